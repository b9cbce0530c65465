"""The compliant-drive (2-DOF) extension: its limits, its linear response, its identification.

Stated tolerances:
* 1-DOF limit (mu = 0) against the event-driven solver over two periods: median |dx| < 1e-6 rad,
  max |dx| < 1e-4 rad (the fixed-step integrator is O(h) at a contact switch), and the steady
  mean amplitude within 1e-5 rad;
* linear response in steady contact to one profile harmonic: drive deviation and relative
  displacement within 1 % of the closed-form 2x2 frequency response;
* identification from exact synthetic profiles: J1, Kp, Kd and the boundary to 1e-9 relative;
* boundary ensemble: antithetic factors with their RMS within 0.01 of the stated 0.2 (12,000 draws),
  the ensemble prediction equal to the mean of its members to 1e-15 rad.
"""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest

from gear_rattle_analysis import identify
from gear_rattle_analysis.compliant_drive import (
    DriveCompliance,
    ForcedRunSamples,
    boundary_from_baseline,
    boundary_from_forced_contact,
    identify_drive_compliance,
    mesh_transfer,
    predict_run_compliant,
    predict_run_compliant_ensemble,
    simulate_compliant,
)
from gear_rattle_analysis.params import RigConfig
from gear_rattle_analysis.predict import (
    RunModelInputs,
    boundary_ensemble_factors,
    build_model_spec,
    mean_over_boundary_uncertainty,
    perturbed_profile,
    predict_run,
)
from gear_rattle_analysis.solver import FourierSeries, ModelSpec, simulate

TWO_PI = 2 * math.pi
J1, KP, KD = 4.0e-3, 142.0, 1.06  # the seed rig's drive


def _inputs(eps=0.43, phase=1.0, profile=None):
    cfg = RigConfig()
    return cfg, RunModelInputs(cfg.rig, cfg.model, 1.0, eps, phase, 2.0e-3, 0.3, tooth_profile=profile)


def test_the_one_dof_limit_is_the_papers_model():
    _cfg, inp = _inputs()
    spec = build_model_spec(inp)
    exact = simulate(spec, 2, sample_tau=np.arange(2000) / 1000.0).samples_x
    rk4 = simulate_compliant(spec, 0.0, 0.0, 0.0, 2, 1000).x_rad
    d = np.abs(rk4 - exact)
    print(f"1-DOF limit: median {np.median(d):.2e} rad, max {d.max():.2e} rad")
    assert np.median(d) < 1e-6
    assert d.max() < 1e-4
    a = predict_run(inp, n_steady_periods=20).mean_amplitude_rad
    b = predict_run_compliant(inp, DriveCompliance(1e9, 0.0, 0.0), n_steady_periods=20).mean_amplitude_rad
    assert a > 5e-3  # a rattling point: the comparison means something
    assert abs(a - b) < 1e-5, (a, b)


def test_the_linear_response_to_a_profile_harmonic_matches_the_frequency_response():
    cfg, _ = _inputs()
    rig, model = cfg.rig, cfg.model
    omega_hz = 1.0
    delta = rig.damping_nms_per_rad / (rig.driven_inertia_kgm2 * omega_hz)
    kappa = model.contact_stiffness_nm_per_rad / (rig.driven_inertia_kgm2 * omega_hz**2)
    dc = model.contact_damping_nms_per_rad / (rig.driven_inertia_kgm2 * omega_hz)
    h, amp = 36, 5e-5
    cos = np.zeros(h)
    cos[h - 1] = amp
    spec = ModelSpec(delta=delta, half_backlash_rad=rig.half_backlash_rad, forcing=FourierSeries(TWO_PI * delta),
                     kappa=kappa, contact_damping=dc, boundary_pos=FourierSeries(0.0, cos, np.zeros(h)))
    drive = DriveCompliance(J1, KP, KD)
    mu, d1, k1 = drive.nondimensional(rig.driven_inertia_kgm2, omega_hz)
    res = simulate_compliant(spec, mu, d1, k1, 12, 1000)
    tail = slice(10000, 12000)  # the last two periods (the transient has died out)
    tau = res.sample_tau[tail]
    basis = np.exp(-1j * TWO_PI * h * tau)

    def harmonic(sig):
        return 2.0 * np.mean((sig - sig.mean()) * basis)

    x_h, e_h = harmonic(res.x_rad[tail]), harmonic(res.drive_deviation_rad[tail])
    # closed form: s = i 2 pi h; b = amp e^{s tau}; unknowns X, E
    s = 1j * TWO_PI * h
    kc = kappa + dc * s
    a = np.array([[s**2 + delta * s + (1 + mu) * kc, (d1 - delta) * s + k1],
                  [mu * kc, s**2 + d1 * s + k1]])
    rhs = np.array([(1 + mu) * kc * amp, mu * kc * amp])
    x_th, e_th = np.linalg.solve(a, rhs)
    print(f"x: {abs(x_h):.4e} vs {abs(x_th):.4e}; e: {abs(e_h):.4e} vs {abs(e_th):.4e}")
    assert abs(e_th) > 0.05 * amp  # the drive really yields at this harmonic
    assert abs(x_h - x_th) < 0.01 * abs(x_th)
    assert abs(e_h - e_th) < 0.01 * abs(e_th)


def _profile(harmonics, z):
    return identify.ToothErrorProfile(np.asarray(harmonics), z.real.copy(), -z.imag.copy(), 0.0, 1e-9, 0.0, 1, 0.0,
                                      0.0, 0)


def _mesh_and_boundary(seed: int, last_harmonic: int):
    """The seed rig's I, c, k, c_c and a random boundary ``Z_h`` (1e-5 rad scale) over harmonics 2..last."""
    cfg, _ = _inputs()
    rig, model = cfg.rig, cfg.model
    rng = np.random.default_rng(seed)
    h = np.arange(2, last_harmonic + 1)
    g = (rng.standard_normal(h.size) + 1j * rng.standard_normal(h.size)) * 1e-5
    return (rig.driven_inertia_kgm2, rig.damping_nms_per_rad, model.contact_stiffness_nm_per_rad,
            model.contact_damping_nms_per_rad, h, g)


def test_identification_inverts_the_two_dof_contact_exactly():
    """Y and Theta1 made by the 2-DOF linear theory from a known G and drive give them back."""
    inertia, c, k, cc, h, g = _mesh_and_boundary(4, 59)
    w = TWO_PI * h
    d1 = KP - J1 * w**2 + 1j * w * KD
    d2 = -inertia * w**2 + 1j * w * c
    kc = k + 1j * w * cc
    torque = -kc * g / (1.0 + kc / d1 + kc / d2)
    theta1, theta2 = -torque / d1, torque / d2
    y = theta1 - theta2
    y_prof, d_prof = _profile(h, y), _profile(h, theta1)
    fit = identify_drive_compliance(y_prof, d_prof, 1.0, inertia, c, strong_fraction=0.0)
    assert fit is not None
    assert fit.inertia_kgm2 == pytest.approx(J1, rel=1e-9)
    assert fit.stiffness_nm_per_rad == pytest.approx(KP, rel=1e-9)
    assert fit.damping_nms_per_rad == pytest.approx(KD, rel=1e-9)
    back = boundary_from_baseline(y_prof, d_prof, 1.0, inertia, c, k, cc)
    np.testing.assert_allclose(back.cos - 1j * back.sin, g, rtol=1e-9, atol=1e-18)
    # a rigid drive (Theta1 = 0) reduces to the 1-DOF contact correction
    zero = _profile(h, np.zeros(h.size, dtype=complex))
    one_dof = identify.contact_boundary_profile(y_prof, 1.0, inertia, c, k, cc)
    rigid = boundary_from_baseline(y_prof, zero, 1.0, inertia, c, k, cc)
    np.testing.assert_allclose(rigid.cos, one_dof.cos, rtol=1e-12, atol=1e-18)
    # too few harmonics with a measured drive motion: no fit
    assert identify_drive_compliance(y_prof, zero, 1.0, inertia, c) is None


def test_rotated_and_pooled_profiles():
    rng = np.random.default_rng(7)
    h = np.array([2, 5, 18, 36])
    z = (rng.standard_normal(4) + 1j * rng.standard_normal(4)) * 1e-4
    prof = _profile(h, z)
    th = rng.uniform(0, TWO_PI, 50)
    shift = 0.731
    np.testing.assert_allclose(identify.rotated_profile(prof, shift)(th), prof(th + shift), atol=1e-15)
    # runs with arbitrary encoder zeros d_j, registered by them, pool to the common profile
    angles, residuals, regs = [], [], []
    for _ in range(6):
        d = rng.uniform(-math.pi, math.pi)  # the run's eccentricity phase = its encoder zero
        theta = np.linspace(0, 4 * TWO_PI, 4000)
        angles.append(theta)
        residuals.append(prof(theta + d) + 2e-6 * rng.standard_normal(theta.size))
        regs.append(d)
    pooled = identify.pooled_tooth_error_profile(angles, residuals, regs, 18, 40)
    grid = np.linspace(0, TWO_PI, 512, endpoint=False)
    err = np.sqrt(np.mean((pooled(grid) - prof(grid)) ** 2)) / np.sqrt(np.mean(prof(grid) ** 2))
    assert err < 0.01, err
    own = identify.tooth_error_profile(angles[0], residuals[0], 18, 40)
    same = identify.profile_consistency_sigma(own, identify.rotated_profile(pooled, regs[0]))
    other = identify.profile_consistency_sigma(own, identify.rotated_profile(pooled, regs[0] + 0.5))
    print(f"consistency: same profile {same:.1f} sigma, misregistered {other:.1f} sigma")
    assert abs(same) < 6.0
    assert other > 50.0


def _polar_profile(harmonics, amplitudes_rad, phases_rad):
    """sum_k A_k cos(k theta + phi_k)"""
    return _profile(harmonics, np.asarray(amplitudes_rad) * np.exp(1j * np.asarray(phases_rad)))


def test_the_boundary_ensemble_factors_are_antithetic_with_the_stated_spread():
    f = boundary_ensemble_factors(4000, n_pairs=3, relative_sigma=0.2, seed=5)
    assert f.shape == (6, 4000)
    np.testing.assert_allclose(f[:3] + f[3:], 2.0, atol=1e-15)  # pairs 1 + d, 1 - d
    d = f[:3] - 1.0
    rms = float(np.sqrt(np.mean(np.abs(d) ** 2)))
    assert abs(rms - 0.2) < 0.01, rms  # 12,000 complex draws: relative SE ~0.6 %
    assert abs(float(np.mean(d.real))) < 0.01 and abs(float(np.mean(d.imag))) < 0.01
    np.testing.assert_array_equal(f, boundary_ensemble_factors(4000, 3, 0.2, seed=5))  # the same for every run
    with pytest.raises(ValueError, match="relative_sigma"):
        boundary_ensemble_factors(4, 1, float("nan"))


def test_a_perturbed_profile_scales_each_harmonic_by_its_complex_factor():
    p = _polar_profile([18, 36], [8e-5, 4e-5], [0.3, -1.1])
    q = perturbed_profile(p, np.array([1.1 * np.exp(0.2j), 0.5]))
    th = np.linspace(0.0, TWO_PI, 997)
    # factor a e^{i phi} on c - i s: the harmonic's amplitude times a, its phase advanced by phi
    want = 1.1 * 8e-5 * np.cos(18 * th + 0.3 + 0.2) + 0.5 * 4e-5 * np.cos(36 * th - 1.1)
    np.testing.assert_allclose(p(th), 8e-5 * np.cos(18 * th + 0.3) + 4e-5 * np.cos(36 * th - 1.1), atol=1e-18)
    np.testing.assert_allclose(q(th), want, atol=1e-18)
    assert abs(q.rms_rad - math.sqrt(0.5 * ((1.1 * 8e-5) ** 2 + (0.5 * 4e-5) ** 2))) < 1e-18


def test_the_ensemble_prediction_is_the_mean_of_its_members():
    p = _polar_profile([18, 36, 54], [8e-5, 6e-5, 3e-5], [0.3, -1.1, 2.0])
    _cfg, inp = _inputs(eps=0.43, profile=p)
    drive = DriveCompliance(J1, KP, KD)
    ens = predict_run_compliant_ensemble(inp, drive, n_steady_periods=8, n_pairs=1, relative_sigma=0.2, seed=3)
    nominal = predict_run_compliant(inp, drive, n_steady_periods=8)
    members = [predict_run_compliant(replace(inp, tooth_profile=perturbed_profile(p, f)), drive,
                                     n_steady_periods=8).mean_amplitude_rad
               for f in boundary_ensemble_factors(p.cos.size, 1, 0.2, seed=3)]
    assert nominal.mean_amplitude_rad > 2e-3  # rattling: the members differ
    assert abs(ens.mean_amplitude_rad - np.mean([nominal.mean_amplitude_rad, *members])) < 1e-15
    assert ens.periods == nominal.periods  # trajectory and per-period amplitudes: the identified boundary's
    assert ens.standard_error_rad >= nominal.standard_error_rad
    # no uncertainty, or no profile: the plain prediction
    same = predict_run_compliant_ensemble(inp, drive, n_steady_periods=8, relative_sigma=0.0)
    assert same.mean_amplitude_rad == nominal.mean_amplitude_rad



def test_the_one_dof_extension_is_averaged_the_same_way():
    p = _polar_profile([18, 36], [8e-5, 6e-5], [0.3, -1.1])
    _cfg, inp = _inputs(eps=0.43, profile=p)
    ens = mean_over_boundary_uncertainty(lambda i: predict_run(i, n_steady_periods=8), inp, n_pairs=1, seed=2)
    members = [predict_run(inp, n_steady_periods=8).mean_amplitude_rad] + [
        predict_run(replace(inp, tooth_profile=perturbed_profile(p, f)), n_steady_periods=8).mean_amplitude_rad
        for f in boundary_ensemble_factors(p.cos.size, 1, seed=2)]
    assert abs(ens.mean_amplitude_rad - np.mean(members)) < 1e-15


def test_the_boundary_noise_power_is_what_independent_encoder_noise_gives():
    """Monte Carlo: white noise on each encoder over a baseline, fitted and corrected as the analysis
    does; the mean |G_h|^2 over draws against boundary_noise_power (both drive cases), in bands of
    16 harmonics within 8 % (200 draws: a band mean's own standard error is 1.8 %; the power rises
    more than 8x over the harmonics)."""
    cfg, _ = _inputs()
    rig, model = cfg.rig, cfg.model
    inertia, c = 2.0 * rig.driven_inertia_kgm2, rig.damping_nms_per_rad
    k, cc = model.contact_stiffness_nm_per_rad, model.contact_damping_nms_per_rad
    rotation_hz, teeth, fs = 1.5, 12, 1000.0
    t = np.arange(int(4.0 * fs)) / fs
    theta1 = TWO_PI * rotation_hz * t
    rng = np.random.default_rng(7)
    sigma_enc = 2e-4
    acc_measured = acc_ideal = 0.0
    n_draws = 200
    for _ in range(n_draws):
        n1, n2 = sigma_enc * rng.standard_normal(t.size), sigma_enc * rng.standard_normal(t.size)
        y = identify.tooth_error_profile(theta1, n1 - n2, teeth)
        d = identify.tooth_error_profile(theta1, n1, teeth)
        g = boundary_from_baseline(y, d, rotation_hz, inertia, c, k, cc)
        g1 = identify.contact_boundary_profile(y, rotation_hz, inertia, c, k, cc)
        acc_measured = acc_measured + g.cos**2 + g.sin**2
        acc_ideal = acc_ideal + g1.cos**2 + g1.sin**2
    ref = identify.tooth_error_profile(theta1, sigma_enc * (rng.standard_normal(t.size) - rng.standard_normal(t.size)),
                                       teeth)
    expected_measured = identify.boundary_noise_power(ref, rotation_hz, inertia, c, k, cc, drive_measured=True)
    expected_ideal = identify.boundary_noise_power(ref, rotation_hz, inertia, c, k, cc, drive_measured=False)
    assert expected_measured[-1] / expected_measured[0] > 8.0  # the correction amplifies the high harmonics
    for got, expected in ((acc_measured / n_draws, expected_measured), (acc_ideal / n_draws, expected_ideal)):
        bands = np.arange(0, got.size, 16)
        np.testing.assert_allclose(np.add.reduceat(got, bands), np.add.reduceat(expected, bands), rtol=0.08)


def test_denoising_drops_noise_harmonics_and_keeps_a_profile():
    """Pure noise of known power: e^-1 of the harmonics pass (binomial bound), E1(1) = 21.9 % of the
    power is left (e^-4 and 5.9 % with ratio 4); a harmonic 5x the noise in amplitude passes, scaled
    by 1 - 1/25, one 0.9x is dropped."""
    rng = np.random.default_rng(11)
    h = np.arange(2, 20002)
    noise_power = np.full(h.size, 2.0e-12)
    z = math.sqrt(1.0e-12) * (rng.standard_normal(h.size) + 1j * rng.standard_normal(h.size))
    for ratio, kept_expected, left_expected in ((1.0, math.exp(-1.0), 0.2194), (4.0, math.exp(-4.0), 0.0587)):
        out = identify.denoised_profile(_profile(h, z), noise_power, ratio)
        kept = np.count_nonzero(out.cos) / h.size
        assert kept == pytest.approx(kept_expected, abs=4 * math.sqrt(kept_expected / h.size))
        left = np.sum(out.cos**2 + out.sin**2) / np.sum(noise_power)
        assert left == pytest.approx(left_expected, rel=0.1)
    strong = np.array([5.0 * math.sqrt(2.0e-12) * np.exp(0.3j), 0.9 * math.sqrt(2.0e-12)])
    out2 = identify.denoised_profile(_profile([24, 48], strong), np.full(2, 2.0e-12))
    np.testing.assert_allclose(out2.cos - 1j * out2.sin, [strong[0] * (1.0 - 1.0 / 25.0), 0.0], rtol=1e-12)
    assert out2.rms_rad == pytest.approx(abs(strong[0]) * 0.96 / math.sqrt(2.0), rel=1e-12)


def test_the_pooled_noise_power_from_the_runs_scatter():
    """Runs = one profile + independent noise of power N each; the pooled (mean) profile's noise
    power N / n is recovered from the scatter, within 10 % over 500 harmonics (2 (n - 1) = 14 degrees
    of freedom each)."""
    rng = np.random.default_rng(3)
    h = np.arange(2, 502)
    true = 1e-5 * (rng.standard_normal(h.size) + 1j * rng.standard_normal(h.size))
    n_runs, noise_power = 8, 4e-12
    runs = [true + math.sqrt(noise_power / 2) * (rng.standard_normal(h.size) + 1j * rng.standard_normal(h.size))
            for _ in range(n_runs)]
    pooled = _profile(h, np.mean(runs, axis=0))
    est = identify.pooled_noise_power([_profile(h, r) for r in runs], [pooled] * n_runs)
    assert float(np.mean(est)) == pytest.approx(noise_power / n_runs, rel=0.1)
    with pytest.raises(ValueError):
        identify.pooled_noise_power([pooled], [pooled])


@pytest.mark.parametrize("model", ["one_dof", "compliant"])
def test_a_model_with_a_profile_in_permanent_contact_has_no_disconnection(model):
    """The report's amplitude is the excursion from the positive flank, 0 in permanent contact.  A model
    whose boundary carries tooth errors is measured from its own flank (its contact trajectory with no
    forcing, predict.model_flank_rad): well below the onset (eps 0.2, a contact of 1e4 N m/rad whose
    mode is far above the mesh harmonics) it stays under 10 % of the profile's RMS, where the
    eccentricity sinusoid as the flank reads the profile's troughs (over its RMS); above the onset it
    rattles (amplitudes of mrad)."""
    p = _polar_profile([18, 36, 54], [8e-5, 6e-5, 3e-5], [0.3, -1.1, 2.0])
    rms = math.sqrt(0.5 * (8e-5**2 + 6e-5**2 + 3e-5**2))
    drive = DriveCompliance(J1, KP, KD)

    def run(eps, profile, stiff=True):
        cfg, inp = _inputs(eps=eps, profile=profile)
        if stiff:
            inp = replace(inp, choices=cfg.model.with_contact_stiffness(1.0e4))
        if model == "one_dof":
            return predict_run(inp, n_steady_periods=6)
        return predict_run_compliant(inp, drive, n_steady_periods=6)

    quiet = run(0.2, p)
    assert quiet.mean_amplitude_rad < 0.1 * rms, quiet.mean_amplitude_rad
    theta = TWO_PI * np.arange(4096) / 4096
    assert np.max(-np.asarray(p(theta))) > rms  # what the sinusoid as the flank would have read
    assert run(0.43, p).mean_amplitude_rad > 2e-3  # real disconnections are still measured


def test_a_prediction_read_through_encoders_reads_what_quantised_data_read():
    """An exact trajectory in permanent contact under forcing (eps 0.3 at 1 Hz, 40,000 counts at
    1 kHz) read through encoders with random offsets and analysed as data (baseline fit, drive zero,
    x, 12-sample smoothing, per-period maxima) has a mean amplitude of several tenths of a count
    though it never leaves the flank; the same trajectory predicted and read through the run's
    encoder grid (predict.encoder_readings, the mean over grid phases) reads that mean within 25 %,
    where read exactly it reads 0."""
    from gear_rattle_analysis import dte
    from gear_rattle_analysis.predict import EncoderGrid, periods_through_encoders

    cfg = RigConfig()
    q = cfg.rig.encoder_resolution_rad
    rng = np.random.default_rng(5)
    fs, omega, eps, phi = 1000.0, 1.0, 0.3, 1.1
    t = np.arange(0, 16.0, 1 / fs)
    forced = t >= 6.0
    fluct = np.where(forced, eps * np.cos(TWO_PI * omega * t + phi), 0.0)
    th1 = TWO_PI * omega * t + 0.37 + fluct
    th2 = th1 - 0.0123 - 3e-4 * np.sin(th1 + 0.7)  # in contact throughout: x = 0
    measured, fits = [], []
    for _ in range(16):
        o1, o2 = rng.uniform(0, q, 2)
        m1, m2 = np.floor((th1 + o1) / q) * q, np.floor((th2 + o2) / q) * q
        fit = dte.fit_eccentricity(m1[~forced], (m1 - m2)[~forced], t[~forced], omega)
        zero = float(np.mean(m1[~forced] - TWO_PI * omega * t[~forced]))
        exc = dte.moving_average(-dte.dynamic_transmission_error(fit, m1, m2), dte.smoothing_samples(fs))
        periods = dte.per_period_amplitudes(t, exc, 6.0, omega, phi, cfg.rig.backlash_rad)
        measured.append(dte.steady_state_mean(periods)[0])
        fits.append((fit, zero))
    mean_measured = float(np.mean(measured))
    assert mean_measured > 0.3 * q, mean_measured
    fit, zero = fits[0]
    inp = RunModelInputs(cfg.rig, cfg.model, omega, eps, phi, fit.amplitude_rad, fit.time_phase_rad, drive_zero_rad=zero,
                         encoder_grid=EncoderGrid(q, fit.offset_rad, fit.amplitude_rad, fit.phase_rad))
    n_periods = 12
    tau = np.arange(n_periods * 1000) / 1000.0
    read = periods_through_encoders(inp, tau / omega, tau, np.zeros_like(tau), dte.smoothing_samples(fs), n_periods,
                                    dte.DEFAULT_BOUNDARY_PHASE_RAD)
    predicted = dte.steady_state_mean(read)[0]
    print(f"measured {mean_measured / q:.3f} counts (spread {np.std(measured) / q:.3f}), predicted {predicted / q:.3f}")
    assert abs(predicted - mean_measured) < 0.25 * mean_measured
    exact = periods_through_encoders(replace(inp, encoder_grid=None), tau / omega, tau, np.zeros_like(tau),
                                     dte.smoothing_samples(fs), n_periods, dte.DEFAULT_BOUNDARY_PHASE_RAD)
    assert dte.steady_state_mean(exact)[0] == 0.0


def test_the_mesh_transfer_is_what_the_baseline_correction_inverts():
    """``Y = F G`` with the drive's ``Theta1 = -T / D1`` fed to boundary_from_baseline gives back G; the
    ideal drive's F is the 1-DOF correction's inverse; a rigid contact gives F = 1."""
    inertia, c, k, cc, h, g = _mesh_and_boundary(8, 69)
    w = TWO_PI * 1.3 * h
    drive = DriveCompliance(J1, KP, KD)
    f = mesh_transfer(w, drive, inertia, c, k, cc)
    y = f * g
    torque = (k + 1j * w * cc) * (y - g)
    theta1 = -torque / (KP - J1 * w**2 + 1j * w * KD)
    back = boundary_from_baseline(_profile(h, y), _profile(h, theta1), 1.3, inertia, c, k, cc)
    np.testing.assert_allclose(back.cos - 1j * back.sin, g, rtol=1e-9, atol=1e-18)
    f_ideal = mesh_transfer(w, None, inertia, c, k, cc)
    one_dof = identify.contact_boundary_profile(_profile(h, f_ideal * g), 1.3, inertia, c, k, cc)
    np.testing.assert_allclose(one_dof.cos - 1j * one_dof.sin, g, rtol=1e-9, atol=1e-18)
    np.testing.assert_array_equal(mesh_transfer(w, drive, inertia, c, None, cc), np.ones(h.size))


def _forced_contact_run(rng, g_harmonics, g, eps, phase, drive, rig, model, duration_s=20.0, dip_rad=3e-3):
    """One synthetic forced run: contact with ``x = Re sum F Z e^{i h theta1}`` plus the forcing's deflection,
    a separation of ``dip_rad`` once per period (a smooth dip, then the contact mode's ringing), and
    both angles read through encoders at whole counts (random grid phases)."""
    fs, w_rot = rig.sample_rate_hz, TWO_PI * 1.0
    res = rig.encoder_resolution_rad
    inertia, c = rig.driven_inertia_kgm2, rig.damping_nms_per_rad
    k, cc = model.contact_stiffness_nm_per_rad, model.contact_damping_nms_per_rad
    t = np.arange(int(duration_s * fs)) / fs
    theta1 = w_rot * t + eps * np.cos(w_rot * t + phase) + rng.uniform(0, 100) * res
    speed = w_rot * (1.0 - eps * np.sin(w_rot * t + phase))
    x = 2e-4 * np.cos(w_rot * t + 0.4) + 1e-4
    for j, hh in enumerate(g_harmonics):
        x += np.real(mesh_transfer(hh * speed, drive, inertia, c, k, cc) * g[j] * np.exp(1j * hh * theta1))
    tp = (t + rng.uniform(0, 1)) % 1.0  # time within the period
    dip = (tp < 0.2) * np.sin(np.pi * tp / 0.2) ** 2
    after = tp - 0.2
    ring = (after > 0) * 3e-4 * np.exp(-after / 0.027) * np.sin(316.0 * np.maximum(after, 0))
    x = x - dip_rad * dip + ring
    theta2 = theta1 - x
    q1 = np.floor(theta1 / res) * res
    q2 = np.floor(theta2 / res) * res
    return ForcedRunSamples(t, q1, q1 - q2, 0.0, 1.0, eps)


def test_the_forced_contact_boundary_recovers_a_profile_through_quantised_encoders():
    """Synthetic contact phases (the fit's own model, with separations and re-mesh ringing to be
    excluded) read through whole-count encoders: the boundary within 15 % RMS of the truth, though
    it is a fifth of a count per harmonic (10.5 % measured: the dithered quantisation is not white, the
    encoders stall on a grid phase wherever the drive's counts per sample pass a whole number, 5x the
    white-noise formula's error); with the separations' samples kept (no masking) it is far off."""
    cfg, _ = _inputs()
    rig, model = cfg.rig, cfg.model
    rng = np.random.default_rng(12)
    h = np.arange(2, 41)
    g = (rng.standard_normal(h.size) + 1j * rng.standard_normal(h.size)) * 2e-5
    drive = DriveCompliance(J1, KP, KD)
    runs = [_forced_contact_run(rng, h, g, eps, ph, drive, rig, model)
            for eps, ph in [(0.3, 0.0), (0.35, 1.6), (0.4, 3.1), (0.45, 4.7), (0.3, 2.2), (0.4, 5.5)]]
    fit = boundary_from_forced_contact(runs, h, drive, rig.driven_inertia_kgm2, rig.damping_nms_per_rad,
                                       model.contact_stiffness_nm_per_rad, model.contact_damping_nms_per_rad,
                                       rig.encoder_resolution_rad)
    assert fit is not None
    z = fit.profile.cos - 1j * fit.profile.sin
    rel = float(np.sqrt(np.sum(np.abs(z - g) ** 2) / np.sum(np.abs(g) ** 2)))
    print(f"relative RMS error {rel:.4f}; contact share {fit.contact_share:.3f}; "
          f"residual {fit.residual_rms_rad / rig.encoder_resolution_rad:.3f} counts; cond {fit.condition:.1f}")
    assert rel < 0.15
    # the contact found excludes the dips (20 % of each period) and the ringing after them
    assert 0.55 < fit.contact_share < 0.8
    # the residual is the two dithered encoders' quantisation, sqrt(2 / 12) = 0.41 counts
    assert fit.residual_rms_rad / rig.encoder_resolution_rad < 0.5
    # the expected noise power (from the two halves' scatter) is not below the errors' and at most 5x
    # above them (each half covers less of the revolution than the pooled fit)
    ratio = float(np.mean(np.abs(z - g) ** 2) / np.mean(fit.noise_power_rad2))
    assert 0.2 < ratio < 1.5, ratio
    # kept whole (a threshold far outside the dips), the separations bias the fit
    import gear_rattle_analysis.compliant_drive as cd

    saved = cd.FORCED_CONTACT_MARGIN_COUNTS, cd.FORCED_CONTACT_PASSES
    try:
        cd.FORCED_CONTACT_MARGIN_COUNTS, cd.FORCED_CONTACT_PASSES = 1e6, 1
        naive = boundary_from_forced_contact(runs, h, drive, rig.driven_inertia_kgm2, rig.damping_nms_per_rad,
                                             model.contact_stiffness_nm_per_rad, model.contact_damping_nms_per_rad,
                                             rig.encoder_resolution_rad)
    finally:
        cd.FORCED_CONTACT_MARGIN_COUNTS, cd.FORCED_CONTACT_PASSES = saved
    zn = naive.profile.cos - 1j * naive.profile.sin
    rel_naive = float(np.sqrt(np.sum(np.abs(zn - g) ** 2) / np.sum(np.abs(g) ** 2)))
    print(f"without the contact mask: {rel_naive:.3f}")
    assert rel_naive > 3 * rel


@pytest.mark.slow
def test_on_the_simulated_rig_the_forced_contact_reads_the_mesh_harmonic_the_baseline_misreads():
    """Seed case C set-up (40,000 counts at 1 kHz and 1 Hz: exactly 40 counts per sample), 8 runs.

    The baselines read the mesh harmonic 18 through encoders that do not dither (the phase off by
    about 1.1 rad, ``benchmarks/bench_quantised_profile.py``); the forced runs' contact phases read it
    within 0.35 rad and the whole boundary closer to the simulator's profile (measured: RMS error 0.076
    against 0.199, harmonic 18 within 0.031 rad against 1.137).  The truth stays in the
    test: the analysis gets the quantised angles only."""
    from gear_rattle_analysis import discrepancy
    from gear_rattle_analysis.discrepancy import tooth_boundaries
    from gear_rattle_analysis.motion import SweepSchedule
    from gear_rattle_analysis.params import SimulatedEffects
    from gear_rattle_analysis.predict import ModelChoices
    from gear_rattle_analysis.rig_sim import simulate_run
    from gear_rattle_analysis.rig_sim import tooth_error_profile as true_profile

    base = RigConfig()
    cfg = replace(base, rig=replace(base.rig, alignment_rad=math.pi),
                  effects=SimulatedEffects(tooth_error_rms_rad=1.2e-4, tooth_error_seed=7))
    rig = cfg.rig
    runs = []
    for eps in (0.40, 0.42):
        for k_ph, ph in enumerate((0.0, 0.5 * math.pi, math.pi, 1.5 * math.pi)):
            sched = SweepSchedule([eps], [ph], 1.0, 10.0, 2.0, 20.0)[0]
            rec = simulate_run(cfg, sched, seed=3 + k_ph)
            runs.append(discrepancy.MeasuredRun(f"e{eps}_p{k_ph}", eps, ph, 1.0, 10.0, 2.0, 20.0, rec.time_s,
                                                rec.drive_angle_rad, rec.driven_angle_rad))
    analyses = [discrepancy.analyse_run(r, rig) for r in runs]
    bp = tooth_boundaries.baseline_profiles(analyses, rig)
    choices = ModelChoices()
    compliance = {a.run.id: bp.compliance.get(round(a.run.rotation_hz, 6)) for a in analyses}
    assert all(c is not None for c in compliance.values())
    a0 = analyses[0]
    baseline = tooth_boundaries.contact_boundary(bp.relative[a0.run.id], bp.drive[a0.run.id], 1.0, rig, choices, True)
    fc = tooth_boundaries.forced_contact_boundary(analyses, rig, choices, baseline.harmonics, compliance[a0.run.id])
    assert fc is not None
    forced = identify.rotated_profile(fc.profile, a0.fit.phase_rad)  # in run 0's drive angle, the simulator's
    tc, ts = true_profile(rig.teeth, 1.2e-4, 7, "pos")
    h = baseline.harmonics
    zt = np.array([complex(tc[k], -ts[k]) if k < tc.size else 0j for k in h])

    def errors(p):
        z = p.cos - 1j * p.sin
        i18 = int(np.nonzero(h == 18)[0][0])
        return (float(np.sqrt(np.sum(np.abs(z - zt) ** 2) / np.sum(np.abs(zt) ** 2))),
                abs(float(np.angle(z[i18] / zt[i18]))))

    rel_b, ph_b = errors(baseline)
    rel_f, ph_f = errors(forced)
    print(f"baseline: RMS error {rel_b:.3f}, harmonic 18 phase {ph_b:.3f} rad; forced contact: {rel_f:.3f}, "
          f"{ph_f:.3f} rad ({fc.n_samples} samples, {fc.contact_share:.0%} in contact)")
    assert ph_b > 0.8  # the baselines' misreading this test is about
    assert ph_f < 0.35
    assert rel_f < 0.6 * rel_b
