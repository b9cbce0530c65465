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
import math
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


# Tolerances.  The analysis is deterministic (its only random numbers are seeded bootstrap
# resamples; BLAS runs single-threaded), so on one machine the report is reproduced bit for bit.
# IDENTIFIED: figures computed from the measured samples by closed-form fits (eccentricity,
# tooth-error profiles, free-flight and contact fits): relative 1e-9 leaves room only for a
# different summation order of a library (numpy/BLAS build), not for a changed computation.
IDENTIFIED_REL = 1e-9
# PREDICTED: figures read from the model's simulations (amplitudes, errors, scores, gains):
# compiled kernels may use fused multiply-adds on another CPU, and a rattling trajectory
# amplifies round-off over its periods; 1e-6 of an amplitude (~1e-9 rad) is far below any
# effect the analysis names (its smallest, 5 % damping, moves amplitudes by ~1e-4 rad).
PREDICTED_REL = 1e-6
# numbers that are zero in the golden (absolute floor for both): 1e-15 rad is below double
# precision of any angle in the reports
ABS_FLOOR = 1e-15
PREDICTED_KEYS = ("amplitude", "score", "error", "gain")


def _tolerance(path: str) -> float:
    leaf = path.rsplit(".", 1)[-1].split("[", 1)[0]
    return PREDICTED_REL if any(k in leaf for k in PREDICTED_KEYS) else IDENTIFIED_REL


def _compare(got, want, path: str, problems: list[str]) -> None:
    if isinstance(want, dict):
        if not isinstance(got, dict) or set(got) != set(want):
            problems.append(f"{path}: keys {sorted(got) if isinstance(got, dict) else got!r} != {sorted(want)}")
            return
        for k in want:
            _compare(got[k], want[k], f"{path}.{k}", problems)
    elif isinstance(want, list):
        if not isinstance(got, list) or len(got) != len(want):
            problems.append(f"{path}: {got!r} != {want!r}")
            return
        for i, (g, w) in enumerate(zip(got, want)):
            _compare(g, w, f"{path}[{i}]", problems)
    elif isinstance(want, bool) or want is None or isinstance(want, str):
        if got != want:
            problems.append(f"{path}: {got!r} != {want!r}")
    elif isinstance(want, (int, float)):
        if isinstance(got, bool) or not isinstance(got, (int, float)):
            problems.append(f"{path}: {got!r} is not a number ({want!r})")
        elif math.isnan(want) or math.isnan(got):  # NaN parameters (an unmeasured standard error)
            if not (math.isnan(want) and math.isnan(got)):
                problems.append(f"{path}: {got!r} != {want!r}")
        elif not math.isclose(got, want, rel_tol=_tolerance(path), abs_tol=ABS_FLOOR):
            problems.append(f"{path}: {got!r} != {want!r} (rel {_tolerance(path):g})")
    else:  # pragma: no cover - json gives nothing else
        problems.append(f"{path}: unexpected {type(want).__name__}")


def compare_reports(got: dict, want: dict) -> list[str]:
    """What differs between two report dicts beyond the tolerances above (``input`` included if present)."""
    problems: list[str] = []
    _compare(got, want, "report", problems)
    return problems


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
