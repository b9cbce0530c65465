"""Cosines and sines of harmonics of angles as explicit tables, numpy's to the bit (the least-squares
design of a profile fit that its normal equations cannot solve; the regressors of free flights).
Profiles are evaluated and fitted by the harmonic recurrence instead (:mod:`gear_rattle_analysis.fourier_sums`).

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

__all__ = ["cos_sin_outer", "fourier_design", "twice_integrated_harmonic", "twice_integrated_into"]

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


#: the compiled kernel of :func:`twice_integrated_harmonic`, for other compiled code:
#: ``twice_integrated_into(angle, steps, order, out_cos, out_sin)`` (``steps`` one shorter than ``angle``)
twice_integrated_into = _twice_integrated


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
