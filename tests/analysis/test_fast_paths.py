"""The analysis's fast paths give the values of their plain definitions.

The vectorised per-period amplitudes and moving average and the bag reader's compiled record walk
are compared with the computation they replace, to the bit; the compliant drive's FFT tables and a
tooth profile's harmonic recurrence with the plain sums, to round-off
(``tests/analysis/test_fourier_sums.py`` has the recurrence against extended precision).
"""

from __future__ import annotations

import math
import struct

import numpy as np
import pytest

from gear_rattle_analysis import compliant_drive, dte, identify
from gear_rattle_analysis.bag import reader
from gear_rattle_analysis.solver import FourierSeries


def _plain_profile(profile: identify.ToothErrorProfile, angle_rad: np.ndarray) -> np.ndarray:
    """The profile's sum from numpy's tables."""
    arg = np.multiply.outer(angle_rad, profile.harmonics.astype(float))
    return np.cos(arg) @ profile.cos + np.sin(arg) @ profile.sin


def _profile(rng: np.random.Generator, kmax: int) -> identify.ToothErrorProfile:
    ks = np.arange(2, kmax + 1)
    return identify.ToothErrorProfile(ks, rng.normal(size=ks.size) * 1e-5, rng.normal(size=ks.size) * 1e-5,
                                      1e-6, 1e-7, 0.0, 2 * ks.size, 1e-5, 1e-5, 1000)


def test_compliant_tables_are_the_series_to_round_off():
    """The integrator's tables (an inverse FFT on the half-step grid) are the series summed at each
    point, to 1e-13 of the coefficients' size (values) and of the derivative's (derivatives)."""
    rng = np.random.default_rng(3)
    n_half = 2000
    tau = np.arange(n_half + 1) / n_half
    for k in (5, 120, 3, 0, 64, 121, 1, 999, 1000):  # 1000 = n_half / 2: summed directly
        series = FourierSeries(rng.normal(), rng.normal(size=k), rng.normal(size=k))
        values, deriv = compliant_drive._table(series, n_half, 0.25)
        scale = 1.0 + float(np.sum(np.abs(series.cos)) + np.sum(np.abs(series.sin)))
        assert values.shape == deriv.shape == tau.shape
        assert float(np.max(np.abs(values - (0.25 + np.asarray(series(tau)))))) < 1e-13 * scale
        d = series.derivative(1)
        d_scale = 1.0 + float(np.sum(np.abs(d.cos)) + np.sum(np.abs(d.sin)))
        assert float(np.max(np.abs(deriv - np.asarray(d(tau))))) < 1e-13 * d_scale


def test_profile_is_the_plain_sum_on_a_period_and_on_a_long_record():
    rng = np.random.default_rng(4)
    for angle in (0.3 + 2 * math.pi * np.arange(4096) / 4096, np.cumsum(rng.uniform(0.0, 0.01, size=100077))):
        for kmax in (40, 90):
            p = _profile(rng, kmax)
            scale = float(np.sum(np.abs(p.cos)) + np.sum(np.abs(p.sin)))
            assert float(np.max(np.abs(p(angle) - _plain_profile(p, angle)))) < 1e-11 * scale


def _plain_periods(t, e, start_s, hz, phase, backlash, end_s):
    period = 1.0 / hz
    start = dte._first_boundary_time(start_s, hz, phase, dte.DEFAULT_BOUNDARY_PHASE_RAD)
    out, k = [], 0
    while start + period <= end_s + 1e-9:
        i0, i1 = np.searchsorted(t, [start, start + period], side="left")
        if i1 > i0:
            amp = float(np.clip(np.max(e[i0:i1]), 0.0, backlash))
            out.append(dte.PeriodMeasurement(k, start, amp, amp >= backlash - 0.05 * backlash))
        k += 1
        start += period
    return out


@pytest.mark.parametrize("seed", range(6))
def test_per_period_amplitudes_are_the_loop_over_periods(seed):
    rng = np.random.default_rng(seed)
    t = np.arange(4000) / 500.0
    keep = np.ones(t.size, dtype=bool)
    keep[1200:1900] = False  # a gap longer than a period: empty periods are skipped
    t = t[keep]
    e = rng.normal(size=t.size) * 0.02
    end_s = float(t[-1]) if seed % 2 else 5.5
    got = dte.per_period_amplitudes(t, e, 0.7, 1.3, 0.4, 0.03, end_s=end_s)
    want = _plain_periods(t, e, 0.7, 1.3, 0.4, 0.03, end_s)
    assert got == want and len(got) > 3


def test_moving_average_is_the_cumulative_sum_formula():
    rng = np.random.default_rng(7)
    for size, n in ((0, 12), (5, 12), (12, 12), (1000, 12), (1000, 1), (30, 25)):
        x = rng.normal(size=size)
        c = np.cumsum(np.concatenate([[0.0], x]))
        k = np.arange(x.size)
        lo = np.maximum(k + 1 - n, 0)
        want = (c[k + 1] - c[lo]) / (k + 1 - lo) if n > 1 else x
        assert np.array_equal(dte.moving_average(x, n), want)


def _record(op: int, body: bytes) -> bytes:
    return struct.pack("<BQ", op, len(body)) + body


def test_bag_record_walk_finds_the_wanted_messages_and_defers_a_cut_record():
    msg = reader.OP_MESSAGE
    records = [_record(msg, struct.pack("<HIQQ", cid, 0, 10 + cid, 0) + b"x" * cid) for cid in (1, 2, 1, 3)]
    records.insert(2, _record(0x07, b"other"))
    data = b"".join(records)
    pos, lengths = reader._message_records(np.frombuffer(data, dtype=np.uint8), np.array([1, 3], dtype=np.int64))
    offsets = np.cumsum([0] + [len(r) for r in records])[:-1] + 9
    assert list(pos) == [offsets[0], offsets[3], offsets[4]]
    assert list(lengths) == [len(records[i]) - 9 for i in (0, 3, 4)]
    assert reader._message_records(np.frombuffer(data[:-3], dtype=np.uint8), np.array([1], dtype=np.int64)) is None


def test_smoothed_encoder_readings_in_one_pass_are_the_numpy_steps():
    from gear_rattle_analysis import predict
    from gear_rattle_analysis.params import GearRig, ModelChoices

    rng = np.random.default_rng(9)
    grid = predict.EncoderGrid(2 * math.pi / 40960, 0.013, 3.2e-4, 0.7)
    inp = predict.RunModelInputs(GearRig(), ModelChoices(), 1.0, 0.45, 1.1, 3.2e-4, 0.4, drive_zero_rad=0.2,
                                 encoder_grid=grid)
    tau = np.arange(6 * 1000) / 1000
    x = -np.abs(rng.normal(0.0, 2e-3, tau.size)) * (rng.uniform(size=tau.size) < 0.3)
    rows = np.array(predict.encoder_readings(inp, tau, x))
    for n in (1, 12, 25):
        got = predict._smoothed_excursions(inp, tau, x, -2.0, n)
        assert np.array_equal(got, dte.moving_average(-np.array(predict.encoder_readings(inp, tau, x, -2.0)), n))
    assert rows.shape == (predict.ENCODER_READINGS, tau.size)
