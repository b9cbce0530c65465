"""Fourier series of an angle evaluated, and Fourier least-squares normal equations formed, by
the harmonic recurrence: one ``cos`` and ``sin`` per sample instead of one per sample and harmonic.

Both walk the harmonics of each sample's angle ``theta`` as powers of ``z = exp(i theta)``:
``exp(i k theta) = z exp(i (k - 1) theta)``, one complex product per harmonic, re-anchored on a
directly computed ``exp(i k theta)`` every :data:`ANCHOR_HARMONICS` harmonics.  Each product adds
about one unit in the last place, so harmonic k carries ~k ulp of relative error: 3e-15 of the
series' size at harmonic 90 (against an extended-precision sum).  The explicit tables
(numpy's ``cos(outer(theta, k))``) are less accurate at
the cumulative angles of a run: the product ``k theta`` is rounded before the cosine, 7e-12 rad at
``k theta`` = 5e4 rad; they differ from the recurrence by 3e-12 of the series' size at angles of
1000 rad (checked in ``tests/analysis/test_fourier_sums.py``).

* :func:`harmonic_series` - ``sum_k c_k cos(k theta) + s_k sin(k theta)`` at every sample.
* :func:`harmonic_columns` - the table ``cos(k theta), sin(k theta)`` itself, k = 1..K.
* :func:`fourier_normal_equations` - ``D'D`` and ``D'y`` of the design ``D = [1, cos(k theta)...,
  sin(k theta)...]`` without the design: ``D'D`` is a Toeplitz-plus-Hankel matrix of the sums
  ``sum cos(m theta)`` and ``sum sin(m theta)``, m = 0..2 K (product-to-sum identities,
  ``cos a cos b = (cos(a - b) + cos(a + b)) / 2``, ``sin a sin b = (cos(a - b) - cos(a + b)) / 2``,
  ``cos a sin b = (sin(a + b) + sin(b - a)) / 2``), so the cost is O(samples x K) instead of
  O(samples x K^2).

Samples are taken in blocks of :data:`BLOCK_SAMPLES` side by side in threads
(:func:`gear_rattle_analysis.threads.map_in_threads`); the blocks' sums are added in block order, so
the result does not depend on the number of threads.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np

from .threads import map_in_threads

__all__ = ["ANCHOR_HARMONICS", "BLOCK_SAMPLES", "harmonic_series", "harmonic_columns", "fourier_normal_equations"]

# harmonics between directly computed exp(i k theta) (the error grows by ~1 ulp per harmonic between
# anchors; an anchor costs a cosine and a sine per sample, as much as ~30 products)
ANCHOR_HARMONICS = 128
# samples per block of work (one thread's piece); inner loops run over a lane of LANE samples
BLOCK_SAMPLES = 65536
_LANE = 256


@numba.njit(cache=True, nogil=True, inline="always")
def _lane_buffers():  # pragma: no cover - compiled
    """One lane's scratch: z = exp(i theta) and w = exp(i k theta), real and imaginary parts."""
    return np.empty(_LANE), np.empty(_LANE), np.empty(_LANE), np.empty(_LANE)


@numba.njit(cache=True, nogil=True, inline="always")
def _lane_start(angle, i0, m, zr, zi, wr, wi):  # pragma: no cover - compiled
    """z = exp(i theta) and w = z^0 = 1 for the lane's samples ``angle[i0:i0 + m]``."""
    for i in range(m):
        a = angle[i0 + i]
        zr[i] = math.cos(a)
        zi[i] = math.sin(a)
        wr[i] = 1.0
        wi[i] = 0.0


@numba.njit(cache=True, nogil=True, inline="always")
def _lane_step(angle, i0, m, k, anchor, zr, zi, wr, wi):  # pragma: no cover - compiled
    """w = exp(i k theta) from w = exp(i (k - 1) theta) for the lane: w z, or directly at an anchor."""
    if k % anchor == 0:
        for i in range(m):
            a = k * angle[i0 + i]
            wr[i] = math.cos(a)
            wi[i] = math.sin(a)
    else:
        for i in range(m):
            r = wr[i] * zr[i] - wi[i] * zi[i]
            wi[i] = wr[i] * zi[i] + wi[i] * zr[i]
            wr[i] = r


@numba.njit(cache=True, nogil=True)
def _series_kernel(angle, cos_coef, sin_coef, anchor, out):  # pragma: no cover - compiled
    n = angle.size
    kmax = cos_coef.size - 1
    wr, wi, zr, zi = _lane_buffers()
    acc = np.empty(_LANE)
    for i0 in range(0, n, _LANE):
        m = min(_LANE, n - i0)
        _lane_start(angle, i0, m, zr, zi, wr, wi)
        for i in range(m):
            acc[i] = cos_coef[0]
        for k in range(1, kmax + 1):
            ck = cos_coef[k]
            sk = sin_coef[k]
            _lane_step(angle, i0, m, k, anchor, zr, zi, wr, wi)
            for i in range(m):
                acc[i] += ck * wr[i] + sk * wi[i]
        for i in range(m):
            out[i0 + i] = acc[i]


# reassociation lets the compiler vectorise the lane sums (1.6x faster); each block's sums are then
# formed in another (fixed) order, which changes them at round-off only
@numba.njit(cache=True, nogil=True, fastmath={"reassoc"})
def _sums_kernel(angle, values, m_max, k_max, anchor, sum_cos, sum_sin, vcos, vsin):  # pragma: no cover
    # sum_cos[m] += sum_i cos(m theta_i), m = 0..m_max; vcos[j, k] += sum_i values[j, i] cos(k theta_i), k <= k_max
    n = angle.size
    n_values = values.shape[0]
    wr, wi, zr, zi = _lane_buffers()
    for i0 in range(0, n, _LANE):
        m = min(_LANE, n - i0)
        _lane_start(angle, i0, m, zr, zi, wr, wi)
        for k in range(m_max + 1):
            if k > 0:
                _lane_step(angle, i0, m, k, anchor, zr, zi, wr, wi)
            sc = 0.0
            ss = 0.0
            for i in range(m):
                sc += wr[i]
                ss += wi[i]
            sum_cos[k] += sc
            sum_sin[k] += ss
            if k <= k_max:
                for j in range(n_values):
                    vc = 0.0
                    vs = 0.0
                    for i in range(m):
                        v = values[j, i0 + i]
                        vc += v * wr[i]
                        vs += v * wi[i]
                    vcos[j, k] += vc
                    vsin[j, k] += vs


@numba.njit(cache=True, nogil=True)
def _columns_kernel(angle, n_harmonics, anchor, cos_out, sin_out):  # pragma: no cover - compiled
    for i in range(angle.size):
        a = angle[i]
        zr = math.cos(a)
        zi = math.sin(a)
        wr = zr
        wi = zi
        for k in range(1, n_harmonics + 1):
            if k > 1:
                if k % anchor == 0:
                    wr = math.cos(k * a)
                    wi = math.sin(k * a)
                else:
                    r = wr * zr - wi * zi
                    wi = wr * zi + wi * zr
                    wr = r
            cos_out[i, k - 1] = wr
            sin_out[i, k - 1] = wi


def harmonic_columns(angle_rad, n_harmonics: int) -> tuple[np.ndarray, np.ndarray]:
    """``cos(k theta)`` and ``sin(k theta)`` for k = 1..n_harmonics at each angle (samples x harmonics),
    by the recurrence (the design of a fit in a few harmonics of one angle)."""
    th = np.ascontiguousarray(angle_rad, dtype=float).reshape(-1)
    n = int(n_harmonics)
    cos_out, sin_out = np.empty((th.size, n)), np.empty((th.size, n))
    if n > 0 and th.size:
        _columns_kernel(th, n, ANCHOR_HARMONICS, cos_out, sin_out)
    return cos_out, sin_out


def _blocks(n_samples: int) -> list[slice]:
    return [slice(i0, min(i0 + BLOCK_SAMPLES, n_samples)) for i0 in range(0, n_samples, BLOCK_SAMPLES)]


def _integer_harmonics(harmonics) -> np.ndarray:
    k = np.asarray(harmonics)
    ki = np.rint(k).astype(np.int64)
    if k.ndim != 1 or np.any(ki != k) or np.any(ki < 0):
        raise ValueError(f"harmonics must be non-negative integers, got {k!r}")
    return ki


def harmonic_series(angle_rad, harmonics, cos_coef, sin_coef) -> np.ndarray:
    """``sum_j cos_coef[j] cos(harmonics[j] theta) + sin_coef[j] sin(harmonics[j] theta)`` at each angle.

    Parameters
    ----------
    angle_rad : array
        Angles ``theta`` (any shape), rad.
    harmonics : 1-D array of int
        Non-negative integer harmonics (any order; a repeated harmonic's coefficients add).
    cos_coef, sin_coef : 1-D array
        Coefficients, one per harmonic.

    Returns
    -------
    ndarray
        The series, shaped like ``angle_rad``.
    """
    th = np.asarray(angle_rad, dtype=float)
    ks = _integer_harmonics(harmonics)
    flat = np.ascontiguousarray(th.reshape(-1))
    out = np.empty(flat.size)
    if ks.size == 0 or flat.size == 0:
        out[:] = 0.0
        return out.reshape(th.shape)
    dense_cos = np.zeros(int(ks.max()) + 1)
    dense_sin = np.zeros_like(dense_cos)
    np.add.at(dense_cos, ks, np.asarray(cos_coef, dtype=float))
    np.add.at(dense_sin, ks, np.asarray(sin_coef, dtype=float))

    def block(sl: slice) -> None:
        _series_kernel(flat[sl], dense_cos, dense_sin, ANCHOR_HARMONICS, out[sl])

    map_in_threads(block, _blocks(flat.size))
    return out.reshape(th.shape)


def fourier_normal_equations(angle_rad, values: Sequence[np.ndarray], harmonics) -> tuple[np.ndarray, list[np.ndarray]]:
    """Normal matrix ``D'D`` and right-hand sides ``D'y`` of the Fourier design
    ``D = [1, cos(k theta) for k in harmonics, sin(k theta) for k in harmonics]``.

    Parameters
    ----------
    angle_rad : 1-D array
        Angles ``theta`` of the samples, rad.
    values : sequence of 1-D arrays
        The fitted samples ``y``, each as long as ``angle_rad``.
    harmonics : 1-D array of int
        Positive integer harmonics.

    Returns
    -------
    ata : ndarray, (1 + 2 K, 1 + 2 K)
    atbs : list of ndarray, (1 + 2 K,)
        One per entry of ``values``.
    """
    th = np.ascontiguousarray(angle_rad, dtype=float).reshape(-1)
    ks = _integer_harmonics(harmonics)
    ys = np.ascontiguousarray(np.array([np.asarray(v, dtype=float).reshape(-1) for v in values]).reshape(len(values), th.size))
    k_max = int(ks.max()) if ks.size else 0
    m_max = 2 * k_max

    def block(sl: slice) -> tuple[np.ndarray, ...]:
        sc, ss = np.zeros(m_max + 1), np.zeros(m_max + 1)
        vc, vs = np.zeros((ys.shape[0], k_max + 1)), np.zeros((ys.shape[0], k_max + 1))
        _sums_kernel(th[sl], ys[:, sl], m_max, k_max, ANCHOR_HARMONICS, sc, ss, vc, vs)
        return sc, ss, vc, vs

    sum_cos, sum_sin = np.zeros(m_max + 1), np.zeros(m_max + 1)
    vcos, vsin = np.zeros((ys.shape[0], k_max + 1)), np.zeros((ys.shape[0], k_max + 1))
    for sc, ss, vc, vs in map_in_threads(block, _blocks(th.size)):  # added in block order
        sum_cos += sc
        sum_sin += ss
        vcos += vc
        vsin += vs
    n_k = ks.size
    diff = np.abs(ks[:, None] - ks[None, :])
    total = ks[:, None] + ks[None, :]
    sign = np.sign(ks[None, :] - ks[:, None])
    ata = np.empty((1 + 2 * n_k, 1 + 2 * n_k))
    ata[0, 0] = float(th.size)
    ata[0, 1 : 1 + n_k] = ata[1 : 1 + n_k, 0] = sum_cos[ks]
    ata[0, 1 + n_k :] = ata[1 + n_k :, 0] = sum_sin[ks]
    ata[1 : 1 + n_k, 1 : 1 + n_k] = 0.5 * (sum_cos[diff] + sum_cos[total])
    ata[1 + n_k :, 1 + n_k :] = 0.5 * (sum_cos[diff] - sum_cos[total])
    cos_sin = 0.5 * (sum_sin[total] + sign * sum_sin[diff])  # [j, l]: sum cos(k_j theta) sin(k_l theta)
    ata[1 : 1 + n_k, 1 + n_k :] = cos_sin
    ata[1 + n_k :, 1 : 1 + n_k] = cos_sin.T
    atbs = [np.concatenate([[float(np.sum(ys[j]))], vcos[j, ks], vsin[j, ks]]) for j in range(ys.shape[0])]
    return ata, atbs
