"""The analysis's fast paths give the values of their plain definitions, to the bit.

Reused trigonometric matrices (the compliant drive's tables, a tooth profile on one period's
angles), threaded sample blocks, the vectorised per-period amplitudes and moving average, and the
bag reader's compiled record walk are each compared with the computation they replace.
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
    """The profile's sum in blocks of FOURIER_CHUNK_SAMPLES, one after the other."""
    k = profile.harmonics.astype(float)
    out = np.empty(angle_rad.size)
    for i0 in range(0, angle_rad.size, identify.FOURIER_CHUNK_SAMPLES):
        arg = np.multiply.outer(angle_rad[i0:i0 + identify.FOURIER_CHUNK_SAMPLES], k)
        out[i0:i0 + identify.FOURIER_CHUNK_SAMPLES] = np.cos(arg) @ profile.cos + np.sin(arg) @ profile.sin
    return out


def _profile(rng: np.random.Generator, kmax: int) -> identify.ToothErrorProfile:
    ks = np.arange(2, kmax + 1)
    return identify.ToothErrorProfile(ks, rng.normal(size=ks.size) * 1e-5, rng.normal(size=ks.size) * 1e-5,
                                      1e-6, 1e-7, 0.0, 2 * ks.size, 1e-5, 1e-5, 1000)


def test_compliant_tables_match_the_series_whatever_the_order_of_sizes():
    rng = np.random.default_rng(3)
    n_half = 2000
    tau = np.arange(n_half + 1) / n_half
    for k in (5, 120, 3, 0, 64, 121, 1):  # the shared matrices grow, then are sliced
        series = FourierSeries(rng.normal(), rng.normal(size=k), rng.normal(size=k))
        values, deriv = compliant_drive._table(series, n_half, 0.25)
        assert np.array_equal(values, 0.25 + np.asarray(series(tau)))
        assert np.array_equal(deriv, np.asarray(series.derivative(1)(tau)))


def test_profile_on_a_period_reuses_its_matrices_with_the_same_values():
    rng = np.random.default_rng(4)
    angle = 0.3 + 2 * math.pi * np.arange(4096) / 4096
    for _ in range(3):  # the second and third evaluations hit the kept matrices
        for kmax in (40, 90):
            p = _profile(rng, kmax)
            assert np.array_equal(p(angle), _plain_profile(p, angle))


def test_profile_on_a_long_record_in_threaded_blocks_is_the_plain_sum():
    rng = np.random.default_rng(5)
    angle = np.cumsum(rng.uniform(0.0, 0.01, size=3 * identify.FOURIER_CHUNK_SAMPLES + 77))
    p = _profile(rng, 60)
    assert np.array_equal(p(angle), _plain_profile(p, angle))


def test_pooled_fit_sums_its_blocks_in_order():
    rng = np.random.default_rng(6)
    n = 2 * identify.FOURIER_CHUNK_SAMPLES + 1000
    th = np.cumsum(rng.uniform(0.0, 0.01, size=n))
    truth = _profile(rng, 30)
    r = truth(th) + rng.normal(size=n) * 1e-6
    fit = identify.tooth_error_profile(th, r, 6, 30)
    ks = np.arange(2, 31).astype(float)
    ata = np.zeros((1 + 2 * ks.size,) * 2)
    atb = np.zeros(1 + 2 * ks.size)
    for i0 in range(0, n, identify.FOURIER_CHUNK_SAMPLES):
        arg = np.multiply.outer(th[i0:i0 + identify.FOURIER_CHUNK_SAMPLES], ks)
        d = np.hstack([np.ones((arg.shape[0], 1)), np.cos(arg), np.sin(arg)])
        ata += d.T @ d
        atb += d.T @ r[i0:i0 + identify.FOURIER_CHUNK_SAMPLES]
    coef = np.linalg.solve(ata, atb)
    assert np.array_equal(fit.cos, coef[1:1 + ks.size]) and np.array_equal(fit.sin, coef[1 + ks.size:])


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
