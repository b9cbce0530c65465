"""Where the records of an MCAP file are: the summary's chunk indexes, or a scan of the data section.

:func:`index_mcap` gives a :class:`FileIndex` of one MCAP file: its schemas, channels, message
counts per channel, time range, attachments and metadata records, and the *spans* that hold its
messages (a Chunk record, or a run of messages written outside chunks). Readers then read the
spans they need and nothing else.

Fast path: a file whose summary holds statistics, a chunk index for every chunk and every channel
and schema the statistics name (what this suite's writer and rosbag2 write) is indexed from the
summary; only the stretches of the data section between the indexed chunks are walked record by
record (record headers only: a few reads), to find messages, attachments and metadata outside
chunks. Any other file (no summary, no statistics, no chunk index, channels only inside chunks,
messages outside chunks) is scanned: every top-level record of the data section is visited, and
chunks are decompressed where the message indexes behind them do not give the counts or where
schemas and channels are only found inside them. Counts always describe what the spans deliver.
"""

from __future__ import annotations

import struct
import zlib
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, BinaryIO

from . import BagCorruptError

if TYPE_CHECKING:
    from collections.abc import Iterator
    from pathlib import Path

__all__ = [
    "MCAP_MAGIC",
    "AttachmentRecord",
    "ChannelRecord",
    "FileIndex",
    "SchemaRecord",
    "Span",
    "collect_definition",
    "decode_chunk",
    "index_mcap",
    "iter_chunk_records",
    "parse_attachment",
    "parse_channel",
    "parse_metadata",
    "parse_schema",
    "read_attachment",
]

MCAP_MAGIC = b"\x89MCAP0\r\n"
OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_CHUNK_INDEX, OP_ATTACHMENT, OP_METADATA, OP_DATA_END = 0x07, 0x08, 0x09, 0x0C, 0x0F

_OPLEN = struct.Struct("<BQ")
_MSGHEAD = struct.Struct("<HIQQ")
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")
_CHUNKHEAD = struct.Struct("<QQQI")
_FOOTER_RECORD_BYTES = 9 + 20

#: Loose messages (outside chunks) are grouped into spans of about this many bytes.
LOOSE_SPAN_BYTES = 4 * 2**20


@dataclass(frozen=True)
class SchemaRecord:
    """An MCAP Schema: name, encoding (``ros2msg``, ``ros2idl``, ...) and data (may be empty)."""

    name: str
    encoding: str
    data: bytes


@dataclass(frozen=True)
class ChannelRecord:
    """An MCAP Channel: schema id (0: no schema), topic, message encoding, metadata."""

    schema_id: int
    topic: str
    message_encoding: str
    metadata: dict[str, str]


@dataclass(frozen=True)
class AttachmentRecord:
    """An MCAP Attachment, its data left on disk (:func:`read_attachment` reads it)."""

    name: str
    media_type: str
    log_time_ns: int
    create_time_ns: int
    size_bytes: int
    record_offset: int
    record_length: int


@dataclass
class Span:
    """Messages to read: a Chunk record (``chunk``) or a run of top-level records outside chunks.

    ``offset`` and ``length`` cover the whole Chunk record (opcode and length included) or the
    raw records of the run.
    """

    start_ns: int
    end_ns: int
    offset: int
    length: int
    chunk: bool


@dataclass
class FileIndex:
    """What :func:`index_mcap` found in one MCAP file."""

    schemas: dict[int, SchemaRecord] = field(default_factory=dict)
    channels: dict[int, ChannelRecord] = field(default_factory=dict)
    counts: dict[int, int] = field(default_factory=dict)
    spans: list[Span] = field(default_factory=list)
    attachments: list[AttachmentRecord] = field(default_factory=list)
    metadata: list[tuple[str, dict[str, str]]] = field(default_factory=list)
    start_ns: int = 0
    end_ns: int = 0
    compressions: set[str] = field(default_factory=set)
    statistics_count: int | None = None
    scan_reason: str = ""  # why the data section was scanned ('' : indexed from the summary)

    @property
    def scanned(self) -> bool:
        """bool: the data section was scanned (the summary was missing, incomplete or corrupt)."""
        return bool(self.scan_reason)

    @property
    def message_count(self) -> int:
        """int: messages the spans hold."""
        return sum(self.counts.values())


# -- record bodies -----------------------------------------------------------------------------
def _string(buf: bytes | memoryview, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    if pos + n > len(buf):
        raise ValueError("string runs past record end")
    return bytes(buf[pos : pos + n]).decode("utf-8"), pos + n


def _string_map(buf: bytes | memoryview, pos: int) -> tuple[dict[str, str], int]:
    (n,) = _U32.unpack_from(buf, pos)
    pos += 4
    end = pos + n
    if end > len(buf):
        raise ValueError("map runs past record end")
    out: dict[str, str] = {}
    while pos < end:
        key, pos = _string(buf, pos)
        out[key], pos = _string(buf, pos)
    return out, end


def parse_schema(body: bytes | memoryview) -> tuple[int, SchemaRecord]:
    """Parse a Schema record body into ``(id, SchemaRecord)``."""
    (sid,) = _U16.unpack_from(body, 0)
    name, pos = _string(body, 2)
    enc, pos = _string(body, pos)
    (n,) = _U32.unpack_from(body, pos)
    pos += 4
    if pos + n > len(body):
        raise ValueError("schema data runs past record end")
    return sid, SchemaRecord(name, enc, bytes(body[pos : pos + n]))


def parse_channel(body: bytes | memoryview) -> tuple[int, ChannelRecord]:
    """Parse a Channel record body into ``(id, ChannelRecord)``."""
    cid, sid = struct.unpack_from("<HH", body, 0)
    topic, pos = _string(body, 4)
    enc, pos = _string(body, pos)
    meta, _ = _string_map(body, pos)
    return cid, ChannelRecord(sid, topic, enc, meta)


def collect_definition(op: int, body: bytes | memoryview, schemas: dict[int, SchemaRecord],
                       channels: dict[int, ChannelRecord]) -> bool:
    """Put a Schema or Channel record into ``schemas`` / ``channels`` (the first record of an id
    counts); return False for any other record. ValueError, struct.error or UnicodeDecodeError
    for a corrupt one."""
    if op == OP_SCHEMA:
        sid, schema = parse_schema(body)
        schemas.setdefault(sid, schema)
    elif op == OP_CHANNEL:
        cid, channel = parse_channel(body)
        channels.setdefault(cid, channel)
    else:
        return False
    return True


def parse_metadata(body: bytes | memoryview) -> tuple[str, dict[str, str]]:
    """Parse a Metadata record body into ``(name, mapping)``."""
    name, pos = _string(body, 0)
    meta, _ = _string_map(body, pos)
    return name, meta


def _parse_attachment_head(body: bytes | memoryview, offset: int, length: int) -> AttachmentRecord:
    log, create = struct.unpack_from("<QQ", body, 0)
    name, pos = _string(body, 16)
    media, pos = _string(body, pos)
    (size,) = _U64.unpack_from(body, pos)
    if pos + 8 + size > len(body):
        raise ValueError("attachment data runs past record end")
    return AttachmentRecord(name, media, log, create, size, offset, length)


def parse_attachment(body: bytes | memoryview) -> tuple[str, str, int, int, bytes]:
    """Parse an Attachment record body into ``(name, media_type, log_time, create_time, data)``."""
    head = _parse_attachment_head(body, 0, 9 + len(body))
    _, pos = _string(body, 16)
    _, pos = _string(body, pos)
    return head.name, head.media_type, head.log_time_ns, head.create_time_ns, bytes(body[pos + 8 : pos + 8 + head.size_bytes])


def read_attachment(fh: BinaryIO, att: AttachmentRecord) -> bytes:
    """Read the data of an attachment found by :func:`index_mcap`.

    Parameters
    ----------
    fh : binary file
        The MCAP file, open for reading.
    att : AttachmentRecord
        The attachment.

    Returns
    -------
    bytes
        Its data.
    """
    fh.seek(att.record_offset + 9)
    return parse_attachment(fh.read(att.record_length - 9))[4]


def iter_chunk_records(data: bytes | memoryview) -> Iterator[tuple[int, memoryview]]:
    """Iterate ``(opcode, body)`` over the records of a decompressed chunk.

    Parameters
    ----------
    data : bytes-like
        Uncompressed chunk records.

    Yields
    ------
    tuple
        Opcode and record body.

    Raises
    ------
    ValueError
        A record runs past the end of the data.
    """
    view = memoryview(data)
    pos, end = 0, len(view)
    while pos < end:
        if pos + 9 > end:
            raise ValueError(f"torn record header at chunk offset {pos}")
        op, length = _OPLEN.unpack_from(view, pos)
        pos += 9
        if pos + length > end:
            raise ValueError(f"record at chunk offset {pos - 9} runs past the chunk end")
        yield op, view[pos : pos + length]
        pos += length


def decode_chunk(body: bytes | memoryview, *, check_crc: bool = True) -> tuple[int, int, bytes]:
    """Decompress a Chunk record body and check size and CRC.

    Parameters
    ----------
    body : bytes-like
        Chunk record body.
    check_crc : bool, optional
        Verify the uncompressed CRC when the writer stored one.

    Returns
    -------
    tuple
        ``(message_start_time, message_end_time, records)``.

    Raises
    ------
    ValueError
        Unknown compression, size or CRC mismatch, torn compressed data.
    """
    start, end, usize, crc = _CHUNKHEAD.unpack_from(body, 0)
    comp, pos = _string(body, 28)
    (clen,) = _U64.unpack_from(body, pos)
    pos += 8
    if pos + clen > len(body):
        raise ValueError("chunk data runs past record end")
    raw = bytes(body[pos : pos + clen])
    if comp == "":
        data = raw
    elif comp == "zstd":
        import zstandard

        try:
            data = zstandard.ZstdDecompressor().decompress(raw, max_output_size=usize)
        except zstandard.ZstdError as exc:
            raise ValueError(f"zstd: {exc}") from None
    elif comp == "lz4":
        import lz4.frame

        try:
            data = lz4.frame.decompress(raw)
        except RuntimeError as exc:
            raise ValueError(f"lz4: {exc}") from None
    else:
        raise ValueError(f"unsupported chunk compression {comp!r}")
    if len(data) != usize:
        raise ValueError(f"chunk holds {len(data)} bytes, header says {usize}")
    if check_crc and crc and zlib.crc32(data) != crc:
        raise ValueError("chunk CRC mismatch")
    return start, end, data


# -- the walk of the data section --------------------------------------------------------------
@dataclass
class _Walk:
    """What a walk over a stretch of the data section saw."""

    chunks: list[list[int]] = field(default_factory=list)  # [offset, length, start, end]
    chunk_counts: list[dict[int, int] | None] = field(default_factory=list)  # from the message indexes
    loose: list[Span] = field(default_factory=list)
    loose_counts: dict[int, int] = field(default_factory=dict)
    data_end: bool = False


def _walk(fh: BinaryIO, path: Path, start: int, stop: int, out: FileIndex, walk: _Walk) -> None:
    """Visit the top-level records in ``[start, stop)``, reading headers and small bodies only."""
    pos = start
    span: Span | None = None
    while pos < stop:
        fh.seek(pos)
        head = fh.read(9)
        if len(head) < 9:
            raise BagCorruptError(path, f"torn record header at offset {pos}: run `rattle bag recover`")
        op, length = _OPLEN.unpack(head)
        end = pos + 9 + length
        if end > stop:
            raise BagCorruptError(path, f"record at offset {pos} (opcode {op:#x}) runs past the data section end")
        if op == OP_MESSAGE:
            if length < 22:
                raise BagCorruptError(path, f"message record at offset {pos} is shorter than its header")
            cid, _seq, log, _pub = _MSGHEAD.unpack(fh.read(22))
            walk.loose_counts[cid] = walk.loose_counts.get(cid, 0) + 1
            if span is None or span.offset + span.length != pos or span.length > LOOSE_SPAN_BYTES:
                span = Span(log, log, pos, 0, chunk=False)
                walk.loose.append(span)
            span.length = end - span.offset
            span.start_ns, span.end_ns = min(span.start_ns, log), max(span.end_ns, log)
        elif op == OP_CHUNK:
            span = None
            if length < 28:
                raise BagCorruptError(path, f"chunk record at offset {pos} is shorter than its header")
            cstart, cend = struct.unpack("<QQ", fh.read(16))
            walk.chunks.append([pos, end - pos, cstart, cend])
            walk.chunk_counts.append(None)
        elif op == OP_MESSAGE_INDEX:
            if length >= 6 and walk.chunk_counts:
                cid, nbytes = struct.unpack("<HI", fh.read(6))
                counts = walk.chunk_counts[-1]
                if counts is None:
                    counts = walk.chunk_counts[-1] = {}
                counts[cid] = counts.get(cid, 0) + nbytes // 16
        elif op in (OP_SCHEMA, OP_CHANNEL, OP_METADATA, OP_ATTACHMENT):
            span = None
            _top_level_record(fh, path, op, pos, length, out)
        elif op in (OP_DATA_END, OP_FOOTER):
            walk.data_end = True
            return
        pos = end


def _top_level_record(fh: BinaryIO, path: Path, op: int, pos: int, length: int, out: FileIndex) -> None:
    if op == OP_ATTACHMENT:
        body = fh.read(min(length, 64 * 1024))
        try:
            out.attachments.append(_parse_attachment_head(body, pos, 9 + length) if length <= len(body)
                                   else _attachment_head_long(fh, pos, length))
        except (ValueError, struct.error, UnicodeDecodeError) as exc:
            raise BagCorruptError(path, f"attachment record at offset {pos} is corrupt: {exc}") from None
        return
    body = fh.read(length)
    try:
        if not collect_definition(op, body, out.schemas, out.channels):
            out.metadata.append(parse_metadata(body))
    except (ValueError, struct.error, UnicodeDecodeError) as exc:
        raise BagCorruptError(path, f"record at offset {pos} (opcode {op:#x}) is corrupt: {exc}") from None


def _attachment_head_long(fh: BinaryIO, pos: int, length: int) -> AttachmentRecord:
    """The head of an attachment larger than the first read (its data is not read)."""
    fh.seek(pos + 9)
    log, create = struct.unpack("<QQ", fh.read(16))
    name = fh.read(_U32.unpack(fh.read(4))[0]).decode("utf-8")
    media = fh.read(_U32.unpack(fh.read(4))[0]).decode("utf-8")
    (size,) = _U64.unpack(fh.read(8))
    return AttachmentRecord(name, media, log, create, size, pos, 9 + length)


# -- chunks decompressed where the indexes do not tell -----------------------------------------
def _chunk_contents(fh: BinaryIO, path: Path, chunk: list[int], out: FileIndex, check_crc: bool) -> dict[int, int]:
    """Decompress one chunk: collect its schemas and channels, return its message count per channel."""
    offset, length = chunk[0], chunk[1]
    fh.seek(offset)
    rec = fh.read(length)
    counts: dict[int, int] = {}
    try:
        _, _, data = decode_chunk(memoryview(rec)[9:], check_crc=check_crc)
        for op, body in iter_chunk_records(data):
            if op == OP_MESSAGE:
                (cid,) = _U16.unpack_from(body, 0)
                counts[cid] = counts.get(cid, 0) + 1
            else:
                collect_definition(op, body, out.schemas, out.channels)
    except (ValueError, struct.error, UnicodeDecodeError) as exc:
        raise BagCorruptError(path, f"corrupt chunk at offset {offset}: {exc}: run `rattle bag recover`") from None
    return counts


def _chunk_compression(fh: BinaryIO, offset: int) -> str:
    fh.seek(offset + 9 + 28)
    (n,) = _U32.unpack(fh.read(4))
    return fh.read(n).decode("utf-8", "replace") or "none"


# -- the index ---------------------------------------------------------------------------------
def _read_footer(fh: BinaryIO, path: Path, size: int) -> tuple[int, int]:
    """Return ``(summary_start, data_stop)``: where the summary starts (0: none) and where the
    data section walk must stop at the latest."""
    footer_at = size - 8 - _FOOTER_RECORD_BYTES
    fh.seek(footer_at)
    rec = fh.read(_FOOTER_RECORD_BYTES)
    op, length = _OPLEN.unpack_from(rec, 0)
    if op != OP_FOOTER or length != 20:
        raise BagCorruptError(path, "no MCAP footer before the closing magic: run `rattle bag recover`")
    summary_start, _summary_offsets, _crc = struct.unpack_from("<QQI", rec, 9)
    if summary_start > footer_at:
        raise BagCorruptError(path, f"footer points past the file end (summary at {summary_start})")
    return summary_start, summary_start or footer_at


def _summary(fh: BinaryIO, path: Path):  # noqa: ANN202 - mcap.summary.Summary or None
    from mcap.exceptions import McapError
    from mcap.reader import make_reader

    fh.seek(0)
    try:
        return make_reader(fh).get_summary()
    except (McapError, struct.error, ValueError, EOFError, KeyError, StopIteration, UnicodeDecodeError) as exc:
        raise BagCorruptError(path, f"corrupt MCAP summary ({type(exc).__name__}: {exc}): run `rattle bag recover`"
                              ) from None


def _from_summary(fh: BinaryIO, path: Path, summary, data_stop: int, out: FileIndex) -> str:  # noqa: ANN001
    """Index from the summary when it is complete; else return why the file must be scanned."""
    st = summary.statistics if summary is not None else None
    if st is None:
        return "no summary" if summary is None else "no statistics in the summary"
    if st.message_count and not summary.chunk_indexes:
        return "no chunk index in the summary"
    if any(cid not in summary.channels for cid in st.channel_message_counts):
        return "channels missing from the summary"
    if any(c.schema_id and c.schema_id not in summary.schemas for c in summary.channels.values()):
        return "schemas missing from the summary"
    if sum(st.channel_message_counts.values()) != st.message_count:
        return "statistics disagree with themselves"
    indexes = sorted(summary.chunk_indexes, key=lambda ci: ci.chunk_start_offset)
    walk, pos = _Walk(), 8
    for ci in indexes:
        if ci.chunk_start_offset < pos or ci.chunk_start_offset + ci.chunk_length > data_stop:
            return "chunk indexes overlap or point outside the data section"
        _walk(fh, path, pos, ci.chunk_start_offset, out, walk)
        pos = ci.chunk_start_offset + ci.chunk_length + ci.message_index_length
    if pos > data_stop:
        return "chunk indexes point outside the data section"
    _walk(fh, path, pos, data_stop, out, walk)
    if walk.chunks:
        return "chunks the summary does not index"
    if walk.loose:
        return "messages outside chunks"
    _definitions_from_summary(summary, out)
    out.counts = {cid: n for cid, n in st.channel_message_counts.items() if n}
    out.spans = [Span(ci.message_start_time, ci.message_end_time, ci.chunk_start_offset, ci.chunk_length, chunk=True)
                 for ci in indexes]
    out.compressions = {ci.compression or "none" for ci in indexes}
    out.start_ns, out.end_ns = (st.message_start_time, st.message_end_time) if st.message_count else (0, 0)
    return ""


def _definitions_from_summary(summary, out: FileIndex) -> None:  # noqa: ANN001 - mcap.summary.Summary or None
    if summary is None:
        return
    for sid, s in summary.schemas.items():
        out.schemas.setdefault(sid, SchemaRecord(s.name, s.encoding, bytes(s.data)))
    for cid, c in summary.channels.items():
        out.channels.setdefault(cid, ChannelRecord(c.schema_id, c.topic, c.message_encoding, dict(c.metadata)))


def _from_scan(fh: BinaryIO, path: Path, data_stop: int, out: FileIndex, check_crc: bool,
               summary) -> None:  # noqa: ANN001 - mcap.summary.Summary or None
    """Index by walking the whole data section (and decompressing chunks where needed); the
    summary's schemas and channels (if any) stand in for definitions the data section lacks."""
    out.schemas.clear()
    out.channels.clear()
    out.attachments.clear()
    out.metadata.clear()
    walk = _Walk()
    _walk(fh, path, 8, data_stop, out, walk)
    _definitions_from_summary(summary, out)
    counts = dict(walk.loose_counts)
    known = all(c is not None for c in walk.chunk_counts)
    referenced = set(counts).union(*(c for c in walk.chunk_counts if c is not None))
    if known and not all(cid in out.channels and out.channels[cid].schema_id in (0, *out.schemas)
                         for cid in referenced):
        known = False  # channels or schemas only inside the chunks: read them
    per_chunk = (walk.chunk_counts if known
                 else [_chunk_contents(fh, path, ch, out, check_crc) for ch in walk.chunks])
    for chunk, chunk_counts in zip(walk.chunks, per_chunk):
        n = sum(chunk_counts.values()) if chunk_counts else 0
        if not n:
            continue
        for cid, k in chunk_counts.items():
            counts[cid] = counts.get(cid, 0) + k
        out.spans.append(Span(chunk[2], chunk[3], chunk[0], chunk[1], chunk=True))
        out.compressions.add(_chunk_compression(fh, chunk[0]))
    out.spans.extend(walk.loose)
    missing = sorted(cid for cid in counts if cid not in out.channels)
    if missing:
        raise BagCorruptError(path, f"messages on channel id {missing[0]}, which no Channel record defines")
    out.counts = {cid: n for cid, n in counts.items() if n}
    if out.spans:
        out.start_ns = min(s.start_ns for s in out.spans)
        out.end_ns = max(s.end_ns for s in out.spans)


def index_mcap(fh: BinaryIO, path: Path, size: int, *, check_crc: bool = True) -> FileIndex:
    """Index one complete MCAP file (both magics present).

    Parameters
    ----------
    fh : binary file
        The file, open for reading (seekable).
    path : pathlib.Path
        Its path, for error messages.
    size : int
        Its size in bytes.
    check_crc : bool, optional
        Check chunk CRCs of chunks decompressed while indexing.

    Returns
    -------
    FileIndex
        Schemas, channels, counts, spans (sorted by start time), attachments and metadata.

    Raises
    ------
    BagCorruptError
        Footer, summary or a data-section record is corrupt, or a message refers to a channel
        that no record defines.
    """
    summary_start, data_stop = _read_footer(fh, path, size)
    out = FileIndex()
    summary, problem = None, ""
    if summary_start:
        try:
            summary = _summary(fh, path)
        except BagCorruptError as exc:
            problem = exc.reason.split(": run")[0]  # the data section may well be intact: scan it
    if summary is not None and summary.statistics is not None:
        out.statistics_count = summary.statistics.message_count
    reason = problem or _from_summary(fh, path, summary, data_stop, out)
    if reason:
        out.scan_reason = reason
        _from_scan(fh, path, data_stop, out, check_crc, summary)
    out.spans.sort(key=lambda s: (s.start_ns, s.offset))
    return out
