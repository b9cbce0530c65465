#!/usr/bin/env python3
"""Regenerate the golden run-sets and their reports (``tests/analysis/test_golden_report.py``).

Each case is a small sweep of the simulated rig with one hidden effect, written as a
``gear-rattle-runset/1`` directory and packed into ``tests/golden/<case>.tar.xz``; its report by the
analysis as it stands (``rattle analyse --model-periods MODEL_PERIODS``) goes to
``tests/golden/<case>.report.json``.  Rewriting the reports accepts the analysis's current
behaviour as the reference: do it only in a commit that argues the change of behaviour.

    ./rattle exec python tests/golden/make_golden.py [--reports-only]
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import tarfile
import tempfile
from pathlib import Path

from gear_rattle_analysis import cli
from gear_rattle_analysis.hidden import draw_scenario, make_scenario_runset

HERE = Path(__file__).resolve().parent
MODEL_PERIODS = 12

#: case -> (hidden effect, scenario seed, make_scenario_runset keywords)
CASES = {
    "tooth_errors": ("tooth_errors", 11, {"eps_values": (0.43, 0.48), "phase_values": (0.3, 1.9, 3.5, 5.1),
                                          "baseline_s": 4.0, "ramp_s": 1.0, "forcing_s": 10.0}),
    "friction": ("coulomb_friction", 12, {"eps_values": (0.43, 0.48), "phase_values": (0.3, 1.9, 3.5, 5.1),
                                          "baseline_s": 4.0, "ramp_s": 1.0, "forcing_s": 10.0}),
    # strong friction near the rattle onset: few free flights, the drags fitted to the amplitudes
    "few_flights": ("coulomb_friction", 10, {"eps_values": (0.41, 0.43), "phase_values": (0.3, 1.9, 3.5, 5.1),
                                            "baseline_s": 4.0, "ramp_s": 1.0, "forcing_s": 10.0}),
}


def unpack(case: str, into: Path) -> Path:
    """Extract the case's run-set into ``into`` and return its directory."""
    with tarfile.open(HERE / f"{case}.tar.xz") as tar:
        tar.extractall(into, filter="data")
    return into / case


def analyse(runset: Path, out: Path) -> dict:
    """``rattle analyse`` as the golden test runs it; the report dict."""
    rc = cli.main(["analyse", str(runset), "--out", str(out), "--quiet", "--model-periods", str(MODEL_PERIODS)])
    if rc:
        raise SystemExit(rc)
    return json.loads((out / "report.json").read_text())


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--reports-only", action="store_true", help="keep the packed run-sets, rewrite the reports")
    p.add_argument("--cases", default=",".join(CASES), help="comma-separated subset of " + ", ".join(CASES))
    args = p.parse_args(argv)
    for case in args.cases.split(","):
        effect, seed, kw = CASES[case]
        with tempfile.TemporaryDirectory() as tmp_:
            tmp = Path(tmp_)
            if args.reports_only:
                runset = unpack(case, tmp)
            else:
                runset = make_scenario_runset(draw_scenario(effect, seed), tmp / case, **kw)
                with tarfile.open(HERE / f"{case}.tar.xz", "w:xz") as tar:
                    tar.add(runset, arcname=case)
            report = analyse(runset, tmp / "report")
            report.pop("input")
            (HERE / f"{case}.report.json").write_text(json.dumps(report, indent=1, sort_keys=True) + "\n")
            print(f"{case}: cause {report['cause']}, gain {report['gain']:.3f}", file=sys.stderr)
        shutil.rmtree(tmp_, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
