"""Tests of the commanded drive motion (Eq. 1) and the schedules."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gear_rattle_analysis import motion
from gear_rattle_analysis.motion import (
    BASELINE,
    DONE,
    FORCING,
    IDLE,
    RAMP,
    SPINUP,
    MotionError,
    RunSchedule,
    SweepSchedule,
    validate_limits,
)


def _sched(**kw):
    base = dict(eps_rad=0.43, phase_rad=1.9503, rotation_hz=1.0, baseline_s=3.0, ramp_s=2.0, forcing_s=4.0, run_id="r")
    base.update(kw)
    return RunSchedule(**base)


def test_segment_codes_match_message_constants():
    assert (IDLE, BASELINE, RAMP, FORCING, SPINUP, DONE) == (0, 1, 2, 3, 4, 5)


def test_equation_1_exact_in_forcing_and_zero_forcing_in_baseline():
    s = _sched()
    t = np.linspace(5.0, 9.0, 401)
    ang, vel, acc, eps, seg = s.setpoint(t)
    w = 2 * math.pi
    np.testing.assert_allclose(ang, w * t + 0.43 * np.cos(w * t + 1.9503), rtol=0, atol=1e-12)
    np.testing.assert_allclose(vel, w - 0.43 * w * np.sin(w * t + 1.9503), atol=1e-12)
    np.testing.assert_allclose(acc, -0.43 * w * w * np.cos(w * t + 1.9503), atol=1e-11)
    assert np.all(seg[:-1] == FORCING) and seg[-1] == DONE
    tb = np.linspace(0.0, 2.999, 100)
    sp = s.setpoint(tb)
    np.testing.assert_allclose(sp.angle_rad, w * tb, atol=1e-12)
    assert np.all(sp.eps_now_rad == 0.0) and np.all(sp.segment == BASELINE)


def test_ramp_profile_linear():
    s = _sched()
    sp = s.setpoint(np.array([3.0, 3.5, 4.0, 4.999, 5.0]))
    np.testing.assert_allclose(sp.eps_now_rad, [0.0, 0.1075, 0.215, 0.43 * 1.999 / 2, 0.43], atol=1e-12)
    assert list(sp.segment) == [RAMP, RAMP, RAMP, RAMP, FORCING]


@pytest.mark.parametrize("spinup", [0.0, 1.5])
def test_derivatives_are_exact(spinup):
    """Central differences of angle and velocity match velocity and acceleration (incl. eps' terms)."""
    s = _sched(spinup_s=spinup)
    h = 1e-6
    # avoid the segment boundaries where derivatives jump
    bounds = [0.0, s.baseline_start_s, s.ramp_start_s, s.forcing_start_s, s.end_s]
    t = np.linspace(0.01, s.end_s - 0.01, 2001)
    t = t[np.min(np.abs(t[:, None] - np.array(bounds)[None, :]), axis=1) > 1e-4]
    sp = s.setpoint(t)
    num_v = (s.setpoint(t + h).angle_rad - s.setpoint(t - h).angle_rad) / (2 * h)
    num_a = (s.setpoint(t + h).velocity_rad_per_s - s.setpoint(t - h).velocity_rad_per_s) / (2 * h)
    np.testing.assert_allclose(sp.velocity_rad_per_s, num_v, atol=2e-6)
    np.testing.assert_allclose(sp.acceleration_rad_per_s2, num_a, atol=2e-5)


def test_spinup_starts_from_rest_and_is_smooth():
    s = _sched(spinup_s=2.0)
    sp0 = s.setpoint(0.0)
    assert float(sp0.angle_rad) == 0.0 and float(sp0.velocity_rad_per_s) == 0.0
    assert float(sp0.acceleration_rad_per_s2) == pytest.approx(0.0, abs=1e-12)
    assert int(sp0.segment) == SPINUP
    t = np.linspace(0, 2.0, 2001)
    sp = s.setpoint(t)
    assert np.max(sp.acceleration_rad_per_s2) == pytest.approx(math.pi * 2 * math.pi / 4.0, rel=1e-5)
    assert np.all(np.diff(sp.velocity_rad_per_s) >= 0)
    end = s.setpoint(np.array([2.0 - 1e-9, 2.0]))
    np.testing.assert_allclose(end.velocity_rad_per_s, 2 * math.pi, atol=1e-6)
    np.testing.assert_allclose(end.angle_rad, s.spinup_angle_rad, atol=1e-6)
    assert int(end.segment[1]) == BASELINE
    # the forcing stays tied to the gross angle
    tf = s.forcing_start_s + 0.3
    g = s.gross_angle_rad(tf)
    assert float(s.setpoint(tf).angle_rad) == pytest.approx(g + 0.43 * math.cos(g + 1.9503), abs=1e-12)


def test_idle_before_zero_and_done_continuous():
    s = _sched()
    assert int(s.setpoint(-1.0).segment) == IDLE
    a = s.setpoint(np.array([s.end_s - 1e-9, s.end_s + 1e-9])).angle_rad
    assert abs(a[1] - a[0]) < 1e-6


@pytest.mark.parametrize(
    "field,value",
    [
        ("eps_rad", -0.1),
        ("eps_rad", float("nan")),
        ("rotation_hz", 0.0),
        ("rotation_hz", float("inf")),
        ("baseline_s", -1.0),
        ("ramp_s", "2"),
        ("forcing_s", 2e6),
        ("spinup_s", float("nan")),
        ("run_id", ""),
    ],
)
def test_invalid_fields_raise_motion_error(field, value):
    with pytest.raises(MotionError) as exc:
        _sched(**{field: value})
    assert field in str(exc.value) and repr(value)[:3] in str(exc.value)


def test_sweep_ids_and_order():
    sw = SweepSchedule([0.43, 0.44], [0.0, 1.9503], baseline_s=20, ramp_s=2, forcing_s=40)
    assert len(sw) == 4
    assert [r.run_id for r in sw] == ["e0.430_p0.000", "e0.430_p1.950", "e0.440_p0.000", "e0.440_p1.950"]
    assert sw[1].eps_rad == 0.43 and sw[1].phase_rad == 1.9503 and sw[1].forcing_s == 40.0
    with pytest.raises(MotionError):
        SweepSchedule([], [0.0])
    with pytest.raises(MotionError):
        SweepSchedule([0.4, 0.4], [0.0])


def test_validate_limits():
    s = _sched()
    assert validate_limits(s, 0.8, 5.0, 200.0) is None
    msg = validate_limits(s, 0.4, 5.0, 200.0)
    assert "eps_rad" in msg and "0.43" in msg
    assert "rotation_hz" in validate_limits(_sched(rotation_hz=6.0), 0.8, 5.0, 1e6)
    assert "acceleration" in validate_limits(_sched(rotation_hz=4.0), 0.8, 5.0, 200.0)
    assert "ramp_s" in validate_limits(_sched(ramp_s=0.0), 0.8, 5.0, 200.0)
    sw = SweepSchedule([0.3, 0.9], [0.0])
    assert "e0.900" in validate_limits(sw, 0.8, 5.0, 200.0)
    # the bound really bounds the sampled acceleration
    t = np.linspace(0, s.end_s, 20001)
    assert np.max(np.abs(s.setpoint(t).acceleration_rad_per_s2)) <= motion.peak_acceleration_rad_per_s2(s) + 1e-9
