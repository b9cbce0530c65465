"""The compiled trig tables are numpy's, to the bit."""

from __future__ import annotations

import numpy as np

from gear_rattle_analysis import trig_tables


def _angles() -> np.ndarray:
    rng = np.random.default_rng(7)
    return np.concatenate([np.cumsum(rng.uniform(0.0, 0.01, 3000)) + 400.0, rng.uniform(-3e4, 3e4, 500), [0.0, -0.0]])


def test_fourier_design_is_numpys_hstack_bit_for_bit():
    th, k = _angles()[::3], np.arange(2.0, 41.0)
    arg = np.multiply.outer(th, k)
    want = np.hstack([np.ones((th.size, 1)), np.cos(arg), np.sin(arg)])
    got = trig_tables.fourier_design(th, k)
    assert got.shape == want.shape and got.flags.c_contiguous and np.array_equal(got, want)


def test_twice_integrated_harmonic_is_numpys_running_sums_bit_for_bit():
    def cumtrapz(y, dx):
        out = np.zeros_like(y)
        out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * dx)
        return out

    rng = np.random.default_rng(8)
    for n in (2, 9, 150, 700):
        t = np.cumsum(rng.uniform(0.0009, 0.0011, n))
        ds = np.diff(t - t[0])
        ang = rng.uniform(-5.0, 400.0) + np.cumsum(rng.uniform(0.0, 0.01, n))
        for order in (1, 2, 7):
            c, s = trig_tables.twice_integrated_harmonic(ang, order, ds)
            assert np.array_equal(c, cumtrapz(cumtrapz(np.cos(order * ang), ds), ds))
            assert np.array_equal(s, cumtrapz(cumtrapz(np.sin(order * ang), ds), ds))
