"""Tests of the PD servo law and its safety logic."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gear_rattle_analysis.params import DriveParameters
from gear_rattle_analysis.servo import PDServo, ServoError, ServoState, filter_alpha

DRIVE = DriveParameters()


def _servo(**kw):
    return PDServo(DRIVE, 4.0e-3, 0.007, **kw)


def test_law_terms():
    s = _servo()
    out = s.update(0.0, 1.0, 1.01, 2.0, 3.0)  # first sample: v_filt = commanded velocity
    expected = 142.0 * 0.01 + 0.0 + 4e-3 * 3.0 + 0.007 * 2.0
    assert out.torque_nm == pytest.approx(expected, rel=1e-14)
    assert out.tracking_error_rad == pytest.approx(0.01)
    assert out.state == ServoState.RUNNING and not out.saturated
    out = s.update(0.001, 1.002, 1.002, 2.0, 0.0)
    v_f = 2.0 + filter_alpha(200.0, 0.001) * (2.0 - 2.0)
    assert s.velocity_estimate_rad_per_s == pytest.approx(v_f)
    out = s.update(0.002, 1.005, 1.005, 2.0, 0.0)
    a = filter_alpha(200.0, 0.001)
    v_f2 = v_f + a * (3.0 - v_f)
    assert s.velocity_estimate_rad_per_s == pytest.approx(v_f2, rel=1e-12)
    assert out.torque_nm == pytest.approx(1.06 * (2.0 - v_f2) + 0.014, rel=1e-12)


def test_saturation_reported():
    s = _servo()
    out = s.update(0.0, 0.0, 1.0, 0.0, 0.0)
    assert out.saturated and out.torque_nm == 5.5 and out.unsaturated_torque_nm == pytest.approx(142.0)
    out = s.update(0.001, 0.0, -1.0, 0.0, 0.0)
    assert out.saturated and out.torque_nm == -5.5


@pytest.mark.parametrize("index", range(5))
def test_non_finite_input_latches_fault(index):
    s = _servo()
    s.update(0.0, 0.0, 0.0, 0.0, 0.0)
    args = [0.001, 0.0, 0.0, 0.0, 0.0]
    args[index] = float("nan")
    out = s.update(*args)
    assert out.state == ServoState.FAULT and out.torque_nm == 0.0 and "non-finite" in out.fault_reason
    # latched: a good sample does not clear it
    out = s.update(0.002, 0.0, 0.5, 0.0, 0.0)
    assert out.state == ServoState.FAULT and out.torque_nm == 0.0
    s.reset()
    out = s.update(0.003, 0.0, 0.01, 0.0, 0.0)
    assert out.state == ServoState.RUNNING and out.torque_nm != 0.0


def test_watchdog():
    s = _servo(watchdog_timeout_s=0.005)
    assert s.check_watchdog(100.0).state == ServoState.READY  # not armed before the first sample
    s.update(1.0, 0.0, 0.01, 0.0, 0.0)
    assert s.check_watchdog(1.004).state == ServoState.RUNNING
    out = s.check_watchdog(1.0061)
    assert out.state == ServoState.FAULT and out.torque_nm == 0.0 and "watchdog" in out.fault_reason
    assert s.update(1.007, 0.0, 0.01, 0.0, 0.0).torque_nm == 0.0
    s.reset()
    assert s.update(1.008, 0.0, 0.01, 0.0, 0.0).state == ServoState.RUNNING


def test_external_latch():
    s = _servo()
    s.update(0.0, 0.0, 0.01, 0.0, 0.0)
    out = s.latch_fault("operator stop")
    assert out.state == ServoState.FAULT and out.fault_reason == "operator stop"
    assert s.latch_fault("second").fault_reason == "operator stop"  # first reason kept
    assert s.update(0.001, 0.0, 0.5, 0.0, 0.0).torque_nm == 0.0


def test_time_not_increasing_and_gap_fault():
    s = _servo()
    s.update(1.0, 0.0, 0.0, 0.0, 0.0)
    assert "not increasing" in s.update(1.0, 0.0, 0.0, 0.0, 0.0).fault_reason
    s.reset()
    s.update(1.0, 0.0, 0.0, 0.0, 0.0)
    assert "gap" in s.update(1.01, 0.0, 0.0, 0.0, 0.0).fault_reason


def test_bad_construction():
    with pytest.raises(ServoError, match="feedforward_inertia_kgm2"):
        PDServo(DRIVE, float("nan"), 0.0)
    with pytest.raises(ServoError, match="watchdog_timeout_s"):
        PDServo(DRIVE, 0.0, 0.0, watchdog_timeout_s=0.0)


_any_float = st.floats(allow_nan=True, allow_infinity=True, width=64)


@settings(max_examples=300, deadline=None)
@given(
    st.lists(st.tuples(st.floats(1e-5, 0.004), _any_float, _any_float, _any_float, _any_float), min_size=1, max_size=12)
)
def test_torque_never_nan_and_within_limit(samples):
    s = _servo()
    t = 0.0
    for dt, ang, sa, sv, sacc in samples:
        t += dt
        for out in (s.update(t, ang, sa, sv, sacc), s.check_watchdog(t)):
            assert math.isfinite(out.torque_nm)
            assert abs(out.torque_nm) <= DRIVE.torque_limit_nm
            if out.state == ServoState.FAULT:
                assert out.torque_nm == 0.0 and out.fault_reason


def test_python_law_equals_compiled_twin():
    """PDServo (pure Python) and rig_sim's numba-compiled pd_step agree to 1e-12 on a sequence."""
    from gear_rattle_analysis.rig_sim import servo_sequence_compiled

    rng = np.random.default_rng(3)
    n = 500
    dt = 1e-3
    t = np.arange(n) * dt
    res = 2 * math.pi / 40000
    angle = np.floor((2 * math.pi * t + 0.01 * rng.standard_normal(n)) / res) * res
    sp_a = 2 * math.pi * t + 0.43 * np.cos(2 * math.pi * t + 1.0)
    sp_v = 2 * math.pi - 0.43 * 2 * math.pi * np.sin(2 * math.pi * t + 1.0)
    sp_acc = -0.43 * (2 * math.pi) ** 2 * np.cos(2 * math.pi * t + 1.0)
    s = _servo()
    py = np.array([s.update(t[i], angle[i], sp_a[i], sp_v[i], sp_acc[i]).torque_nm for i in range(n)])
    nb = servo_sequence_compiled(DRIVE, 4.0e-3, 0.007, dt, angle, sp_a, sp_v, sp_acc)
    assert np.max(np.abs(py - nb)) <= 1e-12
