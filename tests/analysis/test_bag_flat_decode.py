"""The one-pass flat decoder of the bag reader (bag/flat.py) against the general decoders.

Flat types (no sequences) are decoded by a compiled walk per message straight out of each
decompressed chunk; the field-by-field numpy decoder (``reader.FLAT_DECODING = False``) and
rosbags (``vectorized=False``) are the references. Bags here hold several chunks, each chunk
compression, strings of many lengths (empty, multi-byte UTF-8), and log times out of order within
chunks and across them.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from gear_rattle_analysis import topics
from gear_rattle_analysis.bag import BagCorruptError
from gear_rattle_analysis.bag import reader as reader_module
from gear_rattle_analysis.bag.flat import compile_flat
from gear_rattle_analysis.bag.reader import BagReader
from gear_rattle_analysis.bag.writer import BagWriter, TypeRegistry
from gear_rattle_analysis.inputs import runs_from_bag

REPO_ROOT = Path(__file__).resolve().parents[2]
ENCODER = topics.ENCODER_SAMPLE.msgtype
SETPOINT = topics.SERVO_SETPOINT.msgtype
RUN_IDS = ("", "r1", "run-0007", "é→ü", "x" * 37)
FRAMES = ("sim", "", "rig-longer-name")


def _registry() -> TypeRegistry:
    return TypeRegistry(prefixes=[], source_dirs=[REPO_ROOT])


def _encoder(reg: TypeRegistry, i: int, stamp_ns: int, frame_id: str) -> bytes:
    ts = reg.typestore
    reg.ensure(ENCODER)
    header = ts.types["std_msgs/msg/Header"](
        stamp=ts.types["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
        frame_id=frame_id)
    msg = ts.types[ENCODER](header=header, hardware_stamp_ns=stamp_ns + 7, sequence=i & 0xFFFFFFFF,
                            counts_drive=4 * i - 50, counts_driven=-3 * i, counts_per_rev=40000,
                            drive_angle_rad=i * 1e-3, driven_angle_rad=-i * 2e-3 + 0.5)
    return reg.serialize(msg, ENCODER)


def _setpoint(reg: TypeRegistry, i: int, stamp_ns: int, run_id: str, frame_id: str) -> bytes:
    ts = reg.typestore
    reg.ensure(SETPOINT)
    header = ts.types["std_msgs/msg/Header"](
        stamp=ts.types["builtin_interfaces/msg/Time"](sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
        frame_id=frame_id)
    msg = ts.types[SETPOINT](header=header, drive_angle_rad=0.01 * i, drive_velocity_rad_per_s=6.28,
                             drive_acceleration_rad_per_s2=-0.5 * i, eps_rad=0.4 + 1e-4 * i, phase_rad=1.25,
                             rotation_hz=1.0, segment=i % 4, run_id=run_id, segment_time_s=1e-3 * i)
    return reg.serialize(msg, SETPOINT)


def _log_times(n: int, start_ns: int = 10**12) -> list[int]:
    """1 ms apart, with every 17th message 3 ms early (out of order within its chunk) and every 90th
    0.2 s late (reaching into later chunks: chunks overlapping in time)."""
    out = []
    for i in range(n):
        t = start_ns + i * 10**6
        if i % 17 == 5:
            t -= 3 * 10**6
        if i % 90 == 40:
            t += 200 * 10**6
        out.append(t)
    return out


def _write_suite_bag(path: Path, n: int, compression: str, chunk_size: int = 6000) -> None:
    reg = _registry()
    with BagWriter(path, registry=reg, compression=compression, chunk_size=chunk_size, max_chunk_interval_s=None,
                   fsync=False) as w:
        enc = w.add_topic(topics.ENCODER_SAMPLE.name, ENCODER)
        sp = w.add_topic(topics.SERVO_SETPOINT.name, SETPOINT)
        note = w.add_topic("/note", "std_msgs/msg/String")
        string_t = reg.typestore.types["std_msgs/msg/String"]
        for i, log in enumerate(_log_times(n)):
            stamp = log - 50_000
            w.write(enc, log, _encoder(reg, i, stamp, FRAMES[i % 3]), sequence=i)
            w.write(sp, log, _setpoint(reg, i, stamp, RUN_IDS[(i // 40) % len(RUN_IDS)], FRAMES[(i // 7) % 3]))
            if i % 25 == 0:
                w.write(note, log, reg.serialize(string_t(data="ü" * (i % 5)), "std_msgs/msg/String"))


def _decode(path: Path, topic: str, msgtype: str, fields, *, flat: bool, monkeypatch) -> dict[str, np.ndarray]:
    monkeypatch.setattr(reader_module, "FLAT_DECODING", flat)
    return BagReader(path).topic_arrays(topic, msgtype, fields=fields)


def _assert_identical(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> None:
    """Same keys in the same order, dtypes, shapes and values."""
    assert list(a) == list(b)
    for key in a:
        assert a[key].dtype == b[key].dtype and a[key].shape == b[key].shape, key
        assert np.array_equal(a[key], b[key]), key


@pytest.fixture(scope="module", params=["none", "zstd", "lz4"])
def suite_bag(request, tmp_path_factory):
    path = tmp_path_factory.mktemp(f"flat_{request.param}") / "bag"
    _write_suite_bag(path, 1200, request.param)
    return path


@pytest.mark.parametrize(("topic", "msgtype", "fields"), [
    (topics.ENCODER_SAMPLE.name, ENCODER, None),
    (topics.SERVO_SETPOINT.name, SETPOINT, None),
    (topics.ENCODER_SAMPLE.name, ENCODER, ("header.stamp.sec", "header.stamp.nanosec", "drive_angle_rad",
                                           "driven_angle_rad")),
    (topics.SERVO_SETPOINT.name, SETPOINT, ("run_id", "segment", "log_time_ns")),
    (topics.SERVO_SETPOINT.name, SETPOINT, ("header.frame_id", "publish_time_ns", "segment_time_s")),
    ("/note", "std_msgs/msg/String", None),
])
def test_flat_decoder_gives_the_general_decoders_arrays(suite_bag, topic, msgtype, fields, monkeypatch):
    """Several chunks, log times out of order within and across chunks, strings of every length: the
    flat decoder's arrays are the field-by-field decoder's (keys, order, dtypes, values) and hold
    rosbags' values, sorted by log time."""
    reader = BagReader(suite_bag)
    assert len(reader.chunks) > 5
    general = _decode(suite_bag, topic, msgtype, fields, flat=False, monkeypatch=monkeypatch)

    def no_general_path(*args, **kwargs):
        raise AssertionError("the flat path fell back to the general decoder")

    monkeypatch.setattr(BagReader, "_decode_stream", no_general_path)
    flat = _decode(suite_bag, topic, msgtype, fields, flat=True, monkeypatch=monkeypatch)
    _assert_identical(flat, general)
    monkeypatch.undo()
    reference = BagReader(suite_bag).topic_arrays(topic, msgtype, fields=fields, vectorized=False)
    assert list(reference) == list(flat)
    for key in flat:
        assert np.array_equal(flat[key], reference[key]), key
    if fields is None:
        assert np.all(np.diff(flat["log_time_ns"]) >= 0)


def test_the_bags_log_times_are_out_of_order_in_and_across_chunks(suite_bag):
    """The premise of the comparisons: records stored out of log-time order within chunks, and chunks
    overlapping in time."""
    import struct

    from gear_rattle_analysis.bag.index import OP_MESSAGE, iter_chunk_records

    reader = BagReader(suite_bag)
    handles: dict = {}
    try:
        fi, span = reader.chunks[0]
        records = reader._span_records(handles, fi, span)
    finally:
        for fh in handles.values():
            fh.close()
    logs = [struct.unpack_from("<Q", body, 6)[0] for op, body in iter_chunk_records(records) if op == OP_MESSAGE]
    assert logs != sorted(logs)
    spans = [span for _, span in reader.chunks]
    assert any(b.start_ns < a.end_ns for a, b in zip(spans, spans[1:]))


def test_preload_reads_each_chunk_once_for_both_topics(suite_bag, monkeypatch):
    """preload_topics decompresses each chunk once for two topics; the next topic_arrays call of each
    (same fields) hands out those arrays, equal to a decode of its own; a call with other fields decodes
    afresh."""
    enc_fields = {"header.stamp.sec", "header.stamp.nanosec", "drive_angle_rad", "driven_angle_rad"}
    sp_fields = ("header.stamp.sec", "header.stamp.nanosec", "segment", "run_id", "eps_rad")
    alone_enc = BagReader(suite_bag).topic_arrays(topics.ENCODER_SAMPLE.name, ENCODER, fields=enc_fields)
    alone_sp = BagReader(suite_bag).topic_arrays(topics.SERVO_SETPOINT.name, SETPOINT, fields=sp_fields)
    reader = BagReader(suite_bag)
    reads = []
    original = BagReader._span_records

    def counted(self, handles, fi, span):
        reads.append(span.offset)
        return original(self, handles, fi, span)

    monkeypatch.setattr(BagReader, "_span_records", counted)
    done = reader.preload_topics({topics.ENCODER_SAMPLE.name: (ENCODER, enc_fields),
                                  topics.SERVO_SETPOINT.name: (SETPOINT, sp_fields)})
    assert done == [topics.ENCODER_SAMPLE.name, topics.SERVO_SETPOINT.name]
    assert sorted(reads) == sorted(span.offset for _, span in reader.chunks)
    reads.clear()
    _assert_identical(reader.topic_arrays(topics.ENCODER_SAMPLE.name, ENCODER, fields=enc_fields), alone_enc)
    _assert_identical(reader.topic_arrays(topics.SERVO_SETPOINT.name, SETPOINT, fields=sp_fields), alone_sp)
    assert reads == []  # handed out, not decoded
    again = reader.topic_arrays(topics.SERVO_SETPOINT.name, SETPOINT, fields=sp_fields)
    assert len(reads) == len(reader.chunks)  # once only: decoded afresh
    _assert_identical(again, alone_sp)
    reader.preload_topics({topics.SERVO_SETPOINT.name: (SETPOINT, sp_fields)})
    other = reader.topic_arrays(topics.SERVO_SETPOINT.name, SETPOINT, fields=("segment",))
    assert list(other) == ["segment"] and np.array_equal(other["segment"], alone_sp["segment"])
    assert not reader._preloaded  # the read-ahead of other fields is dropped, not kept in memory


def test_runs_from_bag_are_the_same_with_the_flat_decoder(tmp_path, monkeypatch):
    """The measurements the analysis reads from a bag of the suite's topics (two runs, setpoints out
    of order) are those of the general decoder, array for array."""
    reg = _registry()
    path = tmp_path / "sweep"
    period_ns, start_ns = 10**6, 5 * 10**9
    with BagWriter(path, registry=reg, chunk_size=20_000, max_chunk_interval_s=None, fsync=False) as w:
        enc = w.add_topic(topics.ENCODER_SAMPLE.name, ENCODER)
        sp = w.add_topic(topics.SERVO_SETPOINT.name, SETPOINT)
        for k, run_id in enumerate(("run-a", "run-bb")):
            for j in range(1500):
                i = k * 1500 + j
                stamp = start_ns + i * period_ns
                log = stamp + (4 * period_ns if j % 31 == 3 else 0)
                w.write(enc, log, _encoder(reg, i, stamp, "sim"))
                ts = reg.typestore
                header = ts.types["std_msgs/msg/Header"](
                    stamp=ts.types["builtin_interfaces/msg/Time"](sec=stamp // 10**9, nanosec=stamp % 10**9),
                    frame_id="")
                segment = 1 if j < 500 else (2 if j < 700 else 3)
                msg = ts.types[SETPOINT](header=header, drive_angle_rad=0.0, drive_velocity_rad_per_s=0.0,
                                         drive_acceleration_rad_per_s2=0.0, eps_rad=0.02 * (k + 1), phase_rad=0.5 * k,
                                         rotation_hz=1.0, segment=segment, run_id=run_id, segment_time_s=0.0)
                w.write(sp, log, reg.serialize(msg, SETPOINT))
    monkeypatch.setattr(reader_module, "FLAT_DECODING", False)
    general = runs_from_bag(path)
    monkeypatch.setattr(reader_module, "FLAT_DECODING", True)
    flat = runs_from_bag(path)
    assert [r.id for r in flat.runs] == [r.id for r in general.runs] == ["run-a", "run-bb"]
    assert flat.notes == general.notes
    for a, b in zip(flat.runs, general.runs, strict=True):
        assert (a.eps_rad, a.phase_rad, a.rotation_hz, a.baseline_s, a.ramp_s, a.forcing_s) == \
            (b.eps_rad, b.phase_rad, b.rotation_hz, b.baseline_s, b.ramp_s, b.forcing_s)
        for name in ("time_s", "drive_angle_rad", "driven_angle_rad"):
            x, y = getattr(a, name), getattr(b, name)
            assert x.dtype == y.dtype and np.array_equal(x, y), name


@pytest.mark.parametrize(("damage", "error"), [
    (lambda data: data[:-3], "message #120 is shorter than its type needs"),
    (lambda data: data[:2], "message shorter than the CDR header"),
])
def test_damaged_message_gives_the_general_decoders_error(tmp_path, monkeypatch, damage, error):
    """A message shorter than its type or than the CDR header: the flat walk leaves it to the general
    decoder, whose error (naming the message) the caller gets, whether read alone or ahead with
    another topic."""
    reg = _registry()
    path = tmp_path / "cut"
    with BagWriter(path, registry=reg, chunk_size=3000, max_chunk_interval_s=None, fsync=False) as w:
        enc = w.add_topic(topics.ENCODER_SAMPLE.name, ENCODER)
        sp = w.add_topic(topics.SERVO_SETPOINT.name, SETPOINT)
        for i in range(200):
            data = _encoder(reg, i, 10**9 + i * 10**6, "sim")
            w.write(enc, 10**9 + i * 10**6, damage(data) if i == 120 else data)
            w.write(sp, 10**9 + i * 10**6, _setpoint(reg, i, 10**9 + i * 10**6, "r", ""))
    messages = {}
    for flat in (False, True):
        monkeypatch.setattr(reader_module, "FLAT_DECODING", flat)
        reader = BagReader(path)
        with pytest.raises(BagCorruptError) as err:
            reader.topic_arrays(topics.ENCODER_SAMPLE.name, ENCODER)
        messages[flat] = str(err.value)
    assert messages[True] == messages[False] and error in messages[True]
    reader = BagReader(path)
    assert reader.preload_topics({topics.ENCODER_SAMPLE.name: (ENCODER, None),
                                  topics.SERVO_SETPOINT.name: (SETPOINT, None)}) == []
    with pytest.raises(BagCorruptError, match=error):
        reader.topic_arrays(topics.ENCODER_SAMPLE.name, ENCODER)


def test_big_endian_cdr_is_left_to_rosbags(tmp_path, monkeypatch):
    """A big-endian CDR message (neither flat walk nor field-by-field decoder reads it): the topic is
    decoded by rosbags, which reads the values written."""
    reg = _registry()
    reg.ensure("std_msgs/msg/UInt32")
    values = [3, 70000, 2**32 - 1]
    with BagWriter(tmp_path / "be", registry=reg, fsync=False) as w:
        cid = w.add_topic("/n", "std_msgs/msg/UInt32")
        for i, v in enumerate(values):
            w.write(cid, 100 + i, b"\x00\x00\x00\x00" + v.to_bytes(4, "big"))
    for flat in (True, False):
        monkeypatch.setattr(reader_module, "FLAT_DECODING", flat)
        assert BagReader(tmp_path / "be").topic_arrays("/n")["data"].tolist() == values


def test_fixed_arrays_and_bools_flat_sequences_not(tmp_path, monkeypatch):
    """Fixed arrays (one element: 1-D, as the general decoder gives it), bools and nested headers are
    flat and decode to the general decoder's arrays; a type with a sequence, or an array of strings,
    is not flat (compile_flat gives None) and goes the general way."""
    from rosbags.typesys import get_types_from_msg

    reg = _registry()
    reg.ensure("std_msgs/msg/Header")
    reg.typestore.register(get_types_from_msg(
        "std_msgs/Header header\nbool flag\nfloat64[3] xyz\nint16[1] one\nstring name\nuint8 last", "test_msgs/msg/Fixed"))
    reg.typestore.register(get_types_from_msg("float64 a\nint16[] ragged", "test_msgs/msg/Ragged"))
    reg.typestore.register(get_types_from_msg("string[2] names", "test_msgs/msg/Names"))
    fielddefs = reg.typestore.fielddefs
    prims = reader_module._PRIM
    assert compile_flat(fielddefs, "test_msgs/msg/Ragged", None, prims) is None
    assert compile_flat(fielddefs, "test_msgs/msg/Names", None, prims) is None
    program = compile_flat(fielddefs, "test_msgs/msg/Fixed", frozenset({"xyz", "name"}), prims)
    assert [f.key for f in program.fields] == ["xyz", "name"] and program.row_bytes == 24
    fixed_t = reg.typestore.types["test_msgs/msg/Fixed"]
    header_t, time_t = reg.typestore.types["std_msgs/msg/Header"], reg.typestore.types["builtin_interfaces/msg/Time"]
    with BagWriter(tmp_path / "fixed", registry=reg, chunk_size=2000, max_chunk_interval_s=None, fsync=False) as w:
        cid = w.add_topic("/fixed", "test_msgs/msg/Fixed")
        for i in range(150):
            msg = fixed_t(header=header_t(stamp=time_t(sec=i, nanosec=3), frame_id="f" * (i % 6)), flag=bool(i % 3),
                          xyz=np.array([i, -2.0 * i, 0.5], dtype=np.float64), one=np.array([-i], dtype=np.int16),
                          name="ñ" * (i % 4), last=i % 256)
            w.write(cid, 1000 + (i * 7919) % 150, reg.serialize(msg, "test_msgs/msg/Fixed"))
    flat = _decode(tmp_path / "fixed", "/fixed", None, None, flat=True, monkeypatch=monkeypatch)
    general = _decode(tmp_path / "fixed", "/fixed", None, None, flat=False, monkeypatch=monkeypatch)
    _assert_identical(flat, general)
    assert flat["xyz"].shape == (150, 3) and flat["one"].shape == (150,) and flat["flag"].dtype == np.bool_


_MESSAGE = st.tuples(st.integers(0, 2**31 - 1), st.text(max_size=9), st.text(alphabet="ab\x00é", max_size=5),
                     st.floats(allow_nan=False), st.integers(0, 255), st.integers(0, 3000))


@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(messages=st.lists(_MESSAGE, min_size=1, max_size=60), chunk_size=st.sampled_from([300, 1500, 10**6]),
       compression=st.sampled_from(["none", "zstd", "lz4"]))
def test_flat_equals_general_on_any_setpoints(tmp_path_factory, messages, chunk_size, compression):
    """Any setpoints (strings with NULs and multi-byte characters, any log times, any chunking): the
    flat decoder's arrays are the general decoder's."""
    reg = _registry()
    path = tmp_path_factory.mktemp("prop") / "bag"
    with BagWriter(path, registry=reg, compression=compression, chunk_size=chunk_size, max_chunk_interval_s=None,
                   fsync=False) as w:
        sp = w.add_topic(topics.SERVO_SETPOINT.name, SETPOINT)
        for i, (sec, run_id, frame_id, value, segment, log) in enumerate(messages):
            ts = reg.typestore
            reg.ensure(SETPOINT)
            header = ts.types["std_msgs/msg/Header"](stamp=ts.types["builtin_interfaces/msg/Time"](sec=sec, nanosec=i),
                                                     frame_id=frame_id)
            msg = ts.types[SETPOINT](header=header, drive_angle_rad=value, drive_velocity_rad_per_s=-value,
                                     drive_acceleration_rad_per_s2=0.0, eps_rad=1.0, phase_rad=2.0, rotation_hz=3.0,
                                     segment=segment, run_id=run_id, segment_time_s=float(i))
            w.write(sp, log, reg.serialize(msg, SETPOINT))
    results = []
    for flat in (True, False):
        reader_module.FLAT_DECODING = flat
        try:
            results.append(BagReader(path).topic_arrays(topics.SERVO_SETPOINT.name, SETPOINT))
        finally:
            reader_module.FLAT_DECODING = True
    _assert_identical(*results)
