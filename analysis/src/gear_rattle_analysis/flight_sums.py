"""Every free flight's least-squares sums in one compiled pass: the normal equations of the drag and
gravity regression of :func:`gear_rattle_analysis.identify.identify_free_flight`, and the speeds at
the flight's ends from its quadratic in time.

Per flight (``s = t - t0``; ``J`` the cumulative trapezoid integral, as
``out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * np.diff(s))`` forms it) the regressors are
``-J[theta2 - theta2_0]``, ``-s^2 / 2``, with gravity ``J[J[cos psi]]`` and ``J[J[sin psi]]`` (``psi``
the gravity angle) and with an extra order ``k`` ``J[J[cos k psi]]`` and ``J[J[sin k psi]]``; they and
the angle are projected onto the complement of ``span{1, s}`` (each column less its mean and its slope on the centred ``s``: the flight's start angle and speed),
and the flight's ``G'G``, ``G'y`` and ``y'y`` are summed from the projected columns.  The angle is
taken from its first sample before the projection (which removes constants), so a large angle loses
no digits.  The end speeds are those of the quadratic fitted to the angle less its mean over the
time scaled to ``u = s / (s_end / 2) - 1`` in [-1, 1] (3 x 3 normal equations, solved by Gaussian
elimination with partial pivoting).  Checked in ``tests/analysis/test_flight_sums.py`` against the
per-flight numpy forms (QR projection, ``np.linalg.solve``).
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numba
import numpy as np

__all__ = ["FlightSums", "flight_columns_into", "flight_sums"]


@numba.njit(cache=True, nogil=True)
def _solve3(m, r):  # pragma: no cover - compiled
    # Gaussian elimination with partial pivoting of the 3 x 3 system m x = r (m and r overwritten)
    for c in range(3):
        p = c
        for i in range(c + 1, 3):
            if abs(m[i, c]) > abs(m[p, c]):
                p = i
        if p != c:
            for j in range(3):
                m[c, j], m[p, j] = m[p, j], m[c, j]
            r[c], r[p] = r[p], r[c]
        for i in range(c + 1, 3):
            f = m[i, c] / m[c, c]
            for j in range(c, 3):
                m[i, j] -= f * m[c, j]
            r[i] -= f * r[c]
    x = np.empty(3)
    for i in range(2, -1, -1):
        acc = r[i]
        for j in range(i + 1, 3):
            acc -= m[i, j] * x[j]
        x[i] = acc / m[i, i]
    return x


@numba.njit(cache=True, nogil=True)
def flight_columns_into(time_s, driven_rad, angle_rad, a, b, max_order, out):  # pragma: no cover - compiled
    """(Compiled) the projected regressors of the flight of samples ``a:b`` into ``out`` (``b - a`` rows;
    columns: 0 the drag ``-J[theta2 - theta2_0]``, 1 Coulomb ``-s^2 / 2``, ``2 k, 2 k + 1`` ``J[J[cos k psi]]``
    and ``J[J[sin k psi]]`` for ``k = 1..max_order``, last the driven angle from its first sample), each
    column less its mean and its slope on the centred ``s``.  cos and sin of ``k psi`` by the angle-addition
    recurrence from those of ``psi`` (~k ulp from the direct values)."""
    n = b - a
    n_cols = out.shape[1]
    s = np.empty(n)
    t0 = time_s[a]
    for i in range(n):
        s[i] = time_s[a + i] - t0
    th0 = driven_rad[a]
    acc = 0.0
    out[0, 0] = -0.0
    for i in range(1, n):
        acc += 0.5 * ((driven_rad[a + i] - th0) + (driven_rad[a + i - 1] - th0)) * (s[i] - s[i - 1])
        out[i, 0] = -acc
    for i in range(n):
        out[i, 1] = -0.5 * s[i] * s[i]
        out[i, n_cols - 1] = driven_rad[a + i] - th0
    c_prev = np.empty(max_order)
    s_prev = np.empty(max_order)
    c_once = np.zeros(max_order)
    s_once = np.zeros(max_order)
    c_twice = np.zeros(max_order)
    s_twice = np.zeros(max_order)
    cb, sb = math.cos(angle_rad[a]), math.sin(angle_rad[a])
    ck, sk = cb, sb
    for k in range(max_order):
        c_prev[k], s_prev[k] = ck, sk
        out[0, 2 + 2 * k] = 0.0
        out[0, 3 + 2 * k] = 0.0
        ck, sk = ck * cb - sk * sb, sk * cb + ck * sb
    for i in range(1, n):
        step = s[i] - s[i - 1]
        cb, sb = math.cos(angle_rad[a + i]), math.sin(angle_rad[a + i])
        ck, sk = cb, sb
        for k in range(max_order):
            c_was, s_was = c_once[k], s_once[k]
            c_once[k] = c_was + 0.5 * (ck + c_prev[k]) * step
            s_once[k] = s_was + 0.5 * (sk + s_prev[k]) * step
            c_twice[k] = c_twice[k] + 0.5 * (c_once[k] + c_was) * step
            s_twice[k] = s_twice[k] + 0.5 * (s_once[k] + s_was) * step
            out[i, 2 + 2 * k] = c_twice[k]
            out[i, 3 + 2 * k] = s_twice[k]
            c_prev[k], s_prev[k] = ck, sk
            ck, sk = ck * cb - sk * sb, sk * cb + ck * sb
    # project out span{1, s}: subtract each column's mean and its slope on the centred s
    s_mean = 0.0
    for i in range(n):
        s_mean += s[i]
    s_mean /= n
    ss = 0.0
    for i in range(n):
        ss += (s[i] - s_mean) * (s[i] - s_mean)
    for c in range(n_cols):
        mean = 0.0
        slope = 0.0
        for i in range(n):
            mean += out[i, c]
            slope += (s[i] - s_mean) * out[i, c]
        mean /= n
        slope /= ss
        for i in range(n):
            out[i, c] -= mean + slope * (s[i] - s_mean)


@numba.njit(cache=True, nogil=True)
def _fill(time_s, angle_rad, gravity_rad, starts, ends, orders, gtg, gty, yty, speeds):  # pragma: no cover - compiled
    # the regressors: drag, Coulomb and cos / sin of each of ``orders`` (ascending), then the angle
    n_g = gtg.shape[1]
    max_order = orders[-1] if orders.size else 0
    sel = np.empty(n_g + 1, dtype=np.int64)
    sel[0], sel[1] = 0, 1
    for j in range(orders.size):
        sel[2 + 2 * j] = 2 * orders[j]
        sel[3 + 2 * j] = 2 * orders[j] + 1
    sel[n_g] = 2 + 2 * max_order
    for f in range(starts.size):
        a, b = starts[f], ends[f]
        n = b - a
        cols = np.empty((n, 3 + 2 * max_order))
        flight_columns_into(time_s, angle_rad, gravity_rad, a, b, max_order, cols)
        for p in range(n_g + 1):
            for q in range(p, n_g + 1):
                acc = 0.0
                cp, cq = sel[p], sel[q]
                for i in range(n):
                    acc += cols[i, cp] * cols[i, cq]
                if q < n_g:
                    gtg[f, p, q] = acc
                    gtg[f, q, p] = acc
                elif p < n_g:
                    gty[f, p] = acc
                else:
                    yty[f] = acc
        t0 = time_s[a]
        th0 = angle_rad[a]
        # the end speeds: the quadratic in u of the angle less its mean
        half = 0.5 * (time_s[b - 1] - t0)
        th_mean = 0.0
        for i in range(n):
            th_mean += angle_rad[a + i] - th0
        th_mean /= n
        su1 = su2 = su3 = su4 = 0.0
        r0 = r1 = r2 = 0.0
        for i in range(n):
            u = (time_s[a + i] - t0) / half - 1.0
            uu = u * u
            y = (angle_rad[a + i] - th0) - th_mean
            su1 += u
            su2 += uu
            su3 += uu * u
            su4 += uu * uu
            r0 += y
            r1 += u * y
            r2 += uu * y
        m = np.array([[float(n), su1, su2], [su1, su2, su3], [su2, su3, su4]])
        r = np.array([r0, r1, r2])
        x = _solve3(m, r)
        speeds[f, 0] = (x[1] - 2.0 * x[2]) / half
        speeds[f, 1] = (x[1] + 2.0 * x[2]) / half


class FlightSums:
    """The flights' sums (one row per flight, in order): ``gtg`` (flights x p x p), ``gty`` (flights x p),
    ``yty`` (flights) and ``end_speeds_rad_per_s`` (flights x 2: start, end); the p regressors are the
    drag, Coulomb, then cos and sin of each harmonic order fitted (gravity's order 1 first where
    fitted, then the extra order).  Read-only: kept results are shared."""

    def __init__(self, gtg: np.ndarray, gty: np.ndarray, yty: np.ndarray, end_speeds_rad_per_s: np.ndarray) -> None:
        for arr in (gtg, gty, yty, end_speeds_rad_per_s):
            arr.flags.writeable = False
        self.gtg, self.gty, self.yty, self.end_speeds_rad_per_s = gtg, gty, yty, end_speeds_rad_per_s


def flight_sums(flights: Sequence[tuple[np.ndarray, np.ndarray, np.ndarray]], fit_gravity: bool,
                extra_order: int | None = None) -> FlightSums:
    """The :class:`FlightSums` of flights ``(time_s, driven_angle_rad, gravity_angle_rad)``, each of at
    least 3 samples and a positive duration (the caller's filter: :func:`identify_free_flight` needs 8).

    ``extra_order``: a harmonic order from 2 up of the gravity angle fitted alongside (a torque on the
    driven shaft at that order of its rotation), its cos and sin the last two regressors."""
    sizes = np.array([np.asarray(fl[0]).size for fl in flights], dtype=np.int64)
    if np.any(sizes < 3):
        raise ValueError(f"flight_sums needs 3 samples per flight, got {int(sizes.min())}")
    if extra_order is not None and int(extra_order) < 2:
        raise ValueError(f"flight_sums: extra_order must be 2 or more (order 1 is gravity), got {extra_order!r}")
    orders = np.array(([1] if fit_gravity else []) + ([int(extra_order)] if extra_order is not None else []),
                      dtype=np.int64)
    ends = np.cumsum(sizes)
    starts = ends - sizes
    n_g = 2 + 2 * orders.size
    n_f = sizes.size
    gtg, gty, yty, speeds = np.empty((n_f, n_g, n_g)), np.empty((n_f, n_g)), np.empty(n_f), np.empty((n_f, 2))
    if n_f:
        cat = [np.ascontiguousarray(np.concatenate([np.asarray(fl[j], dtype=float) for fl in flights]))
               for j in range(3)]
        _fill(cat[0], cat[1], cat[2], starts, ends, orders, gtg, gty, yty, speeds)
    return FlightSums(gtg, gty, yty, speeds)
