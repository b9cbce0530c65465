"""Every free flight's sums in one compiled pass against the per-flight numpy forms (QR projection,
``np.linalg.solve``), against an extended-precision reference, and the regressors of high orders
against the direct cos and sin."""

from __future__ import annotations

import numpy as np
import pytest

from gear_rattle_analysis.discrepancy import flight_orders
from gear_rattle_analysis.flight_sums import flight_sums


def _flights(rng: np.random.Generator, n_flights: int, angle_offset_rad: float = 0.0):
    """Decelerating flights at 1 kHz (jittered clock), quantised to 40,000 counts per revolution."""
    res = 2 * np.pi / 40000
    out = []
    for _ in range(n_flights):
        n = int(rng.integers(8, 250))
        t = 100.0 * rng.uniform() + np.cumsum(rng.uniform(0.0009, 0.0011, n))
        s = t - t[0]
        v0 = rng.uniform(2.0, 8.0)
        th = angle_offset_rad + rng.uniform(0, 2 * np.pi) + v0 * s - 0.5 * 2.7 * v0 * s * s + 1e-4 * np.sin(30 * s)
        th = np.floor(th / res) * res
        out.append((t, th, th - angle_offset_rad + 0.3))
    return out


def _cumtrapz(y, ds):
    out = np.zeros_like(y)
    out[1:] = np.cumsum(0.5 * (y[1:] + y[:-1]) * ds)
    return out


def _per_flight(t, th, th_g, fit_gravity):
    """One flight's ``(G'G, G'y, y'y)`` by a QR projection and its end speeds by np.linalg.solve."""
    s = t - t[0]
    ds = np.diff(s)
    cols = [-_cumtrapz(th - th[0], ds), -0.5 * s * s]
    if fit_gravity:
        cols += [_cumtrapz(_cumtrapz(np.cos(th_g), ds), ds), _cumtrapz(_cumtrapz(np.sin(th_g), ds), ds)]
    g = np.column_stack(cols)
    q, _ = np.linalg.qr(np.column_stack([np.ones_like(s), s]))
    g_p, y_p = g - q @ (q.T @ g), th - q @ (q.T @ th)
    half = 0.5 * s[-1]
    u = s / half - 1.0
    design = np.column_stack([np.ones_like(u), u, u * u])
    _, c1, c2 = np.linalg.solve(design.T @ design, design.T @ (th - th.mean()))
    return g_p.T @ g_p, g_p.T @ y_p, y_p @ y_p, ((c1 - 2 * c2) / half, (c1 + 2 * c2) / half)


@pytest.mark.parametrize("fit_gravity", [True, False])
def test_the_sums_are_the_per_flight_numpy_forms(fit_gravity):
    rng = np.random.default_rng(31)
    flights = _flights(rng, 60)
    got = flight_sums(flights, fit_gravity)
    n_g = 4 if fit_gravity else 2
    assert got.gtg.shape == (60, n_g, n_g) and got.gty.shape == (60, n_g) and got.end_speeds_rad_per_s.shape == (60, 2)
    for i, fl in enumerate(flights):
        gtg, gty, yty, ends = _per_flight(*fl, fit_gravity)
        np.testing.assert_allclose(got.gtg[i], gtg, rtol=1e-11, atol=1e-13 * np.abs(gtg).max())
        np.testing.assert_allclose(got.gty[i], gty, rtol=1e-9, atol=1e-11 * np.abs(gty).max())
        assert got.yty[i] == pytest.approx(yty, rel=1e-8)
        np.testing.assert_allclose(got.end_speeds_rad_per_s[i], ends, rtol=1e-11)
    with pytest.raises(ValueError):
        got.gtg[0, 0, 0] = 1.0  # shared, read-only


def test_the_sums_keep_their_digits_at_large_angles():
    """An hour at 1 Hz is ~2e4 rad: the angle is taken from its first sample before the projection,
    so the summed G'y keeps ~1e-15 of its size where a projection of the raw angle keeps ~1e-13
    (both against the same sums formed in extended precision from the same doubles)."""
    rng = np.random.default_rng(32)
    flights = _flights(rng, 200, angle_offset_rad=2.0e4)
    ld = np.longdouble
    ata, atb = np.zeros((4, 4), ld), np.zeros(4, ld)
    raw_atb = np.zeros(4)
    for t, th, th_g in flights:
        s = np.asarray(t, ld) - ld(t[0])
        ds = np.diff(s)
        y = np.asarray(th, ld)

        def once(v, ds=ds):
            out = np.zeros_like(v)
            out[1:] = np.cumsum(ld(0.5) * (v[1:] + v[:-1]) * ds)
            return out

        cols = np.column_stack([-once(y - y[0]), -ld(0.5) * s * s, once(once(np.cos(th_g).astype(ld))),
                                once(once(np.sin(th_g).astype(ld))), y])
        sc = s - s.mean()
        cols = cols - cols.mean(axis=0) - np.outer(sc, (sc @ cols) / (sc @ sc))
        ata += cols[:, :4].T @ cols[:, :4]
        atb += cols[:, :4].T @ cols[:, 4]
        raw_atb += _per_flight(t, th, th_g, True)[1]
    got = flight_sums(flights, True)
    err = float(np.max(np.abs(got.gty.sum(axis=0) - atb) / np.abs(atb)))
    raw_err = float(np.max(np.abs(raw_atb - atb) / np.abs(atb)))
    print(f"G'y relative error: {err:.2e} (raw-angle projection {raw_err:.2e})")
    assert err < 1e-14 < raw_err
    assert float(np.max(np.abs(got.gtg.sum(axis=0) - ata) / np.abs(ata).max())) < 1e-14


def test_the_high_orders_regressors_are_the_direct_harmonics():
    """The design's orders 1..12 (the angle-addition recurrence) against cos and sin of k psi taken
    directly, integrated twice and projected: ~k ulp of the regressors."""
    rng = np.random.default_rng(33)
    flights = _flights(rng, 20)
    design = flight_orders.flight_design(flights, 12)
    row = 0
    for t, _th, ang in flights:
        s = t - t[0]
        ds = np.diff(s)
        sc = s - s.mean()
        for k in range(1, 13):
            for col, trig in ((2 * k, np.cos), (2 * k + 1, np.sin)):
                want = _cumtrapz(_cumtrapz(trig(k * ang), ds), ds)
                want = want - want.mean() - sc * (sc @ want) / (sc @ sc)
                got = design.columns[row:row + t.size, col]
                assert np.max(np.abs(got - want)) < 1e-13 * max(np.abs(want).max(), 1e-12), (k, col)
        row += t.size
    assert row == design.columns.shape[0]


def test_no_flights_and_too_short_flights():
    empty = flight_sums([], True)
    assert empty.gtg.shape == (0, 4, 4) and empty.end_speeds_rad_per_s.shape == (0, 2)
    t = np.arange(2) * 1e-3
    with pytest.raises(ValueError, match="3 samples"):
        flight_sums([(t, t, t)], False)
