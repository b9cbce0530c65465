"""``bag recover``: rebuild a readable bag from what a killed recorder left on disk.

After SIGKILL or power loss the MCAP file ends somewhere inside a chunk (or its message
indexes), has no summary and no footer, and the bag has no ``metadata.yaml``. Everything up to
the last complete chunk is intact: the recorder writes and fsyncs a chunk at the latest every
``max_chunk_interval_s`` (see :mod:`gear_rattle_analysis.bag.writer`).

Recovery scans the data section record by record from the start:

- Schema and Channel records (in chunks or outside) are collected;
- a Chunk is kept when it is complete, decompresses to its stated size and matches its CRC;
  a complete but corrupt chunk (bit rot) is dropped and the scan goes on behind it, because
  the record framing tells where the next record starts;
- the scan stops at the torn tail (a record header or body running past the end of the file,
  or an impossible opcode), at DataEnd, or at the footer.

The kept messages are written to a new bag through :class:`~gear_rattle_analysis.bag.writer.BagWriter`
(full summary, chunk and message indexes, statistics, ``metadata.yaml``), in a temporary
directory renamed to the output name only when complete, so that a half-written recovery
never looks like a bag. The source is never modified unless ``--in-place`` is given, and then
it is kept as ``<BAG>.torn``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import struct
import sys
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import yaml

from . import BagCorruptError, BagError, BagExistsError, BagNotFoundError
from .reader import (
    MCAP_MAGIC,
    OP_CHANNEL,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_METADATA,
    OP_SCHEMA,
    decode_chunk,
    iter_chunk_records,
    parse_channel,
    parse_schema,
)

if TYPE_CHECKING:
    from collections.abc import Iterator, Sequence

__all__ = ["RecoverReport", "main", "recover_bag", "scan_mcap"]

_OPLEN = struct.Struct("<BQ")
_MSGHEAD = struct.Struct("<HIQQ")
_KNOWN_OPS = set(range(0x01, 0x10))
#: Records larger than this are taken as garbage (a torn length field), not as data.
MAX_RECORD = 2**32


@dataclass
class ScanResult:
    """What a scan of one MCAP file found."""

    schemas: dict[int, tuple[str, str, bytes]] = field(default_factory=dict)
    channels: dict[int, tuple[int, str, str, dict[str, str]]] = field(default_factory=dict)
    chunks_ok: int = 0
    chunks_bad: int = 0
    bad_chunk_offsets: list[int] = field(default_factory=list)
    loose_messages: int = 0
    orphan_messages: int = 0
    complete: bool = False
    data_end_offset: int = 0
    file_size: int = 0
    stop_reason: str = ""
    custom_data: dict[str, str] = field(default_factory=dict)


@dataclass
class RecoverReport:
    """Outcome of a recovery."""

    source: str
    output: str
    messages: int
    topics: dict[str, int]
    chunks_ok: int
    chunks_dropped: int
    bytes_dropped: int
    was_complete: bool
    stop_reason: str
    start_ns: int
    end_ns: int

    def lines(self) -> list[str]:
        """Return the report as text lines.

        Returns
        -------
        list of str
            Human-readable summary.
        """
        out = [
            f"recovered {self.messages} messages from {self.source} into {self.output}",
            f"  chunks kept: {self.chunks_ok}, dropped (corrupt): {self.chunks_dropped}, "
            f"torn tail dropped: {self.bytes_dropped} bytes ({self.stop_reason})",
        ]
        if self.messages:
            out.append(
                f"  time range: {self.start_ns} .. {self.end_ns} ns ({(self.end_ns - self.start_ns) / 1e9:.3f} s)"
            )
        for t, n in sorted(self.topics.items()):
            out.append(f"  {t}: {n}")
        if self.was_complete:
            out.append("  note: the data section was complete (DataEnd present); summary, indexes and metadata rebuilt")
        return out


def _find_mcap(src: Path) -> Path:
    if not src.exists():
        raise BagNotFoundError(src, "no such file or directory")
    if src.is_file():
        return src
    mcaps = sorted(src.glob("*.mcap"))
    if not mcaps:
        raise BagNotFoundError(src, "no .mcap file in the directory: nothing to recover")
    if len(mcaps) > 1:
        names = ", ".join(m.name for m in mcaps)
        raise BagCorruptError(src, f"several .mcap files ({names}); split bags are not supported by recover")
    return mcaps[0]


def scan_mcap(path: Path, result: ScanResult) -> Iterator[tuple[int, int, int, int, bytes]]:
    """Scan an MCAP file and yield the messages of every intact record, in file order.

    Parameters
    ----------
    path : pathlib.Path
        The ``.mcap`` file.
    result : ScanResult
        Filled with schemas, channels and counters while iterating.

    Yields
    ------
    tuple
        ``(channel_id, sequence, log_time_ns, publish_time_ns, data)``.

    Raises
    ------
    BagCorruptError
        Not an MCAP file (bad magic or header).
    """
    size = path.stat().st_size
    result.file_size = size
    with open(path, "rb") as fh:
        magic = fh.read(8)
        if magic != MCAP_MAGIC:
            raise BagCorruptError(path, "not an MCAP file (bad magic): cannot recover")
        pos = 8
        first = True
        while True:
            head = fh.read(9)
            if len(head) < 9:
                result.stop_reason = "end of file" if not head else "torn record header at end of file"
                break
            op, length = _OPLEN.unpack(head)
            if first and op != OP_HEADER:
                raise BagCorruptError(path, f"first record has opcode {op:#x}, not Header: cannot recover")
            first = False
            if op not in _KNOWN_OPS or length > MAX_RECORD or pos + 9 + length > size:
                result.stop_reason = (
                    f"torn {'record' if op in _KNOWN_OPS else 'garbage'} at offset {pos} "
                    f"(opcode {op:#x}, {length} bytes, {size - pos} left)"
                )
                break
            body = fh.read(length)
            if len(body) < length:
                result.stop_reason = f"torn record at offset {pos}"
                break
            rec_pos = pos
            pos += 9 + length
            result.data_end_offset = pos
            if op == OP_CHUNK:
                try:
                    _, _, data = decode_chunk(body)
                    msgs: list[tuple[int, int, int, int, bytes]] = []
                    for iop, ibody in iter_chunk_records(data):
                        if iop == OP_MESSAGE:
                            cid, seq, log, pub = _MSGHEAD.unpack_from(ibody, 0)
                            msgs.append((cid, seq, log, pub, bytes(ibody[22:])))
                        elif iop == OP_SCHEMA:
                            sid, name, enc, sdata = parse_schema(ibody)
                            result.schemas.setdefault(sid, (name, enc, sdata))
                        elif iop == OP_CHANNEL:
                            cid, sid, topic, enc, meta = parse_channel(ibody)
                            result.channels.setdefault(cid, (sid, topic, enc, meta))
                except (ValueError, struct.error, UnicodeDecodeError):
                    result.chunks_bad += 1
                    result.bad_chunk_offsets.append(rec_pos)
                    continue
                result.chunks_ok += 1
                yield from msgs
            elif op == OP_MESSAGE:
                try:
                    cid, seq, log, pub = _MSGHEAD.unpack_from(body, 0)
                except struct.error:
                    continue
                result.loose_messages += 1
                yield cid, seq, log, pub, bytes(body[22:])
            elif op == OP_SCHEMA:
                try:
                    sid, name, enc, sdata = parse_schema(body)
                except (ValueError, struct.error, UnicodeDecodeError):
                    continue
                result.schemas.setdefault(sid, (name, enc, sdata))
            elif op == OP_CHANNEL:
                try:
                    cid, sid, topic, enc, meta = parse_channel(body)
                except (ValueError, struct.error, UnicodeDecodeError):
                    continue
                result.channels.setdefault(cid, (sid, topic, enc, meta))
            elif op == OP_METADATA:
                _read_custom_data(body, result)
            elif op in (OP_DATA_END, OP_FOOTER):
                result.complete = True
                result.stop_reason = "data end"
                break


def _read_custom_data(body: bytes, result: ScanResult) -> None:
    from .reader import _string

    try:
        name, pos = _string(body, 0)
        if name != "rosbag2":
            return
        (n,) = struct.unpack_from("<I", body, pos)
        pos += 4
        end = pos + n
        while pos < end:
            key, pos = _string(body, pos)
            val, pos = _string(body, pos)
            if key == "serialized_metadata":
                meta = yaml.safe_load(val) or {}
                custom = meta.get("custom_data") or {}
                result.custom_data.update({str(k): str(v) for k, v in custom.items()})
    except (ValueError, struct.error, UnicodeDecodeError, yaml.YAMLError, AttributeError):
        return


def _qos_list(meta: dict[str, str]) -> list[dict[str, Any]]:
    text = meta.get("offered_qos_profiles", "")
    if not text:
        return []
    try:
        items = yaml.safe_load(text)
    except yaml.YAMLError:
        return []
    return [x for x in items if isinstance(x, dict)] if isinstance(items, list) else []


def recover_bag(
    src: os.PathLike | str,
    output: os.PathLike | str | None = None,
    *,
    in_place: bool = False,
    compression: str = "zstd",
) -> RecoverReport:
    """Rebuild a complete bag from a torn one.

    Parameters
    ----------
    src : path-like
        Bag directory (or a bare ``.mcap`` file) to recover.
    output : path-like, optional
        Output bag directory; default ``<src>_recovered`` beside the source.
    in_place : bool, optional
        Replace ``src`` by the recovered bag, keeping the original as ``<src>.torn``.
    compression : str, optional
        Chunk compression of the output.

    Returns
    -------
    RecoverReport
        What was kept and dropped.

    Raises
    ------
    BagNotFoundError
        No source.
    BagExistsError
        The output exists.
    BagCorruptError
        Not an MCAP file, or nothing recoverable.
    """
    from .writer import BagWriter

    src = Path(src)
    mcap_path = _find_mcap(src)
    base = src if src.is_dir() else src.with_suffix("")
    if in_place:
        if not src.is_dir():
            raise BagError(src, "--in-place needs a bag directory")
        final = src
        backup = src.with_name(src.name + ".torn")
        if backup.exists():
            raise BagExistsError(backup, "backup of an earlier in-place recovery exists; move it away first")
    else:
        final = Path(output) if output is not None else base.with_name(base.name + "_recovered")
        if final.exists():
            raise BagExistsError(final, "exists already; choose another --output")
    tmp = final.with_name(f".{final.name}.recovering-{os.getpid()}")
    if tmp.exists():
        shutil.rmtree(tmp)
    result = ScanResult()
    writer = BagWriter(tmp, name=final.name, compression=compression, max_chunk_interval_s=None, fsync=True)
    topics: dict[int, int] = {}
    messages = 0
    start, end = 2**63 - 1, 0
    try:
        writer.open()
        for cid, seq, log, pub, data in scan_mcap(mcap_path, result):
            out_cid = topics.get(cid)
            if out_cid is None:
                chan = result.channels.get(cid)
                if chan is None:
                    result.orphan_messages += 1
                    continue
                sid, topic, enc, meta = chan
                name, senc, sdata = result.schemas.get(sid, ("", "", b""))
                if not name:
                    result.orphan_messages += 1
                    continue
                out_cid = writer.add_topic(
                    topic,
                    name,
                    definition=sdata.decode("utf-8", "replace"),
                    type_hash=meta.get("topic_type_hash", ""),
                    qos=_qos_list(meta),
                    serialization_format=enc,
                    schema_encoding=senc or "ros2msg",
                )
                topics[cid] = out_cid
            writer.write(out_cid, log, data, pub, seq)
            messages += 1
            start, end = min(start, log), max(end, log)
        # Channels without messages are kept too, as rosbag2 keeps subscribed but silent topics.
        for cid, (sid, topic, enc, meta) in result.channels.items():
            if cid not in topics and sid in result.schemas:
                name, senc, sdata = result.schemas[sid]
                writer.add_topic(
                    topic,
                    name,
                    definition=sdata.decode("utf-8", "replace"),
                    type_hash=meta.get("topic_type_hash", ""),
                    qos=_qos_list(meta),
                    serialization_format=enc,
                    schema_encoding=senc or "ros2msg",
                )
        if not result.channels and not messages:
            raise BagCorruptError(
                mcap_path, f"nothing recoverable: no complete chunk or channel ({result.stop_reason})"
            )
        writer.custom_data.update(result.custom_data)
        writer.custom_data["recovered_from"] = str(mcap_path)
        writer.close()
        if in_place:
            os.replace(src, src.with_name(src.name + ".torn"))
        os.replace(tmp, final)
    except BaseException:
        writer.abort()
        shutil.rmtree(tmp, ignore_errors=True)
        raise
    counts = {t.topic: t.count for t in writer.topics.values()}
    dropped = result.file_size - result.data_end_offset if not result.complete else 0
    return RecoverReport(
        str(src),
        str(final),
        messages,
        counts,
        result.chunks_ok,
        result.chunks_bad,
        dropped,
        result.complete,
        result.stop_reason,
        start if messages else 0,
        end,
    )


def main(argv: Sequence[str] | None = None) -> int:
    """Command line: ``rattle bag recover BAG [--output OUT | --in-place]``.

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        0 on success, 2 when the bag cannot be recovered (one line on stderr).
    """
    parser = argparse.ArgumentParser(
        prog="rattle bag recover",
        description="Rebuild a readable bag from a torn recording (after SIGKILL, power loss, disk full).",
    )
    parser.add_argument("bag", help="bag directory (or .mcap file) to recover")
    group = parser.add_mutually_exclusive_group()
    group.add_argument("-o", "--output", help="output bag directory (default: BAG_recovered)")
    group.add_argument("--in-place", action="store_true", help="replace BAG, keep the original as BAG.torn")
    parser.add_argument("--compression", choices=["zstd", "lz4", "none"], default="zstd")
    args = parser.parse_args(argv)
    try:
        report = recover_bag(args.bag, args.output, in_place=args.in_place, compression=args.compression)
    except BagError as exc:
        print(f"rattle bag recover: error: {exc}", file=sys.stderr)
        return 2
    except OSError as exc:
        print(f"rattle bag recover: error: {args.bag}: {exc.strerror or exc}", file=sys.stderr)
        return 2
    print("\n".join(report.lines()))
    return 0


if __name__ == "__main__":
    sys.exit(main())
