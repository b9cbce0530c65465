#!/usr/bin/env python3
"""Cost of one ``rattle analyse`` per 40-run set, reference code and this tree side by side.

For each kind of set (no hidden effect, tooth errors, Coulomb friction: the hidden-effect
scenarios of :mod:`gear_rattle_analysis.hidden`, 5 eps levels x 8 phases = 40 runs of 62.5 s,
2.5 M samples) a run-set is simulated once, then analysed by the reference code (a git revision,
default ``main``, extracted with ``git archive``) and by this tree, alternately, each in its own
process (``python -m gear_rattle_analysis.cli analyse``, as a campaign task runs it).  Prints the
wall and CPU seconds per set of both and whether the two ``report.json`` are identical, or agree within
the golden reports' tolerances (the ``input`` path aside).  ``--throughput`` adds the bag of ``bench_analysis_throughput.py`` (36 runs
of 100 s, 3.6 M samples, written once) analysed by both: samples per second end to end.

    .venv/bin/python benchmarks/bench_analysis_cost.py [--kinds none,tooth_errors,coulomb_friction]
        [--reference main] [--work DIR] [--throughput] [--repeat 1]

Each code tree first analyses a small set untimed, so that numba's compilation cache is warm.
"""

from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import tempfile
import time
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
THIS_SRC = REPO / "analysis" / "src"
KINDS = ("none", "tooth_errors", "coulomb_friction")
SEEDS = {"none": 101, "tooth_errors": 102, "coulomb_friction": 103, "damping": 104, "servo_tracking": 105}
EPS_RAD = (0.41, 0.43, 0.45, 0.48, 0.51)
PHASES_RAD = tuple(0.3 + k * 0.785 for k in range(8))
BASELINE_S, RAMP_S, FORCING_S = 8.0, 2.0, 52.5  # 62.5 s at 1 kHz: 62,500 samples per run


def make_set(kind: str, out: Path, quick: bool = False) -> Path:
    """Simulate the 40-run set of ``kind`` into ``out`` (kept when it exists); ``quick``: 8 short runs."""
    from gear_rattle_analysis.hidden import draw_scenario, make_scenario_runset

    if (out / "runset.json").exists():
        return out
    if quick:
        return make_scenario_runset(draw_scenario(kind, SEEDS[kind]), out, eps_values=(0.43, 0.48),
                                    phase_values=(0.3, 1.9, 3.5, 5.1), forcing_s=8.0)
    return make_scenario_runset(draw_scenario(kind, SEEDS[kind]), out, baseline_s=BASELINE_S, ramp_s=RAMP_S,
                                forcing_s=FORCING_S, eps_values=EPS_RAD, phase_values=PHASES_RAD)


def reference_tree(rev: str, into: Path) -> Path:
    """The analysis sources of git revision ``rev`` extracted into ``into`` (``git archive``)."""
    src = into / "analysis" / "src"
    if not (src / "gear_rattle_analysis").is_dir():
        into.mkdir(parents=True, exist_ok=True)
        archive = subprocess.run(["git", "-C", str(REPO), "archive", rev, "analysis/src"], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    return src


def analyse(src: Path, data: Path, out: Path) -> tuple[float, float]:
    """``rattle analyse data --out out`` with the package of ``src``; (wall s, CPU s of the child)."""
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(src), os.environ.get("PYTHONPATH", "")]))
    code = ("import sys, gear_rattle_analysis as g, gear_rattle_analysis.cli as c;"
            f"assert g.__file__.startswith({str(src)!r}), g.__file__;"
            "sys.exit(c.main(sys.argv[1:]))")
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    t0 = time.perf_counter()
    subprocess.run([sys.executable, "-c", code, "analyse", str(data), "--out", str(out), "--quiet"], env=env,
                   check=True, stdout=subprocess.DEVNULL)
    wall = time.perf_counter() - t0
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    return wall, (after.ru_utime - before.ru_utime) + (after.ru_stime - before.ru_stime)


def same_report(a: Path, b: Path) -> str:
    """How two report.json agree, the ``input`` path aside: ``identical``, ``within tolerances`` (the
    golden reports' comparison, ``tests/golden/make_golden.compare_reports``: the same causes, texts
    and flags, identified figures to 1e-9 and predicted ones to 1e-6 relative) or the number of
    figures that differ beyond them."""
    ra, rb = (json.loads((p / "report.json").read_text()) for p in (a, b))
    ra.pop("input", None)
    rb.pop("input", None)
    if ra == rb:
        return "identical"
    sys.path.insert(0, str(REPO / "tests" / "golden"))
    from make_golden import compare_reports

    problems = compare_reports(ra, rb)
    return "within tolerances" if not problems else f"{len(problems)} differences: {problems[0]}"


def _timed_pair(codes: dict[str, Path], data: Path, out: Path, repeat: int, order: list[str]) -> dict[str, tuple]:
    """Best-of-``repeat`` (wall, CPU) of each code on ``data``, alternating the order."""
    best: dict[str, tuple[float, float]] = {}
    for r in range(repeat):
        for name in (order if r % 2 == 0 else order[::-1]):
            wall, cpu = analyse(codes[name], data, out / name)
            if name not in best or wall < best[name][0]:
                best[name] = (wall, cpu)
    return best


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kinds", default=",".join(KINDS), help="comma-separated hidden effects (default: %(default)s)")
    ap.add_argument("--reference", default="main", help="git revision of the reference code (default: main)")
    ap.add_argument("--work", default=None, help="keep sets, trees and reports here (default: a temporary directory)")
    ap.add_argument("--repeat", type=int, default=1, help="analyses per code and set; the fastest counts")
    ap.add_argument("--throughput", action="store_true", help="also the hour-long bag of bench_analysis_throughput")
    args = ap.parse_args(argv)
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="bench_cost_"))
    codes = {"reference": reference_tree(args.reference, work / "reference"), "this tree": THIS_SRC}
    order = list(codes)
    warm = make_set("none", work / "sets" / "warm_up", quick=True)
    for name, src in codes.items():  # fill each tree's numba cache, untimed
        analyse(src, warm, work / "reports" / "warm_up" / name)
    print(f"reference: {args.reference}; cores usable: {len(os.sched_getaffinity(0))}; "
          f"load average at start: {os.getloadavg()[0]:.1f}")
    print(f"{'set':<22}{'reference s':>13}{'(CPU s)':>9}{'this tree s':>13}{'(CPU s)':>9}{'speed-up':>10}  same report")
    for kind in [k for k in args.kinds.split(",") if k]:
        data = make_set(kind, work / "sets" / kind)
        out = work / "reports" / kind
        best = _timed_pair(codes, data, out, args.repeat, order)
        (w0, c0), (w1, c1) = best["reference"], best["this tree"]
        same = same_report(out / "reference", out / "this tree")
        print(f"{kind + ' (40 runs)':<22}{w0:13.1f}{c0:9.1f}{w1:13.1f}{c1:9.1f}{w0 / w1:9.1f}x  {same}")
    if args.throughput:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from bench_analysis_throughput import write_bag

        bag = work / "sets" / "hour_bag"
        count = work / "sets" / "hour_bag.samples"
        if not count.exists():
            count.write_text(str(write_bag(bag, 36, 100.0, work / "sets")))
        n = int(count.read_text())
        out = work / "reports" / "hour_bag"
        best = _timed_pair(codes, bag, out, args.repeat, order)
        (w0, c0), (w1, c1) = best["reference"], best["this tree"]
        print(f"bag, {n} samples: reference {w0:.1f} s (CPU {c0:.1f} s, {n / w0:,.0f} samples/s), this tree "
              f"{w1:.1f} s (CPU {c1:.1f} s, {n / w1:,.0f} samples/s), "
              f"same report {same_report(out / 'reference', out / 'this tree')}")
    print(f"load average at end: {os.getloadavg()[0]:.1f} (2 cores shared: wall times include waiting)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
