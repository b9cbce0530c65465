#!/usr/bin/env python3
"""Compound, torque-ripple and none sets: the causes and gains of main's analysis and of this tree's.

The run-sets are simulated once with this tree's simulated rig (the torque ripple exists only here);
each is analysed by this tree's ``rattle analyse`` and by main's (``git archive main`` unpacked into a
temporary directory and run in a subprocess with its ``analysis/src`` first on the path), so both
columns come from one run of this script on the same data.

    nice -n 5 ./rattle exec python benchmarks/bench_attribution_compound.py [--sets a,b] [--ref main]

Sizes: ``hidden.small_sweep`` (12 runs per set, 10 s forcing), 12 model periods (as
``tests/analysis/test_hidden_compound.py``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
from pathlib import Path

from gear_rattle_analysis.hidden import (
    draw_compound_scenario,
    draw_ripple_scenario,
    draw_scenario,
    make_scenario_runset,
    other_rig_config,
    small_sweep,
)

REPO = Path(__file__).resolve().parents[1]

#: name -> (scenario maker, on the other rig); the damping + tooth-error set at lower eps (damping drawn low)
LOW_EPS = (0.37, 0.39, 0.41)
SETS = {
    "seed damping+tooth_errors s12": (lambda: draw_compound_scenario(("damping", "tooth_errors"), 12), False),
    "seed friction+servo s12": (lambda: draw_compound_scenario(("coulomb_friction", "servo_tracking"), 12), False),
    "other friction+servo s21": (lambda: draw_compound_scenario(("coulomb_friction", "servo_tracking"), 21,
                                                                other_rig_config()), True),
    "seed ripple s11": (lambda: draw_ripple_scenario(11), False),
    "other ripple s21": (lambda: draw_ripple_scenario(21, other_rig_config()), True),
    "seed none s11": (lambda: draw_scenario("none", 11), False),
    "other none s21": (lambda: draw_scenario("none", 21), True),
}

ANALYSE = ("import json, sys; from gear_rattle_analysis import cli; "
           "rc = cli.main(['analyse', sys.argv[1], '--out', sys.argv[2], '--quiet', '--model-periods', '12']); "
           "sys.exit(rc)")


def _analyse(src: Path, runset: Path, out: Path) -> dict:
    env = {**os.environ, "PYTHONPATH": str(src)}
    done = subprocess.run([sys.executable, "-c", ANALYSE, str(runset), str(out)], env=env, capture_output=True,
                          text=True)
    if done.returncode:
        raise SystemExit(f"analysis of {runset} by {src} failed:\n{done.stderr[-2000:]}")
    return json.loads((out / "report.json").read_text())


def _summary(r: dict) -> str:
    causes = r.get("causes")
    names = "+".join(causes) if causes else r["cause"]
    contrib = r.get("contributions") or {}
    shares = " (" + ", ".join(f"{k} {v:.2f}" for k, v in contrib.items()) + ")" if len(contrib) > 1 else ""
    return f"{names}{shares} gain {r['gain']:.3f}"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--sets", default=",".join(SETS), help="comma-separated subset of: " + ", ".join(SETS))
    p.add_argument("--ref", default="main", help="the git revision compared with this tree (default main)")
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="bench_attribution_") as tmp:
        tmp = Path(tmp)
        archive = tmp / "ref.tar"
        subprocess.run(["git", "-C", str(REPO), "archive", "--format=tar", "-o", str(archive), args.ref, "analysis"],
                       check=True)
        with tarfile.open(archive) as tar:
            tar.extractall(tmp / "ref", filter="data")
        ref_src, here_src = tmp / "ref" / "analysis" / "src", REPO / "analysis" / "src"
        print(f"{'set':32s} | {args.ref + ' (before)':40s} | this tree (after)")
        for name in args.sets.split(","):
            make, other = SETS[name]
            scenario = make()
            kw = small_sweep(other)
            if "damping+tooth" in name:
                kw["eps_values"] = LOW_EPS
            data = make_scenario_runset(scenario, tmp / name.replace(" ", "_") / "runset", **kw)
            before = _analyse(ref_src, data, data.parent / "before")
            after = _analyse(here_src, data, data.parent / "after")
            extra = ""
            if after.get("unexplained"):
                pk = after["discrepancy"]["free_flight_residual_peak"]
                extra = f"; free-flight residual peak order {pk['order']} ({pk['amplitude_over_sigma']:.0f} standard errors)"
            print(f"{name:32s} | {_summary(before):40s} | {_summary(after)}{extra}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
