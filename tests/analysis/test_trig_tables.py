"""The trig tables are numpy's, to the bit."""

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
