"""Identification on synthetic signals with known parameters (each assertion could fail)."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from gear_rattle_analysis import identify

TWO_PI = 2 * math.pi
RES = TWO_PI / 40000


def _flight(v0, a, b, g, psi, duration, seed):
    def rhs(t, y):
        return [y[1], -a * y[1] - b + g * math.cos(y[0] + psi)]

    t = np.arange(0, duration, 1e-3)
    sol = solve_ivp(rhs, (0, duration), [seed * 0.7, v0], t_eval=t, rtol=1e-10, atol=1e-12)
    return t, np.floor(sol.y[0] / RES) * RES


@pytest.mark.parametrize("a,b", [(2.7, 0.0), (2.7, 3.0), (3.5, 0.0), (2.0, 1.5)])
def test_free_flight_recovers_viscous_and_dry(a, b):
    rng = np.random.default_rng(1)
    segs = []
    for i in range(40):
        v0 = rng.uniform(4.0, 8.5)
        segs.append(_flight(v0, a, b, 0.11, 0.4, rng.uniform(0.08, 0.25), i))
    fit = identify.identify_free_flight(segs)
    assert fit is not None
    assert fit.a_per_s == pytest.approx(a, abs=max(4 * fit.a_sigma, 0.02))
    assert fit.b_rad_per_s2 == pytest.approx(b, abs=max(4 * fit.b_sigma, 0.1))
    assert fit.a_sigma < 0.1 and fit.b_sigma < 0.5


def test_a_harmonic_torque_fitted_beside_the_drags_leaves_them_unbiased():
    """Flights with gravity and a torque h sin(4 theta): fitted without the order the drags absorb
    it (each flight sits at a few angles); with ``torque_order=4`` the drags and the torque's
    amplitude come back."""
    a, b, g, h = 2.7, 0.0, 0.11, 4.6

    def rhs(_t, y):
        return [y[1], -a * y[1] - b + g * math.cos(y[0] + 0.4) + h * math.sin(4 * y[0])]

    rng = np.random.default_rng(9)
    segs = []
    for _ in range(60):
        t = np.arange(0, rng.uniform(0.05, 0.12), 1e-3)
        sol = solve_ivp(rhs, (0, t[-1]), [rng.uniform(0, TWO_PI), rng.uniform(3.0, 6.0)], t_eval=t, rtol=1e-10,
                        atol=1e-12)
        th = np.floor(sol.y[0] / RES) * RES
        segs.append((t, th, th))
    plain = identify.identify_free_flight(segs)
    fitted = identify.identify_free_flight(segs, torque_order=4)
    print(f"without the order: a {plain.a_per_s:.3f} b {plain.b_rad_per_s2:.3f}; with it: a {fitted.a_per_s:.4f} "
          f"+- {fitted.a_sigma:.4f}, b {fitted.b_rad_per_s2:.3f} +- {fitted.b_sigma:.3f}, "
          f"torque {fitted.torque_amplitude_rad_per_s2:.3f}")
    assert abs(plain.a_per_s - a) > 10 * fitted.a_sigma  # the plain fit is biased
    assert fitted.torque_order == 4 and plain.torque_order is None and plain.torque_amplitude_rad_per_s2 == 0.0
    assert fitted.a_per_s == pytest.approx(a, abs=4 * fitted.a_sigma + 0.01)
    assert fitted.b_rad_per_s2 == pytest.approx(b, abs=4 * fitted.b_sigma + 0.05)
    assert fitted.torque_amplitude_rad_per_s2 == pytest.approx(h, rel=0.05)
    hyp = identify.compare_drag_hypotheses(segs, a, torque_order=4)
    assert hyp is not None and hyp.n_segments == 60
    b_fixed, _ = identify.friction_at_fixed_damping(segs, a, torque_order=4)
    assert abs(b_fixed) < 0.1


def test_tooth_profile_detects_and_measures():
    rng = np.random.default_rng(3)
    th = TWO_PI * np.arange(8000) / 1000.0 + 0.2
    true = 1e-4 * np.sin(18 * th + 0.3) + 5e-5 * np.cos(5 * th)
    noise = rng.normal(0, 6.4e-5, th.size)
    prof = identify.tooth_error_profile(th, true + noise, 18)
    assert prof.significance_sigma > 10
    rms_true = math.sqrt((1e-4**2 + 5e-5**2) / 2)
    assert prof.rms_debiased_rad == pytest.approx(rms_true, rel=0.1)
    k18 = list(prof.harmonics).index(18)
    assert prof.amplitude_spectrum()[k18] == pytest.approx(1e-4, rel=0.05)
    empty = identify.tooth_error_profile(th, noise, 18)
    assert abs(empty.significance_sigma) < 4
    assert empty.rms_debiased_rad < 0.25 * rms_true


def test_drive_tracking_ratio():
    t = np.arange(0, 10, 1e-3)
    g = 0.9 * np.exp(-0.2j)
    cmd = 0.43 * np.exp(1.1j)
    th = TWO_PI * t + 3.0 + (g * cmd * np.exp(1j * TWO_PI * t)).real + 1e-3 * np.cos(2 * TWO_PI * t)
    tr = identify.drive_tracking(t, np.floor(th / RES) * RES, 1.0, 0.43, 1.1)
    assert tr.gain == pytest.approx(0.9, abs=1e-4)
    assert tr.lag_rad == pytest.approx(0.2, abs=1e-4)
    assert abs(tr.phasors[1]) == pytest.approx(1e-3, abs=1e-5)


def test_contact_boundary_profile_inverts_the_models_contact_deflection():
    """A known profile simulated at constant speed (the baseline) through the model's compliant
    contact, measured like data and corrected by ``contact_boundary_profile``, is recovered to 2 %
    of its RMS; uncorrected, the contact mode near the 2nd and 3rd mesh harmonics distorts it by
    more than 20 % (so the correction is needed, and the test could fail either way)."""
    from gear_rattle_analysis.params import ModelChoices, RigConfig
    from gear_rattle_analysis.predict import RunModelInputs, build_model_spec
    from gear_rattle_analysis.solver import simulate

    rig, choices = RigConfig().rig, ModelChoices()
    omega_hz, zero = 1.0, 0.4
    z = rig.teeth
    harmonics = np.array([3, z, 2 * z, 3 * z])
    amps = np.array([2e-5, 6e-5, 6e-5, 3e-5])
    phases = np.array([0.3, 1.1, -2.0, 2.5])

    def g_true(theta1):
        th = np.asarray(theta1, dtype=float)
        return np.cos(np.multiply.outer(th, harmonics) + phases) @ amps

    inp = RunModelInputs(rig, choices, omega_hz, 0.0, 0.0, tooth_profile=g_true, drive_zero_rad=zero)
    spec = build_model_spec(inp)
    tau = 20.0 + np.arange(4000) / 1000.0  # 4 revolutions at 1 kHz after the start transient
    res = simulate(spec, 25, sample_tau=tau)
    t = inp.boundary_time_s() + tau / omega_hz
    theta1 = 2.0 * math.pi * omega_hz * t + zero
    x = res.samples_x - res.samples_x.mean()
    measured = identify.tooth_error_profile(theta1, x, z)
    corrected = identify.contact_boundary_profile(measured, omega_hz, rig.driven_inertia_kgm2, rig.damping_nms_per_rad,
                                                  choices.contact_stiffness_nm_per_rad,
                                                  choices.contact_damping_nms_per_rad)
    grid = np.linspace(0.0, 2.0 * math.pi, 2048, endpoint=False)
    truth = g_true(grid)
    rms_truth = float(np.sqrt(np.mean(truth**2)))
    raw_err = float(np.sqrt(np.mean((measured(grid) - truth) ** 2))) / rms_truth
    corr_err = float(np.sqrt(np.mean((corrected(grid) - truth) ** 2))) / rms_truth
    print(f"profile error: uncorrected {raw_err:.3f}, corrected {corr_err:.4f} of the RMS")
    assert raw_err > 0.2, raw_err
    assert corr_err < 0.02, corr_err
    # the rigid limit leaves the profile unchanged
    assert identify.contact_boundary_profile(measured, omega_hz, rig.driven_inertia_kgm2, rig.damping_nms_per_rad,
                                             None) is measured


@pytest.mark.parametrize("a,b,expected", [(2.7, 3.0, "coulomb_friction"), (3.5, 0.0, "damping"), (2.0, 0.0, "damping"),
                                          (2.7, 0.0, None)])
def test_few_free_flights_still_tell_dry_from_viscous_drag(a, b, expected):
    # four short flights over a narrow speed range (a heavily damped rig rattling little): the joint
    # fit cannot separate a and b, the two one-parameter hypotheses can
    rng = np.random.default_rng(7)
    segs = [_flight(rng.uniform(3.0, 4.5), a, b, 0.11, 0.4, rng.uniform(0.10, 0.16), i) for i in range(4)]
    joint = identify.identify_free_flight(segs)
    assert joint is not None and joint.n_segments == 4
    h = identify.compare_drag_hypotheses(segs, a_nominal_per_s=2.7)
    assert h is not None and h.n_segments == 4
    print(f"a {a} b {b}: joint a {joint.a_per_s:.2f} +- {joint.a_sigma:.2f}, b {joint.b_rad_per_s2:.2f} +- "
          f"{joint.b_sigma:.2f}; delta chi2 {h.delta_chi2:.1f}, {h.segments_favouring_friction}/4 for friction")
    assert h.preferred() == expected
    if expected == "coulomb_friction":
        assert h.b_friction_only_rad_per_s2 == pytest.approx(b, rel=0.25)
    if expected == "damping":
        assert h.a_damping_only_per_s == pytest.approx(a, rel=0.1)
    assert identify.compare_drag_hypotheses(segs[:1], 2.7) is None


def test_a_short_flank_contact_hidden_by_the_smoothing_splits_the_flight():
    # a flight across the backlash with a 2 ms re-mesh bounce on the drive flank in the middle: the
    # 12-sample average stays clear of the flank, the raw relative angle does not
    t = np.arange(600) * 1e-3
    raw = 0.015 + 0.012 * np.sin(np.pi * t / 0.6)  # clear of both flanks (0 and 0.03)
    raw[298:300] = 0.0  # the bounce
    smooth = np.convolve(raw, np.ones(12) / 12, mode="same")
    margin = 0.0015
    assert smooth[290:310].min() > margin  # the average hides it
    one = identify.free_flight_segments(t, smooth, 0.03, margin)
    two = identify.free_flight_segments(t, smooth, 0.03, margin, raw_excursion_rad=raw)
    assert len(one) == 1
    assert len(two) == 2 and all(b <= 298 - 10 or a >= 300 + 10 for a, b in two)


@pytest.mark.parametrize("k_true", [259.3, 2000.0])
def test_the_contact_stiffness_is_measured_in_forced_contact(k_true):
    # steady forced motion in permanent contact through a linear contact k + i w c_c, quantised
    inertia, c, cc, omega_hz, eps = 2.593e-3, 0.007, 0.185, 1.0, 0.35
    w = TWO_PI * omega_hz
    rng = np.random.default_rng(3)
    windows = []
    for phase in (0.3, 1.9, 3.5):
        t = np.arange(0.0, 12.0, 1e-3)
        e = eps * np.exp(1j * phase)
        d = -inertia * w * w + 1j * w * c
        x_ph = d * e / (k_true + 1j * w * cc + d)
        th1 = w * t + (e * np.exp(1j * w * t)).real
        x = 1e-4 + (x_ph * np.exp(1j * w * t)).real + rng.normal(0.0, 4e-5, t.size)
        windows.append((t, np.floor(th1 / RES) * RES, np.round(x / RES * 4) * RES / 4))
    fit = identify.contact_stiffness_from_forced_contact(windows, omega_hz, inertia, c)
    assert fit is not None and fit.n_runs == 3
    print(f"k {k_true}: measured {fit.stiffness_nm_per_rad}, compliance {fit.compliance_rad_per_nm:.3e} "
          f"+- {fit.compliance_sigma_rad_per_nm:.1e}")
    assert fit.stiffness_nm_per_rad == pytest.approx(k_true, rel=0.05)


def test_a_stiff_contact_gives_a_lower_bound():
    inertia, c, omega_hz = 2.593e-3, 0.007, 1.0
    w = TWO_PI * omega_hz
    rng = np.random.default_rng(4)
    windows = []
    for phase in (0.3, 1.9):
        t = np.arange(0.0, 12.0, 1e-3)
        th1 = w * t + 0.35 * np.cos(w * t + phase)
        windows.append((t, th1, rng.normal(0.0, 1e-4, t.size)))  # no measurable deflection
    fit = identify.contact_stiffness_from_forced_contact(windows, omega_hz, inertia, c)
    assert fit is not None and fit.stiffness_nm_per_rad is None
    assert fit.stiffness_lower_bound_nm_per_rad > 1e4  # 3 sigma of a 1e-4 rad noise over 24,000 samples
    assert identify.contact_stiffness_from_forced_contact([], omega_hz, inertia, c) is None


def _quantised_contact(rng, t, th1, deflection):
    """Excursion off the flank (minus the relative angle) of two quantised encoders, profile-free."""
    th2 = th1 - deflection
    q1 = np.floor((th1 + rng.uniform(0, RES)) / RES) * RES
    q2 = np.floor((th2 + rng.uniform(0, RES)) / RES) * RES
    return q2 - q1


def test_micro_separations_exceed_the_baseline_and_contact_does_not():
    # baseline at constant speed and 40 counts per sample: the quantisation repeats every sample;
    # the forced run (eps 0.35) decorrelates it, and the compliant contact deflects at Omega
    rng = np.random.default_rng(5)
    w = TWO_PI * 1.0
    tb = np.arange(0.0, 6.0, 1e-3)
    base = _quantised_contact(rng, tb, w * tb, 0.0)
    t = np.arange(0.0, 20.0, 1e-3)
    th1 = w * t + 0.35 * np.cos(w * t + 0.4)
    contact = _quantised_contact(rng, t, th1, 1.4e-4 * np.cos(w * t + 1.0))  # the seed's 259 N m/rad
    # a 4 ms lift-off of 0.5 mrad (3 counts) once per period, at the same forcing phase
    lift = 5e-4 * np.clip(1.0 - np.abs(((t + 0.25) % 1.0) - 0.5) / 0.004, 0.0, None)
    separated = _quantised_contact(rng, t, th1, 1.4e-4 * np.cos(w * t + 1.0) - lift)
    in_contact = identify.separation_excess_rad(base, t, contact, 1.0)
    lifting = identify.separation_excess_rad(base, t, separated, 1.0)
    print(f"excess: contact {in_contact / RES:.2f} counts, lift-off {lifting / RES:.2f} counts")
    assert in_contact < 1.5 * RES < lifting


def test_the_stiffness_error_includes_the_scatter_between_runs():
    # each run's deflection phasor carries its own repeatable error (what white noise does not model)
    inertia, c, omega_hz, k_true = 2.593e-3, 0.007, 1.0, 1.0e4
    w = TWO_PI * omega_hz
    rng = np.random.default_rng(6)
    windows = []
    for phase in (0.3, 1.9, 3.5, 5.0):
        t = np.arange(0.0, 12.0, 1e-3)
        e = 0.35 * np.exp(1j * phase)
        d = -inertia * w * w + 1j * w * c
        x_ph = d * e / (k_true + d) + 4e-6 * np.exp(1j * rng.uniform(0, TWO_PI))  # a bias as large as the signal
        th1 = w * t + (e * np.exp(1j * w * t)).real
        windows.append((t, th1, (x_ph * np.exp(1j * w * t)).real + rng.normal(0.0, 1e-5, t.size)))
    fit = identify.contact_stiffness_from_forced_contact(windows, omega_hz, inertia, c)
    per_run = [identify.contact_stiffness_from_forced_contact([wi], omega_hz, inertia, c).compliance_rad_per_nm
               for wi in windows]
    print(f"compliance {fit.compliance_rad_per_nm:.2e} +- {fit.compliance_sigma_rad_per_nm:.1e}, per run "
          + " ".join(f"{v:.1e}" for v in per_run))
    assert fit.compliance_sigma_rad_per_nm >= 0.9 * np.std(per_run, ddof=1) / 2  # the scatter's error of a mean
    assert fit.stiffness_nm_per_rad is None or abs(fit.compliance_rad_per_nm - 1 / k_true) < 3 * fit.compliance_sigma_rad_per_nm


def _impact_train(k, inertia, zeta, speeds, rng, fs=1000.0, depth=6e-3):
    """Relative angle of a train of re-mesh impacts: a flight at constant speed ``v`` towards the
    flank from ``depth`` away, a damped linear contact that never pulls (half a damped period), then
    the next flight; both shafts quantised (random zero offsets).  Exact pieces, sampled at ``fs``."""
    w = math.sqrt(k / inertia)
    wd = w * math.sqrt(1 - zeta**2)
    pieces_t, pieces_x = [], []
    t0 = rng.uniform(0, 1 / fs)
    for v in speeds:
        flight_s = depth / v
        tf = np.arange(0.0, flight_s, 1e-5)
        pieces_t.append(t0 + tf)
        pieces_x.append(-depth + v * tf)
        t0 += flight_s
        tc = np.arange(0.0, math.pi / wd, 1e-6)
        pieces_t.append(t0 + tc)
        pieces_x.append(v / wd * np.exp(-zeta * w * tc) * np.sin(wd * tc))
        t0 += math.pi / wd
    tt, xx = np.concatenate(pieces_t), np.concatenate(pieces_x)
    ts = np.arange(tt[0], tt[-1], 1 / fs)
    x = np.interp(ts, tt, xx)
    return ts, -_quantised_contact(rng, ts, 6.0 * ts, x)  # the relative angle


def _impact_peaks_one_by_one(t, x, depth, th1=None, nf=6, nd=20, window_s=0.025):
    """The impacts as np.polyfit and np.roots find them, one impact at a time (the reference of the
    batched :func:`identify.impact_peaks`)."""
    nw = max(int(round(window_s / float(np.median(np.diff(t))))), 2)
    rows, next_free = [], 0
    for i in range(max(nf, nd), x.size - 1):
        if i < next_free or not (x[i] >= 0 and x[i - nf] < -depth and np.all(x[i - nf:i] < 0)):
            continue
        c = np.polyfit(t[i - nf:i] - t[i], x[i - nf:i], 2)
        roots = np.roots(c)
        roots = roots[np.abs(roots.imag) < 1e-12].real
        tc = float(roots[np.argmin(np.abs(roots))]) if roots.size else 0.0
        v = 2.0 * c[0] * tc + c[1]
        w = x[i:i + nw]
        leave = np.nonzero(w < -depth)[0]
        w = w[:leave[0]] if leave.size else w
        j = i + int(np.argmax(w))
        if v > 0.0:
            drv = np.nan
            if th1 is not None:
                drv = np.polyval(np.polyfit(t[i - nd:i] - t[i], th1[i - nd:i], 2), t[j] - t[i]) - th1[j]
            rows.append((v, w.max(), v * (t[j] - t[i] - tc) - x[j], drv))
        next_free = i + w.size
    return np.array(rows).reshape(-1, 4).T


def test_the_batched_impact_peaks_are_the_one_by_one_fits():
    """Every impact the per-impact polyfit finds, in order, with the same speed, peak and yields (to
    round-off: QR against polyfit's SVD); each window is cut where the gear leaves the flank, the
    last by the end of the record.  A drive angle of hundreds of radians (an hour's rotation) costs
    the reference ~1e-13 rad, far below a count."""
    rng = np.random.default_rng(11)
    t, x = _impact_train(259.3, 2.593e-3, 0.113, rng.uniform(0.2, 0.6, 80), rng)
    th1 = 500.0 + 6.0 * t + 2e-4 * np.sin(40 * t) + 1e-5 * rng.standard_normal(t.size)
    found = identify.impact_peaks(t, x, 9e-4, drive_angle_rad=th1)
    want = _impact_peaks_one_by_one(t, x, 9e-4, th1)
    assert found.speeds_rad_per_s.size == want.shape[1] >= 60
    np.testing.assert_allclose(found.speeds_rad_per_s, want[0], rtol=1e-11)
    np.testing.assert_array_equal(found.peaks_rad, want[1])
    np.testing.assert_allclose(found.relative_yield_rad, want[2], rtol=0, atol=1e-15)
    np.testing.assert_allclose(found.drive_yield_rad, want[3], rtol=0, atol=1e-11)
    none = identify.impact_peaks(t[:5], x[:5], 9e-4)
    assert none.speeds_rad_per_s.size == 0 and np.isnan(identify.impact_peaks(t, x, 9e-4).drive_yield_rad).all()


def test_the_nearest_real_root_is_np_roots():
    """Random quadratics, double roots, complex pairs (none real: 0), a vanishing leading or
    trailing coefficient: the real root nearest to 0 as np.roots gives it."""
    rng = np.random.default_rng(3)
    coeffs = [*rng.standard_normal((200, 3)), (1.0, -2.0, 1.0), (2.0, 0.0, 0.0), (1.0, 0.0, 1.0),
              (0.0, 2.0, -1.0), (3.0, -1.5, 0.0), (0.0, 0.0, 1.0), (1.0, 1e-3, 2.5e-7)]
    got = identify._nearest_real_root(np.array(coeffs, dtype=float))
    for c, g in zip(coeffs, got):
        roots = np.roots(c)
        roots = roots[np.abs(roots.imag) < 1e-12].real
        want = roots[np.argmin(np.abs(roots))] if roots.size else 0.0
        assert g == pytest.approx(want, rel=1e-9, abs=1e-15), c


def test_the_impact_peak_formula_matches_integration():
    k, inertia, zeta, v = 259.3, 2.593e-3, 0.113, 0.4
    w = math.sqrt(k / inertia)
    sol = solve_ivp(lambda t, y: [y[1], -2 * zeta * w * y[1] - w * w * y[0]], (0, math.pi / w), [0.0, v],
                    rtol=1e-11, atol=1e-14, dense_output=True)
    peak = sol.sol(np.linspace(0, math.pi / w, 200001))[0].max()
    nan = np.full(40, np.nan)
    fit = identify.contact_stiffness_from_impacts(identify.ImpactPeaks(np.full(40, v), np.full(40, peak), nan, nan),
                                                  inertia, zeta, 1e-9)
    assert fit.stiffness_nm_per_rad == pytest.approx(k, rel=1e-6)


@pytest.mark.parametrize("k_true", [259.3, 1.0e4])
def test_the_contact_stiffness_is_measured_from_impacts(k_true):
    rng = np.random.default_rng(7)
    inertia, zeta = 2.593e-3, 0.113
    t, x = _impact_train(k_true, inertia, zeta, rng.uniform(0.3, 0.5, 60), rng)
    found = identify.impact_peaks(t, x, 9e-4)
    fit = identify.contact_stiffness_from_impacts(found, inertia, zeta, RES)
    print(f"k {k_true}: {fit}")
    assert fit is not None and fit.n_impacts >= 50
    assert np.median(found.speeds_rad_per_s) == pytest.approx(0.4, rel=0.1)
    assert fit.drive_share == 0.0  # no drive angle given
    if k_true < 1e3:
        assert not fit.resolution_limited
        assert fit.stiffness_nm_per_rad == pytest.approx(k_true, rel=0.2)
    else:  # a fraction of a count: a lower bound, far above a soft contact
        assert fit.resolution_limited
        assert 3 * 259.3 < fit.stiffness_nm_per_rad < 2 * k_true


@pytest.mark.slow
def test_a_drive_that_yields_within_the_impact_is_measured_and_corrected():
    # two free inertias meet through the contact (the drive held on its path only by a slow servo):
    # the impact's inertia is I1 I2 / (I1 + I2), the drive takes I2 / (I1 + I2) of the yield
    i1, i2, k, zeta = 4.0e-3, 2.593e-3, 259.3, 0.113
    i_eff = i1 * i2 / (i1 + i2)
    cc = 2 * zeta * math.sqrt(k * i_eff)
    kp, kd, w0 = 2.0, 0.05, 6.0  # servo: about 3.5 Hz, far slower than the 63 Hz impact
    rng = np.random.default_rng(8)

    def rhs(t, y):
        th1, w1, th2, w2 = y
        xr, vr = th1 - th2, w1 - w2
        f = max(0.0, k * xr + cc * vr) if xr > 0 else 0.0
        return [w1, (kp * (w0 * t - th1) + kd * (w0 - w1) - f) / i1, w2, f / i2]

    ts_all, x_all, th1_all = [], [], []
    t0, th1_0, w1_0 = 0.0, 0.0, w0
    for v in rng.uniform(0.3, 0.5, 50):
        # the drive carries on; the driven gear starts each impact 15 mrad ahead, closing at v
        y0 = [th1_0, w1_0, th1_0 + 15e-3, w1_0 - v]
        sol = solve_ivp(rhs, (t0, t0 + 15e-3 / v + 0.02), y0, max_step=2e-5, rtol=1e-9, atol=1e-12,
                        dense_output=True)
        ts = np.arange(math.ceil(t0 * 1000) / 1000, sol.t[-1], 1e-3)
        th1, _, th2, _ = sol.sol(ts)
        ts_all.append(ts)
        th1_all.append(th1)
        x_all.append(th1 - th2)
        t0 = ts[-1] + 1e-3
        th1_0, w1_0 = sol.sol(t0)[:2]
    t = np.concatenate(ts_all)
    th1 = np.floor(np.concatenate(th1_all) / RES) * RES
    x = th1 - np.floor((np.concatenate(th1_all) - np.concatenate(x_all)) / RES) * RES
    found = identify.impact_peaks(t, x, 9e-4, drive_angle_rad=th1)
    fit = identify.contact_stiffness_from_impacts(found, i2, zeta, RES)
    print(f"drive share {fit.drive_share:.3f} (free drive: {i2 / (i1 + i2):.3f}), k {fit.stiffness_nm_per_rad:.1f}")
    assert fit.n_impacts >= 40
    assert fit.drive_share == pytest.approx(i2 / (i1 + i2), abs=0.08)
    assert fit.stiffness_nm_per_rad == pytest.approx(k, rel=0.25)


def test_the_profile_fit_does_not_depend_on_the_fallback_threshold(monkeypatch):
    """A well-conditioned fit is solved from its normal equations whatever the sample count up to
    which an ill-conditioned one would use its design (identify.FOURIER_CHUNK_SAMPLES): the same
    coefficients and noise; the profile evaluates the same whatever the angles' shape."""
    rng = np.random.default_rng(5)
    th = np.linspace(0.3, 0.3 + 2 * np.pi * 12.5, 9000)
    r = 1e-4 * np.sin(18 * th + 0.2) + 3e-5 * np.cos(5 * th) + 2e-5 * rng.standard_normal(th.size)
    whole = identify.tooth_error_profile(th, r, 18)
    values_whole = whole(th)
    monkeypatch.setattr(identify, "FOURIER_CHUNK_SAMPLES", 1000)
    blocks = identify.tooth_error_profile(th, r, 18)
    np.testing.assert_allclose(blocks.cos, whole.cos, rtol=0, atol=1e-15)
    np.testing.assert_allclose(blocks.sin, whole.sin, rtol=0, atol=1e-15)
    assert blocks.noise_rms_rad == pytest.approx(whole.noise_rms_rad, rel=1e-9)
    assert blocks.chi2 == pytest.approx(whole.chi2, rel=1e-9)
    np.testing.assert_allclose(whole(th), values_whole, rtol=0, atol=1e-18)
    assert whole(th.reshape(3, -1)).shape == (3, 3000)


def test_friction_with_the_damping_held_is_exact_where_the_damping_is_right():
    """Forty quantised flights (a 2.7 1/s, b 1.5 rad/s^2, gravity): with a held at its true value
    the dry term comes back within 4 bootstrap standard errors and its error is under the joint
    fit's; held 1 % low, b reads higher by about 0.01 a times the mean speed (the trade-off the
    joint fit makes over a narrow speed range)."""
    rng = np.random.default_rng(2)
    a, b = 2.7, 1.5
    segs = [_flight(rng.uniform(5.0, 8.0), a, b, 0.11, 0.4, rng.uniform(0.08, 0.2), i) for i in range(40)]
    joint = identify.identify_free_flight(segs)
    got, sigma = identify.friction_at_fixed_damping(segs, a)
    assert got == pytest.approx(b, abs=max(4 * sigma, 1e-3))
    assert sigma < joint.b_sigma
    low, _ = identify.friction_at_fixed_damping(segs, 0.99 * a)
    mean_speed = float(np.mean([np.mean(np.diff(th) / np.diff(t)) for t, th in segs]))
    assert low - got == pytest.approx(0.01 * a * mean_speed, rel=0.15)
    assert identify.friction_at_fixed_damping(segs[:1], a) is None


def test_gravity_held_where_the_flights_sit_at_one_angle():
    """Flights all starting near one angle (runs at one forcing phase) leave gravity's regressors
    nearly constant, collinear with the dry term: fitted freely b's error is several times what it is
    with gravity held at its true value, which recovers b = 0 within 4 standard errors; the
    concentration measure tells the two layouts apart (> 0.6 here, < 0.2 for flights spread over
    the revolution)."""
    rng = np.random.default_rng(4)
    a, g, psi = 2.7, 0.5, 0.4
    bunched = [_flight(rng.uniform(5.0, 7.0), a, 0.0, g, psi, rng.uniform(0.08, 0.16), 0) for _ in range(40)]
    spread = [_flight(rng.uniform(5.0, 7.0), a, 0.0, g, psi, rng.uniform(0.08, 0.16), i) for i in range(40)]
    assert identify.flight_angle_concentration(bunched) == 1.0  # no gravity angles given: treated as one angle
    with_angles = [(t, th, th) for t, th in bunched]
    assert identify.flight_angle_concentration(with_angles) > 0.6
    assert identify.flight_angle_concentration([(t, th, th) for t, th in spread]) < 0.2
    free = identify.identify_free_flight(with_angles)
    held = identify.identify_free_flight(with_angles, gravity_fixed=(g * math.cos(psi), -g * math.sin(psi)))
    assert held.gravity_held and not free.gravity_held
    assert held.gravity_cos_rad_per_s2 == g * math.cos(psi) and math.isnan(held.gravity_cos_sigma)
    assert held.b_rad_per_s2 == pytest.approx(0.0, abs=max(4 * held.b_sigma, 1e-3))
    assert held.b_sigma < 0.3 * free.b_sigma
    fixed_b, _ = identify.friction_at_fixed_damping(with_angles, a, gravity_fixed=(g * math.cos(psi), -g * math.sin(psi)))
    assert fixed_b == pytest.approx(0.0, abs=0.05)
