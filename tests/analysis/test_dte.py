"""Eccentricity fit, DTE and per-period amplitudes: batch and online agree; known signals recovered."""

from __future__ import annotations

import math

import numpy as np
import pytest

from gear_rattle_analysis import dte

TWO_PI = 2 * math.pi


def _synthetic(seed=0, n_base=5000, n_force=20000, amp=2e-3, phase=0.8, res=TWO_PI / 40000):
    rng = np.random.default_rng(seed)
    t = np.arange(n_base + n_force) / 1000.0
    th1 = TWO_PI * t + 0.3 + rng.normal(0, 1e-5, t.size)
    # a disconnection of 4 mrad once per period in the forcing part, centred at forcing phase 0.5
    phi = 1.1
    bump = np.where(t >= 5.0, 4e-3 * np.exp(-(((TWO_PI * t + phi - 0.5 + math.pi) % TWO_PI - math.pi) ** 2) / 0.1), 0)
    q = 0.015 + amp * np.sin(th1 + phase) - bump
    th2 = th1 - q
    quant = lambda a: np.floor(a / res) * res  # noqa: E731
    return t, quant(th1 + 10.0), quant(th2 - 3.0), phi


def test_fit_recovers_sinusoid_within_quantisation():
    t, th1, th2, _ = _synthetic()
    base = t < 5.0
    fit = dte.fit_eccentricity(th1[base], (th1 - th2)[base], t[base], 1.0)
    assert fit.amplitude_rad == pytest.approx(2e-3, abs=5e-6)
    # the phase w.r.t. the (shifted) encoder zero, and in time
    assert float(dte.wrap_angle(fit.phase_rad - (0.8 - 10.0))) == pytest.approx(0.0, abs=5e-3)
    assert float(dte.wrap_angle(fit.time_phase_rad - (0.8 + 0.3))) == pytest.approx(0.0, abs=5e-3)
    res = TWO_PI / 40000
    assert fit.residual_rms_rad < res  # two quantised encoders: ~0.41 res


def test_batch_and_online_agree_and_find_bump():
    t, th1, th2, phi = _synthetic()
    base = t < 5.0
    fit = dte.fit_eccentricity(th1[base], (th1 - th2)[base], t[base], 1.0)
    x = dte.dynamic_transmission_error(fit, th1, th2)
    exc = dte.moving_average(-x)
    periods = dte.per_period_amplitudes(t, exc, 5.0, 1.0, phi, 0.03)
    assert len(periods) == 19
    amps = np.array([p.amplitude_rad for p in periods])
    assert np.all(np.abs(amps - 4e-3) < 2e-4)
    tracker = dte.OnlineDisconnectionTracker(backlash_rad=0.03)
    tracker.start_run(0.43, phi, 1.0, 0.0, 5.0, 5.0)
    events = []
    for i in range(t.size):
        events += tracker.push(float(t[i]), float(th1[i]), float(th2[i]))
    fits = [e for e in events if isinstance(e, dte.EccentricityFit)]
    online = [e for e in events if isinstance(e, dte.PeriodMeasurement)]
    assert len(fits) == 1
    assert fits[0].amplitude_rad == pytest.approx(fit.amplitude_rad, rel=1e-9)
    assert len(online) == len(periods)
    for a, b in zip(online, periods, strict=True):
        assert a.period_index == b.period_index
        assert a.amplitude_rad == pytest.approx(b.amplitude_rad, abs=1e-12)
    mean, se, n = dte.steady_state_mean(periods)
    assert n == 16 and mean == pytest.approx(4e-3, abs=2e-4)


def test_far_flank_flag_and_clip():
    t = np.arange(0, 5, 1e-3)
    exc = np.where((t % 1.0) < 0.3, 0.031, 0.0)
    periods = dte.per_period_amplitudes(t, exc, 0.0, 1.0, 0.0, 0.03)
    assert all(p.far_flank_hit and p.amplitude_rad == 0.03 for p in periods)


def test_moving_average_is_streaming_equivalent():
    x = np.random.default_rng(1).normal(size=100)
    ma = dte.moving_average(x, 12)
    assert ma[0] == x[0]
    assert ma[50] == pytest.approx(x[39:51].mean())
