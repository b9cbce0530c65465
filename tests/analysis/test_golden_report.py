"""The analysis reproduces its golden reports (``tests/golden``): the refactoring guard.

Each golden case is a small run-set of the simulated rig with one hidden effect, packed in
``tests/golden/<case>.tar.xz``, and the ``report.json`` the analysis wrote for it
(``tests/golden/make_golden.py``, which also says when the goldens may be rewritten).  The test
re-analyses the run-set through ``rattle analyse`` and compares: the same keys, the same cause,
the same notes and evidence texts, the same candidate names and significance flags, and every
number within the tolerance of its kind (below).  The cases cover: tooth errors (pooled
baseline profile, the forced-contact boundary chosen on one fold, the compliant-drive ensemble,
the Eq. 67 alternative), Coulomb friction measured in free flight (friction at the rig file's
damping), and Coulomb friction near the rattle onset (3 free flights: drags fitted to the
amplitudes, a bound, the one-drag-at-a-time hypotheses deciding, gravity held).
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest

GOLDEN = Path(__file__).resolve().parents[1] / "golden"
sys.path.insert(0, str(GOLDEN))
from make_golden import CASES, analyse, unpack  # noqa: E402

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


@pytest.mark.slow
@pytest.mark.parametrize("case", sorted(CASES))
def test_report_matches_golden(case, tmp_path):
    want = json.loads((GOLDEN / f"{case}.report.json").read_text())
    got = analyse(unpack(case, tmp_path), tmp_path / "report")
    got.pop("input")
    assert got["cause"] == want["cause"]
    assert got["notes"] == want["notes"]
    assert {n: c["significant"] for n, c in got["candidates"].items()} == {
        n: c["significant"] for n, c in want["candidates"].items()}
    problems: list[str] = []
    _compare(got, want, "report", problems)
    assert not problems, "\n".join(problems[:40])


def test_comparison_catches_a_changed_figure():
    """The comparison itself fails on a changed number, text, flag or key."""
    want = {"gain": 0.5, "fit_rad": 1e-4, "notes": ["a"], "c": {"significant": True}}
    for changed in ({"gain": 0.5 + 1e-5, "fit_rad": 1e-4, "notes": ["a"], "c": {"significant": True}},
                    {"gain": 0.5, "fit_rad": 1e-4 * (1 + 1e-8), "notes": ["a"], "c": {"significant": True}},
                    {"gain": 0.5, "fit_rad": 1e-4, "notes": ["b"], "c": {"significant": True}},
                    {"gain": 0.5, "fit_rad": 1e-4, "notes": ["a"], "c": {"significant": False}},
                    {"gain": 0.5, "fit_rad": 1e-4, "notes": ["a"], "c": {}}):
        problems: list[str] = []
        _compare(changed, want, "report", problems)
        assert problems, changed
    same: list[str] = []
    _compare(json.loads(json.dumps(want)), want, "report", same)
    assert not same
