"""Read rosbag2 (MCAP) bags fast: raw messages for the player, numpy arrays for the analysis.

:class:`BagReader` opens a bag directory (``metadata.yaml`` + ``*.mcap``) or a bare ``.mcap``
file, checks that it is complete, and offers

- :meth:`BagReader.raw_messages`: ``(topic, msgtype, log_time_ns, publish_time_ns, sequence,
  data)`` in log-time order, CDR bytes untouched (the player republishes these);
- :meth:`BagReader.messages`: the same decoded by the rosbags typestore;
- :meth:`BagReader.topic_arrays`: a whole topic as a dict of numpy arrays, one per (flattened)
  field, e.g. ``hardware_stamp_ns``, ``sequence``, ``drive_angle_rad``, ``header.stamp.sec``;
- :meth:`BagReader.encoder_samples` / :meth:`BagReader.servo_commands`: the 1 kHz streams per
  sample, whether recorded one message per sample or batched (:mod:`.streams`).

Types without sequences (flat types: EncoderSample, ForcingSetpoint, String...) are decoded by
:mod:`.flat`: a compiled walk per message straight out of each decompressed chunk, and
:meth:`BagReader.preload_topics` decodes several of them in one pass over the chunks for the
next ``topic_arrays`` call of each. Other types (and flat ones the walk cannot read) are decoded
field by field, vectorised and streaming: chunk by chunk, the topic's records are
joined into groups of some 65,536 messages and each field is gathered for all messages of a group
at once, following the CDR alignment rules per message (so variable-length strings such as
``header.frame_id`` are handled), into columns preallocated from the summary's message count; the
peak is about the decoded fields plus some 40 MB, whatever the bag's length. ``fields`` names the
fields wanted (the others are stepped over). Types with sequences of strings or of nested messages
fall back to decoding message by message with rosbags. The paths are tested against each other.

Any valid MCAP file is read, whoever wrote it: :mod:`.index` takes the summary's chunk indexes
where the summary is complete and scans the data section where it is not (no summary, messages
outside chunks, channels only inside chunks); counts are always those of the messages delivered.
Channels whose message encoding is not ``cdr`` are passed through by :meth:`BagReader.raw_messages`
and refused for decoding.

Schemas embedded in the bag are the authority for decoding; the installed ``.msg`` files are
used only when a bag has no schema. Every failure is a :class:`~gear_rattle_analysis.bag.BagError`
naming file, topic and reason.
"""

from __future__ import annotations

import os
import shutil
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, NamedTuple

import numpy as np
import yaml

from . import BagCorruptError, BagError, BagNotFoundError, BagTopicError, BagTypeError
from .flat import FlatUnsupported, compile_flat, decode_flat_topics, walk_message_records
from .index import (
    MCAP_MAGIC,
    OP_CHUNK,
    OP_MESSAGE,
    AttachmentRecord,
    ChannelRecord,
    FileIndex,
    SchemaRecord,
    Span,
    decode_chunk,
    index_mcap,
    iter_chunk_records,
)

if TYPE_CHECKING:
    from collections.abc import Iterable, Iterator

    from .writer import TypeRegistry

__all__ = [
    "MCAP_MAGIC",
    "BagReader",
    "RawMessage",
    "TopicInfo",
    "decode_chunk",
    "iter_chunk_records",
]

#: First bytes of a zstd frame: a storage file compressed as a whole (rosbag2 file compression).
ZSTD_MAGIC = b"\x28\xb5\x2f\xfd"
_NO_SCHEMA = SchemaRecord("", "", b"")

_U16 = struct.Struct("<H")
_OPLEN = struct.Struct("<BQ")
_MSGHEAD = struct.Struct("<HIQQ")

_PRIM = {
    "bool": ("?", 1),
    "byte": ("u1", 1),
    "char": ("u1", 1),
    "octet": ("u1", 1),
    "int8": ("i1", 1),
    "uint8": ("u1", 1),
    "int16": ("<i2", 2),
    "uint16": ("<u2", 2),
    "int32": ("<i4", 4),
    "uint32": ("<u4", 4),
    "int64": ("<i8", 8),
    "uint64": ("<u8", 8),
    "float32": ("<f4", 4),
    "float64": ("<f8", 8),
}


class RawMessage(NamedTuple):
    """One message as stored: CDR bytes and times."""

    topic: str
    msgtype: str
    log_time_ns: int
    publish_time_ns: int
    sequence: int
    data: bytes


@dataclass
class TopicInfo:
    """A topic of a bag: type, count, MCAP channel, QoS and type hash."""

    name: str
    msgtype: str
    message_count: int
    channel_id: int
    serialization_format: str
    offered_qos_profiles: str
    type_hash: str


# -- vectorised CDR decoding -------------------------------------------------------------------
class _Unsupported(Exception):
    """The vectorised decoder cannot handle this type; use the per-message path."""


class _Cdr:
    """Field-by-field CDR decoding of many messages at once (little endian)."""

    def __init__(self, buf: np.ndarray, starts: np.ndarray, ends: np.ndarray, where: str, first_index: int = 0) -> None:
        self.buf = buf
        self.origin = starts + 4
        self.ends = ends
        self.rel = np.zeros(len(starts), dtype=np.int64)
        self.where = where
        self.first_index = first_index  # the topic's index of the first message here (for error messages)

    def _check(self, size: np.ndarray | int) -> None:
        if np.any(self.origin + self.rel + size > self.ends):
            bad = int(np.argmax(self.origin + self.rel + size > self.ends)) + self.first_index
            raise BagCorruptError(self.where, f"message #{bad} is shorter than its type needs (truncated CDR)")

    def skip(self, typ: str, count: int = 1) -> None:
        """Step over ``count`` primitives of ``typ`` without gathering them."""
        size = _PRIM[typ][1]
        self.align(size)
        self._check(size * count)
        self.rel = self.rel + size * count

    def skip_string(self) -> None:
        n = self.prim("uint32").astype(np.int64)
        self._check(n)
        self.rel = self.rel + n

    def skip_seq(self, typ: str) -> None:
        counts = self.prim("uint32").astype(np.int64)
        size = _PRIM[typ][1]
        if size > 1:  # the elements are aligned only where there are any
            self.rel = np.where(counts > 0, (self.rel + (size - 1)) & ~(size - 1), self.rel)
        self._check(counts * size)
        self.rel = self.rel + counts * size

    def align(self, n: int) -> None:
        if n > 1:
            self.rel = (self.rel + (n - 1)) & ~(n - 1)

    def prim(self, typ: str, count: int = 1) -> np.ndarray:
        dtype, size = _PRIM[typ]
        self.align(size)
        nbytes = size * count
        self._check(nbytes)
        idx = (self.origin + self.rel)[:, None] + np.arange(nbytes)
        raw = self.buf[idx]
        self.rel = self.rel + nbytes
        out = (
            raw.view(np.dtype(dtype)).reshape(len(self.rel), count)
            if len(self.rel)
            else np.zeros((0, count), dtype=np.dtype(dtype))
        )
        return out[:, 0] if count == 1 else out

    def string(self) -> np.ndarray:
        n = self.prim("uint32").astype(np.int64)
        self._check(n)
        pos = self.origin + self.rel
        out = np.empty(len(n), dtype=object)
        out[:] = ""
        for k in np.unique(n):  # strings of one length at a time: gather, then decode each distinct value once
            if k <= 1:
                continue
            sel = np.nonzero(n == k)[0]
            raw = self.buf[pos[sel][:, None] + np.arange(k - 1)]
            values, inverse = np.unique(raw.view(f"S{k - 1}").reshape(-1), return_inverse=True)
            texts = np.array([v.decode("utf-8", "replace") for v in values], dtype=object)
            out[sel] = texts[inverse.reshape(-1)]
        self.rel = self.rel + n
        return out

    def prim_seq(self, typ: str) -> np.ndarray:
        counts = self.prim("uint32").astype(np.int64)
        dtype, size = _PRIM[typ]
        if len(counts) and np.all(counts == counts[0]):
            if counts[0] == 0:
                return np.zeros((len(counts), 0), dtype=np.dtype(dtype))
            return self.prim(typ, int(counts[0]))
        out = np.empty(len(counts), dtype=object)
        for i, k in enumerate(counts):
            rel = int(self.rel[i])
            if k:
                rel = (rel + size - 1) & ~(size - 1)
            a = int(self.origin[i]) + rel
            if a + k * size > int(self.ends[i]):
                raise BagCorruptError(
                    self.where, f"message #{i + self.first_index} is shorter than its type needs (truncated CDR)"
                )
            out[i] = self.buf[a : a + k * size].view(np.dtype(dtype)).copy()
            self.rel[i] = rel + k * size
        return out


def _decode_fields(
    cdr: _Cdr,
    fielddefs: dict[str, Any],
    msgtype: str,
    prefix: str,
    out: dict[str, np.ndarray],
    keep: frozenset[str] | None = None,
) -> None:
    """Decode every field of ``msgtype`` for all of ``cdr``'s messages into ``out`` (flattened keys);
    fields not in ``keep`` (when given) are stepped over, not gathered."""
    from rosbags.interfaces import Nodetype

    for name, desc in fielddefs[msgtype][1]:
        key = prefix + name
        kind, detail = desc
        wanted = keep is None or key in keep
        if kind == Nodetype.BASE:
            typ = detail[0]
            if typ == "string":
                if wanted:
                    out[key] = cdr.string()
                else:
                    cdr.skip_string()
            elif typ in _PRIM:
                if wanted:
                    out[key] = cdr.prim(typ)
                else:
                    cdr.skip(typ)
            else:
                raise _Unsupported(typ)
        elif kind == Nodetype.NAME:
            _decode_fields(cdr, fielddefs, detail, key + ".", out, keep)
        else:
            (ikind, idetail), count = detail
            if ikind != Nodetype.BASE or idetail[0] not in _PRIM:
                raise _Unsupported(key)
            if kind == Nodetype.ARRAY:
                if wanted:
                    out[key] = cdr.prim(idetail[0], count)
                else:
                    cdr.skip(idetail[0], count)
            elif wanted:
                out[key] = cdr.prim_seq(idetail[0])
            else:
                cdr.skip_seq(idetail[0])


def _flatten(msg: object, fielddefs: dict[str, Any], msgtype: str, prefix: str, out: dict[str, list]) -> None:
    from rosbags.interfaces import Nodetype
    from rosbags.typesys.base import normalize_fieldname

    for name, desc in fielddefs[msgtype][1]:
        value = getattr(msg, normalize_fieldname(name))
        key = prefix + name
        if desc[0] == Nodetype.NAME:
            _flatten(value, fielddefs, desc[1], key + ".", out)
        else:
            out.setdefault(key, []).append(value)


# -- the reader --------------------------------------------------------------------------------
class BagReader:
    """Reader for one rosbag2 bag in MCAP storage (or a bare ``.mcap`` file).

    Parameters
    ----------
    path : path-like
        Bag directory or ``.mcap`` file.
    registry : TypeRegistry, optional
        Types for channels without an embedded schema.
    check_crc : bool, optional
        Verify chunk CRCs while reading messages.

    Raises
    ------
    BagNotFoundError
        Path missing or not a bag.
    BagCorruptError
        Truncated or corrupt file, missing or invalid ``metadata.yaml``.
    """

    def __init__(self, path: os.PathLike | str, registry: TypeRegistry | None = None, *, check_crc: bool = True):
        self.path = Path(path)
        self.check_crc = check_crc
        self._registry = registry
        self._types: TypeRegistry | None = None
        self._decodable: set[str] = set()
        # topic -> (keep, times, arrays) decoded ahead by preload_topics, handed out once
        self._preloaded: dict[str, tuple[frozenset[str] | None, frozenset[str], dict[str, np.ndarray]]] = {}
        self.metadata: dict[str, Any] = {}
        self.files: list[Path] = []
        self._resolve()
        self._open_summary()

    # -- opening -----------------------------------------------------------------------------
    def _resolve(self) -> None:
        path = self.path
        if not path.exists():
            raise BagNotFoundError(path, "no such file or directory")
        if path.is_file():
            if path.name == "metadata.yaml":
                self.path = path = path.parent
            else:
                self.files = [path]
                return
        meta_path = path / "metadata.yaml"
        mcaps = sorted([*path.glob("*.mcap"), *path.glob("*.mcap.zstd")])
        if not meta_path.exists():
            if mcaps:
                raise BagCorruptError(
                    path, f"metadata.yaml is missing (recording not closed?): run `rattle bag recover {path}`"
                )
            raise BagNotFoundError(path, "not a rosbag2 bag (no metadata.yaml, no .mcap file)")
        try:
            doc = yaml.safe_load(meta_path.read_text(encoding="utf-8"))
            meta = doc["rosbag2_bagfile_information"]
            storage = meta["storage_identifier"]
            rel = meta["relative_file_paths"]
        except (yaml.YAMLError, OSError, UnicodeDecodeError) as exc:
            raise BagCorruptError(meta_path, f"unreadable metadata: {str(exc).splitlines()[0]}") from None
        except (KeyError, TypeError) as exc:
            raise BagCorruptError(meta_path, f"invalid rosbag2 metadata: missing key {exc}") from None
        if storage != "mcap":
            raise BagCorruptError(meta_path, f"storage_identifier is {storage!r}; only mcap bags are supported")
        self.metadata = meta
        self.files = [path / Path(p).name for p in rel]
        for f in self.files:
            if not f.is_file():
                raise BagCorruptError(f, "listed in metadata.yaml but missing: run `rattle bag recover` on the bag")

    def _open_summary(self) -> None:
        self.schemas: dict[tuple[int, int], SchemaRecord] = {}
        self.channels: dict[tuple[int, int], ChannelRecord] = {}
        self.chunks: list[tuple[int, Span]] = []  # (file index, span), by start time
        self.attachments: list[tuple[int, AttachmentRecord]] = []
        self.metadata_records: list[tuple[str, dict[str, str]]] = []
        self.indexes: list[FileIndex] = []
        self._storage: list[Path] = []
        self.start_ns = 2**63 - 1
        self.end_ns = 0
        counts: dict[tuple[int, int], int] = {}
        for fi, f in enumerate(self.files):
            index = self._index_file(fi, f)
            self.indexes.append(index)
            self.schemas.update({(fi, sid): s for sid, s in index.schemas.items()})
            self.channels.update({(fi, cid): c for cid, c in index.channels.items()})
            counts.update({(fi, cid): n for cid, n in index.counts.items()})
            self.chunks.extend((fi, span) for span in index.spans)
            self.attachments.extend((fi, a) for a in index.attachments)
            self.metadata_records.extend(index.metadata)
            if index.message_count:
                self.start_ns = min(self.start_ns, index.start_ns)
                self.end_ns = max(self.end_ns, index.end_ns)
        self.chunks.sort(key=lambda c: (c[1].start_ns, c[0], c[1].offset))
        self.stats_count = sum(counts.values())
        if not self.stats_count:
            self.start_ns = self.end_ns = 0
        self.topics: dict[str, TopicInfo] = {}
        self._topic_channels: dict[str, list[tuple[int, int]]] = {}
        for key, chan in self.channels.items():
            msgtype = self.schema_of(key).name
            info = self.topics.get(chan.topic)
            if info is None:
                info = TopicInfo(chan.topic, msgtype, 0, key[1], chan.message_encoding,
                                 chan.metadata.get("offered_qos_profiles", ""), chan.metadata.get("topic_type_hash", ""))
                self.topics[chan.topic] = info
            elif msgtype and info.msgtype and msgtype != info.msgtype:
                raise BagCorruptError(self.path, f"recorded with two types ({info.msgtype}, {msgtype})", chan.topic)
            info.message_count += counts.get(key, 0)
            self._topic_channels.setdefault(chan.topic, []).append(key)
        for t in self.metadata.get("topics_with_message_count", []) or []:
            tm = t.get("topic_metadata", {})
            if tm.get("name") in self.topics and not self.topics[tm["name"]].msgtype:
                self.topics[tm["name"]].msgtype = tm.get("type", "")

    def schema_of(self, channel: tuple[int, int]) -> SchemaRecord:
        """Return the schema of channel ``(file index, channel id)`` (an empty record when it has none).

        Parameters
        ----------
        channel : tuple of int
            Key of :attr:`channels`.

        Returns
        -------
        SchemaRecord
            Name, encoding and data; name ``''`` for a channel without schema.
        """
        sid = self.channels[channel].schema_id
        return self.schemas.get((channel[0], sid), _NO_SCHEMA) if sid else _NO_SCHEMA

    def _index_file(self, fi: int, f: Path) -> FileIndex:
        try:
            size = f.stat().st_size
            if size == 0:
                raise BagCorruptError(f, "empty file (recording stopped before its first write?)")
            with open(f, "rb") as fh:
                magic = fh.read(8)
            if magic[:4] == ZSTD_MAGIC:
                storage = self._decompressed(f)
                size = storage.stat().st_size
            elif magic != MCAP_MAGIC:
                raise BagCorruptError(f, "not an MCAP file (bad magic)")
            else:
                storage = f
            self._storage.append(storage)
            with open(storage, "rb") as fh:
                if fh.read(8) != MCAP_MAGIC:
                    raise BagCorruptError(f, "not an MCAP file inside the zstd compression (bad magic)")
                if size < 8 + 9 + 37:
                    raise BagCorruptError(f, f"truncated ({size} bytes): run `rattle bag recover`")
                fh.seek(-8, 2)
                if fh.read(8) != MCAP_MAGIC:
                    from .writer import is_open_for_writing

                    if is_open_for_writing(f):
                        raise BagCorruptError(f, "is being recorded (open for writing): not complete until the "
                                              "recorder stops")
                    raise BagCorruptError(
                        f, "truncated or torn (no closing MCAP magic, recording killed?): run `rattle bag recover`"
                    )
                return index_mcap(fh, f, size, check_crc=self.check_crc)
        except OSError as exc:
            raise BagCorruptError(f, f"cannot read: {exc.strerror or exc}") from None

    def _decompressed(self, f: Path) -> Path:
        """Decompress a file-compressed storage file (rosbag2 ``--compression-mode file``, zstd of
        the whole ``.mcap``) into a temporary file removed with the reader."""
        import tempfile
        import weakref

        import zstandard

        fd, name = tempfile.mkstemp(prefix=f".{f.name}.", suffix=".mcap")
        weakref.finalize(self, _unlink_quietly, name)
        try:
            with open(f, "rb") as src, os.fdopen(fd, "wb") as dst:
                shutil.copyfileobj(zstandard.ZstdDecompressor().stream_reader(src, read_across_frames=True), dst,
                                   4 * 2**20)
        except zstandard.ZstdError as exc:
            raise BagCorruptError(f, f"zstd file compression is corrupt or torn: {exc}") from None
        return Path(name)

    def iter_attachments(self) -> Iterator[tuple[AttachmentRecord, bytes]]:
        """Iterate the attachments of the bag's files with their data, in file order.

        Yields
        ------
        tuple
            ``(AttachmentRecord, data)``: name, media type, times and size, then the bytes.
        """
        from .index import read_attachment

        for fi, att in self.attachments:
            with open(self._storage[fi], "rb") as fh:
                yield att, read_attachment(fh, att)

    @property
    def message_count(self) -> int:
        """int: total number of messages the reader delivers (from the summary's statistics when its
        indexes are complete, else counted by the scan)."""
        return self.stats_count

    @property
    def duration_ns(self) -> int:
        """int: last minus first log time [ns]."""
        return max(0, self.end_ns - self.start_ns) if self.stats_count else 0

    @property
    def types(self) -> TypeRegistry:
        """TypeRegistry: types for decoding, from the bag's schemas first."""
        if self._types is None:
            from rosbags.typesys import Stores, get_typestore

            from .writer import TypeRegistry

            base = self._registry.prefixes if self._registry is not None else None
            sources = self._registry.source_dirs if self._registry is not None else ()
            self._types = TypeRegistry(get_typestore(Stores.EMPTY), prefixes=base, source_dirs=sources)
            for name, enc, data in ((s.name, s.encoding, s.data) for s in self.schemas.values()):
                if enc in ("ros2msg", "ros2idl") and name:  # empty data: a type without fields
                    try:
                        self._types.register_schema(name, enc, data.decode("utf-8"))
                    except BagError as exc:
                        raise BagTypeError(self.path, exc.reason) from None
        return self._types

    def _ensure_type(self, topic: str, msgtype: str) -> None:
        if topic in self._decodable:
            return
        info = self.topics[topic]
        if info.serialization_format != "cdr":
            raise BagTypeError(self.path, f"serialization format is {info.serialization_format!r}, not cdr: only CDR "
                               "is decoded (raw_messages passes the bytes through)", topic)
        if not msgtype:
            raise BagTypeError(self.path, "has no schema (no message type): not decoded "
                               "(raw_messages passes the bytes through)", topic)
        encoding = self.schema_of(self._topic_channels[topic][0]).encoding
        if encoding not in ("", "ros2msg", "ros2idl"):
            raise BagTypeError(self.path, f"schema {msgtype} has encoding {encoding!r}: only ros2msg and ros2idl "
                               "schemas are decoded (raw_messages passes the bytes through)", topic)
        types = self.types
        if not types.knows(msgtype):
            try:
                types.ensure(msgtype)
            except BagError as exc:
                raise BagTypeError(self.path, f"no schema in the bag and {exc.reason}", topic) from None
        self._decodable.add(topic)

    def topic(self, name: str, msgtype: str | None = None) -> TopicInfo:
        """Return the info of topic ``name``, checking its type.

        Parameters
        ----------
        name : str
            Topic name.
        msgtype : str, optional
            Expected ``pkg/msg/Type``.

        Returns
        -------
        TopicInfo
            The topic.

        Raises
        ------
        BagTopicError
            Topic missing.
        BagTypeError
            Topic has another type.
        """
        info = self.topics.get(name)
        if info is None:
            have = ", ".join(sorted(self.topics)) or "none"
            raise BagTopicError(self.path, f"not in bag (topics: {have})", name)
        if msgtype is not None and info.msgtype != msgtype:
            raise BagTypeError(self.path, f"has type {info.msgtype}, expected {msgtype}", name)
        return info

    # -- iteration ---------------------------------------------------------------------------
    def _span_records(self, handles: dict[int, Any], fi: int, span: Span) -> bytes:
        """The records of ``span`` of file ``fi``: a chunk decompressed (size and CRC checked), or the
        raw records of a run outside chunks."""
        fh = handles.get(fi)
        if fh is None:
            fh = handles[fi] = open(self._storage[fi], "rb")  # noqa: SIM115 - closed by the callers
        fh.seek(span.offset)
        rec = fh.read(span.length)
        where = self.files[fi]
        if len(rec) != span.length or (span.chunk and rec[0] != OP_CHUNK):
            raise BagCorruptError(where, f"no chunk record at offset {span.offset} (file truncated or corrupt)")
        if not span.chunk:
            return rec
        try:
            return decode_chunk(memoryview(rec)[9:], check_crc=self.check_crc)[2]
        except (ValueError, struct.error) as exc:
            raise BagCorruptError(
                where, f"corrupt chunk at offset {span.offset}: {exc}: run `rattle bag recover`"
            ) from None

    def _iter_chunk_messages(
        self, wanted: set[tuple[int, int]] | None, start_ns: int | None, end_ns: int | None
    ) -> Iterator[tuple[int, int, int, int, int, bytes]]:
        """Yield (file, channel, log, publish, sequence, data) span by span, each span time-sorted."""
        handles: dict[int, Any] = {}
        try:
            for fi, span in self.chunks:
                if (start_ns is not None and span.end_ns < start_ns) or (end_ns is not None and span.start_ns >= end_ns):
                    continue
                data = self._span_records(handles, fi, span)
                try:
                    batch = []
                    for op, body in iter_chunk_records(data):
                        if op != OP_MESSAGE:
                            continue
                        cid, seq, log, pub = _MSGHEAD.unpack_from(body, 0)
                        if wanted is not None and (fi, cid) not in wanted:
                            continue
                        if (start_ns is not None and log < start_ns) or (end_ns is not None and log >= end_ns):
                            continue
                        batch.append((log, fi, cid, pub, seq, bytes(body[22:])))
                except (ValueError, struct.error) as exc:
                    raise BagCorruptError(
                        self.files[fi], f"corrupt chunk at offset {span.offset}: {exc}: run `rattle bag recover`"
                    ) from None
                batch.sort(key=lambda m: m[0])
                for log, f, cid, pub, seq, payload in batch:
                    yield f, cid, log, pub, seq, payload
        finally:
            for fh in handles.values():
                fh.close()

    def _wanted(self, topics: Iterable[str] | None) -> set[tuple[int, int]] | None:
        if topics is None:
            return None
        wanted: set[tuple[int, int]] = set()
        for t in topics:
            self.topic(t)
            wanted.update(self._topic_channels.get(t, []))
        return wanted

    def raw_messages(
        self, topics: Iterable[str] | None = None, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[RawMessage]:
        """Iterate stored messages in log-time order without decoding them.

        Parameters
        ----------
        topics : iterable of str, optional
            Topics to read (default all). Unknown topics raise :class:`BagTopicError`.
        start_ns, end_ns : int, optional
            Half-open log-time window ``[start_ns, end_ns)``.

        Yields
        ------
        RawMessage
            Topic, type, times, sequence and CDR bytes.
        """
        import heapq

        wanted = self._wanted(topics)
        names = {k: (c.topic, self.schema_of(k).name or self.topics[c.topic].msgtype) for k, c in self.channels.items()}
        # Chunks of one writer do not overlap in time; merge lazily in case another writer's do.
        overlapping = any(b[1].start_ns < a[1].end_ns for a, b in zip(self.chunks, self.chunks[1:]))
        it = self._iter_chunk_messages(wanted, start_ns, end_ns)
        if overlapping:
            it = iter(heapq.merge(*[iter([m]) for m in it], key=lambda m: m[2]))
        for fi, cid, log, pub, seq, data in it:
            name = names.get((fi, cid))
            if name is None:
                raise BagCorruptError(self.files[fi], f"message on channel id {cid}, which no Channel record defines")
            yield RawMessage(name[0], name[1], log, pub, seq, data)

    def messages(
        self, topics: Iterable[str] | None = None, start_ns: int | None = None, end_ns: int | None = None
    ) -> Iterator[tuple[str, int, object]]:
        """Iterate decoded messages in log-time order.

        Parameters
        ----------
        topics : iterable of str, optional
            Topics to read (default all).
        start_ns, end_ns : int, optional
            Half-open log-time window.

        Yields
        ------
        tuple
            ``(topic, log_time_ns, message)`` with rosbags message objects.
        """
        from rosbags.serde import SerdeError

        for m in self.raw_messages(topics, start_ns, end_ns):
            self._ensure_type(m.topic, m.msgtype)
            try:
                yield m.topic, m.log_time_ns, self.types.typestore.deserialize_cdr(m.data, m.msgtype)
            except SerdeError as exc:
                raise BagCorruptError(
                    self.path, f"message at {m.log_time_ns} ns does not decode as {m.msgtype}: {exc}", m.topic
                ) from None

    def _topic_chunks(self, topic: str) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """Per chunk holding ``topic``: (byte buffer, payload starts, payload ends, log times, publish
        times), the messages log-time sorted within the chunk (stable), chunks in the summary's order."""
        wanted = self._topic_channels.get(topic, [])
        handles: dict[int, Any] = {}
        unpack_oplen = _OPLEN.unpack_from
        unpack_u16 = _U16.unpack_from
        try:
            for fi, span in self.chunks:
                cids = {cid for f, cid in wanted if f == fi}
                if not cids:
                    continue
                data = self._span_records(handles, fi, span)
                found = _message_records(np.frombuffer(data, dtype=np.uint8), np.array(sorted(cids), dtype=np.int64))
                if found is None:  # a record the compiled walk cannot read: the same walk, with its error
                    try:
                        positions: list[int] = []
                        lengths: list[int] = []
                        pos, end = 0, len(data)
                        while pos < end:
                            op, rlen = unpack_oplen(data, pos)
                            if pos + 9 + rlen > end:
                                raise ValueError(f"record at chunk offset {pos} runs past the chunk end")
                            if op == OP_MESSAGE and unpack_u16(data, pos + 9)[0] in cids:
                                positions.append(pos + 9)
                                lengths.append(rlen)
                            pos += 9 + rlen
                    except (ValueError, struct.error) as exc:
                        raise BagCorruptError(
                            self.files[fi], f"corrupt chunk at offset {span.offset}: {exc}: run `rattle bag recover`"
                        ) from None
                    found = np.asarray(positions, dtype=np.int64), np.asarray(lengths, dtype=np.int64)
                rec_p, rec_l = found
                if not rec_p.size:
                    continue
                # keep only this topic's records where the chunk holds much else (every topic recorded
                # with it: a bag of interleaved per-sample topics otherwise keeps all of them in memory
                # for each topic read); a chunk mostly of this topic is kept as it is (no copy)
                total = int(rec_l.sum())
                if total >= KEEP_WHOLE_CHUNK_SHARE * len(data):
                    compact, compact_start = np.frombuffer(data, dtype=np.uint8), rec_p
                else:
                    compact_start = np.zeros(rec_l.size, dtype=np.int64)
                    np.cumsum(rec_l[:-1], out=compact_start[1:])
                    # a byte mask of the records (+1 at each start, -1 after each end, summed up): two
                    # bytes per chunk byte, where an index per kept byte took eight per byte, twice
                    edges = np.zeros(len(data) + 1, dtype=np.int8)
                    edges[rec_p] = 1
                    edges[rec_p + rec_l] -= 1
                    inside = np.cumsum(edges[:-1], dtype=np.int8).view(np.bool_)
                    del edges
                    compact = np.frombuffer(data, dtype=np.uint8)[inside]
                del data
                # record body: channel u16, sequence u32, log_time u64, publish_time u64, data
                log = _u64_at(compact, compact_start + 6)
                pub = _u64_at(compact, compact_start + 14)
                starts, ends = compact_start + 22, compact_start + rec_l
                order = np.argsort(log, kind="stable")
                if np.any(order != np.arange(order.size)):
                    log, pub, starts, ends = log[order], pub[order], starts[order], ends[order]
                yield compact, starts, ends, log, pub
        finally:
            for fh in handles.values():
                fh.close()

    def _topic_buffer(self, topic: str) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Gather all messages of ``topic``: one byte buffer, payload bounds and times, log-time sorted."""
        bufs: list[np.ndarray] = []
        starts_all: list[np.ndarray] = []
        ends_all: list[np.ndarray] = []
        log_all: list[np.ndarray] = []
        pub_all: list[np.ndarray] = []
        base = 0
        for buf, starts, ends, log, pub in self._topic_chunks(topic):
            bufs.append(buf)
            starts_all.append(starts + base)
            ends_all.append(ends + base)
            log_all.append(log)
            pub_all.append(pub)
            base += buf.size
        if not bufs:
            empty = np.zeros(0, dtype=np.int64)
            return np.zeros(0, dtype=np.uint8), empty, empty, empty, empty
        buf = np.concatenate(bufs)
        del bufs
        starts, ends = np.concatenate(starts_all), np.concatenate(ends_all)
        log, pub = np.concatenate(log_all), np.concatenate(pub_all)
        order = np.argsort(log, kind="stable")
        if np.any(order != np.arange(len(order))):
            log, pub, starts, ends = log[order], pub[order], starts[order], ends[order]
        return buf, starts, ends, log, pub

    def _topic_groups(self, topic: str) -> Iterator[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]]:
        """:meth:`_topic_chunks` joined into groups of at least ``DECODE_BLOCK_MESSAGES`` messages (the
        last may hold fewer): few enough numpy calls per message, one group's bytes in memory at a time."""
        group: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = []
        count = 0
        for chunk in self._topic_chunks(topic):
            group.append(chunk)
            count += chunk[1].size
            if count >= DECODE_BLOCK_MESSAGES:
                yield _join_chunks(group)
                group, count = [], 0
        if group:
            yield _join_chunks(group)

    def _decode_stream(
        self, topic: str, msgtype: str, keep: frozenset[str] | None, times: set[str]
    ) -> dict[str, np.ndarray]:
        """The vectorised decode, group by group into preallocated columns (the summary's message
        count): the peak is the decoded fields plus one group, not the whole topic's bytes besides."""
        fielddefs = self.types.typestore.fielddefs
        where = f"{self.path}: topic {topic}"
        capacity = self.topics[topic].message_count
        columns: dict[str, _Column] = {}
        log_col, pub_col = _Column(capacity), _Column(capacity)
        done, latest, ordered = 0, None, True
        store_log = "log_time_ns" in times
        for buf, starts, ends, log, pub in self._topic_groups(topic):
            if np.any(ends - starts < 4):
                raise BagCorruptError(self.path, "message shorter than the CDR header", topic)
            if not (np.all(buf[starts + 1] == 1) and np.all(buf[starts] == 0)):
                raise _Unsupported("not little-endian plain CDR")
            for i0 in range(0, starts.size, DECODE_BLOCK_MESSAGES):
                blk = slice(i0, i0 + DECODE_BLOCK_MESSAGES)
                part: dict[str, np.ndarray] = {}
                _decode_fields(_Cdr(buf, starts[blk], ends[blk], where, done + i0), fielddefs, msgtype, "", part, keep)
                for key, values in part.items():
                    columns.setdefault(key, _Column(capacity)).add(values)
            if store_log:
                log_col.add(log)
            if "publish_time_ns" in times:
                pub_col.add(pub)
            if (latest is not None and log[0] < latest) or np.any(log[1:] < log[:-1]):
                ordered = False  # chunks overlap in time (another writer's): sort at the end
            latest = int(log.max()) if latest is None else max(latest, int(log.max()))
            done += starts.size
        if not done:
            raise _Unsupported("no messages")  # the reference path gives the empty fields
        if not ordered and not store_log:  # rare (chunks overlapping in time): again, with the times to sort by
            out = self._decode_stream(topic, msgtype, keep, times | {"log_time_ns"})
            del out["log_time_ns"]
            return out
        out = {"log_time_ns": log_col.result()} if store_log else {}
        if "publish_time_ns" in times:
            out["publish_time_ns"] = pub_col.result()
        out.update({key: col.result() for key, col in columns.items()})
        if not ordered:
            order = np.argsort(out["log_time_ns"], kind="stable")
            out = {key: values[order] for key, values in out.items()}
        return out

    def _request(self, topic: str, msgtype: str | None, fields: Iterable[str] | None
                 ) -> tuple[str, frozenset[str] | None, frozenset[str]]:
        """(type, fields kept or None for all, times returned) of a :meth:`topic_arrays` request, checked."""
        info = self.topic(topic, msgtype)
        msgtype = info.msgtype
        self._ensure_type(topic, msgtype)
        keep = None
        times = {"log_time_ns", "publish_time_ns"}
        if fields is not None:
            times &= set(fields)
            keep = frozenset(fields) - {"log_time_ns", "publish_time_ns"}
            have: dict[str, list] = {}
            _flatten_empty(self.types.typestore.fielddefs, msgtype, "", have)
            unknown = sorted(keep - set(have))
            if unknown:
                raise BagTypeError(self.path, f"{msgtype} has no field {', '.join(unknown)} "
                                   f"(fields: {', '.join(have)}, log_time_ns, publish_time_ns)", topic)
        return msgtype, keep, frozenset(times)

    def preload_topics(self, requests: dict[str, tuple[str | None, Iterable[str] | None]]) -> list[str]:
        """Decode several topics in one pass over the chunks (each chunk decompressed once) for the
        next :meth:`topic_arrays` call of each with the same type and ``fields``, which returns the
        result without decoding (once; a call with other fields drops it).

        Only flat types (no sequences) are read ahead; the others, and every topic when the bag holds
        something the one-pass decoder does not read, are left to :meth:`topic_arrays`.

        Parameters
        ----------
        requests : dict
            Topic -> ``(msgtype, fields)`` as :meth:`topic_arrays` takes them.

        Returns
        -------
        list of str
            The topics read ahead.

        Raises
        ------
        BagTopicError, BagTypeError
            As :meth:`topic_arrays`.
        """
        programs, times, keeps = {}, {}, {}
        for topic, (msgtype, fields) in requests.items():
            msgtype, keep, wanted_times = self._request(topic, msgtype, fields)
            program = compile_flat(self.types.typestore.fielddefs, msgtype, keep, _PRIM) if FLAT_DECODING else None
            if program is not None:
                programs[topic], times[topic], keeps[topic] = program, wanted_times, keep
        if not programs:
            return []
        try:
            decoded = decode_flat_topics(self, programs, times, _Column)
        except FlatUnsupported:
            return []
        for topic, arrays in decoded.items():
            self._preloaded[topic] = (keeps[topic], times[topic], arrays)
        return list(decoded)

    def topic_arrays(
        self,
        topic: str,
        msgtype: str | None = None,
        *,
        vectorized: bool = True,
        fields: Iterable[str] | None = None,
    ) -> dict[str, np.ndarray]:
        """Load a whole topic as numpy arrays, one per flattened field.

        The vectorised decoder reads the bag chunk by chunk into arrays preallocated from the
        summary's message count, so its peak memory is about the decoded fields (plus ~10 MB),
        not the topic's bytes as well; ``fields`` keeps only the named fields (the rest are
        stepped over), which saves both memory and time where a reader needs few of them.

        Parameters
        ----------
        topic : str
            Topic name.
        msgtype : str, optional
            Expected type; a mismatch raises :class:`BagTypeError`.
        vectorized : bool, optional
            Use the vectorised CDR decoder when the type allows (default); False decodes
            message by message with rosbags (reference path).
        fields : iterable of str, optional
            Flattened field names to return (default: all, and both times); ``log_time_ns`` and
            ``publish_time_ns`` may be named among them. A name the type does not have raises
            :class:`BagTypeError`.

        Returns
        -------
        dict of str to numpy.ndarray
            ``log_time_ns``, ``publish_time_ns`` and every field, nested names joined with
            dots (``header.stamp.sec``); strings and ragged sequences as object arrays,
            fixed arrays as 2-D arrays. Sorted by log time.

        Raises
        ------
        BagTopicError, BagTypeError, BagCorruptError
            Missing topic, wrong type, unknown field, undecodable data.
        """
        msgtype, keep, times = self._request(topic, msgtype, fields)
        fielddefs = self.types.typestore.fielddefs
        if vectorized:
            ahead = self._preloaded.pop(topic, None)
            if ahead is not None and ahead[0] == keep and ahead[1] == times:
                return ahead[2]
            program = compile_flat(fielddefs, msgtype, keep, _PRIM) if FLAT_DECODING else None
            if program is not None:
                try:
                    return decode_flat_topics(self, {topic: program}, {topic: times}, _Column)[topic]
                except FlatUnsupported:
                    pass
            try:
                return self._decode_stream(topic, msgtype, keep, set(times))
            except _Unsupported:
                pass
        buf, starts, ends, log, pub = self._topic_buffer(topic)
        out: dict[str, np.ndarray] = {"log_time_ns": log, "publish_time_ns": pub}
        if np.any(ends - starts < 4):
            raise BagCorruptError(self.path, "message shorter than the CDR header", topic)
        datas = [buf[a:b].tobytes() for a, b in zip(starts, ends)]
        del buf
        from rosbags.serde import SerdeError

        lists: dict[str, list] = {}
        deser = self.types.typestore.deserialize_cdr
        for i, d in enumerate(datas):
            try:
                msg = deser(d, msgtype)
            except SerdeError as exc:
                raise BagCorruptError(self.path, f"message #{i} does not decode as {msgtype}: {exc}", topic) from None
            _flatten(msg, fielddefs, msgtype, "", lists)
        if not datas:
            _flatten_empty(fielddefs, msgtype, "", lists)
        for key, vals in lists.items():
            if keep is not None and key not in keep:
                continue
            try:
                arr = np.array(vals)
                if arr.dtype.kind in "US":
                    arr = np.array(vals, dtype=object)
            except ValueError:
                arr = np.empty(len(vals), dtype=object)
                arr[:] = vals
            out[key] = arr
        return {key: values for key, values in out.items() if key in times or key not in ("log_time_ns", "publish_time_ns")}

    def encoder_samples(self, fields: Iterable[str] | None = None) -> dict[str, np.ndarray]:
        """Every encoder sample, per sample, from ``/encoder/sample`` and/or the batched
        ``/encoder/samples`` (:func:`gear_rattle_analysis.bag.streams.encoder_samples`; ``fields``
        limits the per-sample fields decoded)."""
        from .streams import encoder_samples

        return encoder_samples(self, fields)

    def servo_commands(self) -> dict[str, np.ndarray]:
        """Every servo command, per command, from ``/servo/command`` and/or the batched
        ``/servo/commands`` (:func:`gear_rattle_analysis.bag.streams.servo_commands`)."""
        from .streams import servo_commands

        return servo_commands(self)


# Decode flat types (no sequences) in one compiled walk per message (:mod:`.flat`); False: field by
# field with numpy (the general vectorised decoder), for comparison.
FLAT_DECODING = True

# A chunk whose records of the topic read make up at least this share of its bytes is kept whole
# (zero-copy) rather than compacted to those records: compacting a chunk of one topic only cost 30 %
# of the decoding time (bench_bag_decode.py) and saves at most the other third.
KEEP_WHOLE_CHUNK_SHARE = 0.67


def _unlink_quietly(name: str) -> None:
    """Remove a temporary file (the decompressed copy of a file-compressed storage file)."""
    try:
        os.unlink(name)
    except OSError:
        pass


def _message_records(data: np.ndarray, cids: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """(body offsets, lengths) of a chunk's Message records on ``cids`` (counted, then read); None
    when a record is cut off: the caller's walk then names it."""
    table = np.full(65536, -1, dtype=np.int64)
    table[cids] = 0
    none = np.zeros(0, dtype=np.int64)
    count = walk_message_records(data, table, none, none, none, none, none)
    if count < 0:
        return None
    positions, lengths, slots, log, pub = (np.empty(count, dtype=np.int64) for _ in range(5))
    walk_message_records(data, table, positions, lengths, slots, log, pub)
    return positions, lengths


def _u64_at(buf: np.ndarray, offsets: np.ndarray) -> np.ndarray:
    """Little-endian uint64 values at byte ``offsets`` of ``buf``, as int64."""
    if not len(offsets):
        return np.zeros(0, dtype=np.int64)
    return buf[offsets[:, None] + np.arange(8)].view("<u8").reshape(-1).astype(np.int64)


# Messages decoded at a time by the vectorised decoder (whole chunks are joined up to at least this
# many): its gathers build index matrices of several times the payload (e.g. 64 bytes per message
# for each float64 field), so a topic of millions of messages decoded in one piece peaked at several
# times its decoded size; in groups it holds one group's bytes and index matrices at a time.
DECODE_BLOCK_MESSAGES = 65536


def _join_chunks(
    chunks: list[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Several :meth:`BagReader._topic_chunks` items as one (bounds shifted into the joined buffer)."""
    if len(chunks) == 1:
        return chunks[0]
    bases = np.cumsum([0] + [c[0].size for c in chunks[:-1]])
    return (np.concatenate([c[0] for c in chunks]),
            np.concatenate([c[1] + b for c, b in zip(chunks, bases)]),
            np.concatenate([c[2] + b for c, b in zip(chunks, bases)]),
            np.concatenate([c[3] for c in chunks]),
            np.concatenate([c[4] for c in chunks]))


class _Column:
    """One decoded field gathered block by block into an array preallocated for ``capacity`` rows
    (grown by half when the count was short); blocks of objects (strings, ragged sequences) or of
    another width are kept as blocks and joined by :func:`_concat_blocks` as the one-piece decode
    would give them."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.array: np.ndarray | None = None
        self.rows = 0
        self.blocks: list[np.ndarray] | None = None

    def add(self, values: np.ndarray) -> None:
        arr = self.array
        fits = self.blocks is None and values.dtype != object and (
            arr is None or (values.shape[1:] == arr.shape[1:] and values.dtype == arr.dtype))
        if not fits:
            if self.blocks is None:
                self.blocks = [arr[: self.rows]] if arr is not None else []
                self.array = None
            self.blocks.append(values)
            return
        n = len(values)
        if arr is None:
            arr = self.array = np.empty((max(self.capacity, n), *values.shape[1:]), dtype=values.dtype)
        elif self.rows + n > len(arr):
            grown = np.empty((max(self.rows + n, len(arr) + len(arr) // 2), *arr.shape[1:]), dtype=arr.dtype)
            grown[: self.rows] = arr[: self.rows]
            arr = self.array = grown
        arr[self.rows : self.rows + n] = values
        self.rows += n

    def result(self) -> np.ndarray:
        if self.blocks is not None:
            return _concat_blocks(self.blocks)
        assert self.array is not None
        return self.array if self.rows == len(self.array) else self.array[: self.rows].copy()


def _concat_blocks(parts: list[np.ndarray]) -> np.ndarray:
    """One field's blocks as the one-piece decode gives it: a 2-D array when every block is 2-D with
    the same width (a fixed array, or a sequence of one length throughout), else an object array of
    rows (a ragged sequence, or blocks whose sequences differ in length); 1-D blocks concatenated."""
    if len(parts) == 1:
        return parts[0]
    two_d = [p.ndim == 2 for p in parts]
    if all(two_d) and len({p.shape[1] for p in parts}) == 1:
        return np.concatenate(parts, axis=0)
    if any(two_d):
        rows = [row for p in parts for row in p]  # rows of 2-D blocks, elements of ragged ones
        out = np.empty(len(rows), dtype=object)
        for i, row in enumerate(rows):
            out[i] = row
        return out
    return np.concatenate(parts)


def _flatten_empty(fielddefs: dict[str, Any], msgtype: str, prefix: str, out: dict[str, list]) -> None:
    from rosbags.interfaces import Nodetype

    for name, desc in fielddefs[msgtype][1]:
        if desc[0] == Nodetype.NAME:
            _flatten_empty(fielddefs, desc[1], prefix + name + ".", out)
        else:
            out[prefix + name] = []
