"""Choosing between extensions on a training fold (discrepancy.scoring.loo_fit_error)."""

from __future__ import annotations

import numpy as np
import pytest

from gear_rattle_analysis.discrepancy import clearly_better, loo_fit_error


def test_a_model_without_parameter_gets_its_plain_rms():
    e = np.array([[1e-3], [-2e-3], [np.nan], [2e-3]])
    err, choice = loo_fit_error(e, [0, 1, 2, 3])
    assert choice == 0
    assert err == pytest.approx(np.sqrt((1 + 4 + 4) / 3) * 1e-3)  # the NaN run is left out


def test_leave_one_out_charges_a_fitted_offset_for_fitting_noise_but_not_for_a_real_bias():
    """A model with a fitted offset (grid including 0) is never worse in-sample than the same model
    without it; its leave-one-out error is larger than its in-sample error, and on pure noise not
    better than the fixed model's, while a real bias of the errors is still found."""
    rng = np.random.default_rng(0)
    offsets = np.linspace(-3e-3, 3e-3, 61)
    rows = range(12)
    for bias, fitted_should_win in ((0.0, False), (2e-3, True)):
        errors = rng.normal(bias, 1e-3, 12)
        fixed = errors[:, None]
        fitted = errors[:, None] - offsets[None, :]
        in_sample = np.sqrt(np.min(np.mean(fitted**2, axis=0)))
        e_fixed, _ = loo_fit_error(fixed, rows)
        e_fitted, choice = loo_fit_error(fitted, rows)
        assert e_fixed == pytest.approx(np.sqrt(np.mean(errors**2)))
        assert in_sample <= e_fixed
        assert e_fitted > in_sample
        assert (e_fitted < e_fixed) == fitted_should_win, (bias, e_fitted, e_fixed)
        assert abs(offsets[choice] - np.mean(errors)) <= 0.05e-3 + 1e-12


def test_the_choice_is_the_training_minimum_and_rows_select_the_training_fold():
    e = np.array([[3.0, 1.0, 2.0], [3.0, 1.0, 2.0], [0.0, 5.0, 5.0]]) * 1e-3
    assert loo_fit_error(e, [0, 1])[1] == 1
    assert loo_fit_error(e, [2])[1] == 0
    err, choice = loo_fit_error(e, [0, 1])
    assert err == pytest.approx(1e-3)  # leaving either run out still picks value 1
    assert loo_fit_error(np.full((2, 3), np.nan), [0, 1]) == (float("inf"), 0)


def test_clearly_better_needs_a_paired_advantage_beyond_two_standard_errors():
    rng = np.random.default_rng(1)
    a = rng.uniform(0.5, 1.5, 30) * 1e-6
    assert clearly_better(a, 0.5 * a)  # b halves every run's squared error
    mixed = a * np.where(np.arange(30) % 2 == 0, 0.4, 1.5)  # better on half the runs, worse on the rest
    assert np.sum(mixed) < np.sum(a)  # lower in total ...
    assert not clearly_better(a, mixed)  # ... but not beyond the run-to-run spread of the difference
    assert not clearly_better(a, a)  # equal: no advantage
    assert not clearly_better(0.5 * a, a)  # worse
    assert not clearly_better(a[:2], 0.1 * a[:2])  # fewer than 3 runs: never
    b = 0.5 * a.copy()
    b[:5] = np.nan  # unusable runs are left out of the pairing
    assert clearly_better(a, b)


def _fake_runs(amplitudes_mrad, half_backlash=0.015):
    from types import SimpleNamespace

    return [SimpleNamespace(run=SimpleNamespace(id=f"r{i}"), mean_amplitude_rad=a * 1e-3, run_half_backlash=half_backlash,
                            fit=SimpleNamespace(time_phase_rad=0.3 + 0.1 * i), gravity_phase_rad=None)
            for i, a in enumerate(amplitudes_mrad)]


def test_the_back_flank_test_decides_on_the_runs_near_it_only(monkeypatch):
    """discrepancy.back_flank.back_flank_test: the varying band (Eq. 6) is used when it lowers the error of the runs
    near the back flank by at least MIN_GAIN, only those runs are re-predicted, and it refuses to decide
    without Psi, without eccentricity, or with fewer than 3 runs near the flank."""
    import dataclasses
    import math
    from types import SimpleNamespace

    from gear_rattle_analysis import geometry
    from gear_rattle_analysis.discrepancy import back_flank
    from gear_rattle_analysis.params import GearRig, ModelChoices
    from gear_rattle_analysis.predict import RunModelInputs

    rig, choices = GearRig(alignment_rad=3.14159), ModelChoices()
    monkeypatch.setattr(back_flank, "model_inputs", lambda a, rig_, ch: RunModelInputs(rig_, ch, 1.0, 0.4, 0.0))
    runs = _fake_runs([5.0, 24.0, 25.0, 26.0, 27.0])  # 30 mrad backlash: four runs near the back flank, under the clip
    base = {a.run.id: SimpleNamespace(mean_amplitude_rad=a.mean_amplitude_rad + 1e-3) for a in runs}
    calls = []

    def run_test(err_varying_rad):
        calls.clear()
        it = iter([a for a in runs if a.mean_amplitude_rad >= 0.75 * 0.03])
        pred = lambda inp: (calls.append(inp.backlash_variation),  # noqa: E731
                            SimpleNamespace(mean_amplitude_rad=next(it).mean_amplitude_rad + err_varying_rad))[1]
        return back_flank.back_flank_test(runs, rig, choices, base, pred)

    test, varied = run_test(0.5e-3)  # half the constant band's 1 mrad error
    assert test.used and test.n_runs == 4 and set(varied) == {"r1", "r2", "r3", "r4"}
    assert test.error_constant_band_rad == pytest.approx(1e-3) and test.error_varying_band_rad == pytest.approx(0.5e-3)
    amp, _ = geometry.backlash_variation(rig)
    assert all(c[0] == amp for c in calls)
    # with the gravity placed by the geometry, the band's time phase is the STE's own (d_t)
    assert [math.remainder(c[1] - a.fit.time_phase_rad, 2 * math.pi) for c, a in zip(calls, runs[1:])] == pytest.approx(
        [0.0] * 4, abs=1e-12)
    test, varied = run_test(0.9e-3)  # 10 % better: not enough
    assert not test.used and varied == {}
    for bad_rig, word in ((dataclasses.replace(rig, alignment_rad=None), "Psi"),
                          (dataclasses.replace(rig, eccentricity_drive_m=0.0, eccentricity_driven_m=0.0), "constant")):
        test, varied = back_flank.back_flank_test(runs, bad_rig, choices, base, lambda inp: None)
        assert not test.used and word in test.reason and varied == {}
    test, _ = back_flank.back_flank_test(runs[:3], rig, choices, base, lambda inp: None)
    assert not test.used and test.n_runs == 2
