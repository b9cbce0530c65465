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

from . import BagBusyError, BagCorruptError, BagError, BagExistsError, BagNotFoundError
from .index import (
    MCAP_MAGIC,
    OP_ATTACHMENT,
    OP_CHUNK,
    OP_DATA_END,
    OP_FOOTER,
    OP_HEADER,
    OP_MESSAGE,
    OP_METADATA,
    ChannelRecord,
    SchemaRecord,
    collect_definition,
    decode_chunk,
    iter_chunk_records,
    parse_attachment,
    parse_metadata,
)

if TYPE_CHECKING:
    from collections.abc import Iterator, Sequence

    from .writer import BagWriter

__all__ = ["RecoverReport", "ScanResult", "main", "recover_bag", "scan_mcap"]

_OPLEN = struct.Struct("<BQ")
_MSGHEAD = struct.Struct("<HIQQ")
_KNOWN_OPS = set(range(0x01, 0x10))
#: Records larger than this are taken as garbage (a torn length field), not as data.
MAX_RECORD = 2**32
#: The metadata record rosbag2 writes (the bag's own, rewritten by the recovered bag's writer).
ROSBAG2_METADATA = "rosbag2"


@dataclass
class ScanResult:
    """What a scan of one MCAP file found."""

    schemas: dict[int, SchemaRecord] = field(default_factory=dict)
    channels: dict[int, ChannelRecord] = field(default_factory=dict)
    attachments: list[tuple[str, str, int, int, bytes]] = field(default_factory=list)  # name, media, log, create, data
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    chunks_ok: int = 0
    chunks_bad: int = 0
    bad_chunk_offsets: list[int] = field(default_factory=list)
    bad_records: int = 0
    loose_messages: int = 0
    orphan_messages: int = 0
    channels_written: set[int] = field(default_factory=set)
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
    attachments: int = 0
    metadata: int = 0
    lost: list[str] = field(default_factory=list)

    def lines(self) -> list[str]:
        """Return the report as text lines.

        Returns
        -------
        list of str
            Human-readable summary: what was kept, then every loss (``lost:`` lines).
        """
        out = [
            f"recovered {self.messages} messages from {self.source} into {self.output}",
            f"  chunks kept: {self.chunks_ok}, dropped (corrupt): {self.chunks_dropped}, "
            f"torn tail dropped: {self.bytes_dropped} bytes ({self.stop_reason})",
            f"  attachments kept: {self.attachments}, metadata records kept: {self.metadata}",
        ]
        if self.messages:
            out.append(
                f"  time range: {self.start_ns} .. {self.end_ns} ns ({(self.end_ns - self.start_ns) / 1e9:.3f} s)"
            )
        for t, n in sorted(self.topics.items()):
            out.append(f"  {t}: {n}")
        out.extend(f"  lost: {text}" for text in self.lost)
        if self.was_complete:
            out.append("  note: the data section was complete (DataEnd present); summary, indexes and metadata rebuilt")
        return out


def _find_mcap(src: Path) -> Path:
    if not src.exists():
        raise BagNotFoundError(src, "no such file or directory")
    if src.is_file():
        return src
    mcaps = sorted([*src.glob("*.mcap"), *src.glob("*.mcap.zstd")])
    if not mcaps:
        raise BagNotFoundError(src, "no .mcap file in the directory: nothing to recover")
    if len(mcaps) > 1:
        names = ", ".join(m.name for m in mcaps)
        raise BagCorruptError(src, f"several .mcap files ({names}); split bags are not supported by recover")
    return mcaps[0]


def _chunk_messages(body: bytes, result: ScanResult) -> list[tuple[int, int, int, int, bytes]]:
    """The messages of a chunk (schemas and channels inside it collected); ValueError if corrupt."""
    _, _, data = decode_chunk(body)
    msgs: list[tuple[int, int, int, int, bytes]] = []
    for iop, ibody in iter_chunk_records(data):
        if iop == OP_MESSAGE:
            cid, seq, log, pub = _MSGHEAD.unpack_from(ibody, 0)
            msgs.append((cid, seq, log, pub, bytes(ibody[22:])))
        else:
            collect_definition(iop, ibody, result.schemas, result.channels)
    return msgs


def _top_level(op: int, body: bytes, result: ScanResult) -> tuple[int, int, int, int, bytes] | None:
    """A record outside chunks: collected into ``result``; a message is returned."""
    if op == OP_MESSAGE:
        cid, seq, log, pub = _MSGHEAD.unpack_from(body, 0)
        result.loose_messages += 1
        return cid, seq, log, pub, bytes(body[22:])
    if collect_definition(op, body, result.schemas, result.channels):
        return None
    if op == OP_ATTACHMENT:
        result.attachments.append(parse_attachment(body))
    elif op == OP_METADATA:
        name, values = parse_metadata(body)
        if name == ROSBAG2_METADATA:
            _read_custom_data(values, result)
        else:
            result.metadata.append((name, values))
    return None


def scan_mcap(path: Path, result: ScanResult) -> Iterator[tuple[int, int, int, int, bytes]]:
    """Scan an MCAP file and yield the messages of every intact record, in file order.

    Parameters
    ----------
    path : pathlib.Path
        The ``.mcap`` file.
    result : ScanResult
        Filled with schemas, channels, attachments, metadata and counters while iterating.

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
            if op in (OP_DATA_END, OP_FOOTER):
                result.complete = True
                result.stop_reason = "data end"
                break
            try:
                if op == OP_CHUNK:
                    msgs = _chunk_messages(body, result)
                    result.chunks_ok += 1
                    yield from msgs
                elif (msg := _top_level(op, body, result)) is not None:
                    yield msg
            except (ValueError, struct.error, UnicodeDecodeError):
                if op == OP_CHUNK:
                    result.chunks_bad += 1
                    result.bad_chunk_offsets.append(rec_pos)
                else:
                    result.bad_records += 1


def _read_custom_data(values: dict[str, str], result: ScanResult) -> None:
    try:
        meta = yaml.safe_load(values.get("serialized_metadata", "")) or {}
        custom = meta.get("custom_data") or {}
        result.custom_data.update({str(k): str(v) for k, v in custom.items()})
    except (yaml.YAMLError, AttributeError):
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
    fsync: bool = True,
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
    fsync : bool, optional
        ``fsync`` the output before it is renamed into place (a scratch copy may skip it).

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
    BagBusyError
        The bag is still being recorded (its writer holds the file's lock).
    """
    from .writer import BagWriter, is_open_for_writing

    src = Path(src)
    mcap_path = _find_mcap(src)
    if is_open_for_writing(mcap_path):
        raise BagBusyError(mcap_path, "is open for writing (a recording in progress holds its lock): "
                           "stop the recorder first, then recover what it leaves")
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
    writer = BagWriter(tmp, name=final.name, compression=compression, max_chunk_interval_s=None, fsync=fsync)
    try:
        writer.open()
        with _plain_mcap(mcap_path, tmp) as plain:
            messages, start, end = _copy_messages(scan_mcap(plain, result), result, writer)
        _copy_silent_channels(result, writer)
        if not (result.complete or result.channels or messages or result.attachments or result.metadata):
            raise BagCorruptError(
                mcap_path, f"nothing recoverable: no complete chunk, channel, attachment or metadata ({result.stop_reason})"
            )
        for name, media, log, create, data in result.attachments:
            writer.add_attachment(name, data, media_type=media, log_time_ns=log, create_time_ns=create)
        for name, values in result.metadata:
            writer.add_metadata(name, values)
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
        str(src), str(final), messages, counts, result.chunks_ok, result.chunks_bad, dropped, result.complete,
        result.stop_reason, start if messages else 0, end, len(result.attachments), len(result.metadata),
        _losses(result, dropped),
    )


def _copy_messages(messages: Iterator[tuple[int, int, int, int, bytes]], result: ScanResult,
                   writer: BagWriter) -> tuple[int, int, int]:
    """Write the scanned messages; returns ``(count, first log time, last log time)``."""
    out_channels: dict[int, int] = {}
    count, start, end = 0, 2**63 - 1, 0
    for cid, seq, log, pub, data in messages:
        out_cid = out_channels.get(cid)
        if out_cid is None:
            chan = result.channels.get(cid)
            if chan is None:
                result.orphan_messages += 1
                continue
            out_cid = out_channels[cid] = _add_channel(writer, chan, result)
        writer.write(out_cid, log, data, pub, seq)
        count += 1
        start, end = min(start, log), max(end, log)
    result.channels_written = set(out_channels)
    return count, start, end


def _add_channel(writer: BagWriter, chan: ChannelRecord, result: ScanResult) -> int:
    """The channel (and its schema) in the output, metadata copied as it is."""
    schema = result.schemas.get(chan.schema_id) if chan.schema_id else None
    return writer.add_topic(
        chan.topic,
        schema.name if schema is not None else "",
        definition=schema.data if schema is not None else b"",
        type_hash=chan.metadata.get("topic_type_hash", ""),
        qos=_qos_list(chan.metadata),
        serialization_format=chan.message_encoding,
        schema_encoding=schema.encoding if schema is not None else "",
        channel_metadata=chan.metadata,
    )


def _copy_silent_channels(result: ScanResult, writer: BagWriter) -> None:
    """Channels without messages are kept too, as rosbag2 keeps subscribed but silent topics."""
    for cid, chan in result.channels.items():
        if cid not in result.channels_written:
            _add_channel(writer, chan, result)


def _losses(result: ScanResult, torn_bytes: int) -> list[str]:
    """What the recovery could not keep, one text each."""
    lost = []
    if result.chunks_bad:
        offsets = ", ".join(str(o) for o in result.bad_chunk_offsets[:5])
        lost.append(f"{result.chunks_bad} corrupt chunks (at offsets {offsets}), their messages with them")
    if torn_bytes:
        lost.append(f"{torn_bytes} bytes of torn tail ({result.stop_reason})")
    if result.orphan_messages:
        lost.append(f"{result.orphan_messages} messages on channel ids that no Channel record defines")
    if result.bad_records:
        lost.append(f"{result.bad_records} corrupt records outside chunks")
    missing = sorted({c.schema_id for c in result.channels.values() if c.schema_id and c.schema_id not in result.schemas})
    if missing:
        lost.append(f"schema ids {missing} (referenced by channels, found nowhere): those channels kept without schema")
    return lost


class _plain_mcap:  # noqa: N801 - used as a context manager like a function
    """The MCAP file itself, or its decompressed copy when the storage file is zstd-compressed as a
    whole (rosbag2 file compression); a torn compressed file is decompressed as far as it goes."""

    def __init__(self, path: Path, workdir: Path) -> None:
        self.path, self.workdir, self.copy = path, workdir, None

    def __enter__(self) -> Path:
        with open(self.path, "rb") as fh:
            if fh.read(4) != b"\x28\xb5\x2f\xfd":
                return self.path
        import zstandard

        self.copy = self.workdir / (self.path.name + ".decompressed")
        with open(self.path, "rb") as src, open(self.copy, "wb") as dst:
            reader = zstandard.ZstdDecompressor().stream_reader(src, read_across_frames=True)
            try:
                while block := reader.read(2**20):
                    dst.write(block)
            except zstandard.ZstdError:
                pass  # torn: keep what decompressed
        return self.copy

    def __exit__(self, *exc: object) -> None:
        if self.copy is not None:
            self.copy.unlink(missing_ok=True)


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
    parser.add_argument("--no-fsync", action="store_true", help="do not fsync the output (scratch copies)")
    args = parser.parse_args(argv)
    try:
        report = recover_bag(args.bag, args.output, in_place=args.in_place, compression=args.compression,
                             fsync=not args.no_fsync)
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
