"""The harmonic recurrence against extended-precision sums and explicit designs.

Tolerances: the recurrence adds ~1 ulp per harmonic, so a series of harmonics up to 90 is within
~1e-14 of its size (asserted: 1e-13); the explicit tables round ``k theta`` before the cosine and
are worse at large cumulative angles, which the tests measure side by side.
"""

from __future__ import annotations

import numpy as np
import pytest

from gear_rattle_analysis import fourier_sums, identify, trig_tables


def _angles(rng: np.random.Generator) -> np.ndarray:
    return np.concatenate([np.cumsum(rng.uniform(0.0, 0.0063, 5000)) + 900.0, rng.uniform(-3e4, 3e4, 400),
                           rng.uniform(-1.0, 1.0, 100), [0.0, -0.0, np.pi]])


def _extended(theta: np.ndarray, ks: np.ndarray, c: np.ndarray, s: np.ndarray) -> np.ndarray:
    arg = np.multiply.outer(theta.astype(np.longdouble), ks.astype(np.longdouble))
    return np.cos(arg) @ c.astype(np.longdouble) + np.sin(arg) @ s.astype(np.longdouble)


def test_series_is_the_extended_precision_sum_and_no_worse_than_the_tables():
    rng = np.random.default_rng(11)
    th = _angles(rng)
    ks = np.arange(2, 91)
    c, s = rng.normal(size=ks.size), rng.normal(size=ks.size)
    want = _extended(th, ks, c, s)
    scale = float(np.sum(np.abs(c)) + np.sum(np.abs(s)))
    got = fourier_sums.harmonic_series(th, ks, c, s)
    arg = np.multiply.outer(th, ks.astype(float))
    tables = np.cos(arg) @ c + np.sin(arg) @ s  # numpy's tables
    err_recurrence = float(np.max(np.abs(got - want))) / scale
    err_tables = float(np.max(np.abs(tables - want))) / scale
    assert err_recurrence < 1e-13
    assert err_recurrence < err_tables  # the tables round k theta at 3e4 rad


def test_series_beyond_an_anchor_and_with_sparse_repeated_and_zero_harmonics():
    rng = np.random.default_rng(12)
    th = rng.uniform(-50.0, 50.0, 3000)
    ks = np.array([0, 3, 3, 7, 130, 260, 1])  # across two anchors; 3 twice adds
    c, s = rng.normal(size=ks.size), rng.normal(size=ks.size)
    want = _extended(th, ks, c, s)
    got = fourier_sums.harmonic_series(th, ks, c, s)
    assert float(np.max(np.abs(got - want))) < 1e-12 * float(np.sum(np.abs(c)) + np.sum(np.abs(s)))


def test_series_keeps_the_shape_and_is_the_same_whatever_the_blocks(monkeypatch):
    rng = np.random.default_rng(13)
    th = np.cumsum(rng.uniform(0.0, 0.01, 20011))
    ks = np.arange(2, 41)
    c, s = rng.normal(size=ks.size), rng.normal(size=ks.size)
    whole = fourier_sums.harmonic_series(th, ks, c, s)
    monkeypatch.setattr(fourier_sums, "BLOCK_SAMPLES", 1000)  # 21 blocks in threads
    assert np.array_equal(fourier_sums.harmonic_series(th, ks, c, s), whole)
    assert fourier_sums.harmonic_series(th[:20000].reshape(4, 5000), ks, c, s).shape == (4, 5000)
    assert fourier_sums.harmonic_series(th[:0], ks, c, s).shape == (0,)
    assert np.array_equal(fourier_sums.harmonic_series(th[:10], ks[:0], c[:0], s[:0]), np.zeros(10))


def test_series_refuses_harmonics_that_are_not_non_negative_integers():
    for bad in ([1.5, 2.0], [-1, 2]):
        with pytest.raises(ValueError, match="non-negative integers"):
            fourier_sums.harmonic_series(np.zeros(3), np.array(bad), np.ones(2), np.ones(2))


@pytest.mark.parametrize("ks", [np.arange(2, 61), np.array([1, 4, 9, 17, 40])])
def test_normal_equations_are_the_designs(ks, monkeypatch):
    rng = np.random.default_rng(14)
    monkeypatch.setattr(fourier_sums, "BLOCK_SAMPLES", 7000)  # several blocks, summed in order
    th = np.cumsum(rng.uniform(0.0, 0.01, 30000)) + 40.0
    ys = [rng.normal(size=th.size), np.sin(5 * th) + 0.1 * rng.normal(size=th.size)]
    design = trig_tables.fourier_design(th, ks.astype(float))
    ata, atbs = fourier_sums.fourier_normal_equations(th, ys, ks)
    want = design.T @ design
    assert ata.shape == want.shape and np.allclose(ata, ata.T, rtol=0, atol=0)
    assert float(np.max(np.abs(ata - want))) < 1e-12 * float(np.max(np.abs(want)))
    for y, atb in zip(ys, atbs, strict=True):
        want_b = design.T @ y
        assert float(np.max(np.abs(atb - want_b))) < 1e-12 * float(np.max(np.abs(want_b)))


def test_profile_fit_is_the_least_squares_fit_of_the_design():
    """The profile fit from the normal equations without a design is the explicit least-squares fit
    (coefficients and noise to 1e-11), for a long record and for part of a revolution (the
    ill-conditioned fallback)."""
    rng = np.random.default_rng(15)
    for th in (np.cumsum(rng.uniform(0.0, 0.006, 50000)), np.linspace(0.0, 2.0, 3000)):
        r = 3e-5 * np.sin(18 * th + 0.2) + 1e-5 * np.cos(7 * th) + 2e-6 * rng.standard_normal(th.size)
        kmax = 40 if th.size > 10000 else 12
        fit = identify.tooth_error_profile(th, r, 9, kmax)
        design = trig_tables.fourier_design(th, np.arange(2, kmax + 1).astype(float))
        coef = np.linalg.lstsq(design, r, rcond=None)[0]
        assert np.allclose(fit.cos, coef[1:kmax], rtol=0, atol=1e-11 * float(np.max(np.abs(coef))))
        assert np.allclose(fit.sin, coef[kmax:], rtol=0, atol=1e-11 * float(np.max(np.abs(coef))))
        left = r - design @ coef
        assert fit.noise_rms_rad == pytest.approx(np.sqrt(left @ left / (th.size - design.shape[1])), rel=1e-9)


def test_harmonic_columns_are_the_extended_precision_table():
    rng = np.random.default_rng(16)
    th = np.concatenate([2 * np.pi * 0.93 * np.arange(0, 3600, 0.05), rng.uniform(-1.0, 1.0, 50)])
    for n in (1, 5, 130):  # 130: across an anchor
        cos_m, sin_m = fourier_sums.harmonic_columns(th, n)
        arg = np.multiply.outer(th.astype(np.longdouble), np.arange(1, n + 1, dtype=np.longdouble))
        assert cos_m.shape == sin_m.shape == (th.size, n)
        assert float(np.max(np.abs(cos_m - np.cos(arg)))) < 1e-13 and float(np.max(np.abs(sin_m - np.sin(arg)))) < 1e-13
    assert fourier_sums.harmonic_columns(th[:0], 3)[0].shape == (0, 3)
