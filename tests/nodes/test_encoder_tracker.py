"""EncoderTracker: int32 counter and uint32 sequence wrap-around, gaps, duplicates, reordering."""

from __future__ import annotations

import math
import random

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gear_rattle_nodes.hardware.encoder_tracker import TRACKER_REJECTIONS, EncoderTracker
from gear_rattle_nodes.protocol import EncoderSampleDatagram, wrap_int32, wrap_uint32

CPR = 40000


def sample(seq: int, c1: int, c2: int = 0, stamp_ns: int | None = None) -> EncoderSampleDatagram:
    return EncoderSampleDatagram(
        wrap_uint32(seq), seq * 1_000_000 if stamp_ns is None else stamp_ns, wrap_int32(c1), wrap_int32(c2)
    )


def adds_up(t: EncoderTracker) -> bool:
    c = t.counters
    return c["received"] == c["accepted"] + sum(c[name] for name in TRACKER_REJECTIONS)


def test_int32_counter_wraps_both_directions_into_continuous_counts():
    t = EncoderTracker(CPR)
    start = 2**31 - 250
    for k in range(500):  # drive forward through +2**31, driven backwards through -2**31
        r = t.update(sample(k, start + 7 * k, -start - 5 * k))
        assert r is not None
        assert r.counts_drive == start + 7 * k and r.counts_driven == -start - 5 * k
        assert -(2**31) <= r.raw_counts_drive < 2**31
        assert r.drive_angle_rad == pytest.approx(2 * math.pi * (start + 7 * k) / CPR, rel=1e-15)
    assert t.counters["accepted"] == 500 and adds_up(t)


def test_counts_across_many_wraps_are_exact():
    t = EncoderTracker(CPR)
    step = 2**30 + 12345  # well under 2**31 per sample: still unambiguous
    for k in range(40):
        r = t.update(sample(k, k * step))
        assert r.counts_drive == k * step  # int64 range reached, exact
    assert r.counts_drive > 2**35


def test_uint32_sequence_wrap_is_not_a_gap():
    t = EncoderTracker(CPR)
    for seq in range(2**32 - 5, 2**32 + 5):
        r = t.update(sample(seq, seq))
        assert r is not None and r.missing_before == 0 and r.sequence == seq % 2**32
    c = t.counters
    assert c["sequence_gaps"] == 0 and c["accepted"] == 10 and c["rejected_stale"] == 0


def test_gap_across_sequence_wrap_counts_missing():
    t = EncoderTracker(CPR)
    t.update(sample(2**32 - 2, 0))
    r = t.update(sample(2**32 + 3, 50))  # 2**32-1, 0, 1, 2 missing
    assert r.missing_before == 4 and r.counts_drive == 50
    c = t.counters
    assert c["sequence_gaps"] == 1 and c["samples_missing"] == 4


def test_duplicates_and_reordering_rejected_and_counted():
    t = EncoderTracker(CPR)
    assert t.update(sample(10, 100)) is not None
    assert t.update(sample(10, 100)) is None  # exact duplicate
    assert t.update(sample(12, 120)).missing_before == 1  # 11 missing
    assert t.update(sample(11, 110)) is None  # 11 arrives late: stale (reordered)
    assert t.update(sample(10, 100)) is None  # re-delivered older sample: duplicate
    assert t.update(sample(13, 130)).counts_drive == 130
    c = t.counters
    assert c == {
        "received": 6,
        "accepted": 3,
        "rejected_duplicate": 2,
        "rejected_stale": 1,
        "rejected_far_ahead": 0,
        "sequence_gaps": 1,
        "samples_missing": 1,
        "resyncs": 0,
        "repeats": 0,
        "stamp_regressions": 0,
    }
    assert adds_up(t)


def test_stale_across_sequence_wrap():
    t = EncoderTracker(CPR)
    t.update(sample(2**32 - 1, 0))
    t.update(sample(2**32 + 1, 2))  # seq 1, seq 0 missing
    assert t.update(sample(2**32, 1)) is None  # 0 is older than 1 even though 0 < 2**32-1 numerically
    assert t.counters["rejected_stale"] == 1


def test_controller_restart_resyncs_after_consecutive_stale():
    t = EncoderTracker(CPR, resync_after_stale=3)
    for k in range(100, 110):
        t.update(sample(k, 1000 + k))
    assert t.update(sample(0, 5)) is None
    assert t.update(sample(1, 6)) is None
    r = t.update(sample(2, 7))
    assert r is not None and r.resynced and r.counts_drive == 7
    r = t.update(sample(3, 8))
    assert r is not None and not r.resynced and r.counts_drive == 8
    c = t.counters
    assert c["resyncs"] == 1 and c["rejected_stale"] == 2 and adds_up(t)


def test_far_ahead_sample_rejected_never_adopted_alone_then_resync_after_a_run():
    t = EncoderTracker(CPR, resync_after_stale=4)
    t.update(sample(100, 1000))
    assert t.update(sample(100 + 1000, 2000)).missing_before == 999  # exactly the window: a gap
    for k in range(3):  # a single jump (or three) beyond the window is never adopted
        assert t.update(sample(5_000_000 + k, 7)) is None
    r = t.update(sample(1101, 2001))  # the stream goes on where it was: nobody locked out
    assert r is not None and not r.resynced and r.missing_before == 0 and r.counts_drive == 2001
    for k in range(3):
        assert t.update(sample(9_000_000 + k, 50 + k)) is None
    r = t.update(sample(9_000_003, 53))  # a run of resync_after_stale out-of-window samples: a restart
    assert r is not None and r.resynced and r.counts_drive == 53
    c = t.counters
    assert c["rejected_far_ahead"] == 6 and c["resyncs"] == 1 and adds_up(t)
    with pytest.raises(ValueError):
        EncoderTracker(CPR, window=0)


def test_one_repeat_of_the_last_sample_after_a_new_session():
    t = EncoderTracker(CPR)
    t.update(sample(7, 70))
    t.allow_one_repeat()
    r = t.update(sample(7, 70))  # the current sample re-sent in the new session: delivered again
    assert r is not None and r.sequence == 7 and r.missing_before == 0 and r.counts_drive == 70
    assert t.update(sample(7, 70)) is None  # only once
    t.allow_one_repeat()
    assert t.update(sample(8, 80)).sequence == 8  # the permission lapses with the next sample
    assert t.update(sample(8, 80)) is None
    c = t.counters
    assert c["repeats"] == 1 and c["rejected_duplicate"] == 2 and c["samples_missing"] == 0 and adds_up(t)


def test_stamp_regression_is_counted_not_rejected():
    t = EncoderTracker(CPR)
    t.update(sample(1, 0, stamp_ns=5000))
    assert t.update(sample(2, 0, stamp_ns=4000)) is not None
    assert t.counters["stamp_regressions"] == 1


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 2**32 - 1), st.integers(-(2**31), 2**31 - 1), st.integers(0, 2**31))
def test_random_stream_counters_add_up_and_only_fresh_samples_emitted(seq0, c0, seed):
    rng = random.Random(seed)
    t = EncoderTracker(CPR, resync_after_stale=10**9)
    true_counts = {}
    highest = None
    first = None
    sent = []
    seq = seq0
    for _ in range(300):
        action = rng.random()
        if action < 0.7 or not sent:
            seq += rng.choice((1, 1, 1, 2, 5))
            counts = c0 + 3 * (seq - seq0)
            true_counts[seq] = counts
            sent.append(seq)
            chosen = seq
        else:
            chosen = rng.choice(sent[-80:])  # duplicate or reordered
        r = t.update(sample(chosen, true_counts[chosen]))
        fresh = highest is None or chosen > highest
        assert (r is not None) == fresh
        if r is not None:
            highest = chosen
            if first is None:
                first = (r.counts_drive, true_counts[chosen])
            assert r.counts_drive - first[0] == true_counts[chosen] - first[1]  # unwrapping exact
            assert r.sequence == chosen % 2**32
        assert adds_up(t)


def test_invalid_construction():
    for bad in (0, -1, 1.5, True):
        with pytest.raises(ValueError):
            EncoderTracker(bad)
    with pytest.raises(ValueError):
        EncoderTracker(CPR, resync_after_stale=0)
