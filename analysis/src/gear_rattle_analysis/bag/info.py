"""``bag info``: what a bag holds, in the spirit of ``ros2 bag info``.

Prints files, size, storage, ROS distro, duration, start and end, message count, and per
topic its type, count, mean rate and serialization format. A truncated or corrupt bag, a
missing bag or a wrong path gives one line on stderr naming the file and the reason (and
suggesting ``rattle bag recover`` where that helps) and exit status 2.

``--check`` also reads every chunk (decompression, CRC, record framing) instead of trusting
the summary, and compares the counts of ``metadata.yaml`` with the MCAP statistics.
"""

from __future__ import annotations

import argparse
import json
import sys
from dataclasses import asdict, dataclass, field
from datetime import UTC, datetime
from pathlib import Path
from typing import TYPE_CHECKING

from . import BagCorruptError, BagError

if TYPE_CHECKING:
    import os
    from collections.abc import Sequence

    from .reader import BagReader

__all__ = ["BagInfo", "TopicSummary", "bag_info", "format_info", "main"]


@dataclass
class TopicSummary:
    """One topic of :class:`BagInfo`."""

    name: str
    type: str
    count: int
    rate_hz: float
    serialization_format: str


@dataclass
class BagInfo:
    """Summary of a bag."""

    path: str
    files: list[str]
    size_bytes: int
    storage: str
    ros_distro: str
    version: int | None
    start_ns: int
    end_ns: int
    duration_s: float
    message_count: int
    compression: str
    topics: list[TopicSummary] = field(default_factory=list)
    checked: bool = False
    indexed_by: str = "summary"  # or "scan (<why>)"
    schemas: list[dict[str, object]] = field(default_factory=list)
    channels: list[dict[str, object]] = field(default_factory=list)
    attachments: list[dict[str, object]] = field(default_factory=list)
    metadata: list[dict[str, object]] = field(default_factory=list)


def bag_info(path: os.PathLike | str, *, check: bool = False) -> BagInfo:
    """Summarise a bag.

    Parameters
    ----------
    path : path-like
        Bag directory or ``.mcap`` file (of this suite, rosbag2 or any MCAP writer).
    check : bool, optional
        Read all chunks to verify them (slower).

    Returns
    -------
    BagInfo
        The summary, with every schema, channel, attachment and metadata record of the file.

    Raises
    ------
    BagError
        Missing, truncated or corrupt bag (one-line message).
    """
    from .reader import BagReader

    reader = BagReader(path)
    meta = reader.metadata
    if meta:
        meta_count = meta.get("message_count")
        if meta_count is not None and int(meta_count) != reader.message_count:
            raise BagCorruptError(
                reader.path,
                f"metadata.yaml says {meta_count} messages, the MCAP file holds "
                f"{reader.message_count}: run `rattle bag recover`",
            )
    if check:
        seen = sum(1 for _ in reader.raw_messages())
        if seen != reader.message_count:
            raise BagCorruptError(reader.path, f"chunks hold {seen} messages, statistics say {reader.message_count}")
    duration = reader.duration_ns / 1e9
    topics = []
    for t in sorted(reader.topics.values(), key=lambda t: t.name):
        rate = (t.message_count - 1) / duration if duration > 0 and t.message_count > 1 else 0.0
        topics.append(TopicSummary(t.name, t.msgtype or "(no schema)", t.message_count, rate, t.serialization_format))
    comps = set().union(*(ix.compressions for ix in reader.indexes))
    return BagInfo(
        path=str(reader.path),
        files=[f.name for f in reader.files],
        size_bytes=sum(f.stat().st_size for f in reader.files),
        storage="mcap",
        ros_distro=str(meta.get("ros_distro", "") or ""),
        version=meta.get("version"),
        start_ns=reader.start_ns if reader.message_count else 0,
        end_ns=reader.end_ns if reader.message_count else 0,
        duration_s=duration,
        message_count=reader.message_count,
        compression="/".join(sorted(comps)) or "none",
        topics=topics,
        checked=check,
        indexed_by=next((f"scan ({ix.scan_reason})" for ix in reader.indexes if ix.scanned), "summary"),
        **_records(reader),
    )


def _records(reader: BagReader) -> dict[str, list[dict[str, object]]]:
    """Schemas, channels, attachments and metadata records of the reader's files, JSON-ready."""
    counts: dict[tuple[int, int], int] = {}
    for ix_file, ix in enumerate(reader.indexes):
        counts.update({(ix_file, cid): n for cid, n in ix.counts.items()})
    return {
        "schemas": [{"file": fi, "id": sid, "name": s.name, "encoding": s.encoding, "size_bytes": len(s.data)}
                    for (fi, sid), s in sorted(reader.schemas.items())],
        "channels": [{"file": fi, "id": cid, "topic": c.topic, "message_encoding": c.message_encoding,
                      "schema_id": c.schema_id, "metadata": dict(c.metadata), "message_count": counts.get((fi, cid), 0)}
                     for (fi, cid), c in sorted(reader.channels.items())],
        "attachments": [{"file": fi, "name": a.name, "media_type": a.media_type, "log_time_ns": a.log_time_ns,
                         "create_time_ns": a.create_time_ns, "size_bytes": a.size_bytes}
                        for fi, a in reader.attachments],
        "metadata": [{"name": name, "metadata": dict(values)} for name, values in reader.metadata_records],
    }


def _human_size(n: float) -> str:
    for unit in ("B", "KiB", "MiB", "GiB"):
        if n < 1024 or unit == "GiB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1024
    return f"{n:.1f} GiB"


def _stamp(ns: int, known: bool) -> str:
    if not known:
        return "-"
    dt = datetime.fromtimestamp(ns / 1e9, tz=UTC)
    return f"{dt:%Y-%m-%d %H:%M:%S}.{ns % 1_000_000_000:09d} UTC ({ns // 1_000_000_000}.{ns % 1_000_000_000:09d})"


def format_info(info: BagInfo) -> str:
    """Format a :class:`BagInfo` as ``ros2 bag info`` does.

    Parameters
    ----------
    info : BagInfo
        Summary.

    Returns
    -------
    str
        Multi-line text.
    """
    lines = [
        f"Files:             {', '.join(info.files)}",
        f"Bag size:          {_human_size(info.size_bytes)} ({info.size_bytes} bytes)",
        f"Storage id:        {info.storage} (chunk compression: {info.compression})",
        f"ROS Distro:        {info.ros_distro or '-'} (metadata version {info.version if info.version else '-'})",
        f"Duration:          {info.duration_s:.9f}s",
        f"Start:             {_stamp(info.start_ns, info.message_count > 0)}",
        f"End:               {_stamp(info.end_ns, info.message_count > 0)}",
        f"Messages:          {info.message_count}",
    ]
    width = max((len(t.name) for t in info.topics), default=0)
    twidth = max((len(t.type) for t in info.topics), default=0)
    for i, t in enumerate(info.topics):
        head = "Topic information: " if i == 0 else " " * 19
        lines.append(
            f"{head}{t.name:<{width}} | {t.type:<{twidth}} | {t.count:>9} msgs | {t.rate_hz:10.2f} Hz | "
            f"{t.serialization_format}"
        )
    if not info.topics:
        lines.append("Topic information: (none)")
    for i, a in enumerate(info.attachments):
        head = "Attachments:       " if i == 0 else " " * 19
        lines.append(f"{head}{a['name']} | {a['media_type']} | {a['size_bytes']} bytes")
    for i, m in enumerate(info.metadata):
        head = "Metadata:          " if i == 0 else " " * 19
        lines.append(f"{head}{m['name']} ({len(m['metadata'])} keys)")
    if info.indexed_by != "summary":
        lines.append(f"Index:             {info.indexed_by}: the data section was read record by record")
    if info.checked:
        lines.append("Check:             all chunks read, CRCs and counts consistent")
    return "\n".join(lines)


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``rattle bag info BAG [--check] [--json]``.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 for a readable bag, 2 for a missing, truncated or corrupt one.
    """
    parser = argparse.ArgumentParser(prog="rattle bag info", description="Summarise a rosbag2 (MCAP) bag.")
    parser.add_argument("bag", help="bag directory or .mcap file")
    parser.add_argument("--check", action="store_true", help="read every chunk (CRC, framing, counts)")
    parser.add_argument("--json", action="store_true", help="print the summary as JSON")
    args = parser.parse_args(argv)
    try:
        info = bag_info(Path(args.bag), check=args.check)
    except BagError as exc:
        print(f"rattle bag info: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"rattle bag info: error: {args.bag}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps(asdict(info), indent=2))
    else:
        print(format_info(info))
    return 0


if __name__ == "__main__":
    sys.exit(main())
