"""Tests of the exact event-driven solver (``gear_rattle_analysis.solver``).

The reference is scipy ``solve_ivp`` with terminal events on the region boundaries and a restart
in each region (``solver.simulate_reference``).  Tolerances are stated in each test.  The most
expensive reference runs (boundary profile with a harmonic k = 18 over two periods for all
forcing levels) run only with ``GEAR_RATTLE_SLOW_TESTS=1``; a representative subset always runs.
"""

from __future__ import annotations

import math
import os
import sys

import numpy as np
import pytest

try:
    from gear_rattle_analysis import solver
except ImportError:  # checkout without an installed package
    sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "..", "analysis", "src"))
    from gear_rattle_analysis import solver

from gear_rattle_analysis.solver import (
    FourierSeries,
    ModelSpec,
    critical_forcing,
    free_flight_closed_form,
    paper_forcing,
    simulate,
    simulate_batch,
    simulate_reference,
)

SLOW = os.environ.get("GEAR_RATTLE_SLOW_TESTS", "") not in ("", "0")
slow = pytest.mark.skipif(not SLOW, reason="slow reference runs: set GEAR_RATTLE_SLOW_TESTS=1")

DELTA = 2.7
BETA = 0.015
HC = critical_forcing(DELTA)
G18 = FourierSeries(0.0, np.r_[np.zeros(17), 1e-4], np.zeros(18))
TS2 = np.linspace(0.0, 2.0, 2001)


def _spec(fac: float, law: str = "stiff", gpos: FourierSeries | None = None, **kw) -> ModelSpec:
    return ModelSpec(DELTA, BETA, paper_forcing(DELTA, fac * HC, 0.3), law, boundary_pos=gpos, **kw)


# ------------------------------------------------------------------------------------------
# building blocks
# ------------------------------------------------------------------------------------------
def test_fourier_series_eval_and_derivatives() -> None:
    fs = FourierSeries(0.3, [1.0, 0.0, -0.2], [0.5, 0.1])
    t = np.linspace(0.0, 1.0, 7)
    direct = 0.3 + np.cos(2 * np.pi * t) - 0.2 * np.cos(6 * np.pi * t) + 0.5 * np.sin(2 * np.pi * t)
    direct += 0.1 * np.sin(4 * np.pi * t)
    assert np.allclose(fs(t), direct, rtol=0, atol=1e-14)
    h = 1e-5
    fd1 = (fs(t + h) - fs(t - h)) / (2 * h)
    fd2 = (fs(t + h) - 2 * fs(t) + fs(t - h)) / h**2
    assert np.allclose(fs.derivative(1)(t), fd1, atol=1e-7)
    assert np.allclose(fs.derivative(2)(t), fd2, atol=1e-3)


def test_paper_forcing_matches_eq43() -> None:
    f = paper_forcing(DELTA, 12.0, 0.7)
    t = np.linspace(0, 1, 11)
    assert np.allclose(f(t), 2 * np.pi * DELTA + 12.0 * np.cos(2 * np.pi * t + 0.7), atol=1e-13)


def test_free_flight_closed_form_satisfies_eq49() -> None:
    """Eq. 62 with the corrected constants of Eqs. 64-65 solves Eq. 49 and meets Eq. 63."""
    H, J, tl = 1.05 * HC, 0.3, 0.37
    x, v = free_flight_closed_form(np.array([tl]), DELTA, H, J, tl, BETA, 0.0)
    assert abs(x[0] - BETA) < 1e-15 and abs(v[0]) < 1e-12  # Eq. 63
    t = np.linspace(tl, tl + 0.8, 41)
    h = 1e-3
    xs = [free_flight_closed_form(t + k * h, DELTA, H, J, tl, BETA)[0] for k in (-2, -1, 0, 1, 2)]
    d1 = (xs[0] - 8 * xs[1] + 8 * xs[3] - xs[4]) / (12 * h)
    d2 = (-xs[0] + 16 * xs[1] - 30 * xs[2] + 16 * xs[3] - xs[4]) / (12 * h**2)
    resid = d2 + DELTA * d1 - (2 * np.pi * DELTA + H * np.cos(2 * np.pi * t + J))
    assert np.max(np.abs(resid)) < 1e-5  # 4th-order FD truncation ~h^4 x^(6) ~ 1e-7 relative to f ~ 17
    # the analytic velocity is the derivative of the displacement
    assert np.allclose(free_flight_closed_form(t, DELTA, H, J, tl, BETA)[1], d1, atol=1e-8)


def test_solver_free_flight_segment_equals_eq62() -> None:
    """The numba free-flight segment equals Eq. 62-65 (start inside the gap, before any event)."""
    H, J = 1.05 * HC, 0.3
    tl, x0, v0 = 0.37, 0.0, -0.2
    spec = ModelSpec(DELTA, BETA, paper_forcing(DELTA, H, J), "impact")
    ts = np.linspace(tl, tl + 0.05, 51)
    r = simulate(spec, 1, x0=x0, v0=v0, tau0=tl, sample_tau=ts)
    first = r.event_tau[0] if r.n_events else np.inf
    sel = ts < first
    assert sel.sum() > 10
    xr, vr = free_flight_closed_form(ts[sel], DELTA, H, J, tl, x0, v0)
    assert np.max(np.abs(r.samples_x[sel] - xr)) < 1e-13
    assert np.max(np.abs(r.samples_v[sel] - vr)) < 1e-11


# ------------------------------------------------------------------------------------------
# (1) pointwise agreement with solve_ivp over the first two periods
# ------------------------------------------------------------------------------------------
@pytest.mark.parametrize("fac", [0.9, 1.0, 1.02, 1.1])
@pytest.mark.parametrize("law", ["stiff", "impact"])
def test_matches_solve_ivp_first_two_periods(law: str, fac: float) -> None:
    """|x_exact - x_ivp| < 1e-7 rad on 2001 samples over tau in [0, 2]; same event sequence."""
    spec = _spec(fac, law)
    r = simulate(spec, 2, sample_tau=TS2)
    rr = simulate_reference(spec, 2, sample_tau=TS2, method="DOP853", rtol=1e-11, atol=1e-13)
    assert r.status == 0
    assert np.max(np.abs(r.samples_x - rr.samples_x)) < 1e-7
    assert r.n_events == rr.n_events
    assert np.allclose(r.event_tau, rr.event_tau, rtol=0, atol=1e-7)
    assert np.allclose(r.amplitudes_rad, rr.amplitudes_rad, rtol=0, atol=1e-7)


@pytest.mark.parametrize(
    ("law", "fac", "n_per"),
    [("stiff", 1.0, 1), ("impact", 1.02, 1)],
)
def test_matches_solve_ivp_with_boundary_harmonic(law: str, fac: float, n_per: int) -> None:
    """g_pos = 1e-4 cos(2 pi 18 tau): |dx| < 1e-7 rad, same events (grazing excursions included).

    solve_ivp only sees event sign changes between its steps, so its max_step must be below the
    shortest boundary excursion (~5e-4 here); the exact solver finds them by its extremum test.
    """
    spec = _spec(fac, law, G18)
    ts = TS2[TS2 <= n_per]
    r = simulate(spec, n_per, sample_tau=ts)
    rr = simulate_reference(spec, n_per, sample_tau=ts, method="DOP853", rtol=1e-11, atol=1e-13, max_step=2e-4)
    assert np.max(np.abs(r.samples_x - rr.samples_x)) < 1e-7
    assert r.n_events == rr.n_events
    assert np.allclose(r.amplitudes_rad, rr.amplitudes_rad, rtol=0, atol=1e-7)


@pytest.mark.parametrize("law", ["stiff", "impact"])
def test_matches_solve_ivp_both_boundaries_far_flank(law: str) -> None:
    """H = 1.4 H_crit, harmonics on both flanks (k = 1..3), first period: both flanks hit, |dx| < 1e-7 rad.

    Regression: a loss of contact from the stuck state (g = g' = g'' = 0 there) must not be taken
    as an immediate re-impact because of the rounding of g'.
    """
    gp = FourierSeries(0.0, [0.0, 1e-4], [5e-5])
    gn = FourierSeries(0.0, [0.0, 0.0, 2e-4], [0.0, 1e-4])
    spec = ModelSpec(
        DELTA, BETA, paper_forcing(DELTA, 1.4 * HC, 1.0), law, boundary_pos=gp, boundary_neg=gn, contact_damping=30.0
    )
    ts = TS2[TS2 <= 1.0]
    r = simulate(spec, 1, sample_tau=ts)
    rr = simulate_reference(spec, 1, sample_tau=ts, method="DOP853", rtol=1e-11, atol=1e-13, max_step=1e-3)
    assert r.status == 0 and r.far_flank_hit.all() and rr.far_flank_hit.all()
    assert r.n_events == rr.n_events
    assert np.all(np.diff(r.event_tau) > 0)
    assert np.max(np.abs(r.samples_x - rr.samples_x)) < 1e-7


@pytest.mark.parametrize(
    ("fac", "J"),
    [
        (1.012404622129998, -0.26120848232955485),
        (1.0024544892659526, 1.1398767371251055),
        (1.103769212411057, 1.139888301083548),
        (1.1150390512937478, 1.2400753267702376),
    ],
)
def test_near_critical_flights_with_several_extrema_per_step(fac: float, J: float) -> None:
    """Near H_crit a flight barely leaves the flank (x' ~ 0) and x'' = f - delta x' changes sign twice
    within ~0.05 period, so x' changes sign several times inside one 1/16-period free step.

    Regression (four points of the benchmark map): the first two lost a return to the flank
    (0.47 -> 0.545 tau) and the deeper of two minima of one flight without dense output during the
    rework of the event search; the last two had a wrong period-0 amplitude without dense output
    in the previous solver (0.01547 instead of 0.01687 rad, 0.03089 instead of 0.02063 rad).  Same
    events and amplitudes as solve_ivp (DOP853, max_step 1e-3) with and without dense output.
    """
    spec = ModelSpec(DELTA, BETA, paper_forcing(DELTA, fac * HC, J), "stiff")
    r = simulate(spec, 2)
    rs = simulate(spec, 2, sample_tau=TS2)
    rr = simulate_reference(spec, 2, sample_tau=TS2, method="DOP853", rtol=1e-11, atol=1e-13, max_step=1e-3)
    assert r.n_events == rs.n_events == rr.n_events
    assert np.allclose(r.event_tau, rr.event_tau, rtol=0, atol=1e-7)
    assert np.allclose(r.amplitudes_rad, rr.amplitudes_rad, rtol=0, atol=1e-9)
    assert np.allclose(rs.amplitudes_rad, rr.amplitudes_rad, rtol=0, atol=1e-9)
    assert np.max(np.abs(rs.samples_x - rr.samples_x)) < 1e-7


@slow
@pytest.mark.parametrize("fac", [0.9, 1.0, 1.02, 1.1])
@pytest.mark.parametrize("law", ["stiff", "impact"])
def test_matches_solve_ivp_with_boundary_harmonic_full(law: str, fac: float) -> None:
    """As above for all forcing levels over two periods (slow: max_step 1e-4 reference)."""
    spec = _spec(fac, law, G18)
    r = simulate(spec, 2, sample_tau=TS2)
    rr = simulate_reference(spec, 2, sample_tau=TS2, method="DOP853", rtol=1e-11, atol=1e-13, max_step=1e-4)
    assert np.max(np.abs(r.samples_x - rr.samples_x)) < 1e-7
    assert r.n_events == rr.n_events


@pytest.mark.parametrize("zeta_extra", [1.0, 1.5])
def test_matches_solve_ivp_critical_and_overdamped_contact(zeta_extra: float) -> None:
    """Critically (zeta = 1) and over-damped (zeta = 1.5) contact branches: |dx| < 1e-7 rad."""
    kappa = 2e3
    dc = zeta_extra * 2.0 * math.sqrt(kappa) - DELTA
    spec = _spec(1.3, "stiff", kappa=kappa, contact_damping=dc)
    r = simulate(spec, 2, sample_tau=TS2)
    rr = simulate_reference(spec, 2, sample_tau=TS2, method="DOP853", rtol=1e-11, atol=1e-13)
    assert r.n_events > 0
    assert np.max(np.abs(r.samples_x - rr.samples_x)) < 1e-7


# ------------------------------------------------------------------------------------------
# (2) later periods: statistics in the chaotic rattle regime
# ------------------------------------------------------------------------------------------
def test_chaotic_regime_statistics_match_solve_ivp() -> None:
    """Stiff, H = 1.1 H_crit: mean and spread of a_k over periods 40-60 agree within 3 standard errors.

    Pointwise agreement is impossible there (next test); SE(mean) = s / sqrt(n), SE(s) = s / sqrt(2 (n - 1)).
    """
    spec = _spec(1.1, "stiff")
    n = 60
    r = simulate(spec, n)
    # statistics need no 1e-11 accuracy: rtol 1e-9 keeps this at ~6 s CPU (~7 s at rtol 1e-10)
    rr = simulate_reference(spec, n, method="DOP853", rtol=1e-9, atol=1e-12, grid_per_period=500)
    a, b = r.amplitudes_rad[40:], rr.amplitudes_rad[40:]
    m = a.size
    se_mean = math.sqrt(a.var(ddof=1) / m + b.var(ddof=1) / m)
    se_std = math.sqrt(a.var(ddof=1) / (2 * (m - 1)) + b.var(ddof=1) / (2 * (m - 1)))
    assert a.std() > 1e-3 and b.std() > 1e-3  # genuinely irregular rattle
    assert abs(a.mean() - b.mean()) < 3 * se_mean
    assert abs(a.std(ddof=1) - b.std(ddof=1)) < 3 * se_std


def test_chaos_small_perturbation_grows() -> None:
    """In the rattle regime a 1e-13 rad change of x0 reaches the amplitude scale within 20 periods."""
    spec = _spec(1.1, "stiff")
    x0 = BETA + spec.forcing.mean / spec.kappa
    r1 = simulate(spec, 30, x0=x0, v0=0.0)
    r2 = simulate(spec, 30, x0=x0 + 1e-13, v0=0.0)
    d = np.abs(r1.amplitudes_rad - r2.amplitudes_rad)
    assert d[0] < 1e-10
    assert d[:20].max() > 1e-3


# ------------------------------------------------------------------------------------------
# (3) below H_crit: permanent contact
# ------------------------------------------------------------------------------------------
def test_below_hcrit_stays_in_contact_from_steady_state() -> None:
    """H = 0.9 H_crit, stiff, started on the steady contact solution (Eqs. 44-46): no event, a_k = 0."""
    spec = _spec(0.9, "stiff")
    mp, coef = solver._pack(spec)
    X1 = coef[1, 0]
    x0 = BETA + spec.forcing.mean / spec.kappa + X1.real
    v0 = -2 * np.pi * X1.imag
    r = simulate(spec, 20, x0=x0, v0=v0)
    assert r.n_events == 0
    assert np.all(r.amplitudes_rad < 1e-6)
    # steady amplitude (Eq. 46) below the static offset 2 pi delta / kappa (Eq. 47)
    assert abs(X1) * 1.0 < 2 * np.pi * DELTA / spec.kappa


def test_below_hcrit_default_start_settles() -> None:
    """Default start (static equilibrium): transient losses die out, a_k < 1e-6 from period 3 on."""
    r = simulate(_spec(0.9, "stiff"), 20)
    assert np.all(r.amplitudes_rad[3:] < 1e-6)
    ri = simulate(_spec(0.9, "impact"), 20)
    assert ri.n_events == 0 and np.all(ri.amplitudes_rad == 0.0)


# ------------------------------------------------------------------------------------------
# (5) stiff contact -> impact law as kappa -> infinity
# ------------------------------------------------------------------------------------------
def test_stiff_limit_approaches_impact_law() -> None:
    """Contact damping set for e = exp(-pi zeta / sqrt(1 - zeta^2)) = 0.7: the stiff-contact
    amplitudes approach the impact-law amplitudes as kappa grows.  Measured at H = 1.1 H_crit: the
    error falls as 1/kappa (7.4e-5, 7.3e-6, 7.3e-7 rad at kappa = 1e5, 1e6, 1e7)."""
    e = 0.7
    zeta = -math.log(e) / math.sqrt(math.pi**2 + math.log(e) ** 2)
    assert abs(math.exp(-math.pi * zeta / math.sqrt(1 - zeta**2)) - e) < 1e-14
    n = 3
    ref = simulate(_spec(1.1, "impact", restitution=e), n).amplitudes_rad
    errs = []
    for kappa in (1e5, 1e7):
        dc = 2 * zeta * math.sqrt(kappa) - DELTA
        a = simulate(_spec(1.1, "stiff", kappa=kappa, contact_damping=dc), n).amplitudes_rad
        errs.append(np.max(np.abs(a - ref)))
    assert errs[1] < 2e-6 and errs[0] / errs[1] > 50  # ~1/kappa convergence


# ------------------------------------------------------------------------------------------
# (6) Eq. 67 loss perturbation
# ------------------------------------------------------------------------------------------
def test_loss_perturbation_direction() -> None:
    """S = 1e-3 rad, V = -+0.06: moving away from the flank (V < 0) gives larger amplitudes."""
    n = 12
    base = simulate(_spec(1.02, "impact"), n)
    away = simulate(_spec(1.02, "impact", loss_perturbation=(1e-3, -0.06)), n)
    toward = simulate(_spec(1.02, "impact", loss_perturbation=(1e-3, +0.06)), n)
    assert away.amplitudes_rad[2:].mean() > toward.amplitudes_rad[2:].mean()
    assert away.amplitudes_rad[2:].mean() > base.amplitudes_rad[2:].mean()
    # with V > 0 the gear heads back to the flank: the first impact follows the loss quickly
    k = np.nonzero(toward.event_kind == solver._core.EV_LOSS_POS)[0][0]
    assert toward.event_kind[k + 1] in (solver._core.EV_IMPACT_POS, solver._core.EV_STICK_POS)


# ------------------------------------------------------------------------------------------
# misc: Zeno handling, amplitude extraction, batch
# ------------------------------------------------------------------------------------------
def test_impact_zeno_sequence_ends_in_stick() -> None:
    """Chatter after an impact ends by the velocity threshold: finite events, a stick per period."""
    r = simulate(_spec(1.02, "impact"), 10)
    assert r.status == 0
    sticks = np.sum(r.event_kind == solver._core.EV_STICK_POS)
    losses = np.sum(r.event_kind == solver._core.EV_LOSS_POS)
    assert sticks >= 9 and abs(sticks - losses) <= 1
    assert r.n_events < 100 * 10


def test_amplitude_is_exact_minimum() -> None:
    """a_k equals beta - min x over the period (dense 1e-5 grid bound, >= and within 1e-8)."""
    spec = _spec(1.05, "stiff")
    ts = np.linspace(0.0, 3.0, 300_001)
    r = simulate(spec, 3, sample_tau=ts)
    for k in range(3):
        sel = (ts >= k) & (ts <= k + 1)
        dense = max(0.0, BETA - np.min(r.samples_x[sel]))
        assert r.amplitudes_rad[k] >= dense - 1e-15
        assert r.amplitudes_rad[k] - dense < 1e-8


def test_batch_matches_simulate() -> None:
    """simulate_batch (H, J arrays and list of specs) reproduces simulate over 4 periods."""
    H = np.array([0.95, 1.03, 1.1, 1.2]) * HC
    J = np.array([0.3, 1.0, 2.0, 4.0])
    base = ModelSpec(DELTA, BETA, paper_forcing(DELTA, 1.0, 0.0), "stiff")
    amps = simulate_batch(base, 4, H=H, J_rad=J)
    specs = [ModelSpec(DELTA, BETA, paper_forcing(DELTA, h, j), "stiff") for h, j in zip(H, J)]
    amps2, far = simulate_batch(specs, 4, return_far_flank=True)
    for i, s in enumerate(specs):
        r = simulate(s, 4)
        assert np.allclose(amps[i], r.amplitudes_rad, atol=1e-9)
        assert np.array_equal(amps2[i], r.amplitudes_rad)
        assert np.array_equal(far[i], r.far_flank_hit)


def test_large_forcing_hits_far_flank() -> None:
    r = simulate(_spec(1.4, "stiff"), 5)
    assert r.far_flank_hit[1:].all()
    assert np.all(r.amplitudes_rad[1:] > 2 * BETA - 1e-3)


def test_invalid_spec_rejected() -> None:
    with pytest.raises(ValueError):
        ModelSpec(-1.0, BETA, paper_forcing(DELTA, 1.0, 0.0))
    with pytest.raises(ValueError):
        ModelSpec(DELTA, BETA, paper_forcing(DELTA, 1.0, 0.0), "soft")  # type: ignore[arg-type]
    with pytest.raises(ValueError):
        ModelSpec(DELTA, BETA, paper_forcing(DELTA, 1.0, 0.0), boundary_pos=FourierSeries(1.0, [0.0], [0.0]))
