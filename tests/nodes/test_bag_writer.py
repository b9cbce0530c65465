"""Tests of the bag writer and reader (no ROS needed): layout, metadata, schemas, chunking, errors.

The helpers at the top (a registry that finds gear_rattle_msgs from the repository's ``.msg``
files, a synthetic EncoderSample bag) are also used by ``test_bag_recover.py``.
"""

from __future__ import annotations

import shutil
import sys
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]
try:
    import gear_rattle_analysis.bag  # noqa: F401
except ImportError:  # not installed into the venv yet: use the source tree
    sys.path.insert(0, str(REPO / "gear_rattle_nodes"))
    for _name in [m for m in sys.modules if m == "gear_rattle_nodes" or m.startswith("gear_rattle_nodes.")]:
        del sys.modules[_name]

from gear_rattle_analysis.bag.writer import BagWriter, TypeRegistry  # noqa: E402

ENCODER = "gear_rattle_msgs/msg/EncoderSample"


class FakeClock:
    """Monotonic clock advanced by hand."""

    def __init__(self) -> None:
        self.t = 0.0

    def __call__(self) -> float:
        return self.t


def msgs_prefix(tmp: Path) -> Path:
    """Lay out the repository's gear_rattle_msgs .msg files as an install prefix under ``tmp``."""
    prefix = tmp / "prefix"
    dst = prefix / "share" / "gear_rattle_msgs" / "msg"
    if not dst.exists():
        dst.mkdir(parents=True)
        for f in (REPO / "gear_rattle_msgs" / "msg").glob("*.msg"):
            shutil.copy(f, dst / f.name)
    return prefix


def registry(tmp: Path) -> TypeRegistry:
    """Return a TypeRegistry that finds gear_rattle_msgs from the repository's .msg files."""
    return TypeRegistry(prefixes=[msgs_prefix(tmp)])


def encoder_bytes(reg: TypeRegistry, seq: int, frame_id: str = "sim") -> bytes:
    """Serialise an EncoderSample with sequence ``seq`` (angles and counts derived from it)."""
    ts = reg.typestore
    reg.ensure(ENCODER)
    Header = ts.types["std_msgs/msg/Header"]
    Time = ts.types["builtin_interfaces/msg/Time"]
    Enc = ts.types[ENCODER]
    msg = Enc(
        header=Header(stamp=Time(sec=seq // 1000, nanosec=(seq % 1000) * 1_000_000), frame_id=frame_id),
        hardware_stamp_ns=seq * 1_000_000 + 7,
        sequence=seq & 0xFFFFFFFF,
        counts_drive=4 * seq,
        counts_driven=-3 * seq,
        counts_per_rev=40000,
        drive_angle_rad=seq * 1e-3,
        driven_angle_rad=-seq * 2e-3,
    )
    return reg.serialize(msg, ENCODER)


def write_encoder_bag(
    path: Path,
    reg: TypeRegistry,
    n: int,
    *,
    per_chunk_s: float = 0.1,
    period_s: float = 0.01,
    clock: FakeClock | None = None,
    close: bool = True,
    frame_ids: tuple[str, ...] = ("sim",),
    compression: str = "zstd",
) -> BagWriter:
    """Write ``n`` EncoderSamples (1 per ``period_s`` of fake time) plus a String topic."""
    clock = clock or FakeClock()
    w = BagWriter(
        path, registry=reg, max_chunk_interval_s=per_chunk_s, clock=clock, fsync=False, compression=compression
    )
    w.open()
    enc = w.add_topic("/encoder", ENCODER)
    txt = w.add_topic("/note", "std_msgs/msg/String")
    String = reg.typestore.types["std_msgs/msg/String"]
    t0 = 1_700_000_000_000_000_000
    for i in range(n):
        clock.t = i * period_s
        stamp = t0 + int(i * period_s * 1e9)
        w.write(enc, stamp, encoder_bytes(reg, i, frame_ids[i % len(frame_ids)]), sequence=i)
        if i % 10 == 0:
            w.write(txt, stamp, reg.serialize(String(data="n" * (i % 7) + str(i)), "std_msgs/msg/String"))
    if close:
        w.close()
    return w


# ----------------------------------------------------------------------------------------------
import os  # noqa: E402
import struct  # noqa: E402

import numpy as np  # noqa: E402
import pytest  # noqa: E402
import yaml  # noqa: E402

from gear_rattle_analysis.bag import (  # noqa: E402
    BagCorruptError,
    BagExistsError,
    BagNotFoundError,
    BagTopicError,
    BagTypeError,
    BagWriteError,
)
from gear_rattle_analysis.bag import info as bag_info_mod  # noqa: E402
from gear_rattle_analysis.bag import writer as writer_mod  # noqa: E402
from gear_rattle_analysis.bag.reader import BagReader  # noqa: E402


@pytest.fixture
def reg(tmp_path):
    return registry(tmp_path)


@pytest.fixture
def bag(tmp_path, reg):
    path = tmp_path / "run1"
    write_encoder_bag(path, reg, 500, frame_ids=("sim", "rig-longer-name", ""))
    return path


def test_layout_and_metadata_match_rosbag2(bag):
    assert sorted(p.name for p in bag.iterdir()) == ["metadata.yaml", "run1_0.mcap"]
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["version"] == 9
    assert meta["storage_identifier"] == "mcap"
    assert meta["relative_file_paths"] == ["run1_0.mcap"]
    assert meta["files"][0]["path"] == "run1_0.mcap"
    assert meta["message_count"] == 550
    assert meta["duration"]["nanoseconds"] == int(499 * 0.01 * 1e9)
    topics = {t["topic_metadata"]["name"]: t for t in meta["topics_with_message_count"]}
    assert topics["/encoder"]["message_count"] == 500
    assert topics["/encoder"]["topic_metadata"]["type"] == ENCODER
    assert topics["/encoder"]["topic_metadata"]["serialization_format"] == "cdr"
    assert topics["/encoder"]["topic_metadata"]["type_description_hash"].startswith("RIHS01_")
    # the ROS-computed hash of std_msgs/msg/String (REP-2011), as rosbag2 records it
    assert topics["/note"]["topic_metadata"]["type_description_hash"] == (
        "RIHS01_df668c740482bbd48fb39d76a70dfd4bd59db1288021743503259e948f6b1a18"
    )
    assert meta["ros_distro"] == "kilted"


def test_mcap_channels_schemas_as_rosbag2_writes_them(bag):
    from mcap.reader import make_reader

    with open(bag / "run1_0.mcap", "rb") as fh:
        reader = make_reader(fh)
        header = reader.get_header()
        summary = reader.get_summary()
        metas = list(reader.iter_metadata())
    assert header.profile == "ros2"
    schemas = {s.name: s for s in summary.schemas.values()}
    enc = schemas[ENCODER]
    assert enc.encoding == "ros2msg"
    text = enc.data.decode()
    # dependencies embedded: Header and builtin_interfaces/Time
    assert "MSG: std_msgs/Header" in text and "MSG: builtin_interfaces/Time" in text
    assert "uint32 sequence" in text
    for ch in summary.channels.values():
        assert ch.message_encoding == "cdr"
        assert set(ch.metadata) == {"offered_qos_profiles", "topic_type_hash"}
        assert ch.metadata["topic_type_hash"].startswith("RIHS01_")
        assert isinstance(yaml.safe_load(ch.metadata["offered_qos_profiles"]), list)
    assert [m.name for m in metas] == ["rosbag2"]
    inner = yaml.safe_load(metas[0].metadata["serialized_metadata"])
    assert inner["message_count"] == 550
    assert summary.statistics.message_count == 550
    assert all(ci.message_index_length > 0 for ci in summary.chunk_indexes)


def test_opens_with_rosbags_and_mcap_ros2(bag, reg):
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader

    with AnyReader([bag]) as r:
        conns = [c for c in r.connections if c.topic == "/encoder"]
        seqs = [r.deserialize(d, c.msgtype).sequence for c, _, d in r.messages(connections=conns)]
    assert seqs == list(range(500))
    with open(bag / "run1_0.mcap", "rb") as fh:
        decoded = [
            m.sequence
            for _, ch, _, m in make_reader(fh, decoder_factories=[DecoderFactory()]).iter_decoded_messages(
                topics=["/encoder"]
            )
        ]
    assert decoded == list(range(500))


def test_chunks_bounded_in_time_and_on_disk_before_close(tmp_path, reg):
    clock = FakeClock()
    w = write_encoder_bag(tmp_path / "open", reg, 95, per_chunk_s=0.095, period_s=0.01, clock=clock, close=False)
    # 95 samples at 10 ms, chunks of at most 0.095 s (10 samples): 9 complete chunks are on disk, the 10th is pending
    assert w.chunks_written == 9
    clock.t += 0.2
    assert w.poll() is True  # no new message: the writer thread's poll closes the stale chunk
    size = (tmp_path / "open" / "open_0.mcap").stat().st_size
    assert size > 0 and not (tmp_path / "open" / "metadata.yaml").exists()
    from gear_rattle_analysis.bag.recover import ScanResult, scan_mcap

    res = ScanResult()
    seqs = [s for cid, s, *_ in scan_mcap(tmp_path / "open" / "open_0.mcap", res) if cid == 1]
    assert seqs == list(range(95)) and res.chunks_ok == 10 and not res.complete
    w.close()
    assert BagReader(tmp_path / "open").message_count == 95 + 10


def test_topic_arrays_vectorised_equals_rosbags(bag):
    r = BagReader(bag)
    fast = r.topic_arrays("/encoder", ENCODER)
    slow = r.topic_arrays("/encoder", ENCODER, vectorized=False)
    assert set(fast) == set(slow)
    for key in fast:
        assert np.array_equal(fast[key], slow[key]), key
    assert fast["sequence"].dtype == np.uint32
    assert np.array_equal(fast["sequence"], np.arange(500))
    assert np.array_equal(fast["hardware_stamp_ns"], np.arange(500) * 1_000_000 + 7)
    assert np.allclose(fast["drive_angle_rad"], np.arange(500) * 1e-3)
    assert list(fast["header.frame_id"][:3]) == ["sim", "rig-longer-name", ""]
    assert np.all(np.diff(fast["log_time_ns"]) > 0)


def test_a_topic_read_keeps_only_that_topics_records(bag, monkeypatch):
    """The byte buffer behind a topic that is a small share of its chunks (/note, 50 of 550 messages)
    holds only its own message records (22-byte record header plus payload each), not the whole
    decompressed chunks; a topic that is most of them (/encoder) keeps the chunks as they are, and is
    compacted too when the share threshold says so, with the same decoded fields."""
    from gear_rattle_analysis.bag import reader as reader_module

    r = BagReader(bag)
    note_buf, note_starts, note_ends, _, _ = r._topic_buffer("/note")
    assert len(note_starts) == 50 and note_buf.size == int(np.sum(note_ends - note_starts + 22))
    buf, starts, ends, _, _ = r._topic_buffer("/encoder")
    assert len(starts) == 500 and buf.size > int(np.sum(ends - starts + 22))
    whole = r.topic_arrays("/encoder", ENCODER)
    monkeypatch.setattr(reader_module, "KEEP_WHOLE_CHUNK_SHARE", 1.01)
    buf, starts, ends, _, _ = r._topic_buffer("/encoder")
    assert buf.size == int(np.sum(ends - starts + 22))
    compacted = r.topic_arrays("/encoder", ENCODER)
    assert all(np.array_equal(compacted[k], whole[k]) for k in whole)


def test_topic_arrays_arrays_and_sequences(tmp_path):
    from rosbags.typesys import get_types_from_msg

    reg = registry(tmp_path)
    reg.typestore.register(
        get_types_from_msg(
            "std_msgs/Header header\nfloat64[3] xyz\nint16[] ragged\nstring name\nuint8 last", "test_msgs/msg/Mixed"
        )
    )
    Mixed = reg.typestore.types["test_msgs/msg/Mixed"]
    Header = reg.typestore.types["std_msgs/msg/Header"]
    Time = reg.typestore.types["builtin_interfaces/msg/Time"]
    with BagWriter(tmp_path / "mixed", registry=reg, fsync=False) as w:
        cid = w.add_topic("/mixed", "test_msgs/msg/Mixed")
        for i in range(20):
            msg = Mixed(
                header=Header(stamp=Time(sec=i, nanosec=1), frame_id="f" * (i % 5)),
                xyz=np.array([i, 2.0 * i, -i], dtype=np.float64),
                ragged=np.arange(i % 4, dtype=np.int16),
                name="x" * i,
                last=i,
            )
            w.write(cid, 1000 + i, reg.serialize(msg, "test_msgs/msg/Mixed"))
    r = BagReader(tmp_path / "mixed")
    fast, slow = r.topic_arrays("/mixed"), r.topic_arrays("/mixed", vectorized=False)
    assert fast["xyz"].shape == (20, 3)
    assert np.array_equal(fast["xyz"], np.stack(slow["xyz"]))
    assert all(np.array_equal(a, b) for a, b in zip(fast["ragged"], slow["ragged"]))
    assert np.array_equal(fast["last"], np.arange(20))
    assert list(fast["name"]) == ["x" * i for i in range(20)]


def test_topic_arrays_decoded_in_blocks_equal_the_one_piece_decode(tmp_path, bag, monkeypatch):
    """Blocks of 7 messages (reader.DECODE_BLOCK_MESSAGES) give the one-piece result: scalars, strings,
    a fixed array, and a sequence ragged in some blocks and of one length in others."""
    from rosbags.typesys import get_types_from_msg

    from gear_rattle_analysis.bag import reader as reader_module

    reg = registry(tmp_path)
    reg.typestore.register(get_types_from_msg("float64[2] xy\nint16[] seq\nstring name", "test_msgs/msg/Blocky"))
    Blocky = reg.typestore.types["test_msgs/msg/Blocky"]
    with BagWriter(tmp_path / "blocky", registry=reg, fsync=False) as w:
        cid = w.add_topic("/blocky", "test_msgs/msg/Blocky")
        for i in range(30):
            n = 2 if i < 14 else i % 3  # blocks 0-1: length 2 throughout; later blocks ragged
            w.write(cid, 1000 + i, reg.serialize(
                Blocky(xy=np.array([i, -i], dtype=np.float64), seq=np.arange(n, dtype=np.int16), name="n" * (i % 4)),
                "test_msgs/msg/Blocky"))
    whole_enc = BagReader(bag).topic_arrays("/encoder", ENCODER)
    whole_blk = BagReader(tmp_path / "blocky").topic_arrays("/blocky")
    monkeypatch.setattr(reader_module, "DECODE_BLOCK_MESSAGES", 7)
    enc = BagReader(bag).topic_arrays("/encoder", ENCODER)
    assert set(enc) == set(whole_enc)
    for key in enc:
        assert enc[key].dtype == whole_enc[key].dtype and np.array_equal(enc[key], whole_enc[key]), key
    blk = BagReader(tmp_path / "blocky").topic_arrays("/blocky")
    assert blk["xy"].shape == whole_blk["xy"].shape == (30, 2) and np.array_equal(blk["xy"], whole_blk["xy"])
    assert blk["seq"].dtype == whole_blk["seq"].dtype == object and len(blk["seq"]) == 30
    assert all(np.array_equal(a, b) and a.dtype == b.dtype for a, b in zip(blk["seq"], whole_blk["seq"]))
    assert list(blk["name"]) == list(whole_blk["name"]) == ["n" * (i % 4) for i in range(30)]
    # blocks that all hold one sequence length: still the 2-D array of the one-piece decode
    monkeypatch.setattr(reader_module, "DECODE_BLOCK_MESSAGES", 5)
    first = BagReader(tmp_path / "blocky")
    assert reader_module._concat_blocks([np.zeros((5, 2)), np.ones((3, 2))]).shape == (8, 2)
    assert first.topic_arrays("/blocky")["xy"].shape == (30, 2)


def _same_arrays(a: dict, b: dict) -> bool:
    """Same keys, shapes and values (the rosbags reference path gives int64 where the vectorised
    decoder keeps the field's own integer type)."""
    return set(a) == set(b) and all(
        a[k].shape == b[k].shape
        and (all(np.array_equal(x, y) for x, y in zip(a[k], b[k])) if a[k].dtype == object and a[k].ndim == 1
             and len(a[k]) and isinstance(a[k][0], np.ndarray) else np.array_equal(a[k], b[k]))
        for k in a)


def test_topic_arrays_streams_chunk_by_chunk_within_the_decoded_size(tmp_path, reg, monkeypatch):
    """The vectorised decoder reads the bag group by group into columns preallocated from the
    summary's count: its peak allocation (tracemalloc, which numpy reports to) stays within the
    decoded fields plus a few groups' bytes, where the topic's bytes alone (kept whole by the
    one-piece decode) are larger than the decoded fields; the result is the reference path's, also
    when the summary's count is short (columns grown) and with chunks overlapping in time."""
    import tracemalloc

    from gear_rattle_analysis.bag import flat
    from gear_rattle_analysis.bag import reader as reader_module

    monkeypatch.setattr(reader_module, "DECODE_BLOCK_MESSAGES", 2048)
    # at most 4 decoded chunks per thread held (the default of 16 is sized for real chunks of MBs; without
    # a window, one slow chunk let the others pile up: 5.6 MB over the decoded size here, once in 8)
    monkeypatch.setattr(flat, "DECODE_WINDOW_PER_THREAD", 4)
    n = 60_000
    payloads = [encoder_bytes(reg, i, "rig-frame") for i in range(64)]
    clock = FakeClock()
    with BagWriter(tmp_path / "long", registry=reg, max_chunk_interval_s=0.5, clock=clock, fsync=False) as w:
        cid = w.add_topic("/encoder", ENCODER)
        for i in range(n):
            clock.t = i * 1e-3
            w.write(cid, 1_000_000 + i * 1_000_000, payloads[i % 64], sequence=i)
    r = BagReader(tmp_path / "long")
    r.topic_arrays("/encoder", ENCODER)  # warm up (type registration)
    tracemalloc.start()
    try:
        fast = r.topic_arrays("/encoder", ENCODER)
        peak = tracemalloc.get_traced_memory()[1]
    finally:
        tracemalloc.stop()
    decoded = sum(v.nbytes for v in fast.values())
    buf, starts, ends, _, _ = r._topic_buffer("/encoder")
    assert buf.size > decoded  # what the one-piece decode held besides the decoded fields
    del buf
    assert peak < decoded + 3_000_000, (peak, decoded)
    slow = r.topic_arrays("/encoder", ENCODER, vectorized=False)
    assert _same_arrays(fast, slow)
    assert np.array_equal(fast["sequence"], np.arange(n) % 64) and fast["sequence"].dtype == np.uint32
    r.topics["/encoder"].message_count = 7  # a short count: the columns grow
    assert _same_arrays(r.topic_arrays("/encoder", ENCODER), slow)
    # chunks overlapping in time (log times out of order across chunks): sorted as the reference does
    clock = FakeClock()
    with BagWriter(tmp_path / "overlap", registry=reg, max_chunk_interval_s=0.01, clock=clock, fsync=False) as w:
        cid = w.add_topic("/encoder", ENCODER)
        for i in range(300):
            clock.t = i * 1e-3
            log = 5_000 + i if i % 50 else 10_000 - i  # one late stamp per chunk reaching into later chunks
            w.write(cid, log, payloads[i % 64], sequence=i)
    r = BagReader(tmp_path / "overlap")
    fast, slow = r.topic_arrays("/encoder", ENCODER), r.topic_arrays("/encoder", ENCODER, vectorized=False)
    assert np.all(np.diff(fast["log_time_ns"]) >= 0) and _same_arrays(fast, slow)
    few = r.topic_arrays("/encoder", ENCODER, fields=("sequence",))  # sorted by the times it does not return
    assert set(few) == {"sequence"} and np.array_equal(few["sequence"], slow["sequence"])


def test_topic_arrays_decodes_only_the_fields_asked_for(bag):
    """``fields`` keeps the named fields (the rest stepped over, strings and sequences included; the
    log and publish times only if named), with the values of the full decode; an unknown name is
    refused naming it and the type's fields."""
    r = BagReader(bag)
    full = r.topic_arrays("/encoder", ENCODER)
    for picked in (("driven_angle_rad",), ("header.frame_id", "counts_per_rev", "log_time_ns"),
                   ("header.stamp.nanosec", "publish_time_ns")):
        for vectorized in (True, False):
            few = r.topic_arrays("/encoder", ENCODER, fields=picked, vectorized=vectorized)
            assert set(few) == set(picked)
            assert all(np.array_equal(few[k], full[k]) for k in few), picked
    with pytest.raises(BagTypeError, match=r"topic /encoder: .*EncoderSample has no field drive_angle "
                                           r"\(fields: header.stamp.sec, .*driven_angle_rad, log_time_ns, publish_time_ns\)"):
        r.topic_arrays("/encoder", ENCODER, fields=("drive_angle",))


def test_fields_skip_strings_and_ragged_sequences(tmp_path):
    from rosbags.typesys import get_types_from_msg

    reg = registry(tmp_path)
    reg.typestore.register(get_types_from_msg("string name\nint16[] seq\nfloat64[] vals\nuint8 last",
                                              "test_msgs/msg/Skippy"))
    Skippy = reg.typestore.types["test_msgs/msg/Skippy"]
    with BagWriter(tmp_path / "skippy", registry=reg, fsync=False) as w:
        cid = w.add_topic("/s", "test_msgs/msg/Skippy")
        for i in range(40):
            w.write(cid, 1000 + i, reg.serialize(Skippy(name="q" * (i % 5), seq=np.arange(i % 3, dtype=np.int16),
                                                        vals=np.full(i % 4, 0.5 * i), last=i), "test_msgs/msg/Skippy"))
    r = BagReader(tmp_path / "skippy")
    assert np.array_equal(r.topic_arrays("/s", fields=("last",))["last"], np.arange(40))
    assert list(r.topic_arrays("/s", fields=("name",))["name"]) == ["q" * (i % 5) for i in range(40)]
    vals = r.topic_arrays("/s", fields=("vals",))["vals"]
    assert [list(v) for v in vals] == [[0.5 * i] * (i % 4) for i in range(40)]


def test_reader_errors_name_file_topic_reason(bag):
    r = BagReader(bag)
    with pytest.raises(BagTopicError, match=r"run1: topic /missing: not in bag \(topics: /encoder, /note\)"):
        r.topic_arrays("/missing")
    with pytest.raises(BagTypeError, match=r"topic /encoder: has type gear_rattle_msgs/msg/EncoderSample, expected "):
        r.topic_arrays("/encoder", "std_msgs/msg/String")
    with pytest.raises(BagNotFoundError, match="no such file"):
        BagReader(bag.parent / "nope")


def test_reader_detects_torn_and_corrupt_files(tmp_path, bag):
    torn = tmp_path / "torn"
    torn.mkdir()
    data = (bag / "run1_0.mcap").read_bytes()
    (torn / "metadata.yaml").write_text((bag / "metadata.yaml").read_text().replace("run1_0", "torn_0"))
    (torn / "torn_0.mcap").write_bytes(data[: len(data) // 2])
    with pytest.raises(BagCorruptError, match=r"torn_0.mcap: truncated or torn .*bag recover"):
        BagReader(torn)
    (torn / "metadata.yaml").unlink()
    with pytest.raises(BagCorruptError, match="metadata.yaml is missing"):
        BagReader(torn)
    # flip bytes inside the first chunk's compressed data: the CRC / decompression catches it
    flipped = tmp_path / "flipped"
    flipped.mkdir()
    (flipped / "metadata.yaml").write_text((bag / "metadata.yaml").read_text().replace("run1_0", "flipped_0"))
    raw = bytearray(data)
    first_chunk = raw.index(b"\x06", 8 + 9)  # header record is first; the next 0x06 opcode is the chunk
    for k in range(200, 240):
        raw[first_chunk + k] ^= 0xFF
    (flipped / "flipped_0.mcap").write_bytes(bytes(raw))
    with pytest.raises(BagCorruptError, match="corrupt chunk"):
        BagReader(flipped).topic_arrays("/encoder")
    bad_yaml = tmp_path / "badyaml"
    bad_yaml.mkdir()
    (bad_yaml / "badyaml_0.mcap").write_bytes(data)
    (bad_yaml / "metadata.yaml").write_text("rosbag2_bagfile_information: {version: 9}\n")
    with pytest.raises(BagCorruptError, match="missing key 'storage_identifier'"):
        BagReader(bad_yaml)


def test_truncated_cdr_message_is_reported(tmp_path, reg):
    with BagWriter(tmp_path / "short", registry=reg, fsync=False) as w:
        cid = w.add_topic("/encoder", ENCODER)
        w.write(cid, 1, encoder_bytes(reg, 1))
        w.write(cid, 2, encoder_bytes(reg, 2)[:30])
    with pytest.raises(BagCorruptError, match=r"topic /encoder: message #1 is shorter than its type needs"):
        BagReader(tmp_path / "short").topic_arrays("/encoder")


def test_writer_refuses_existing_and_unwritable(tmp_path, reg):
    (tmp_path / "exists").mkdir()
    with pytest.raises(BagExistsError, match="exists already"):
        BagWriter(tmp_path / "exists").open()
    (tmp_path / "afile").write_text("x")
    with pytest.raises(BagWriteError, match="cannot create bag"):
        BagWriter(tmp_path / "afile" / "bag").open()
    with pytest.raises(BagTypeError, match="not installed"):
        with BagWriter(tmp_path / "untyped", registry=reg) as w:
            w.add_topic("/x", "nonexistent_msgs/msg/Thing")


def _disk_of(monkeypatch, budget_bytes: int) -> dict:
    """Writes to the bag's storage file fail with ENOSPC once ``budget_bytes`` are written (a disk
    that fills up: the write that crosses the budget is written in part, then refused)."""
    import errno

    real_write = os.write
    state = {"written": 0, "fds": set()}
    real_init = writer_mod.StorageFile.__init__

    def init(self, path):
        real_init(self, path)
        state["fds"].add(self.fd)

    def write(fd, data):
        if fd not in state["fds"]:
            return real_write(fd, data)
        room = budget_bytes - state["written"]
        if room <= 0:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        n = real_write(fd, bytes(data[:room]))
        state["written"] += n
        return n

    monkeypatch.setattr(writer_mod.StorageFile, "__init__", init)
    monkeypatch.setattr(writer_mod.os, "write", write)
    return state


def test_disk_full_gives_bag_write_error_and_true_counts(tmp_path, reg, monkeypatch):
    _disk_of(monkeypatch, 60_000)
    w = BagWriter(tmp_path / "full", registry=reg, max_chunk_interval_s=None, fsync=False)
    w.open()
    cid = w.add_topic("/encoder", ENCODER)
    with pytest.raises(BagWriteError, match="No space left on device"):
        for i in range(10_000):
            w.write(cid, i, encoder_bytes(reg, i))
            if i % 100 == 99:
                w.flush()
    assert 0 < w.durable_message_count < w.message_count  # the chunk that failed is not counted
    assert w.durable_message_count % 100 == 0
    with pytest.raises(BagWriteError):  # stays failed, no crash, no metadata.yaml
        w.close()
    w.abort(cut_to_durable=True)
    monkeypatch.undo()
    mcap = tmp_path / "full" / "full_0.mcap"
    assert mcap.stat().st_size == w.durable_offset  # the partial chunk is cut away
    assert not (tmp_path / "full" / "metadata.yaml").exists()
    from gear_rattle_analysis.bag.recover import recover_bag

    report = recover_bag(tmp_path / "full", fsync=False)
    assert report.messages == w.durable_message_count and report.bytes_dropped == 0


def test_recover_refuses_a_bag_being_recorded(tmp_path, reg, capsys):
    from gear_rattle_analysis.bag import recover as recover_mod

    w = write_encoder_bag(tmp_path / "live", reg, 50, per_chunk_s=0.01, period_s=0.001, clock=FakeClock(), close=False)
    w.flush()
    assert writer_mod.is_open_for_writing(w.file_path)
    with pytest.raises(BagCorruptError, match="is being recorded"):
        BagReader(w.file_path)
    assert recover_mod.main([str(tmp_path / "live"), "--in-place"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "open for writing" in err[0] and "live_0.mcap" in err[0]
    assert not (tmp_path / "live.torn").exists() and (tmp_path / "live" / "live_0.mcap").exists()
    w.abort()  # as a killed recorder leaves it: the lock is gone, recovery goes ahead
    assert not writer_mod.is_open_for_writing(w.file_path)
    assert recover_mod.main([str(tmp_path / "live"), "--in-place", "--no-fsync"]) == 0
    assert BagReader(tmp_path / "live").topics["/encoder"].message_count == 50


def test_info_cli(bag, capsys, tmp_path):
    assert bag_info_mod.main([str(bag)]) == 0
    out = capsys.readouterr().out
    assert "run1_0.mcap" in out and "Messages:          550" in out
    assert "/encoder" in out and ENCODER in out and "100.00 Hz" in out
    assert bag_info_mod.main([str(bag), "--check", "--json"]) == 0
    info = yaml.safe_load(capsys.readouterr().out)
    assert info["message_count"] == 550 and info["duration_s"] == pytest.approx(4.99)
    from gear_rattle_analysis.bag.cli import main as bag_main

    assert bag_main(["info", str(bag)]) == 0 and "Messages:          550" in capsys.readouterr().out
    assert bag_main(["bogus"]) == 2 and "usage: rattle bag" in capsys.readouterr().err
    assert bag_info_mod.main([str(tmp_path / "missing")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "missing: no such file or directory" in err[0]
    torn = tmp_path / "torn"
    torn.mkdir()
    (torn / "torn_0.mcap").write_bytes((bag / "run1_0.mcap").read_bytes()[:3000])
    assert bag_info_mod.main([str(torn)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "rattle bag recover" in err[0]


def test_qos_roundtrip_v8_v9():
    q = writer_mod.normalize_qos_dict({"history": 1, "depth": 5, "reliability": 2, "durability": 1})
    assert q["history"] == "keep_last" and q["reliability"] == "best_effort" and q["durability"] == "transient_local"
    v8 = yaml.safe_load(writer_mod.qos_yaml([q], 8))
    assert v8[0]["reliability"] == 2 and v8[0]["history"] == 1
    assert struct.calcsize("<Q") == 8


def test_version_8_metadata_is_read_by_rosbags(tmp_path, reg):
    from rosbags.rosbag2 import Reader

    with BagWriter(tmp_path / "v8", registry=reg, version=8, fsync=False) as w:
        cid = w.add_topic("/encoder", ENCODER, qos=[writer_mod.default_qos_dict(10)])
        w.write(cid, 5, encoder_bytes(reg, 1))
    meta = yaml.safe_load((tmp_path / "v8" / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    qos_text = meta["topics_with_message_count"][0]["topic_metadata"]["offered_qos_profiles"]
    assert meta["version"] == 8 and isinstance(qos_text, str) and "reliability: 1" in qos_text
    with Reader(tmp_path / "v8") as r:
        (conn,) = r.connections
        assert conn.ext.offered_qos_profiles[0].depth == 10 and r.message_count == 1


def test_corrupt_summary_over_an_intact_data_section_is_scanned(bag, capsys):
    mcap = bag / "run1_0.mcap"
    reference = BagReader(bag).topic_arrays("/encoder", ENCODER)
    data = bytearray(mcap.read_bytes())
    summary_start = int.from_bytes(data[-8 - 20 : -8 - 12], "little")
    assert summary_start > 0
    data[summary_start + 1 : summary_start + 9] = (2**40).to_bytes(8, "little")  # first summary record's length
    mcap.write_bytes(bytes(data))
    reader = BagReader(bag)
    assert reader.indexes[0].scanned and "summary" in reader.indexes[0].scan_reason
    assert reader.message_count == 550
    again = reader.topic_arrays("/encoder", ENCODER)
    assert all(np.array_equal(again[k], reference[k]) for k in reference)
    assert bag_info_mod.main([str(bag), "--check"]) == 0
    assert "Index:             scan (" in capsys.readouterr().out
