"""Several causes, contributions and unexplained (discrepancy.decision.decide) on synthetic results."""

from __future__ import annotations

from dataclasses import dataclass

import pytest

from gear_rattle_analysis.discrepancy import CandidateResult, name_cause
from gear_rattle_analysis.discrepancy import thresholds as th
from gear_rattle_analysis.discrepancy.decision import (
    CombinationRecord,
    DiscrepancySignificance,
    combination_pool,
    decide,
)
from gear_rattle_analysis.discrepancy.detection import Detection
from gear_rattle_analysis.discrepancy.drag import DragPreference

CLOSE_SCORE, MIN_GAIN, UNEXPLAINED_MAX_GAIN = th.CLOSE_SCORE, th.MIN_GAIN, th.UNEXPLAINED_MAX_GAIN
COMBINED_MAX_CAUSES, COMBINED_MIN_DROP, TOLERANCE = th.COMBINED_MAX_CAUSES, th.COMBINED_MIN_DROP, th.COMBINED_TOLERANCE
MIN_RATIO, MIN_SHARE = th.DISCREPANCY_MIN_NOISE_RATIO, th.DISCREPANCY_MIN_BACKLASH_SHARE

ERROR_BASELINE_RAD = 2.0e-3
ORDER = ("damping", "coulomb_friction", "servo_tracking", "tooth_errors")
BACKLASH_RAD = 0.5 * ERROR_BASELINE_RAD / MIN_SHARE  # the error is 2x the practical floor
NOISY = DiscrepancySignificance(ERROR_BASELINE_RAD, ERROR_BASELINE_RAD / (2 * MIN_RATIO), BACKLASH_RAD)
QUIET = DiscrepancySignificance(ERROR_BASELINE_RAD, ERROR_BASELINE_RAD / (0.5 * MIN_RATIO),
                                BACKLASH_RAD)


@dataclass(frozen=True)
class _Structure:
    order: int
    statistic: float
    significant: bool
    amplitude_rad_per_s2: float = 4.6


#: a departure ten times its detection limit: strong enough to name a cause on direct evidence alone
STRONG = Detection(0.4, 0.01, 0.0, "1", th.DETECTION_Z)


def _set(**scores_and_flags) -> dict[str, CandidateResult]:
    """name=(score, significant, direct), in the loop's order."""
    defaults = {n: (0.0, False, False) for n in ORDER}
    defaults.update(scores_and_flags)
    return {n: CandidateResult(n, {}, defaults[n][1], f"evidence for {n}", score=defaults[n][0],
                               error_rad=(1.0 - defaults[n][0]) * ERROR_BASELINE_RAD, direct=defaults[n][2],
                               detection=STRONG)
            for n in ORDER}


def _combos(**gains) -> dict[frozenset, CombinationRecord]:
    """members joined by '__' = score."""
    out = {}
    for key, g in gains.items():
        members = tuple(n for n in ORDER if n in key.split("__"))
        out[frozenset(members)] = CombinationRecord(members, g, (1.0 - g) * ERROR_BASELINE_RAD)
    return out


def test_discrepancy_significance_is_the_ratio_to_the_noise_floor():
    assert NOISY.significant and NOISY.ratio == pytest.approx(2 * MIN_RATIO)
    assert not QUIET.significant
    assert DiscrepancySignificance(1e-3, 0.0).significant  # no noise at all: any error is a discrepancy
    # beyond the noise but under the practical floor (the baseline model's own error without any effect)
    small = DiscrepancySignificance(ERROR_BASELINE_RAD, NOISY.noise_floor_rad, 4 * BACKLASH_RAD)
    assert small.ratio > MIN_RATIO and not small.significant


def test_two_causes_named_with_contributions_summing_to_one():
    cands = _set(damping=(0.5, True, True), tooth_errors=(0.3, True, True))
    d = decide(cands, ERROR_BASELINE_RAD, _combos(damping__tooth_errors=0.9), NOISY)
    assert d.causes == ("damping", "tooth_errors") and d.cause == "damping"
    assert d.gain == pytest.approx(0.9) and d.error_rad == pytest.approx(0.1 * ERROR_BASELINE_RAD)
    # drops: without tooth errors 0.9 - 0.5 = 0.4, without damping 0.9 - 0.3 = 0.6
    assert d.drops == pytest.approx({"damping": 0.6, "tooth_errors": 0.4})
    assert d.contributions == pytest.approx({"damping": 0.6, "tooth_errors": 0.4})
    assert sum(d.contributions.values()) == pytest.approx(1.0)
    assert d.combination == ("damping", "tooth_errors")


def test_strongest_first_is_by_contribution_not_by_loop_order():
    cands = _set(damping=(0.2, True, True), tooth_errors=(0.6, True, True))
    d = decide(cands, ERROR_BASELINE_RAD, _combos(damping__tooth_errors=0.9), NOISY)
    assert d.causes == ("tooth_errors", "damping")


def test_a_cause_adding_less_than_the_margin_is_left_out():
    cands = _set(coulomb_friction=(0.85, True, True), servo_tracking=(-0.1, True, True))
    gain = 0.85 + COMBINED_MIN_DROP / 2
    d = decide(cands, ERROR_BASELINE_RAD, _combos(coulomb_friction__servo_tracking=gain), NOISY)
    assert d.causes == ("coulomb_friction",) and d.cause == "coulomb_friction"
    assert d.gain == pytest.approx(0.85) and d.contributions == {"coulomb_friction": 1.0}
    assert any("servo_tracking is significant but left out" in n for n in d.notes)
    d2 = decide(cands, ERROR_BASELINE_RAD, _combos(coulomb_friction__servo_tracking=0.85 + 2 * COMBINED_MIN_DROP), NOISY)
    assert d2.causes == ("coulomb_friction", "servo_tracking")


def test_a_combination_worse_than_the_best_single_is_not_reported():
    # each member's drop passes the margin only against a weak partner; the combination stays under the best single
    cands = _set(damping=(0.8, True, True), servo_tracking=(0.7, True, True))
    gain = 0.8 - 2 * TOLERANCE
    d = decide(cands, ERROR_BASELINE_RAD, _combos(damping__servo_tracking=gain), NOISY)
    assert d.causes == ("damping",) and d.gain == pytest.approx(0.8)


def test_three_causes_eliminated_back_to_two():
    cands = _set(damping=(0.4, True, True), coulomb_friction=(0.1, True, True), tooth_errors=(0.4, True, True))
    combos = _combos(damping__coulomb_friction__tooth_errors=0.91, damping__tooth_errors=0.90,
                     damping__coulomb_friction=0.45, coulomb_friction__tooth_errors=0.45)
    d = decide(cands, ERROR_BASELINE_RAD, combos, NOISY)
    assert set(d.causes) == {"damping", "tooth_errors"} and d.gain == pytest.approx(0.90)
    assert any("coulomb_friction is significant but left out" in n for n in d.notes)


def test_pool_drops_the_non_preferred_drag_of_a_close_pair_and_is_capped():
    cands = _set(damping=(0.9, True, True), coulomb_friction=(0.9 - CLOSE_SCORE / 2, True, True),
                 servo_tracking=(0.1, True, True))
    pref = DragPreference("damping", -12.0, 0.99, 20)
    assert combination_pool(cands, pref) == ("damping", "servo_tracking")
    assert combination_pool(cands, None) == ("damping", "coulomb_friction", "servo_tracking")
    four = _set(damping=(0.4, True, True), coulomb_friction=(0.1, True, True), servo_tracking=(0.3, True, True),
                tooth_errors=(0.2, True, True))
    pool = combination_pool(four)
    assert len(pool) == COMBINED_MAX_CAUSES and "coulomb_friction" not in pool


def test_single_significant_cause_is_exactly_name_cause():
    for cands in (_set(servo_tracking=(0.9, True, True), damping=(0.95, False, False)),
                  _set(tooth_errors=(0.05, True, True)),  # direct evidence alone, no discrepancy beyond noise
                  _set()):
        want = name_cause(cands, ERROR_BASELINE_RAD)
        got = decide(cands, ERROR_BASELINE_RAD, {}, QUIET)
        assert (got.cause, got.gain, got.error_rad, got.notes) == (want.cause, want.gain, want.error_rad, want.notes)
        assert got.causes == (() if want.cause == "none" else (want.cause,))


def test_no_candidate_and_a_significant_discrepancy_is_unexplained():
    d = decide(_set(), ERROR_BASELINE_RAD, {}, NOISY)
    assert d.cause == "unexplained" and d.causes == () and d.contributions == {}
    assert d.gain == 0.0 and d.error_rad == ERROR_BASELINE_RAD
    assert "no candidate is significant" in d.notes[-1]
    assert decide(_set(), ERROR_BASELINE_RAD, {}, QUIET).cause == "none"


def test_direct_evidence_alone_with_a_significant_discrepancy_is_unexplained():
    cands = _set(tooth_errors=(0.05, True, True))
    assert name_cause(cands, ERROR_BASELINE_RAD).cause == "tooth_errors"  # the single-cause rule names it
    d = decide(cands, ERROR_BASELINE_RAD, {}, NOISY)
    assert d.cause == "unexplained" and "tooth_errors is measured directly" in d.notes[-1]


def test_weak_combination_of_significant_candidates_is_unexplained():
    cands = _set(damping=(0.1, True, True), tooth_errors=(0.05, True, False))
    d = decide(cands, ERROR_BASELINE_RAD, _combos(damping__tooth_errors=MIN_GAIN - 0.05), NOISY)
    assert d.cause == "unexplained"


def test_free_flight_structure_overrules_a_partial_explanation():
    cands = _set(damping=(UNEXPLAINED_MAX_GAIN - 0.1, True, True))
    ripple = _Structure(5, 30.0, True)
    d = decide(cands, ERROR_BASELINE_RAD, {}, NOISY, structure=ripple)
    assert d.cause == "unexplained" and d.causes == ()
    assert "order 5" in d.notes[-1] and "best extension (damping)" in d.notes[-1]
    # not without the structure, nor with the discrepancy within noise, nor when the extension explains most
    assert decide(cands, ERROR_BASELINE_RAD, {}, NOISY, structure=_Structure(5, 1.0, False)).cause == "damping"
    assert decide(cands, ERROR_BASELINE_RAD, {}, QUIET, structure=ripple).cause == "damping"
    good = _set(damping=(min(UNEXPLAINED_MAX_GAIN + 0.1, 0.99), True, True))
    d = decide(good, ERROR_BASELINE_RAD, {}, NOISY, structure=ripple)
    assert d.cause == "damping" and "may stand in for it" in d.notes[-1]
    # the same extension inferred from the amplitudes alone (too few free flights to measure the drag)
    inferred = _set(damping=(min(UNEXPLAINED_MAX_GAIN + 0.1, 0.99), True, False))
    d = decide(inferred, ERROR_BASELINE_RAD, {}, NOISY, structure=ripple)
    assert d.cause == "unexplained" and "rests on the amplitudes alone" in d.notes[-1], d.notes
    assert decide(inferred, ERROR_BASELINE_RAD, {}, NOISY, structure=_Structure(5, 1.0, False)).cause == "damping"


def test_a_torque_no_candidate_models_is_named_in_the_unexplained_note():
    """No candidate significant (the drags measured with the torque fitted alongside): unexplained,
    and the note gives the torque's order, amplitude and statistic."""
    d = decide(_set(), ERROR_BASELINE_RAD, {}, NOISY, structure=_Structure(4, 388.0, True))
    assert d.cause == "unexplained" and d.causes == ()
    assert "no candidate is significant" in d.notes[-1] and "order 4" in d.notes[-1] and "4.6 rad/s^2" in d.notes[-1]
    assert "torque" not in decide(_set(), ERROR_BASELINE_RAD, {}, NOISY, structure=_Structure(4, 3.0, False)).notes[-1]


def test_residual_structure_needs_both_its_statistic_and_its_amplitude():
    from gear_rattle_analysis.discrepancy.unexplained import residual_structure

    spectrum = {"amplitude_over_sigma": [400.0, 2.0, 11.0, 1.0], "amplitude_rad_per_s2": [0.1, 0.001, 0.5, 0.002]}
    st = residual_structure(spectrum, min_amplitude_rad_per_s2=0.3)
    assert st.order == 3 and st.significant  # order 1 (gravity) is not a candidate for the peak
    assert not residual_structure(spectrum, min_amplitude_rad_per_s2=0.6).significant
    assert not residual_structure(spectrum, 0.3, threshold=12.0).significant
    assert residual_structure({"amplitude_over_sigma": [], "amplitude_rad_per_s2": []}) is None
