"""The analysis reproduces its golden reports (``tests/golden``): the refactoring guard.

Each golden case is a small run-set of the simulated rig with one hidden effect, packed in
``tests/golden/<case>.tar.xz``, and the ``report.json`` the analysis wrote for it
(``tests/golden/make_golden.py``, which also says when the goldens may be rewritten).  The test
re-analyses the run-set through ``rattle analyse`` and compares: the same keys, the same cause,
the same notes and evidence texts, the same candidate names and significance flags, and every
number within the tolerance of its kind (``make_golden.compare_reports``).  The cases cover: tooth errors (pooled
baseline profile, the forced-contact boundary chosen on one fold, the compliant-drive ensemble,
the Eq. 67 alternative), Coulomb friction measured in free flight (friction at the rig file's
damping), and Coulomb friction near the rattle onset (3 free flights: drags fitted to the
amplitudes, a bound, the one-drag-at-a-time hypotheses deciding, gravity held).
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

GOLDEN = Path(__file__).resolve().parents[1] / "golden"
sys.path.insert(0, str(GOLDEN))
from make_golden import CASES, analyse, compare_reports, unpack  # noqa: E402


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
    problems = compare_reports(got, want)
    assert not problems, "\n".join(problems[:40])


def test_comparison_catches_a_changed_figure():
    """The comparison itself fails on a changed number, text, flag or key."""
    want = {"gain": 0.5, "fit_rad": 1e-4, "notes": ["a"], "c": {"significant": True}}
    for changed in ({"gain": 0.5 + 1e-5, "fit_rad": 1e-4, "notes": ["a"], "c": {"significant": True}},
                    {"gain": 0.5, "fit_rad": 1e-4 * (1 + 1e-8), "notes": ["a"], "c": {"significant": True}},
                    {"gain": 0.5, "fit_rad": 1e-4, "notes": ["b"], "c": {"significant": True}},
                    {"gain": 0.5, "fit_rad": 1e-4, "notes": ["a"], "c": {"significant": False}},
                    {"gain": 0.5, "fit_rad": 1e-4, "notes": ["a"], "c": {}}):
        assert compare_reports(changed, want), changed
    assert not compare_reports(json.loads(json.dumps(want)), want)
