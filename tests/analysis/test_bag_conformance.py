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

pytestmark = pytest.mark.skipif(not FILES, reason=f"MCAP conformance corpus not found at {CORPUS}")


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


def _ids(path: Path) -> str:
    return path.name


@pytest.mark.parametrize("mcap", FILES, ids=_ids)
def test_reader_gives_every_record(mcap):
    exp = _expected(mcap)
    reader = BagReader(mcap)
    got = _read_back(reader)
    assert reader.message_count == len(exp["messages"])
    assert got == exp
    per_topic: dict[str, int] = {}
    for topic, *_ in exp["messages"]:
        per_topic[topic] = per_topic.get(topic, 0) + 1
    assert {t: i.message_count for t, i in reader.topics.items() if i.message_count} == per_topic


@pytest.mark.parametrize("mcap", FILES, ids=_ids)
def test_bag_info_lists_every_record(mcap, capsys):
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


@pytest.mark.parametrize("mcap", FILES, ids=_ids)
def test_recover_keeps_every_record(mcap, tmp_path, capsys):
    exp = _expected(mcap)
    out = tmp_path / "out"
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
