"""Chunks decoded side by side (bag/flat.py, ``flat.DECODE_THREADS``) against one after the other.

The bags are written by the suite's writer with small chunks that hold different numbers of
messages (payloads of varying length), log times out of order within chunks and chunks
overlapping in time; the arrays of any number of threads must be those of one thread, and a
damaged chunk must give the error it gives one chunk after the other.
"""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np
import pytest

from gear_rattle_analysis import topics
from gear_rattle_analysis.bag import BagCorruptError
from gear_rattle_analysis.bag import flat as flat_module
from gear_rattle_analysis.bag.index import OP_MESSAGE, iter_chunk_records
from gear_rattle_analysis.bag.reader import BagReader
from gear_rattle_analysis.bag.writer import BagWriter, TypeRegistry
from gear_rattle_analysis.inputs import runs_from_bag

REPO_ROOT = Path(__file__).resolve().parents[2]
ENCODER = topics.ENCODER_SAMPLE.msgtype
SETPOINT = topics.SERVO_SETPOINT.msgtype
ENCODER_FIELDS = ("header.stamp.sec", "header.stamp.nanosec", "drive_angle_rad", "driven_angle_rad", "log_time_ns")
SETPOINT_FIELDS = ("header.stamp.sec", "header.stamp.nanosec", "segment", "run_id", "eps_rad", "header.frame_id")


def _stamped(reg: TypeRegistry, stamp_ns: int, frame_id: str):
    ts = reg.typestore
    return ts.types["std_msgs/msg/Header"](
        stamp=ts.types["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
        frame_id=frame_id)


def _write_sweep(path: Path, n: int, *, shuffle_logs: bool, chunk_size: int = 5000, compression: str = "zstd") -> None:
    """Encoder samples and setpoints of two runs (segments 1, 2, 3 each); frame ids of 0 to 40
    characters make the chunks hold different numbers of messages; ``shuffle_logs`` stores log
    times out of order within chunks and reaching into later chunks."""
    reg = TypeRegistry(prefixes=[], source_dirs=[REPO_ROOT])
    reg.ensure(ENCODER)
    reg.ensure(SETPOINT)
    enc_t, sp_t = reg.typestore.types[ENCODER], reg.typestore.types[SETPOINT]
    with BagWriter(path, registry=reg, compression=compression, chunk_size=chunk_size, max_chunk_interval_s=None,
                   fsync=False) as w:
        enc = w.add_topic(topics.ENCODER_SAMPLE.name, ENCODER)
        sp = w.add_topic(topics.SERVO_SETPOINT.name, SETPOINT)
        for i in range(n):
            stamp = 10**10 + i * 10**6
            log = stamp
            if shuffle_logs and i % 13 == 4:
                log -= 2 * 10**6
            if shuffle_logs and i % 97 == 50:
                log += 150 * 10**6
            frame = "f" * ((i * 7) % 41 if (i // 200) % 2 else 0)
            j = i % (n // 2)
            msg = enc_t(header=_stamped(reg, stamp, frame), hardware_stamp_ns=stamp, sequence=i, counts_drive=i,
                        counts_driven=-i, counts_per_rev=40000, drive_angle_rad=1e-3 * i, driven_angle_rad=-2e-3 * i)
            w.write(enc, log, reg.serialize(msg, ENCODER))
            msg = sp_t(header=_stamped(reg, stamp, frame[:5]), drive_angle_rad=0.0, drive_velocity_rad_per_s=0.0,
                       drive_acceleration_rad_per_s2=0.0, eps_rad=0.4 + 0.01 * (i >= n // 2), phase_rad=0.5,
                       rotation_hz=1.0, segment=1 if j < n // 6 else (2 if j < n // 4 else 3),
                       run_id="run-a" if i < n // 2 else "run-bbb", segment_time_s=0.0)
            w.write(sp, log, reg.serialize(msg, SETPOINT))


def _chunk_message_counts(path: Path) -> list[int]:
    reader = BagReader(path)
    handles: dict = {}
    try:
        return [sum(op == OP_MESSAGE for op, _ in iter_chunk_records(reader._span_records(handles, fi, span)))
                for fi, span in reader.chunks]
    finally:
        for fh in handles.values():
            fh.close()


def _preloaded(path: Path, threads: int, monkeypatch) -> tuple[dict[str, np.ndarray], dict[str, np.ndarray], set]:
    """Both topics read ahead with ``threads`` threads: their arrays and the threads that read chunks."""
    monkeypatch.setattr(flat_module, "DECODE_THREADS", threads)
    readers: set[int] = set()
    original = BagReader._span_records

    def recorded(self, handles, fi, span):
        readers.add(threading.get_ident())
        return original(self, handles, fi, span)

    monkeypatch.setattr(BagReader, "_span_records", recorded)
    reader = BagReader(path)
    done = reader.preload_topics({topics.ENCODER_SAMPLE.name: (ENCODER, ENCODER_FIELDS),
                                  topics.SERVO_SETPOINT.name: (SETPOINT, SETPOINT_FIELDS)})
    assert done == [topics.ENCODER_SAMPLE.name, topics.SERVO_SETPOINT.name]
    monkeypatch.undo()
    enc = reader.topic_arrays(topics.ENCODER_SAMPLE.name, ENCODER, fields=ENCODER_FIELDS)
    sp = reader.topic_arrays(topics.SERVO_SETPOINT.name, SETPOINT, fields=SETPOINT_FIELDS)
    assert not reader._preloaded  # handed out
    return enc, sp, readers


def _assert_identical(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    assert list(a) == list(b)
    for key in a:
        assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
        assert np.array_equal(a[key], b[key]), key


@pytest.fixture(scope="module", params=[False, True], ids=["in_order", "out_of_order"])
def sweep_bag(request, tmp_path_factory):
    path = tmp_path_factory.mktemp("parallel") / "sweep"
    _write_sweep(path, 1800, shuffle_logs=request.param)
    return path


def test_the_chunks_hold_different_numbers_of_messages(sweep_bag):
    """The premise: many chunks, not all of one size (a chunk's place in the columns is not a multiple
    of one count)."""
    counts = _chunk_message_counts(sweep_bag)
    assert len(counts) > 10 and len(set(counts)) > 3


@pytest.mark.parametrize("threads", [2, 3])
def test_threads_give_the_arrays_of_one_thread(sweep_bag, threads, monkeypatch):
    """Both topics read ahead in several threads: keys, dtypes, shapes and values of one thread's, in
    the same (log-time) order; with one thread every chunk is read in the calling thread."""
    enc1, sp1, readers1 = _preloaded(sweep_bag, 1, monkeypatch)
    assert readers1 == {threading.get_ident()}
    enc, sp, readers = _preloaded(sweep_bag, threads, monkeypatch)
    assert threading.get_ident() not in readers and len(readers) >= 1
    _assert_identical(enc, enc1)
    _assert_identical(sp, sp1)
    assert np.all(np.diff(enc["log_time_ns"]) >= 0)
    assert set(sp["run_id"].tolist()) == {"run-a", "run-bbb"}


def test_one_topic_alone_in_threads(sweep_bag, monkeypatch):
    """topic_arrays of one topic (all fields, both times) decoded in threads equals one thread's."""
    results = []
    for threads in (1, 2):
        monkeypatch.setattr(flat_module, "DECODE_THREADS", threads)
        results.append(BagReader(sweep_bag).topic_arrays(topics.SERVO_SETPOINT.name, SETPOINT))
    _assert_identical(*results)


def test_runs_from_bag_in_threads(sweep_bag, monkeypatch):
    """The runs the analysis reads are those of one thread, array for array."""
    loaded = []
    for threads in (1, 2):
        monkeypatch.setattr(flat_module, "DECODE_THREADS", threads)
        loaded.append(runs_from_bag(sweep_bag))
    one, many = loaded
    assert [r.id for r in many.runs] == [r.id for r in one.runs] == ["run-a", "run-bbb"]
    for a, b in zip(many.runs, one.runs, strict=True):
        assert (a.eps_rad, a.baseline_s, a.ramp_s, a.forcing_s) == (b.eps_rad, b.baseline_s, b.ramp_s, b.forcing_s)
        for name in ("time_s", "drive_angle_rad", "driven_angle_rad"):
            x, y = getattr(a, name), getattr(b, name)
            assert x.dtype == y.dtype and np.array_equal(x, y), name


def _damage_chunks(path: Path, which: list[int]) -> None:
    """Flip a byte in the middle of the compressed records of the chunks ``which`` (torn data or a
    CRC mismatch)."""
    reader = BagReader(path)
    mcap = reader.files[0]
    data = bytearray(mcap.read_bytes())
    for k in which:
        span = reader.chunks[k][1]
        data[span.offset + span.length // 2 + 20] ^= 0x5A
    mcap.write_bytes(bytes(data))


@pytest.mark.parametrize("damaged", [[7], [3, 9], [0]])
def test_a_damaged_chunk_gives_the_error_of_one_thread(tmp_path, damaged, monkeypatch):
    """A damaged chunk: the read-ahead fails with the error one thread gives (the first damaged chunk
    in the reader's order named), and topic_arrays then names it too."""
    path = tmp_path / "damaged"
    _write_sweep(path, 900, shuffle_logs=True, compression="none")
    _damage_chunks(path, damaged)
    errors = {}
    for threads in (1, 2):
        monkeypatch.setattr(flat_module, "DECODE_THREADS", threads)
        reader = BagReader(path)
        with pytest.raises(BagCorruptError) as err:
            reader.preload_topics({topics.ENCODER_SAMPLE.name: (ENCODER, ENCODER_FIELDS),
                                   topics.SERVO_SETPOINT.name: (SETPOINT, SETPOINT_FIELDS)})
        errors[threads] = str(err.value)
        with pytest.raises(BagCorruptError) as again:
            reader.topic_arrays(topics.ENCODER_SAMPLE.name, ENCODER)
        assert str(again.value) == errors[threads]
    assert errors[2] == errors[1]
    first = BagReader(path).chunks[damaged[0]][1].offset
    assert f"offset {first}" in errors[1]


def test_a_message_the_walk_cannot_read_is_left_to_the_general_decoder(tmp_path, monkeypatch):
    """A message cut short in a middle chunk: in threads as in one, nothing is read ahead and the
    general decoder names the message."""
    reg = TypeRegistry(prefixes=[], source_dirs=[REPO_ROOT])
    reg.ensure(SETPOINT)
    sp_t = reg.typestore.types[SETPOINT]
    path = tmp_path / "cut"
    with BagWriter(path, registry=reg, chunk_size=2000, max_chunk_interval_s=None, fsync=False) as w:
        sp = w.add_topic(topics.SERVO_SETPOINT.name, SETPOINT)
        for i in range(400):
            msg = sp_t(header=_stamped(reg, 10**9 + i, ""), drive_angle_rad=0.0, drive_velocity_rad_per_s=0.0,
                       drive_acceleration_rad_per_s2=0.0, eps_rad=0.4, phase_rad=0.5, rotation_hz=1.0, segment=1,
                       run_id="r", segment_time_s=0.0)
            data = reg.serialize(msg, SETPOINT)
            w.write(sp, 10**9 + i, data[:-5] if i == 250 else data)
    messages = {}
    for threads in (1, 2):
        monkeypatch.setattr(flat_module, "DECODE_THREADS", threads)
        reader = BagReader(path)
        assert len(reader.chunks) > 5
        assert reader.preload_topics({topics.SERVO_SETPOINT.name: (SETPOINT, None)}) == []
        with pytest.raises(BagCorruptError) as err:
            reader.topic_arrays(topics.SERVO_SETPOINT.name, SETPOINT)
        messages[threads] = str(err.value)
    assert messages[1] == messages[2] and "message #250" in messages[1]


@pytest.mark.parametrize("miscount", [-700, 25])
def test_a_summary_count_off_the_mark_gives_the_same_arrays(sweep_bag, miscount, monkeypatch):
    """Columns preallocated from a message count that is short (grown) or long (cut to the messages
    read): in threads as in one, the arrays of the true count."""
    expected = _preloaded(sweep_bag, 1, monkeypatch)[:2]
    for threads in (1, 2):
        monkeypatch.setattr(flat_module, "DECODE_THREADS", threads)
        reader = BagReader(sweep_bag)
        for name in (topics.ENCODER_SAMPLE.name, topics.SERVO_SETPOINT.name):
            reader.topics[name].message_count += miscount
        reader.preload_topics({topics.ENCODER_SAMPLE.name: (ENCODER, ENCODER_FIELDS),
                               topics.SERVO_SETPOINT.name: (SETPOINT, SETPOINT_FIELDS)})
        _assert_identical(reader.topic_arrays(topics.ENCODER_SAMPLE.name, ENCODER, fields=ENCODER_FIELDS), expected[0])
        _assert_identical(reader.topic_arrays(topics.SERVO_SETPOINT.name, SETPOINT, fields=SETPOINT_FIELDS),
                          expected[1])
