"""Explicit tables of harmonics of angles, as numpy forms them: the least-squares design of a profile
fit that its normal equations cannot solve, and the free flights' twice-integrated regressors.
Profiles are evaluated and fitted by the harmonic recurrence (:mod:`gear_rattle_analysis.fourier_sums`).

The twice-integrated harmonic is one compiled pass with the same operations in the same order as
numpy's two cumulative trapezoid sums and the same C library ``cos`` and ``sin``, so the same to the
bit; where numba would vectorise them with its own library (SVML, whose results differ in the last
bits) numpy computes them instead.
"""

from __future__ import annotations

import math

import numba
import numpy as np

__all__ = ["fourier_design", "twice_integrated_harmonic"]

_COMPILED = not numba.config.USING_SVML


def fourier_design(angle_rad: np.ndarray, harmonics: np.ndarray) -> np.ndarray:
    """The least-squares design ``[1, cos(k theta)..., sin(k theta)...]`` (samples x 1 + 2 K), as
    ``np.hstack([ones, np.cos(arg), np.sin(arg)])`` with ``arg = outer(angle_rad, harmonics)``."""
    arg = np.multiply.outer(np.asarray(angle_rad, dtype=float), np.asarray(harmonics, dtype=float))
    return np.hstack([np.ones((arg.shape[0], 1)), np.cos(arg), np.sin(arg)])


@numba.njit(cache=True, nogil=True)
def _twice_integrated(angle, ds, order, out_c, out_s):
    # the trapezoid running sums of _cumtrapz(_cumtrapz(cos(order angle))), term by term as numpy forms them
    c1 = s1 = c2 = s2 = 0.0
    out_c[0] = 0.0
    out_s[0] = 0.0
    a = order * angle[0]
    c_prev, s_prev = math.cos(a), math.sin(a)
    for i in range(1, angle.size):
        a = order * angle[i]
        c, s = math.cos(a), math.sin(a)
        c1_prev, s1_prev = c1, s1
        c1 = c1 + 0.5 * (c + c_prev) * ds[i - 1]
        s1 = s1 + 0.5 * (s + s_prev) * ds[i - 1]
        c2 = c2 + 0.5 * (c1 + c1_prev) * ds[i - 1]
        s2 = s2 + 0.5 * (s1 + s1_prev) * ds[i - 1]
        out_c[i] = c2
        out_s[i] = s2
        c_prev, s_prev = c, s


def _cumtrapz(y: np.ndarray, dx: np.ndarray) -> np.ndarray:
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * dx)
    return out


def twice_integrated_harmonic(angle_rad: np.ndarray, order: int, steps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``cos(order angle)`` and ``sin(order angle)`` integrated twice by the cumulative trapezoid rule over
    the abscissa steps ``steps`` (``np.diff`` of it; 0 at the first sample), as
    ``c = zeros; c[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * steps)`` applied twice forms them."""
    ang = np.ascontiguousarray(angle_rad, dtype=float)
    ds = np.ascontiguousarray(steps, dtype=float)
    if not _COMPILED or ang.size == 0:
        return (_cumtrapz(_cumtrapz(np.cos(order * ang), ds), ds), _cumtrapz(_cumtrapz(np.sin(order * ang), ds), ds))
    out_c, out_s = np.empty(ang.size), np.empty(ang.size)
    _twice_integrated(ang, ds, float(order), out_c, out_s)
    return out_c, out_s
