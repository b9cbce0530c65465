"""Choosing between extensions on a training fold (discrepancy.loo_fit_error)."""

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
