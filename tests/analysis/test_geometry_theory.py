"""Checks of geometry (Eqs. 2-7, 23, 32-42) and theory (Eqs. 47-66) against the seed and numerics."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gear_rattle_analysis import geometry, theory
from gear_rattle_analysis.params import GearRig

TWO_PI = 2 * math.pi
SEED = GearRig()


def _fit_cos(t, y):
    """Least-squares ``y = m + a cos(2 pi t) + b sin(2 pi t)`` -> phasor a - i b (cos convention)."""
    basis = np.column_stack([np.ones_like(t), np.cos(TWO_PI * t), np.sin(TWO_PI * t)])
    coef, *_ = np.linalg.lstsq(basis, y, rcond=None)
    return coef[0], coef[1] - 1j * coef[2]


def test_eps_crit_seed():
    # Section 4: delta = 2.7 gives eps_crit ~ 0.395 rad, lower end of the 0.39-0.46 range
    assert SEED.delta(1.0) == pytest.approx(2.7, rel=2e-3)
    assert theory.eps_crit(2.7) == pytest.approx(0.3948, abs=5e-4)
    assert 0.39 <= theory.eps_crit(SEED.delta(1.0)) <= 0.40


def test_geometry_seed_values():
    assert SEED.base_radius_m == pytest.approx(0.054 * math.cos(math.radians(20)), rel=1e-12)
    g = geometry.eccentricity_geometry(SEED, math.pi)
    assert g.centre_distance_amplitude_m == pytest.approx(0.5 * (4.826e-5 + 5.588e-5), rel=1e-12)
    # U / r_b ~ 2e-3 rad for case C
    assert 1.5e-3 < g.ste_amplitude_rad < 2.5e-3


def test_eq6_against_exact_involute():
    """Eq. 6 is the first-order expansion of Eq. 4 with Eq. 5: compare with a finite difference."""
    rb, r = SEED.base_radius_m, SEED.half_centre_distance_m

    def rhs4(rbar):
        xi = math.acos(rb / rbar)
        xi0 = math.acos(rb / r)
        return (math.tan(xi) - xi) - (math.tan(xi0) - xi0)

    da = 1e-7
    exact = rhs4(r + da)
    eq6 = (1 / rb) * (1 - rb**2 / r**2) * da * r / math.sqrt(r**2 - rb**2)
    assert exact == pytest.approx(eq6, rel=1e-4)


def test_backlash_variation_against_exact_involute():
    """The full backlash over a revolution from the exact involute thickness relation (Eqs. 2, 4-5)
    has the amplitude and phase of :func:`geometry.backlash_variation` (first order in A)."""
    for psi in (0.4, math.pi, 5.0):
        rig = dataclasses.replace(SEED, alignment_rad=psi)
        g = geometry.eccentricity_geometry(rig)
        rb, r, z = rig.base_radius_m, rig.half_centre_distance_m, rig.teeth

        def inv(rbar, rb=rb):
            xi = math.acos(rb / rbar)
            return math.tan(xi) - xi

        half_thickness = 0.25 * (TWO_PI / z - rig.backlash_rad)  # T_R / 2R at the nominal R, rad
        theta = np.linspace(0.0, 1.0, 400, endpoint=False)
        rbar = r + g.centre_distance_amplitude_m * np.sin(TWO_PI * theta + g.centre_distance_phase_rad)
        backlash = np.array([TWO_PI / z - 4.0 * (half_thickness + inv(r) - inv(rb_)) for rb_ in rbar])
        mean, phasor = _fit_cos(theta, backlash)
        amp, phase = geometry.backlash_variation(rig)
        assert mean == pytest.approx(rig.backlash_rad, rel=1e-3)
        # amplitude sin(2 pi t + phase) has the cos-phasor amplitude * e^{i (phase - pi/2)}
        assert abs(phasor) == pytest.approx(amp, rel=2e-3)
        assert abs(math.remainder(np.angle(phasor) - (phase - math.pi / 2), TWO_PI)) < 1e-3
    # the seed's case C: 4 A tan(xi) / R = 1.7 mrad, 6 % of its backlash
    amp_c, _ = geometry.backlash_variation(dataclasses.replace(SEED, alignment_rad=math.pi))
    assert 1.5e-3 < amp_c < 1.9e-3


def test_fig7_shape_both_gear_pairs():
    """Eq. 7 over the 18 alignments: minimum where the eccentricities cancel (Psi = 0), max at pi."""
    for e1, e2 in [(4.826e-5, 5.588e-5), (1.25e-4, 1.25e-4)]:
        rig = dataclasses.replace(SEED, eccentricity_drive_m=e1, eccentricity_driven_m=e2)
        psi, amp = geometry.ste_amplitude_over_alignments(rig)
        assert len(psi) == 18
        assert int(np.argmin(amp)) == 0
        assert int(np.argmax(amp)) == 9
        assert np.all(np.diff(amp[:10]) > 0)
        if e1 == e2:
            assert amp[0] == pytest.approx(0.0, abs=1e-15)
    # equal eccentricities of the first pair give a much larger maximum
    big = dataclasses.replace(SEED, eccentricity_drive_m=1.25e-4, eccentricity_driven_m=1.25e-4)
    assert geometry.ste_amplitude_over_alignments(big)[1].max() > 2 * geometry.ste_amplitude_over_alignments(SEED)[1].max()


def test_eq33_against_numerical_eq23():
    eps, phi = 0.43, 1.2
    t = np.linspace(0, 1, 4001)[:-1]
    theta1 = TWO_PI * t + eps * np.cos(TWO_PI * t + phi)
    dtheta1 = TWO_PI - TWO_PI * eps * np.sin(TWO_PI * t + phi)
    rb, r, e1 = SEED.base_radius_m, SEED.half_centre_distance_m, SEED.eccentricity_drive_m
    u1dot = dtheta1 * rb * (1 + e1 / r * np.cos(theta1))  # Eq. 23, Omega = 1 Hz
    gamma, q = geometry.drive_forcing_gamma(SEED, eps, phi)
    model = TWO_PI * rb + gamma * np.sin(TWO_PI * t + q)  # Eq. 32
    # equal to first order: the neglected products are O(eps E1/R) ~ 4e-4 of the fluctuation
    assert np.max(np.abs(u1dot - model)) < 2e-3 * gamma


def test_eq42_limit_of_paper_forcing():
    rig = dataclasses.replace(SEED, eccentricity_drive_m=0.0, eccentricity_driven_m=0.0)
    delta = rig.delta(1.0)
    for eps, phi in [(0.43, 0.0), (0.39, 2.0), (0.46, -2.5)]:
        f = geometry.paper_interface_forcing(rig, eps, phi)
        tau = np.linspace(0, 1, 101)
        ours = f.h * np.cos(TWO_PI * tau + f.j_rad)
        eq42 = -TWO_PI * eps * math.sqrt(TWO_PI**2 + delta**2) * np.cos(TWO_PI * tau + phi - math.atan(delta / TWO_PI))
        np.testing.assert_allclose(ours, eq42, atol=1e-12)


def test_paper_forcing_matches_eq34_rhs():
    """H, J (Eqs. 38-41 as corrected) equal the first harmonic of Eq. 34's right-hand side."""
    for psi in (0.0, math.pi / 2, math.pi):
        eps, phi = 0.43, 0.9
        delta = SEED.delta(1.0)
        rb, r = SEED.base_radius_m, SEED.half_centre_distance_m
        geo = geometry.eccentricity_geometry(SEED, psi)
        gamma, q = geometry.drive_forcing_gamma(SEED, eps, phi)
        u, d, e2 = geo.ste_amplitude_m, geo.centre_distance_phase_rad, SEED.eccentricity_driven_m
        tau = np.linspace(0, 1, 2001)[:-1]
        par = delta - TWO_PI * e2 / r * np.sin(TWO_PI * tau + psi)
        rhs = (
            TWO_PI * gamma / rb * np.cos(TWO_PI * tau + q)
            + 4 * math.pi**2 * u / rb * np.sin(TWO_PI * tau + d)
            + par * (TWO_PI + gamma / rb * np.sin(TWO_PI * tau + q) - TWO_PI * u / rb * np.cos(TWO_PI * tau + d))
        )
        # drop the second-order products the paper drops (E2/R times the fluctuation)
        rhs -= -TWO_PI * e2 / r * np.sin(TWO_PI * tau + psi) * (
            gamma / rb * np.sin(TWO_PI * tau + q) - TWO_PI * u / rb * np.cos(TWO_PI * tau + d)
        )
        mean, phasor = _fit_cos(tau, rhs)
        f = geometry.paper_interface_forcing(SEED, eps, phi, alignment_rad=psi)
        assert mean == pytest.approx(TWO_PI * delta, rel=1e-9)
        assert abs(phasor) == pytest.approx(f.h, rel=1e-9)
        assert np.angle(phasor) == pytest.approx(f.j_rad, abs=1e-9)


def test_phasor_forcing_against_numerical_derivatives():
    """f = (theta1 - s)'' + delta (theta1 - s)' for Eq. 1 and s = a sin(2 pi tau + d)."""
    eps, phi, a, d, delta = 0.43, 1.95, 2e-3, 0.7, 2.7
    tau = np.linspace(0, 1, 4001)[:-1]
    z = eps * np.cos(TWO_PI * tau + phi) - a * np.sin(TWO_PI * tau + d)
    zd = -TWO_PI * eps * np.sin(TWO_PI * tau + phi) - TWO_PI * a * np.cos(TWO_PI * tau + d)
    zdd = -(TWO_PI**2) * z
    f = zdd + delta * zd
    hj = geometry.interface_forcing(eps, phi, a, d, delta)
    np.testing.assert_allclose(f, hj.h * np.cos(TWO_PI * tau + hj.j_rad), atol=1e-10)
    # phase dependence: |Z| is largest at phi - d = pi/2 and smallest at -pi/2
    hs = [geometry.interface_forcing(eps, d + p, a, d, delta).h for p in (math.pi / 2, -math.pi / 2)]
    assert hs[0] == pytest.approx(TWO_PI * math.sqrt(TWO_PI**2 + delta**2) * (eps + a), rel=1e-12)
    assert hs[1] == pytest.approx(TWO_PI * math.sqrt(TWO_PI**2 + delta**2) * (eps - a), rel=1e-12)


def test_h_crit_exact_tends_to_eq48():
    assert theory.h_crit_exact(2.7, 1e9) == pytest.approx(theory.h_crit(2.7), rel=1e-6)
    assert theory.h_crit_exact(2.7, 1e5) == pytest.approx(theory.h_crit(2.7), rel=1e-3)


def test_h_crit_exact_against_steady_contact_solution():
    """Eq. 46: the steady amplitude of Eq. 45 equals 2 pi delta / kappa exactly at H_crit_exact."""
    delta, kappa = 2.7, 400.0
    hc = theory.h_crit_exact(delta, kappa)
    sol = solve_ivp(
        lambda t, y: [y[1], -delta * y[1] - kappa * y[0] + hc * math.cos(TWO_PI * t)],
        (0, 12), [0, 0], rtol=1e-10, atol=1e-12, dense_output=True,
    )
    tt = np.linspace(10, 12, 4001)
    assert np.max(np.abs(sol.sol(tt)[0])) == pytest.approx(TWO_PI * delta / kappa, rel=1e-4)


def test_fig9_hmin_above_hcrit_at_seed_damping():
    delta = 2.7
    assert theory.h_min(delta, 1, 1.0) > theory.h_crit(delta)
    # regions C and D along the delta = 2.7 line (Fig. 9 conclusion)
    hs = np.linspace(0.5, 2.0, 50) * theory.h_crit(delta)
    regions = {theory.fig9_region(h, delta) for h in hs}
    assert regions <= {"C", "D", "B"} and "A" not in regions
    assert theory.fig9_region(0.9 * theory.h_crit(delta), delta) == "C"
    assert theory.fig9_region(1.1 * theory.h_crit(delta), delta) == "D"


def test_fig9_regions_over_delta():
    """At low damping H_min < H_crit (region A exists); the curves cross once at moderate delta."""
    deltas = np.linspace(0.05, 5, 400)
    diff = np.array([theory.h_min(d) - theory.h_crit(d) for d in deltas])
    assert diff[0] < 0 and diff[-1] > 0
    crossings = np.nonzero(np.diff(np.sign(diff)))[0]
    assert len(crossings) == 1
    d_cross = deltas[crossings[0]]
    assert 0.5 < d_cross < 2.7
    assert theory.fig9_region(0.5 * (theory.h_min(0.2) + theory.h_crit(0.2)), 0.2) == "A"
    assert theory.fig9_region(10 * theory.h_crit(3.0), 3.0) == "B"


def test_periodic_orbit_satisfies_impact_map():
    """Eqs. 57-59: the orbit returns to the flank after M = 1 period with the same velocity."""
    delta, e = 1.0, 0.8
    h = 1.3 * theory.h_min(delta, 1, e)
    orbit = theory.periodic_impact_orbit(h, 0.3, delta, 1, e)
    assert orbit is not None
    tau_i, v_minus, c1b, c2 = orbit
    beta = 0.015
    flight = theory.FreeFlight(h, 0.3, delta, beta + c1b, c2)
    # at tau_i the orbit is at the flank with the velocity after impact -e v_minus ... (Eqs. 53-54)
    assert float(flight.x(tau_i)) == pytest.approx(beta, abs=1e-12)
    assert float(flight.v(tau_i)) == pytest.approx(-e * v_minus, rel=1e-9)
    # one period later it is back at the flank with the pre-impact velocity (Eqs. 55-56)
    assert float(flight.x(tau_i + 1)) == pytest.approx(beta, abs=1e-12)
    assert float(flight.v(tau_i + 1)) == pytest.approx(v_minus, rel=1e-9)
    assert theory.periodic_impact_orbit(0.9 * theory.h_min(delta, 1, e), 0.3, delta, 1, e) is None


def test_free_flight_satisfies_eq49_and_initial_conditions():
    h, j, delta, beta = 19.0, 0.4, 2.7, 0.015
    tl = theory.contact_loss_tau(h, j, delta)
    assert tl is not None
    # the contact force 2 pi delta + H cos(2 pi tau + J) turns negative at tau_loss (Eq. 61)
    force = lambda t: TWO_PI * delta + h * math.cos(TWO_PI * t + j)  # noqa: E731
    assert force(tl) == pytest.approx(0.0, abs=1e-9)
    assert force(tl - 1e-4) > 0 > force(tl + 1e-4)
    flight = theory.free_flight(h, j, delta, tl, beta, 0.0)
    assert float(flight.x(tl)) == pytest.approx(beta, abs=1e-14)
    assert float(flight.v(tl)) == pytest.approx(0.0, abs=1e-12)
    tau = np.linspace(tl, tl + 1, 101)
    residual = flight.a(tau) + delta * flight.v(tau) - np.array([force(t) for t in tau])
    assert np.max(np.abs(residual)) < 1e-9  # Eq. 62 satisfies Eq. 49 to round-off


def test_closed_form_amplitude_against_integration():
    h, j, delta, beta = 19.0, 0.4, 2.7, 0.015
    a = theory.closed_form_amplitude(h, j, delta, beta)
    tl = theory.contact_loss_tau(h, j, delta)

    def rhs(t, y):
        return [y[1], -delta * y[1] + TWO_PI * delta + h * math.cos(TWO_PI * t + j)]

    ret = lambda t, y: y[0] - beta  # noqa: E731
    ret.terminal, ret.direction = True, 1
    sol = solve_ivp(rhs, (tl, tl + 1), [beta, 0.0], rtol=1e-11, atol=1e-13, events=ret, dense_output=True,
                    first_step=1e-6)
    tt = np.linspace(tl + 1e-6, sol.t[-1], 20001)
    assert a == pytest.approx(beta - sol.sol(tt)[0].min(), rel=1e-6)
    assert theory.closed_form_amplitude(0.95 * TWO_PI * delta, j, delta, beta) == 0.0
    # amplitude grows with H; saturates at the full backlash
    assert theory.closed_form_amplitude(22.0, j, delta, beta) > a
    assert theory.closed_form_amplitude(200.0, j, delta, beta) == pytest.approx(2 * beta)


def test_eq67_perturbation_brackets():
    """Fig. 16: V = -0.06 rad/s gives larger amplitudes than none, V = +0.06 smaller."""
    delta, beta = 2.7, 0.015
    for h in (17.1, 17.5, 18.0):
        base = theory.closed_form_amplitude(h, 0.0, delta, beta)
        neg = theory.closed_form_amplitude(h, 0.0, delta, beta, (1e-3, -0.06))
        pos = theory.closed_form_amplitude(h, 0.0, delta, beta, (1e-3, +0.06))
        assert neg > base
        assert pos < neg


def test_closed_form_amplitude_equals_solver_first_disconnection():
    """Eq. 66 against the exact event-driven solver (impact law, starting stuck on the flank)."""
    from gear_rattle_analysis.solver import ModelSpec, paper_forcing, simulate

    delta, beta = 2.7, 0.015
    for ratio in (1.02, 1.05, 1.08):
        h = ratio * TWO_PI * delta
        j = 0.4
        spec = ModelSpec(delta, beta, paper_forcing(delta, h, j), "impact", restitution=0.7)
        tl = theory.contact_loss_tau(h, j, delta)
        res = simulate(spec, 2, tau0=tl - 0.2)
        first = float(res.amplitudes_rad[0])
        assert first == pytest.approx(theory.closed_form_amplitude(h, j, delta, beta), rel=1e-6, abs=1e-9)


def test_closed_form_amplitudes_vectorised_equals_points_one_at_a_time():
    """The map's vectorised Eq. 66 (chunks of points) gives each point's own value to 1e-15 rad,
    zero where H <= 2 pi delta, and keeps the input's shape."""
    delta, beta = 2.7, 0.015
    rng = np.random.default_rng(3)
    h = rng.uniform(0.8 * TWO_PI * delta, 3.0 * TWO_PI * delta, (7, 9))
    j = rng.uniform(-4.0, 8.0, h.shape)
    for lp in (None, (1e-3, -0.06), (1e-3, 0.06)):
        grid = theory.closed_form_amplitudes(h, j, delta, beta, lp, chunk_points=5)
        assert grid.shape == h.shape
        one = np.array([[theory.closed_form_amplitude(a, b, delta, beta, lp) for a, b in zip(ra, rb)]
                        for ra, rb in zip(h, j)])
        assert np.max(np.abs(grid - one)) <= 1e-15
        assert np.all(grid[h <= TWO_PI * delta] == 0.0)
        assert np.count_nonzero(grid) > 0 and np.all((grid >= 0) & (grid <= 2 * beta))
    with pytest.raises(ValueError, match="shape"):
        theory.closed_form_amplitudes(h, j[:, :3], delta, beta)
