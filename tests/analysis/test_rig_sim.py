"""Tests of the simulated rig's physics (the truth model) and its hidden effects."""

from __future__ import annotations

import dataclasses
import math
import time

import numpy as np
import pytest

from gear_rattle_analysis import rig_sim
from gear_rattle_analysis.geometry import eccentricity_ste
from gear_rattle_analysis.motion import RunSchedule
from gear_rattle_analysis.params import GearRig, NoiseParameters, RigConfig, SimulatedEffects
from gear_rattle_analysis.servo import PDServo, nominal_feedforward

CFG = RigConfig()
RES = CFG.rig.encoder_resolution_rad
BETA = CFG.rig.half_backlash_rad
W = 2 * math.pi


def _cfg(effects=None, noise=None, rig=None):
    return dataclasses.replace(
        CFG,
        effects=effects or CFG.effects,
        noise=noise or CFG.noise,
        rig=rig or CFG.rig,
    )


def _fit_1rev(theta, y):
    """Least-squares y = c0 + a sin(theta) + b cos(theta); returns c0, amplitude, phase (y = amp sin(theta + phase))."""
    x = np.c_[np.ones_like(theta), np.sin(theta), np.cos(theta)]
    c0, a, b = np.linalg.lstsq(x, y, rcond=None)[0]
    return c0, math.hypot(a, b), math.atan2(b, a)


def _disconnections(rec, sched):
    """Per-revolution disconnection amplitude (Section 6 of the seed) from the quantised angles."""
    q = rec.drive_angle_rad - rec.driven_angle_rad
    th, t = rec.drive_angle_rad, rec.time_s
    b = (t > 1.0) & (t < sched.ramp_start_s)
    c0, amp, ph = _fit_1rev(th[b], q[b])
    f = t > sched.forcing_start_s + 3.0
    x = q[f] - c0 - amp * np.sin(th[f] + ph)
    per = np.floor(t[f] * sched.rotation_hz).astype(int)
    full = [k for k in np.unique(per) if np.count_nonzero(per == k) > 0.9 * 1000 / sched.rotation_hz]
    return np.array([-x[per == k].min() for k in full])


def _true_gap(cfg, rec):
    plant = rig_sim._Plant(cfg, 10)
    th1 = rec.true_drive_angle_rad
    s = np.array([plant.ste_pos(float(x))[0] for x in th1[::5]])
    return (th1 - rec.true_driven_angle_rad)[::5] - s - BETA


# ----------------------------------------------------------------------------------------
def test_performance_60s_run_after_jit():
    sched = RunSchedule(0.43, 1.9503, 1.0, 20.0, 2.0, 38.0, "perf")
    rig_sim.simulate_run(CFG, RunSchedule(0.43, 1.9503, 1.0, 0.1, 0.1, 0.1, "jit"))
    t0 = time.process_time()
    rec = rig_sim.simulate_run(CFG, sched)
    cpu = time.process_time() - t0
    assert rec.time_s.shape == (60001,) and rec.substeps == 10
    assert cpu < 0.5, f"60 s run took {cpu:.3f} s CPU"


def test_static_deflection_without_eccentricity():
    """E1 = E2 = 0, no forcing, no noise: theta1 - theta2 = beta + c omega / k in contact."""
    rig = dataclasses.replace(CFG.rig, eccentricity_drive_m=0.0, eccentricity_driven_m=0.0)
    cfg = _cfg(rig=rig, noise=NoiseParameters(torque_noise_nm=0.0))
    sched = RunSchedule(0.0, 0.0, 1.0, 5.0, 0.0, 0.0, "base")
    rec = rig_sim.simulate_run(cfg, sched)
    q = rec.true_drive_angle_rad - rec.true_driven_angle_rad
    expected = BETA + CFG.rig.damping_nms_per_rad * W / CFG.model.contact_stiffness_nm_per_rad
    assert np.max(np.abs(q[500:] - expected)) < 2e-7
    qm = rec.drive_angle_rad - rec.driven_angle_rad
    assert abs(np.mean(qm[500:]) - expected) < RES


def test_baseline_shows_eccentricity_sinusoid_from_geometry():
    sched = RunSchedule(0.0, 0.0, 1.0, 10.0, 0.0, 0.0, "base")
    rec = rig_sim.simulate_run(CFG, sched)
    q = rec.drive_angle_rad - rec.driven_angle_rad
    c0, amp, ph = _fit_1rev(rec.drive_angle_rad[1000:], q[1000:])
    a_geo, d_geo = eccentricity_ste(CFG.rig)
    assert abs(amp - a_geo) < RES / 4
    assert abs(amp * math.sin(ph) - a_geo * math.sin(d_geo)) < RES / 4
    assert abs(amp * math.cos(ph) - a_geo * math.cos(d_geo)) < RES / 4
    assert abs(c0 - (BETA + 0.007 * W / CFG.model.contact_stiffness_nm_per_rad)) < RES


@pytest.mark.parametrize("eps,disconnects", [(0.43, True), (0.30, False)])
def test_disconnection_above_and_not_below_eps_crit(eps, disconnects):
    """eps_crit = delta / sqrt(4 pi^2 + delta^2) = 0.395 for delta = 2.7 (Eqs. 42, 48)."""
    sched = RunSchedule(eps, 1.9503, 1.0, 6.0, 2.0, 10.0, "r")
    rec = rig_sim.simulate_run(CFG, sched)
    disc = _disconnections(rec, sched)
    gap = _true_gap(CFG, rec)
    forced = rec.time_s[::5] > sched.forcing_start_s + 3.0
    if disconnects:
        assert np.min(disc) > 5e-3 and np.min(gap[forced]) < -5e-3
    else:
        # servo chatter (Kd on the differentiated quantised angle) may lift the flank by far less than a count
        assert np.max(disc) < 2.5 * RES and np.min(gap[rec.time_s[::5] > 0.1]) > -RES / 4


def test_pd_tracking_error_bound_on_seed_rig():
    """Tracking error |theta_cmd - theta1| of the seed rig's servo (the figures in docs/simulated_rig.md)."""
    for eps, bound in ((0.30, 4e-4), (0.43, 2e-3)):
        sched = RunSchedule(eps, 0.3654, 1.0, 3.0, 2.0, 8.0, "r")
        rec = rig_sim.simulate_run(CFG, sched)
        err = np.abs(rec.commanded_angle_rad - rec.true_drive_angle_rad)[100:]
        assert np.max(err) < bound, (eps, np.max(err))
        assert rec.saturated_samples == 0


def test_substep_halving_converges():
    """Replay one torque sequence open loop with 5, 10, 20 and 80 substeps: errors shrink on halving."""
    cfg = _cfg(noise=NoiseParameters(torque_noise_nm=0.0))
    sched = RunSchedule(0.43, 1.9503, 1.0, 1.0, 1.0, 4.0, "conv")
    torque = rig_sim.simulate_run(cfg, sched, substeps=40).torque_nm

    def replay(n_sub):
        sim = rig_sim.RigSimulator(cfg, substeps=n_sub)
        sim.reset(0.0, W, True)
        out = np.empty((len(torque) - 1, 2))
        for i in range(len(torque) - 1):
            sim.step(float(torque[i]))
            out[i] = sim.state[0], sim.state[2]
        return out

    ref = replay(80)
    errs = [np.max(np.abs(replay(n) - ref)) for n in (5, 10, 20)]
    assert errs[0] > errs[1] > errs[2]
    print("substep convergence errors (5, 10, 20 vs 80) [rad]:", errs)
    assert errs[1] < RES / 10  # 10 substeps: well below one encoder count (1.6e-4 rad)
    assert errs[0] / errs[1] > 1.8 and errs[1] / errs[2] > 1.8


def test_step_path_equals_batch_path():
    """RigSimulator.step + servo.PDServo (the node path) reproduces simulate_run to 1e-12."""
    sched = RunSchedule(0.43, 1.9503, 1.0, 1.0, 0.5, 1.5, "eq")
    rec = rig_sim.simulate_run(CFG, sched, seed=7)
    sim = rig_sim.RigSimulator(CFG, seed=7)
    sp = sched.setpoint(rec.time_s)
    reading = sim.reset(float(sp.angle_rad[0]), float(sp.velocity_rad_per_s[0]), True)
    servo = PDServo(CFG.drive, *nominal_feedforward(CFG))
    for i in range(len(rec.time_s)):
        assert reading.counts_drive == rec.counts_drive[i] and reading.counts_driven == rec.counts_driven[i]
        assert reading.hardware_stamp_ns == round(rec.time_s[i] * 1e9)
        out = servo.update(
            reading.time_s,
            reading.counts_drive * RES,
            float(sp.angle_rad[i]),
            float(sp.velocity_rad_per_s[i]),
            float(sp.acceleration_rad_per_s2[i]),
        )
        # 1e-10: the node path differentiates over stamped times (i * dt rounding), the batch path uses dt
        assert abs(out.torque_nm - rec.torque_nm[i]) <= 1e-10
        reading = sim.step(out.torque_nm)


# ----------------------------------------------------------------------------------------
# Tooth error profile
def test_tooth_profile_rms_and_spectrum():
    z = 18
    c, s = rig_sim.tooth_error_profile(z, 1e-4, seed=3, flank="pos")
    k = np.arange(len(c))
    assert len(c) == 3 * z + 4
    power = 0.5 * (c**2 + s**2)
    assert math.sqrt(power.sum()) == pytest.approx(1e-4, rel=1e-12)
    assert c[0] == 0 and s[0] == 0 and c[1] == 0 and s[1] == 0
    theta = np.linspace(0, 2 * math.pi, 4096, endpoint=False)
    val, _ = rig_sim.evaluate_profile(c, s, theta)
    assert abs(val.mean()) < 1e-15 and math.sqrt(np.mean(val**2)) == pytest.approx(1e-4, rel=1e-9)
    pitch = power[(k >= 2) & (k < z)].sum()
    mesh = sum(power[h * z] for h in (1, 2, 3))
    sidebands = sum(power[h * z + m] + power[h * z - m] for h in (1, 2, 3) for m in (1, 2, 3) if h * z + m < len(c))
    assert 0.2 < pitch / power.sum() < 0.8
    assert mesh > 0.1 * power.sum() and sidebands > 0.01 * power.sum()
    in_band = (k >= 2) & (k < z) | np.isin(k, [h * z + m for h in (1, 2, 3) for m in (-3, -2, -1, 0, 1, 2, 3)])
    assert np.all(power[~in_band] == 0.0)
    # deterministic per seed, independent per flank
    c2, s2 = rig_sim.tooth_error_profile(z, 1e-4, seed=3, flank="pos")
    assert np.array_equal(c, c2) and np.array_equal(s, s2)
    cn, sn = rig_sim.tooth_error_profile(z, 1e-4, seed=3, flank="neg")
    vn, _ = rig_sim.evaluate_profile(cn, sn, theta)
    assert abs(np.corrcoef(val, vn)[0, 1]) < 0.5
    with pytest.raises(rig_sim.RigSimError):
        rig_sim.tooth_error_profile(z, 1e-4, seed=3, flank="up")


def test_tooth_table_interpolation_accuracy():
    c, s = rig_sim.tooth_error_profile(18, 1e-3, seed=5, flank="neg")
    tab = rig_sim._profile_table(c, s)
    theta = np.random.default_rng(0).uniform(-50, 50, 500)
    val, der = rig_sim.evaluate_profile(c, s, theta)
    got = np.array([rig_sim._eval_table(float(x), tab) for x in theta])
    assert np.max(np.abs(got[:, 0] - val)) < 1e-9
    assert np.max(np.abs(got[:, 1] - der)) < 1e-6


def test_tooth_errors_show_in_baseline_relative_angle():
    """Baseline relative angle = eccentricity sinusoid + the contact's response to the profile.

    Below ~10/rev the mesh follows the profile quasi-statically: the harmonics 2..10 of the
    residual match the positive-flank profile times the single-mode response
    ``(k + i c_c w)/(k - I w^2 + i (c + c_c) w)`` (drive held by its servo) within 10 %.
    """
    rms = 1e-4
    cfg = _cfg(effects=SimulatedEffects(tooth_error_rms_rad=rms, tooth_error_seed=4))
    sched = RunSchedule(0.0, 0.0, 1.0, 9.0, 0.0, 0.0, "base")
    rec = rig_sim.simulate_run(cfg, sched)
    th = rec.true_drive_angle_rad[1000:]
    q = th - rec.true_driven_angle_rad[1000:]
    c0, amp, ph = _fit_1rev(th, q)
    assert abs(amp - eccentricity_ste(CFG.rig)[0]) < 2e-5
    resid = q - c0 - amp * np.sin(th + ph)
    assert 0.5 * rms < np.std(resid) < 3 * rms
    c, s = rig_sim.tooth_error_profile(18, rms, 4, "pos")
    k = np.arange(2, 11)
    x = np.c_[np.cos(np.outer(th, k)), np.sin(np.outer(th, k))]
    coef = np.linalg.lstsq(x, resid, rcond=None)[0]
    meas = coef[: len(k)] - 1j * coef[len(k) :]
    w = k * W
    kk, cc = CFG.model.contact_stiffness_nm_per_rad, CFG.model.contact_damping_nms_per_rad
    ii, cv = CFG.rig.driven_inertia_kgm2, 0.007
    pred = (c[k] - 1j * s[k]) * (kk + 1j * cc * w) / (kk - ii * w**2 + 1j * (cv + cc) * w)
    assert np.sqrt(np.sum(np.abs(meas - pred) ** 2)) < 0.1 * np.sqrt(np.sum(np.abs(pred) ** 2))


# ----------------------------------------------------------------------------------------
# Hidden effects
def _rundown(cfg, omega2_0, t_end_s=2.0):
    """Drive held at rest, driven gear coasting inside the backlash from omega2_0 [rad/s]."""
    sim = rig_sim.RigSimulator(cfg)
    sim.set_state(0.0, 0.0, 0.0, omega2_0)
    n = int(t_end_s / sim.control_period_s)
    out = np.empty((n, 2))
    for i in range(n):
        sim.step(0.0)
        out[i] = sim.state[2], sim.state[3]
    return np.arange(1, n + 1) * sim.control_period_s, out


_NO_ECC = dataclasses.replace(CFG.rig, eccentricity_drive_m=0.0, eccentricity_driven_m=0.0)


def test_actual_damping_scales_the_decay():
    for c_true in (None, 0.014):
        cfg = _cfg(
            rig=_NO_ECC,
            noise=NoiseParameters(torque_noise_nm=0.0),
            effects=SimulatedEffects(actual_damping_nms_per_rad=c_true),
        )
        t, out = _rundown(cfg, 0.02, 1.0)
        rate = -np.polyfit(t, np.log(out[:, 1]), 1)[0]
        c = 0.007 if c_true is None else c_true
        assert rate == pytest.approx(c / CFG.rig.driven_inertia_kgm2, rel=1e-4)
        assert out[-1, 0] == pytest.approx(0.02 * CFG.rig.driven_inertia_kgm2 / c * (1 - math.exp(-rate)), rel=1e-4)


def test_coulomb_friction_decelerates_free_flight_more_at_low_speed():
    base = _cfg(rig=_NO_ECC, noise=NoiseParameters(torque_noise_nm=0.0))
    fric = _cfg(
        rig=_NO_ECC, noise=NoiseParameters(torque_noise_nm=0.0), effects=SimulatedEffects(coulomb_friction_nm=2e-3)
    )
    p0 = rig_sim._Plant(base, 10).p
    p1 = rig_sim._Plant(fric, 10).p
    z = np.zeros((2, 2))
    ratios = []
    for w2 in (0.02, 1.0, 6.0):
        dw_0 = rig_sim._rhs(0.0, 0.0, 0.0, w2, 0.0, p0, z, z, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0)[3]
        dw_1 = rig_sim._rhs(0.0, 0.0, 0.0, w2, 0.0, p1, z, z, 0.0, 1.0, 0.0, 0.0, 1.0, 0.0)[3]
        assert dw_1 < dw_0 < 0.0
        assert dw_1 - dw_0 == pytest.approx(-2e-3 * math.tanh(w2 / 0.01) / CFG.rig.driven_inertia_kgm2, rel=1e-12)
        ratios.append(dw_1 / dw_0)
    assert ratios[0] > ratios[1] > ratios[2] > 1.0
    # the run-down stops in finite distance, shorter than viscous-only
    _, out0 = _rundown(base, 0.02, 1.5)
    _, out1 = _rundown(fric, 0.02, 1.5)
    assert out1[-1, 0] < 0.5 * out0[-1, 0]
    assert abs(out1[-1, 1]) < 1e-3


def test_servo_bandwidth_effect_matches_closed_loop_transfer_function():
    """Drive's 1/rev component vs G(j 2 pi Omega) theta_cmd: amplitude within 1 %, phase within 0.01 rad."""
    cfg = _cfg(effects=SimulatedEffects(servo_bandwidth_hz=3.0))
    tp = rig_sim.truth_parameters(cfg)
    assert tp.nominal_loop_bandwidth_hz == pytest.approx(math.sqrt(142.0 / 4e-3) / W)
    assert tp.drive_inertia_kgm2 == pytest.approx(4e-3 * (tp.nominal_loop_bandwidth_hz / 3.0) ** 2)
    eps, phi = 0.2, 1.0
    sched = RunSchedule(eps, phi, 1.0, 2.0, 2.0, 10.0, "bw")
    rec = rig_sim.simulate_run(cfg, sched)
    sel = rec.time_s > sched.forcing_start_s + 4.0
    t = rec.time_s[sel]
    y = rec.drive_angle_rad[sel] - W * t
    x = np.c_[np.ones_like(t), np.cos(W * t), np.sin(W * t)]
    _, a, b = np.linalg.lstsq(x, y, rcond=None)[0]
    measured = complex(a, -b)  # y = Re{measured e^{i w t}}
    g = rig_sim.closed_loop_response(cfg, 1.0)
    expected = g * eps * np.exp(1j * phi)
    assert abs(abs(measured) / abs(expected) - 1.0) < 0.01
    assert abs(np.angle(measured / expected)) < 0.01
    assert abs(g) > 1.1  # the effect is visible: the drive overshoots its command by > 10 %
    nominal = rig_sim.closed_loop_response(CFG, 1.0)
    assert abs(abs(nominal) - 1.0) < 1e-3


def test_alignment_none_is_rejected():
    cfg = _cfg(rig=dataclasses.replace(CFG.rig, alignment_rad=None))
    with pytest.raises(rig_sim.RigSimError, match="alignment"):
        rig_sim.RigSimulator(cfg)


def test_reset_and_step_validation():
    sim = rig_sim.RigSimulator(CFG)
    with pytest.raises(rig_sim.RigSimError):
        sim.step(float("nan"))
    r = sim.reset(1.0, W, in_contact=False)
    assert r.time_s == 0.0 and r.counts_drive == math.floor(1.0 / RES)
    r = sim.step(0.0)
    assert r.time_s == pytest.approx(1e-3) and r.hardware_stamp_ns == 1_000_000
    assert isinstance(GearRig().teeth, int)


def test_seed_rig_file_matches_schema_defaults():
    """rigs/seed_rig.yaml loads and is the seed rig (the schema defaults), every section."""
    from pathlib import Path

    from gear_rattle_analysis.params import load_rig

    path = Path(__file__).resolve().parents[2] / "rigs" / "seed_rig.yaml"
    cfg = load_rig(path)
    for section in ("rig", "model", "drive", "effects", "noise"):
        assert getattr(cfg, section) == getattr(CFG, section), section
    assert rig_sim.truth_parameters(cfg).nominal_loop_bandwidth_hz == pytest.approx(29.98, abs=0.01)
