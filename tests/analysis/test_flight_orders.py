"""The free-flight order fits (Gram matrix, Cholesky, one refinement) against an independent
least-squares fit of explicitly built and projected columns, and on simulated flights with a known
harmonic torque."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gear_rattle_analysis.discrepancy import flight_orders

A_PER_S, B_RAD_PER_S2, GRAVITY_RAD_PER_S2 = 2.5, 1.2, (0.8, -0.5)


def _flights(rng: np.random.Generator, n_flights: int, order3_rad_per_s2: float, noise_rad: float = 2e-6):
    """Flights of the driven gear: theta'' = -a theta' - b + g1 cos psi + g2 sin psi + h cos(3 psi + 0.4),
    psi = theta (the registered angle), sampled at 1 kHz, with white noise."""
    out = []
    for _ in range(n_flights):
        n = int(rng.integers(60, 200))
        t = 3.0 * rng.uniform() + np.arange(n) / 1000.0

        def rhs(_t, y):
            th, w = y
            return [w, -A_PER_S * w - B_RAD_PER_S2 + GRAVITY_RAD_PER_S2[0] * math.cos(th)
                    + GRAVITY_RAD_PER_S2[1] * math.sin(th) + order3_rad_per_s2 * math.cos(3 * th + 0.4)]

        y0 = [rng.uniform(0, 2 * np.pi), rng.uniform(5.0, 8.0)]
        sol = solve_ivp(rhs, (t[0], t[-1]), y0, t_eval=t, rtol=1e-11, atol=1e-12)
        th = sol.y[0] + noise_rad * rng.standard_normal(n)
        out.append((t, th, sol.y[0]))
    return out


def _once(y, ds):
    return np.concatenate([[0.0], np.cumsum(0.5 * (y[1:] + y[:-1]) * ds)])


def _twice(y, ds):
    return _once(_once(y, ds), ds)


def _independent_fit(segments, order: int):
    """z and amplitude from numpy's lstsq on columns built and projected flight by flight."""
    rows_g, rows_y = [], []
    for t, th, ang in segments:
        s = t - t[0]
        ds = np.diff(s)
        cols = [-_once(th - th[0], ds), -0.5 * s * s, _twice(np.cos(ang), ds), _twice(np.sin(ang), ds)]
        if order > 1:
            cols += [_twice(np.cos(order * ang), ds), _twice(np.sin(order * ang), ds)]
        g = np.column_stack(cols)
        basis = np.column_stack([np.ones_like(s), s])
        proj = basis @ np.linalg.lstsq(basis, np.column_stack([g, th]), rcond=None)[0]
        both = np.column_stack([g, th]) - proj
        rows_g.append(both[:, :-1])
        rows_y.append(both[:, -1])
    g, y = np.vstack(rows_g), np.concatenate(rows_y)
    x, *_ = np.linalg.lstsq(g, y, rcond=None)
    n_par = g.shape[1]
    var = float(np.sum((y - g @ x) ** 2)) / (y.size - n_par - 2 * len(segments))
    cov = var * np.linalg.inv(g.T @ g)
    sl = slice(n_par - 2, n_par)
    return float(math.sqrt(x[sl] @ np.linalg.solve(cov[sl, sl], x[sl]))), float(np.hypot(*x[sl]))


def test_order_fits_are_the_independent_least_squares_fits():
    rng = np.random.default_rng(21)
    segs = _flights(rng, 40, 0.05)
    fits = flight_orders.order_fits(segs, 5)
    for order in range(1, 6):
        z_want, amp_want = _independent_fit(segs, order)
        z, amp = fits[order - 1]
        assert z == pytest.approx(z_want, rel=1e-7) and amp == pytest.approx(amp_want, rel=1e-7), order


def test_a_harmonic_torque_is_found_at_its_order_with_its_amplitude():
    rng = np.random.default_rng(22)
    segs = _flights(rng, 60, 0.05)
    fits = flight_orders.order_fits(segs, 6)
    z = [f[0] for f in fits]
    # each order is fitted alone with the drags and gravity: the others absorb part of the torque on
    # flights this short, but the order itself stands out
    assert int(np.argmax(z[1:])) + 2 == 3 and z[2] > 10 * max(z[1], z[3], z[4], z[5])
    assert fits[2][1] == pytest.approx(0.05, rel=0.05)
    assert fits[0][1] == pytest.approx(math.hypot(*GRAVITY_RAD_PER_S2), rel=0.05)  # order 1: gravity
    quiet = flight_orders.order_fits(_flights(rng, 60, 0.0), 6)
    assert max(f[0] for f in quiet[1:]) < 5.0  # noise alone: z of two Gaussian coefficients


def test_the_qr_path_gives_the_same_fits(monkeypatch):
    rng = np.random.default_rng(23)
    segs = _flights(rng, 30, 0.02)
    gram = flight_orders.order_fits(segs, 4)
    monkeypatch.setattr(flight_orders, "GRAM_MAX_CONDITION", 0.0)  # every order by QR
    qr = flight_orders.order_fits(segs, 4)
    for (z_g, a_g), (z_q, a_q) in zip(gram, qr, strict=True):
        assert z_g == pytest.approx(z_q, rel=1e-9) and a_g == pytest.approx(a_q, rel=1e-9)


def test_short_flights_are_left_out_and_none_without_flights():
    rng = np.random.default_rng(24)
    segs = _flights(rng, 20, 0.0)
    short = [(t[:7], th[:7], a[:7]) for t, th, a in segs[:5]]
    assert flight_orders.order_fits(segs + short, 3) == flight_orders.order_fits(segs, 3)
    assert flight_orders.order_fits(short, 3) is None
    assert flight_orders.order_fits([], 3) is None
    few = flight_orders.order_fits(segs[:3], 3)  # fewer flights than parameters: cannot tell
    assert few is not None and all(f is None for f in few)
