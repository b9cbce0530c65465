"""Cosines and sines of harmonics of angles, the tables of every Fourier profile fit and evaluation.

``cos(k theta)`` and ``sin(k theta)`` of each angle and harmonic, computed in one compiled pass:
the same products ``theta * k`` and the same C library ``cos`` and ``sin`` as numpy's
``np.cos(np.multiply.outer(theta, k))`` (numpy calls them element by element), so the tables are
the same to the bit, in about half the time (the compiler pairs each ``cos`` with its ``sin``:
one range reduction).  Where numba would vectorise them with its own library (SVML, whose
results differ in the last bits) numpy computes the tables instead.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["cos_sin_outer", "fourier_design"]

_COMPILED = not numba.config.USING_SVML


@numba.njit(cache=True, nogil=True)
def _fill(angle, harmonics, scale, cos_out, cos_col, sin_out, sin_col):
    for i in range(angle.size):
        for j in range(harmonics.size):
            a = scale * (angle[i] * harmonics[j])  # scale 1: the product itself (exact)
            cos_out[i, cos_col + j] = math.cos(a)
            sin_out[i, sin_col + j] = math.sin(a)


def cos_sin_outer(angle_rad: np.ndarray, harmonics: np.ndarray, scale: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """``cos(arg), sin(arg)`` with ``arg = scale * outer(angle_rad, harmonics)`` (1-D inputs; ``scale``
    a number, 1 by default), as numpy computes them."""
    th = np.ascontiguousarray(angle_rad, dtype=float)
    k = np.ascontiguousarray(harmonics, dtype=float)
    if not _COMPILED:
        arg = np.multiply.outer(th, k) if scale == 1.0 else float(scale) * np.multiply.outer(th, k)
        return np.cos(arg), np.sin(arg)
    c = np.empty((th.size, k.size))
    s = np.empty((th.size, k.size))
    _fill(th, k, float(scale), c, 0, s, 0)
    return c, s


def fourier_design(angle_rad: np.ndarray, harmonics: np.ndarray) -> np.ndarray:
    """The least-squares design ``[1, cos(k theta)..., sin(k theta)...]`` (samples x 1 + 2 K), as
    ``np.hstack([ones, np.cos(arg), np.sin(arg)])`` with ``arg = outer(angle_rad, harmonics)``."""
    th = np.ascontiguousarray(angle_rad, dtype=float)
    k = np.ascontiguousarray(harmonics, dtype=float)
    if not _COMPILED:
        arg = np.multiply.outer(th, k)
        return np.hstack([np.ones((arg.shape[0], 1)), np.cos(arg), np.sin(arg)])
    d = np.empty((th.size, 1 + 2 * k.size))
    d[:, 0] = 1.0
    _fill(th, k, 1.0, d, 1, d, 1 + k.size)
    return d
