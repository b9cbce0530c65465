#!/usr/bin/env python3
"""Seconds per report figure of ``rattle analyse``, reference code and this tree side by side.

One 40-run set (default: the tooth-error set of ``bench_analysis_cost.py``, simulated once into
``--work``, or ``--set DIR``) is analysed once, in this process, as ``rattle analyse`` does
(``load_measurements``, ``analyse_runs`` with the default 30 model periods).  Then the report of
that one result is written by the reference code (``report.py`` and ``maps.py`` of a git revision,
default ``main``, extracted with ``git archive`` and loaded beside this tree's modules; the rest of
the package is this tree's) and by this tree, alternately, for several rounds, each figure
function of ``write_report`` timed (all drawn in this process; where the code can draw in two
processes, its whole ``write_report`` so is timed as well and printed below the table).  Prints the median wall and CPU seconds per figure and for the
whole ``write_report`` of both, the CPU ratio, and how the two PNGs differ (size in pixels, count
of differing pixels); every other file of the two reports (report.json, report.md, the CSV and NPZ
data) is compared byte for byte.  The reports of the last round stay under
``--work``/reports/{reference,this_tree}.  ``--cold N`` adds N fresh processes per code, each
analysing the set and writing its report once: the first report of a process, which also pays for
importing matplotlib, loading the fonts and building the mathtext parser, as ``rattle analyse`` does.

    .venv/bin/python benchmarks/bench_report_figures.py [--set DIR] [--reference main]
        [--work DIR] [--rounds 5] [--cold 0]
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from types import ModuleType

REPO = Path(__file__).resolve().parents[1]
MODEL_PERIODS = 30  # the default of ``rattle analyse --model-periods``
FIGURES = (("maps", "maps.png"), ("periods", "period_distributions.png"), ("trajectories", "trajectories.png"),
           ("ste", "ste_spectrum.png"), ("free_flight", "free_flight.png"))
CODES = ("reference", "this_tree")


def reference_modules(rev: str, into: Path) -> ModuleType:
    """``report.py`` of revision ``rev`` as a module whose map helpers are that revision's ``maps.py``."""
    pkg = into / "analysis" / "src" / "gear_rattle_analysis"
    if not (pkg / "report.py").is_file():
        into.mkdir(parents=True, exist_ok=True)
        files = [f"analysis/src/gear_rattle_analysis/{name}" for name in ("report.py", "maps.py")]
        archive = subprocess.run(["git", "-C", str(REPO), "archive", rev, *files], check=True,
                                 capture_output=True).stdout
        subprocess.run(["tar", "-x", "-C", str(into)], input=archive, check=True)
    loaded = {}
    for name in ("maps", "report"):
        full = f"gear_rattle_analysis._reference_{name}"
        spec = importlib.util.spec_from_file_location(full, pkg / f"{name}.py")
        module = importlib.util.module_from_spec(spec)
        module.__package__ = "gear_rattle_analysis"
        sys.modules[full] = module
        spec.loader.exec_module(module)
        loaded[name] = module
    report, maps = loaded["report"], loaded["maps"]
    import gear_rattle_analysis.maps as this_maps

    for attr, value in list(vars(report).items()):  # map helpers imported from this tree -> the reference's
        if getattr(this_maps, attr, None) is value and hasattr(maps, attr):
            setattr(report, attr, getattr(maps, attr))
    return report


def analysed(run_set: Path):
    """The analysis result of ``run_set`` as ``rattle analyse`` computes it, and the seconds it took."""
    from gear_rattle_analysis.discrepancy import analyse_runs
    from gear_rattle_analysis.inputs import load_measurements
    from gear_rattle_analysis.params import ModelChoices

    t0 = time.perf_counter()
    data = load_measurements(run_set, None)
    result = analyse_runs(data.runs, data.rig, ModelChoices(), n_steady_periods=MODEL_PERIODS)
    return result, time.perf_counter() - t0, len(data.runs)


def _two_processes(report: ModuleType) -> bool:
    """Whether this code's ``write_report`` can draw in two processes (``figure_processes``)."""
    import inspect

    return "figure_processes" in inspect.signature(report.write_report).parameters


def timed_report(report: ModuleType, result, out: Path, source: str) -> dict[str, tuple[float, float]]:
    """``report.write_report(result, out, source)`` with each figure function timed: (wall s, CPU s of
    this process) per figure and for the whole ``write_report`` (key ``"write_report"``), all drawn in
    this process.  Where the code can draw in two processes, the whole ``write_report`` so is timed
    too (key ``"write_report_2p"``; CPU of this process only)."""
    seconds: dict[str, tuple[float, float]] = {}
    originals = {figure: getattr(report, f"_fig_{figure}") for figure, _ in FIGURES}

    def timed(figure, func):
        def call(*args):
            t0, c0 = time.perf_counter(), time.process_time()
            func(*args)
            seconds[figure] = (time.perf_counter() - t0, time.process_time() - c0)
        return call

    for figure, func in originals.items():
        setattr(report, f"_fig_{figure}", timed(figure, func))
    try:
        one = {"figure_processes": 1} if _two_processes(report) else {}
        t0, c0 = time.perf_counter(), time.process_time()
        report.write_report(result, out, source, **one)
        seconds["write_report"] = (time.perf_counter() - t0, time.process_time() - c0)
    finally:
        for figure, func in originals.items():
            setattr(report, f"_fig_{figure}", func)
    if _two_processes(report):
        t0, c0 = time.perf_counter(), time.process_time()
        report.write_report(result, out, source, figure_processes=2)
        seconds["write_report_2p"] = (time.perf_counter() - t0, time.process_time() - c0)
    return seconds


def pixel_difference(a: Path, b: Path) -> str:
    """How two PNGs differ: 'identical', a size mismatch, or the count of differing pixels."""
    import numpy as np
    from PIL import Image

    pa, pb = (np.asarray(Image.open(p).convert("RGBA")) for p in (a, b))
    if pa.shape != pb.shape:
        return f"size {pa.shape[1]}x{pa.shape[0]} vs {pb.shape[1]}x{pb.shape[0]}"
    differ = int(np.any(pa != pb, axis=2).sum())
    if differ == 0:
        return "identical pixels"
    return f"{differ} of {pa.shape[0] * pa.shape[1]} pixels differ (max {int(np.abs(pa.astype(int) - pb).max())}/255)"


def _print_table(title: str, codes: list[str], seconds: dict, work: Path | None) -> None:
    """Median (wall, CPU) per figure and for ``write_report`` of both codes; with ``work``, the pixels."""
    print(title)
    print(f"{'figure':<26}{'ref wall':>9}{'ref CPU':>9}{'tree wall':>10}{'tree CPU':>9}{'CPU ratio':>10}  pixels")
    rows = [(figure, file_name) for figure, file_name in FIGURES] + [("write_report", "write_report (all)")]
    for key, label in rows:
        (rw, rc), (tw, tc) = ([statistics.median(s[k] for s in seconds[(name, key)]) for k in (0, 1)] for name in codes)
        diff = ""
        if work is not None and key != "write_report":
            diff = pixel_difference(work / "reports" / "reference" / label, work / "reports" / "this_tree" / label)
        print(f"{label:<26}{rw:9.3f}{rc:9.3f}{tw:10.3f}{tc:9.3f}{rc / tc:9.1f}x  {diff}")
    for name in codes:
        if (name, "write_report_2p") in seconds:
            wall = statistics.median(s[0] for s in seconds[(name, "write_report_2p")])
            one = statistics.median(s[0] for s in seconds[(name, "write_report")])
            print(f"{name}: write_report with the figures drawn in two processes: {wall:.3f} s wall "
                  f"(one process: {one:.3f} s, {one / wall:.2f}x)")


def _code(name: str, reference: str, work: Path) -> ModuleType:
    if name == "reference":
        return reference_modules(reference, work / "reference")
    import gear_rattle_analysis.report as this_report

    return this_report


def _cold_child(name: str, reference: str, work: Path, run_set: Path) -> None:
    """In a fresh process: analyse ``run_set``, write its report once with code ``name`` (the first
    figure pays for importing matplotlib and loading fonts, as in ``rattle analyse``); JSON out."""
    report = _code(name, reference, work)
    result, _, _ = analysed(run_set)
    print(json.dumps(timed_report(report, result, work / "cold" / name, str(run_set))))


def _cold_rounds(rounds: int, reference: str, work: Path, run_set: Path) -> dict:
    """``rounds`` fresh processes per code, alternating: their (wall, CPU) per figure."""
    seconds: dict[tuple[str, str], list] = {}
    for rnd in range(rounds):
        for name in (CODES if rnd % 2 == 0 else CODES[::-1]):
            out = subprocess.run([sys.executable, __file__, "--cold-child", name, "--reference", reference,
                                  "--work", str(work), "--set", str(run_set)], check=True, capture_output=True,
                                 text=True).stdout
            for key, value in json.loads(out.splitlines()[-1]).items():
                seconds.setdefault((name, key), []).append(value)
    return seconds


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--set", default=None, help="run-set directory (default: the tooth-error set, made in --work)")
    ap.add_argument("--reference", default="main", help="git revision of the reference code (default: main)")
    ap.add_argument("--work", default=None, help="keep the set, the reference code and the reports here")
    ap.add_argument("--rounds", type=int, default=5, help="report-writing rounds per code in this process")
    ap.add_argument("--cold", type=int, default=0, help="also this many fresh processes per code (each analyses)")
    ap.add_argument("--cold-child", choices=CODES, help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    work = Path(args.work) if args.work else Path(tempfile.mkdtemp(prefix="bench_figures_"))
    if args.set:
        run_set = Path(args.set)
    else:
        sys.path.insert(0, str(Path(__file__).resolve().parent))
        from bench_analysis_cost import make_set

        run_set = make_set("tooth_errors", work / "sets" / "tooth_errors")
    if args.cold_child:
        _cold_child(args.cold_child, args.reference, work, run_set)
        return 0
    codes = {name: _code(name, args.reference, work) for name in CODES}
    result, analyse_s, n_runs = analysed(run_set)
    seconds: dict[tuple[str, str], list[tuple[float, float]]] = {}
    for rnd in range(args.rounds + 1):  # round 0 warms fonts, the mathtext parser and caches, untimed
        for name in (CODES if rnd % 2 == 0 else CODES[::-1]):
            for key, value in timed_report(codes[name], result, work / "reports" / name, str(run_set)).items():
                if rnd:
                    seconds.setdefault((name, key), []).append(value)
    print(f"set: {run_set} ({n_runs} runs, analysed in {analyse_s:.1f} s); reference: {args.reference}; "
          f"cores usable: {len(os.sched_getaffinity(0))}; load average {os.getloadavg()[0]:.1f}")
    _print_table(f"warm, {args.rounds} rounds in this process: median seconds, wall and CPU (CPU: this process "
                 "alone, less disturbed by other load)", CODES, seconds, work)
    for path in sorted((work / "reports" / "reference").iterdir()):
        if path.suffix != ".png":
            same = path.read_bytes() == (work / "reports" / "this_tree" / path.name).read_bytes()
            print(f"{path.name}: {'identical bytes' if same else 'DIFFERENT'}")
    if args.cold:
        _print_table(f"cold, {args.cold} fresh processes per code (first report of the process): median seconds",
                     CODES, _cold_rounds(args.cold, args.reference, work, run_set), None)
    print(f"reports: {work / 'reports' / 'reference'} and {work / 'reports' / 'this_tree'}; "
          f"load average at end {os.getloadavg()[0]:.1f} (2 shared cores: times include waiting)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
