"""The bag tools on every file of the MCAP conformance corpus, compared with the records it lists.

The corpus (``shared/testdata/mcap-conformance`` beside the repository) holds the conformance
files of the MCAP specification: each ``NAME-FEATURES.mcap`` comes with a ``.json`` listing every
record the file holds, as the specification's reference readers see them. For each file,
:class:`BagReader`, ``bag info --json`` and ``bag recover`` (into a scratch directory, the result
read back) must give every message (topic, log and publish time, sequence, data bytes), schema,
channel, attachment and metadata record of the data section, or refuse the file with one line
and exit status 2; no file of the corpus is refused today.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gear_rattle_analysis.bag import info as info_mod
from gear_rattle_analysis.bag import recover as recover_mod
from gear_rattle_analysis.bag.reader import BagReader

REPO_ROOT = Path(__file__).resolve().parents[2]


def _corpus() -> Path:
    """``shared/testdata/mcap-conformance`` beside the repository (for a git worktree: beside the
    main checkout it belongs to)."""
    candidates = [REPO_ROOT.parent / "shared" / "testdata" / "mcap-conformance"]
    dot_git = REPO_ROOT / ".git"
    if dot_git.is_file() and dot_git.read_text().startswith("gitdir:"):
        main_checkout = Path(dot_git.read_text().split(":", 1)[1].strip()).parents[2]
        candidates.append(main_checkout.parent / "shared" / "testdata" / "mcap-conformance")
    return next((c for c in candidates if c.is_dir()), candidates[0])


CORPUS = _corpus()
FILES = sorted(CORPUS.glob("*/*.mcap")) if CORPUS.is_dir() else []
# one test per corpus folder (the files of a folder checked in a loop, every failing file named):
# a node id per file would be some 1,250 of them, too many for the rclpy-free runner's command line
GROUPS = sorted({f.parent.name for f in FILES})

pytestmark = pytest.mark.skipif(not FILES, reason=f"MCAP conformance corpus not found at {CORPUS}")


def _each_file(group: str, check) -> None:  # noqa: ANN001 - check(mcap) raises AssertionError
    failures = []
    for mcap in (f for f in FILES if f.parent.name == group):
        try:
            check(mcap)
        except AssertionError as exc:
            failures.append(f"{mcap.name}: {str(exc).splitlines()[0] if str(exc) else 'assertion failed'}")
    assert not failures, f"{len(failures)} files: " + "; ".join(failures[:10])


def _value(v: object) -> object:
    """A JSON field value as the file holds it: integers from strings, bytes from lists of decimals."""
    if isinstance(v, list):
        return bytes(int(x) for x in v)
    if isinstance(v, dict):
        return {str(k): _value(x) for k, x in v.items()}
    return v


def _expected(mcap: Path) -> dict[str, object]:
    """The records of the data section (before DataEnd), by kind, from the file's JSON."""
    records = json.loads(mcap.with_suffix(".json").read_text())["records"]
    data: list[tuple[str, dict]] = []
    for rec in records:
        if rec["type"] == "DataEnd":
            break
        data.append((rec["type"], {k: v for k, v in rec["fields"]}))
    schemas = {int(f["id"]): (f["name"], f["encoding"], _value(f["data"])) for t, f in data if t == "Schema"}
    channels = {int(f["id"]): (f["topic"], f["message_encoding"], int(f["schema_id"]), dict(f["metadata"]))
                for t, f in data if t == "Channel"}
    messages = sorted((channels[int(f["channel_id"])][0], int(f["log_time"]), int(f["publish_time"]),
                       int(f["sequence"]), _value(f["data"])) for t, f in data if t == "Message")
    attachments = sorted((f["name"], f["media_type"], int(f["log_time"]), int(f["create_time"]), _value(f["data"]))
                         for t, f in data if t == "Attachment")
    metadata = sorted((f["name"], sorted(f["metadata"].items())) for t, f in data if t == "Metadata")
    return {"schemas": schemas, "channels": channels, "messages": messages,
            "attachments": attachments, "metadata": metadata}


def _by_content(exp: dict) -> list[tuple]:
    """Channels as (topic, encoding, metadata, schema or None): what a rewrite must keep (ids may change)."""
    schemas = exp["schemas"]
    return sorted((t, enc, sorted(meta.items()), schemas.get(sid) if sid else None)
                  for t, enc, sid, meta in exp["channels"].values())


def _read_back(reader: BagReader, *, skip_metadata: tuple[str, ...] = ()) -> dict[str, object]:
    messages = sorted((m.topic, m.log_time_ns, m.publish_time_ns, m.sequence, m.data) for m in reader.raw_messages())
    schemas = {sid: (s.name, s.encoding, s.data) for (_, sid), s in reader.schemas.items()}
    channels = {cid: (c.topic, c.message_encoding, c.schema_id, dict(c.metadata)) for (_, cid), c in reader.channels.items()}
    attachments = sorted((a.name, a.media_type, a.log_time_ns, a.create_time_ns, data)
                         for a, data in reader.iter_attachments())
    metadata = sorted((name, sorted(values.items())) for name, values in reader.metadata_records
                      if name not in skip_metadata)
    return {"schemas": schemas, "channels": channels, "messages": messages,
            "attachments": attachments, "metadata": metadata}


@pytest.mark.parametrize("group", GROUPS)
def test_reader_gives_every_record(group):
    _each_file(group, _check_reader)


@pytest.mark.parametrize("group", GROUPS)
def test_bag_info_lists_every_record(group, capsys):
    _each_file(group, lambda mcap: _check_info(mcap, capsys))


@pytest.mark.parametrize("group", GROUPS)
def test_recover_keeps_every_record(group, tmp_path, capsys):
    _each_file(group, lambda mcap: _check_recover(mcap, tmp_path / mcap.stem, capsys))


def _check_reader(mcap: Path) -> None:
    exp = _expected(mcap)
    reader = BagReader(mcap)
    got = _read_back(reader)
    assert reader.message_count == len(exp["messages"])
    assert got == exp
    per_topic: dict[str, int] = {}
    for topic, *_ in exp["messages"]:
        per_topic[topic] = per_topic.get(topic, 0) + 1
    assert {t: i.message_count for t, i in reader.topics.items() if i.message_count} == per_topic


def _check_info(mcap: Path, capsys) -> None:  # noqa: ANN001 - pytest's capture fixture
    exp = _expected(mcap)
    assert info_mod.main([str(mcap), "--check", "--json"]) == 0
    info = json.loads(capsys.readouterr().out)
    assert info["message_count"] == len(exp["messages"])
    assert {(s["id"], s["name"], s["encoding"], s["size_bytes"]) for s in info["schemas"]} == {
        (sid, name, enc, len(data)) for sid, (name, enc, data) in exp["schemas"].items()}
    counts: dict[int, int] = {}
    for topic, *_ in exp["messages"]:
        cid = next(c for c, ch in exp["channels"].items() if ch[0] == topic)
        counts[cid] = counts.get(cid, 0) + 1
    assert {(c["id"], c["topic"], c["message_encoding"], c["schema_id"], json.dumps(c["metadata"], sort_keys=True),
             c["message_count"]) for c in info["channels"]} == {
        (cid, t, enc, sid, json.dumps(meta, sort_keys=True), counts.get(cid, 0))
        for cid, (t, enc, sid, meta) in exp["channels"].items()}
    assert sorted((a["name"], a["media_type"], a["log_time_ns"], a["create_time_ns"], a["size_bytes"])
                  for a in info["attachments"]) == [(n, m, lt, ct, len(d)) for n, m, lt, ct, d in exp["attachments"]]
    assert sorted((m["name"], sorted(m["metadata"].items())) for m in info["metadata"]) == exp["metadata"]


def _check_recover(mcap: Path, out: Path, capsys) -> None:  # noqa: ANN001 - pytest's capture fixture
    exp = _expected(mcap)
    assert recover_mod.main([str(mcap), "-o", str(out), "--no-fsync"]) == 0
    report = capsys.readouterr().out
    assert f"recovered {len(exp['messages'])} messages" in report
    assert "lost:" not in report
    reader = BagReader(out)
    got = _read_back(reader, skip_metadata=(recover_mod.ROSBAG2_METADATA,))
    assert got["messages"] == exp["messages"]
    assert got["attachments"] == exp["attachments"]
    assert got["metadata"] == exp["metadata"]
    assert sorted(got["schemas"].values()) == sorted(exp["schemas"].values())
    assert _by_content(got) == _by_content(exp)


# -- rosbag2 cases -------------------------------------------------------------------------------
def _bag_with(tmp: Path, name: str, topics: list[tuple[str, str, str]], messages: list[tuple[int, int, bytes]]) -> Path:
    """A bag written by the suite's writer: ``topics`` = (topic, type, serialization format),
    ``messages`` = (topic index, log time, data)."""
    from gear_rattle_analysis.bag.writer import BagWriter, TypeRegistry

    writer = BagWriter(tmp / name, registry=TypeRegistry(prefixes=[]), max_chunk_interval_s=None, fsync=False)
    with writer:
        ids = [writer.add_topic(t, typ, serialization_format=fmt) for t, typ, fmt in topics]
        for k, log, data in messages:
            writer.write(ids[k], log, data)
    return tmp / name


def test_empty_schema_is_a_type_without_fields(tmp_path):
    from gear_rattle_analysis.bag.writer import TypeRegistry

    empty = bytes(TypeRegistry(prefixes=[]).serialize(TypeRegistry(prefixes=[]).typestore.types[
        "std_msgs/msg/Empty"](), "std_msgs/msg/Empty"))
    bag = _bag_with(tmp_path, "empty", [("/tick", "std_msgs/msg/Empty", "cdr")], [(0, 10 + i, empty) for i in range(3)])
    reader = BagReader(bag)  # decodes with the bag's own schemas only (no store, nothing installed)
    assert [s.data for s in reader.schemas.values()] == [b""]
    arrays = reader.topic_arrays("/tick", "std_msgs/msg/Empty")
    assert list(arrays["log_time_ns"]) == [10, 11, 12]
    assert [type(m).__name__ for _, _, m in reader.messages()] == ["std_msgs__msg__Empty"] * 3


def _file_compressed(bag: Path) -> Path:
    """The bag as ``ros2 bag record --compression-mode file --compression-format zstd`` leaves it:
    the storage file zstd-compressed as a whole, ``.mcap.zstd``, named so in metadata.yaml."""
    import yaml
    import zstandard

    mcap = next(bag.glob("*.mcap"))
    packed = mcap.with_name(mcap.name + ".zstd")
    packed.write_bytes(zstandard.ZstdCompressor().compress(mcap.read_bytes()))
    mcap.unlink()
    meta_path = bag / "metadata.yaml"
    doc = yaml.safe_load(meta_path.read_text())
    info = doc["rosbag2_bagfile_information"]
    info.update(compression_format="zstd", compression_mode="FILE", relative_file_paths=[packed.name])
    info["files"][0]["path"] = packed.name
    meta_path.write_text(yaml.safe_dump(doc, sort_keys=False))
    return packed


def test_file_compressed_bag_reads_and_recovers(tmp_path, capsys):
    from gear_rattle_analysis.bag.writer import TypeRegistry

    reg = TypeRegistry(prefixes=[])
    datas = [bytes(reg.serialize(reg.typestore.types["std_msgs/msg/UInt32"](data=i), "std_msgs/msg/UInt32"))
             for i in range(50)]
    bag = _bag_with(tmp_path, "packed", [("/n", "std_msgs/msg/UInt32", "cdr")],
                    [(0, 1000 + i, d) for i, d in enumerate(datas)])
    _file_compressed(bag)
    assert list(BagReader(bag).topic_arrays("/n")["data"]) == list(range(50))
    assert info_mod.main([str(bag), "--check"]) == 0
    assert "packed_0.mcap.zstd" in capsys.readouterr().out
    assert recover_mod.main([str(bag), "-o", str(tmp_path / "out"), "--no-fsync"]) == 0
    assert list(BagReader(tmp_path / "out").topic_arrays("/n")["data"]) == list(range(50))


def test_serialization_other_than_cdr_is_not_decoded_as_cdr(tmp_path, capsys):
    from gear_rattle_analysis.bag import BagTypeError

    payload = [b'{"data": "a"}', b'{"data": "b"}']
    bag = _bag_with(tmp_path, "json", [("/text", "std_msgs/msg/String", "json")],
                    [(0, 5 + i, p) for i, p in enumerate(payload)])
    reader = BagReader(bag)
    with pytest.raises(BagTypeError, match="serialization format is 'json', not cdr"):
        reader.topic_arrays("/text")
    with pytest.raises(BagTypeError, match="not cdr"):
        list(reader.messages())
    assert [m.data for m in reader.raw_messages()] == payload  # passed through untouched
    assert info_mod.main([str(bag)]) == 0
    assert "| json" in capsys.readouterr().out


def test_sim_time_bag_starting_at_zero_shows_its_start(tmp_path, capsys):
    from gear_rattle_analysis.bag.writer import TypeRegistry

    reg = TypeRegistry(prefixes=[])
    data = bytes(reg.serialize(reg.typestore.types["std_msgs/msg/UInt32"](data=1), "std_msgs/msg/UInt32"))
    bag = _bag_with(tmp_path, "sim", [("/n", "std_msgs/msg/UInt32", "cdr")], [(0, 0, data), (0, 2_000_000, data)])
    assert info_mod.main([str(bag)]) == 0
    out = capsys.readouterr().out
    assert "Start:             1970-01-01 00:00:00.000000000 UTC (0.000000000)" in out
    assert "End:               1970-01-01 00:00:00.002000000 UTC (0.002000000)" in out


# -- damaged files ---------------------------------------------------------------------------------
def _damaged(data: bytes, rng) -> bytes:  # noqa: ANN001 - random.Random
    """``data`` cut short, with bytes overwritten, or with bytes inserted (one of the three)."""
    b = bytearray(data)
    kind = rng.randrange(3)
    if kind == 0:
        return bytes(b[: rng.randrange(len(b))])
    if kind == 1:
        for _ in range(3):
            b[rng.randrange(len(b))] = rng.randrange(256)
        return bytes(b)
    i = rng.randrange(len(b))
    b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randrange(1, 20)))
    return bytes(b)


@pytest.mark.parametrize("group", GROUPS)
def test_damaged_files_are_read_or_refused_in_one_line(group, tmp_path):
    """Every corpus file damaged three ways (seeded): the reader raises only BagError, ``bag info
    --check`` and ``bag recover`` exit 0, or 2 with exactly one line on stderr; no traceback."""
    import contextlib
    import io
    import random

    from gear_rattle_analysis.bag import BagError

    rng = random.Random(group)

    def check(mcap: Path) -> None:
        for k in range(3):
            path = tmp_path / f"{mcap.stem}-{k}.mcap"
            path.write_bytes(_damaged(mcap.read_bytes(), rng))
            try:
                reader = BagReader(path)
                list(reader.raw_messages())
                list(reader.iter_attachments())
            except BagError:
                pass
            for argv in ([str(path), "--check"], [str(path), "-o", str(tmp_path / f"{path.stem}-out"), "--no-fsync"]):
                err = io.StringIO()
                with contextlib.redirect_stdout(io.StringIO()), contextlib.redirect_stderr(err):
                    rc = (info_mod if "--check" in argv else recover_mod).main(argv)
                assert rc in (0, 2), (path.name, argv, rc)
                assert rc == 0 or len(err.getvalue().strip().splitlines()) == 1, (path.name, err.getvalue())

    _each_file(group, check)
