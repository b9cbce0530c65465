"""The free flights fitted with the drags, gravity and one harmonic order of an angle at a time: the
least-squares fits behind :func:`gear_rattle_analysis.discrepancy.unexplained.free_flight_spectrum`.

Per flight (``t``, driven angle ``theta2``, registered angle ``psi``), with ``s = t - t0``, the model
is ``theta2 = A + B s - a J[theta2 - theta2_0] - b s^2 / 2 + sum_k (C_k J[cos k psi] + S_k J[sin k psi])``
(``J`` the cumulative trapezoid integral taken twice; :func:`gear_rattle_analysis.identify.identify_free_flight`
forms the same regressors): the start angle and speed ``A, B`` per flight, projected out; the drags
``a = c/I`` and ``b = T_f/I``, gravity (order 1: ``C_1, S_1``) and one order ``k >= 2`` over all flights.
Each order's amplitude over its standard error is ``sqrt(x' V^-1 x)`` of its ``(C_k, S_k)``.

All orders' fits share one design: every flight's regressors of all orders, its start angle and speed
projected out, are formed once in one compiled pass (:func:`flight_design`), and each order's fit is
solved from the Cholesky factor R of its part of the design's Gram matrix (scaled to unit columns):
the R of the QR factorisation of the same columns (rows signed).  The solution is that of the
semi-normal equations ``R'R x = G'y`` refined once on the explicit residual (every order's residual
formed in one product of the design with a weight column per order), which restores the QR
solution's accuracy (the plain solve loses ~1e-8 of a small order's coefficients at the conditions
of 25-225 met on the seed rig's flights); an order whose scaled Gram matrix is conditioned worse
than :data:`GRAM_MAX_CONDITION` is solved by QR of its columns (:func:`order_fit_qr`).  Checked in
``tests/analysis/test_flight_orders.py`` against an independent least-squares fit.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numba
import numpy as np

from ..flight_sums import flight_columns_into

__all__ = ["GRAM_MAX_CONDITION", "FlightDesign", "flight_design", "order_fits", "order_fit_qr"]

# the largest condition number of an order's scaled Gram matrix solved by its Cholesky factor
# (1e6: the fit's columns conditioned to 1e3, the factor's relative error ~1e-10)
GRAM_MAX_CONDITION = 1e6
MIN_FLIGHT_SAMPLES = 8


@numba.njit(cache=True, nogil=True)
def _fill_design(time_s, driven_rad, angle_rad, starts, ends, max_order, out):  # pragma: no cover - compiled
    for f in range(starts.size):
        flight_columns_into(time_s, driven_rad, angle_rad, starts[f], ends[f], max_order, out[starts[f]:ends[f]])


class FlightDesign:
    """Every flight's regressors of all orders with its start angle and speed projected out (rows:
    the flights' samples in order; columns: drag, Coulomb, then cos and sin of orders 1..max_order
    integrated twice, then the driven angle), the number of flights, and its Gram matrix."""

    def __init__(self, columns: np.ndarray, n_flights: int, max_order: int) -> None:
        self.columns = columns
        self.n_flights = int(n_flights)
        self.max_order = int(max_order)
        self.gram = columns.T @ columns

    def order_columns(self, order: int) -> list[int]:
        """The design's columns of ``order``'s fit (drags, gravity and, from 2 up, the order) and the
        driven angle last."""
        own = [] if order == 1 else [2 * order, 2 * order + 1]
        return [0, 1, 2, 3, *own, self.columns.shape[1] - 1]


def flight_design(segments: Sequence[tuple], max_order: int) -> FlightDesign | None:
    """The :class:`FlightDesign` of flights ``(time_s, driven_angle_rad, angle_rad)``; flights of
    fewer than :data:`MIN_FLIGHT_SAMPLES` samples are left out (None when none is left)."""
    kept = [seg for seg in segments if np.asarray(seg[0]).size >= MIN_FLIGHT_SAMPLES]
    if not kept:
        return None
    sizes = np.array([np.asarray(seg[0]).size for seg in kept], dtype=np.int64)
    ends = np.cumsum(sizes)
    starts = ends - sizes
    cat = [np.ascontiguousarray(np.concatenate([np.asarray(seg[j], dtype=float) for seg in kept])) for j in range(3)]
    out = np.empty((int(ends[-1]), 2 + 2 * int(max_order) + 1))
    _fill_design(cat[0], cat[1], cat[2], starts, ends, int(max_order), out)
    return FlightDesign(out, len(kept), max_order)


def _statistic(r: np.ndarray, qty: np.ndarray, residual_ss: float, n_dof: int,
               scale: np.ndarray) -> tuple[float, float] | None:
    """The order's amplitude over its standard error and the amplitude, from the triangular factor of
    the scaled columns, ``Q'y`` and the residual sum of squares (None where the flights cannot tell
    the order from the drags)."""
    d = np.abs(np.diag(r))
    if np.min(d) < 1e-8 * np.max(d):
        return None
    n_par = r.shape[0]
    sol_n = np.linalg.solve(r, qty)
    var = residual_ss / n_dof
    r_inv = np.linalg.inv(r)
    cov_n = var * (r_inv @ r_inv.T)
    sl = slice(n_par - 2, n_par)
    z = float(math.sqrt(max(sol_n[sl] @ np.linalg.solve(cov_n[sl, sl], sol_n[sl]), 0.0)))
    return z, float(np.hypot(*(sol_n[sl] / scale[sl])))


def _dof(design: FlightDesign, n_par: int) -> int | None:
    n_dof = design.columns.shape[0] - n_par - 2 * design.n_flights
    return None if n_dof < 4 * n_par or design.n_flights < n_par else n_dof


def order_fit_qr(design: FlightDesign, order: int) -> tuple[float, float] | None:
    """``order``'s fit by one QR of its scaled columns and the driven angle (no Gram matrix)."""
    cols = design.order_columns(order)
    g, y = design.columns[:, cols[:-1]], design.columns[:, cols[-1]]
    n_par = g.shape[1]
    n_dof = _dof(design, n_par)
    scale = np.linalg.norm(g, axis=0)
    if n_dof is None or np.any(scale <= 0):
        return None
    r_aug = np.linalg.qr(np.column_stack([g / scale, y]), mode="r")
    return _statistic(r_aug[:n_par, :n_par], r_aug[:n_par, n_par], float(r_aug[n_par, n_par] ** 2), n_dof, scale)


def _normal_solve(r: np.ndarray, rhs: np.ndarray) -> np.ndarray:
    """``x`` with ``R'R x = rhs`` (``R`` upper triangular)."""
    return np.linalg.solve(r, np.linalg.solve(r.T, rhs))


@dataclass(frozen=True)
class _CholeskyFit:
    """One order's fit on the way: its columns, their unit scales, the Cholesky factor of their
    scaled Gram matrix, the degrees of freedom and the semi-normal solution."""

    cols: list[int]
    scale: np.ndarray
    r: np.ndarray
    n_dof: int
    sol: np.ndarray

    def residual_weights(self, n_cols: int) -> np.ndarray:
        """``w`` with ``columns @ w`` the residual ``y - G sol`` of the scaled columns ``G``."""
        w = np.zeros(n_cols)
        w[self.cols[:-1]] = -self.sol / self.scale
        w[self.cols[-1]] = 1.0
        return w


def _cholesky_fit(design: FlightDesign, order: int) -> _CholeskyFit | str | None:
    """``order``'s semi-normal solution from the Cholesky factor of its part of the Gram matrix (its
    columns scaled to unit norm); ``"qr"`` where that part is not well conditioned, None where the
    flights cannot fit it."""
    cols = design.order_columns(order)
    n_par = len(cols) - 1
    sub = design.gram[np.ix_(cols, cols)]
    scale = np.sqrt(np.maximum(np.diag(sub)[:n_par], 0.0))
    n_dof = _dof(design, n_par)
    if n_dof is None or np.any(scale <= 0):
        return None
    unit = np.concatenate([1.0 / scale, [1.0]])
    scaled = sub * np.multiply.outer(unit, unit)
    if not np.linalg.cond(scaled[:n_par, :n_par]) < GRAM_MAX_CONDITION:
        return "qr"
    try:
        r = np.linalg.cholesky(scaled[:n_par, :n_par]).T  # upper: G'G = R'R for the scaled columns G
    except np.linalg.LinAlgError:
        return "qr"
    return _CholeskyFit(cols, scale, r, n_dof, _normal_solve(r, scaled[:n_par, n_par]))


def _residuals(design: FlightDesign, fits: list[_CholeskyFit]) -> np.ndarray:
    """Every fit's residual ``y - G sol`` (a column each), as one product of the design."""
    n_cols = design.columns.shape[1]
    return design.columns @ np.column_stack([f.residual_weights(n_cols) for f in fits])


def _refined_statistics(design: FlightDesign, fits: list[_CholeskyFit]) -> list[tuple[float, float] | None]:
    """The fits' statistics after one step of refinement of their semi-normal solutions on the explicit
    residuals (the accuracy of the QR solution: the plain Cholesky solve alone loses ~1e-8 of a small
    order's coefficients at condition 200), each residual's sum of squares from the residual itself.
    All orders' residuals and their products with the design are formed together."""
    if not fits:
        return []
    corrections = design.columns.T @ _residuals(design, fits)
    fits = [replace(f, sol=f.sol + _normal_solve(f.r, corrections[f.cols[:-1], i] / f.scale)) for i, f in enumerate(fits)]
    left = _residuals(design, fits)
    left_ss = np.einsum("ij,ij->j", left, left)
    return [_statistic(f.r, f.r @ f.sol, float(ss), f.n_dof, f.scale) for f, ss in zip(fits, left_ss)]


def order_fit(design: FlightDesign, order: int) -> tuple[float, float] | None:
    """``order``'s fit from the Cholesky factor of its part of the Gram matrix (its columns scaled to
    unit norm), or by :func:`order_fit_qr` where that part is not well conditioned."""
    return _order_fits(design, [order])[0]


def _order_fits(design: FlightDesign, orders: Sequence[int]) -> list[tuple[float, float] | None]:
    starts = {k: _cholesky_fit(design, k) for k in orders}
    by_cholesky = [k for k in orders if isinstance(starts[k], _CholeskyFit)]
    refined = dict(zip(by_cholesky, _refined_statistics(design, [starts[k] for k in by_cholesky])))
    return [refined[k] if k in refined else order_fit_qr(design, k) if starts[k] == "qr" else None for k in orders]


def order_fits(segments: Sequence[tuple], max_order: int) -> list[tuple[float, float] | None] | None:
    """:func:`order_fit` of orders 1..max_order of flights ``(time_s, driven_angle_rad, angle_rad)``
    (None without a flight of :data:`MIN_FLIGHT_SAMPLES`); the orders' refinements share their
    products with the design."""
    design = flight_design(segments, max_order)
    if design is None:
        return None
    return _order_fits(design, range(1, max_order + 1))
