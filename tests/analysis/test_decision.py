"""Naming the cause (discrepancy.decision.name_cause) on synthetic candidate results, branch by branch."""

from __future__ import annotations

import pytest

from gear_rattle_analysis.discrepancy import CandidateResult, name_cause
from gear_rattle_analysis.discrepancy.detection import Detection
from gear_rattle_analysis.discrepancy.drag import DragPreference
from gear_rattle_analysis.discrepancy.thresholds import CLOSE_SCORE, DETECTION_Z, DIRECT_NAMING_FACTOR, MIN_GAIN

ERROR_BASELINE_RAD = 2.0e-3


def _result(name: str, score: float, significant: bool = True, direct: bool = False,
            over_limit: float = 5.0) -> CandidateResult:
    """A result whose measured departure is ``over_limit`` times its detection limit."""
    detection = Detection(over_limit * DETECTION_Z * 0.01, 0.01, 0.0, "1", DETECTION_Z)
    return CandidateResult(name, {}, significant, f"evidence for {name}", score=score,
                           error_rad=(1.0 - score) * ERROR_BASELINE_RAD, direct=direct, statistic=detection.z,
                           threshold=DETECTION_Z, detection=detection)


def _set(**scores_and_flags) -> dict[str, CandidateResult]:
    """name=(score, significant, direct), in the loop's order (damping, friction, servo, tooth errors)."""
    order = ("damping", "coulomb_friction", "servo_tracking", "tooth_errors")
    defaults = {n: (0.0, False, False) for n in order}
    defaults.update(scores_and_flags)
    return {n: _result(n, *defaults[n]) for n in order}


def test_eligible_best_is_named_with_its_gain_and_error():
    cands = _set(servo_tracking=(0.9, True, True), tooth_errors=(0.5, True, True), damping=(0.95, False, False))
    d = name_cause(cands, ERROR_BASELINE_RAD)
    assert d.cause == "servo_tracking"  # damping scores higher but is not significant
    assert d.gain == pytest.approx(0.9) and d.error_rad == pytest.approx(0.1 * ERROR_BASELINE_RAD)
    assert d.notes == ()


def test_significant_below_min_gain_is_not_eligible():
    cands = _set(coulomb_friction=(MIN_GAIN - 1e-3, True, False), tooth_errors=(MIN_GAIN, True, False))
    assert name_cause(cands, ERROR_BASELINE_RAD).cause == "tooth_errors"  # score >= MIN_GAIN: eligible


def test_close_scores_get_a_note():
    cands = _set(servo_tracking=(0.80, True, True), tooth_errors=(0.80 - CLOSE_SCORE / 2, True, True))
    d = name_cause(cands, ERROR_BASELINE_RAD)
    assert d.cause == "servo_tracking"
    assert len(d.notes) == 1 and d.notes[0].startswith("tooth_errors explain(s) the held-out data almost as well as "
                                                       "servo_tracking")
    far = _set(servo_tracking=(0.80, True, True), tooth_errors=(0.80 - 2 * CLOSE_SCORE, True, True))
    assert name_cause(far, ERROR_BASELINE_RAD).notes == ()


@pytest.mark.parametrize("preferred", ["damping", "coulomb_friction"])
def test_drag_pair_tie_is_decided_by_the_free_flights(preferred):
    cands = _set(damping=(0.97, True, True), coulomb_friction=(0.96, True, True))
    pref = DragPreference(preferred, 120.0 if preferred == "coulomb_friction" else -120.0, 0.99, 40)
    d = name_cause(cands, ERROR_BASELINE_RAD, pref)
    assert d.cause == preferred
    assert d.gain == pytest.approx(cands[preferred].score)
    assert "the free flights fitted with one drag at a time prefer " + preferred in d.notes[0]
    other = "coulomb_friction" if preferred == "damping" else "damping"
    assert d.notes[1].startswith(f"{other} explain(s) the held-out data almost as well as {preferred}")


def test_drag_pair_tie_without_a_preference_keeps_the_best_score():
    cands = _set(damping=(0.97, True, True), coulomb_friction=(0.96, True, True))
    for pref in (None, DragPreference(None, 1.0, 0.5, 3)):
        d = name_cause(cands, ERROR_BASELINE_RAD, pref)
        assert d.cause == "damping" and len(d.notes) == 1  # only the close-scores note


def test_drag_pair_apart_by_more_than_close_score_ignores_the_preference():
    cands = _set(damping=(0.97, True, True), coulomb_friction=(0.97 - 2 * CLOSE_SCORE, True, True))
    d = name_cause(cands, ERROR_BASELINE_RAD, DragPreference("coulomb_friction", 200.0, 1.0, 40))
    assert d.cause == "damping" and d.notes == ()


def test_direct_evidence_alone_names_the_only_direct_candidate_with_a_note():
    cands = _set(tooth_errors=(0.05, True, True), coulomb_friction=(0.02, True, False))
    d = name_cause(cands, ERROR_BASELINE_RAD)
    assert d.cause == "tooth_errors" and d.gain == pytest.approx(0.05)
    assert d.notes == ("tooth_errors is named on its direct evidence alone (the only effect measured beyond its "
                       "detection limit); its extension explains only 5% of the held-out error, under the 20% that "
                       "would confirm it",)


@pytest.mark.parametrize("factor, named", [(DIRECT_NAMING_FACTOR, True), (0.99 * DIRECT_NAMING_FACTOR, False),
                                            (1.1, False)])
def test_direct_evidence_alone_needs_a_departure_well_beyond_its_limit(factor, named):
    cands = _set(tooth_errors=(0.05, True, True))
    cands["tooth_errors"] = _result("tooth_errors", 0.05, True, True, over_limit=factor)
    assert name_cause(cands, ERROR_BASELINE_RAD).cause == ("tooth_errors" if named else "none")


def test_two_direct_candidates_below_min_gain_name_none():
    cands = _set(tooth_errors=(0.05, True, True), servo_tracking=(0.1, True, True))
    d = name_cause(cands, ERROR_BASELINE_RAD)
    assert (d.cause, d.gain, d.error_rad, d.notes) == ("none", 0.0, ERROR_BASELINE_RAD, ())


def test_nothing_significant_names_none():
    cands = _set(damping=(0.9, False, True), tooth_errors=(0.5, False, True))
    d = name_cause(cands, ERROR_BASELINE_RAD)
    assert (d.cause, d.gain, d.error_rad, d.notes) == ("none", 0.0, ERROR_BASELINE_RAD, ())


def test_direct_candidate_that_makes_things_worse_names_none():
    worse = _set(servo_tracking=(-MIN_GAIN - 1e-3, True, True))
    assert name_cause(worse, ERROR_BASELINE_RAD).cause == "none"
    slightly_worse = _set(servo_tracking=(-MIN_GAIN + 1e-3, True, True))
    assert name_cause(slightly_worse, ERROR_BASELINE_RAD).cause == "servo_tracking"


def test_first_of_equal_scores_wins():
    cands = _set(servo_tracking=(0.6, True, True), tooth_errors=(0.6, True, True))
    assert name_cause(cands, ERROR_BASELINE_RAD).cause == "servo_tracking"
