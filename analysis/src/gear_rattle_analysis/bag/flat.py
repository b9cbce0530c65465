"""One-pass decoding of flat CDR topics: several topics per pass over the chunks, compiled per message.

A *flat* message type holds primitives, fixed arrays of primitives, strings and nested messages
of these, but no sequence: ``EncoderSample``, ``ForcingSetpoint``, ``std_msgs/String``. Its
fields follow each other at offsets that only the lengths of its strings move, so the walk of
one message is a short program (align, copy so many bytes, read a string length) that a compiled
loop (numba) runs for every message of a chunk, straight out of the decompressed chunk: no byte
buffer gathered per topic, no index matrix per field, no Python object per message.

:func:`decode_flat_topics` reads each chunk once (one decompression and CRC check whatever the
number of topics asked for), walks its records once for all of them, and fills each topic's
columns (preallocated from the summary's message count). The result is, key for key and dtype
for dtype, what the field-by-field vectorised decoder of :mod:`.reader` gives: messages log-time
sorted within a chunk (stable), chunks in the reader's order, all sorted (stable) by log time
when chunks overlap in time; strings decoded as UTF-8 (errors replaced) up to their terminating
NUL. Anything irregular (a record cut off, a message shorter than its type, not plain
little-endian CDR, no messages) raises :class:`FlatUnsupported` and the caller decodes that
topic on the general path, which names the fault.

The chunks are decoded side by side in :data:`DECODE_THREADS` threads
(:func:`~gear_rattle_analysis.threads.map_in_threads`: decompression, CRC and the compiled walks
release the GIL) and added to the columns one after the other in the reader's order, so the
arrays are those of one thread whatever the number; a failure is that of the first chunk, in
that order, that fails, as when the chunks are decoded one after the other.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

import numba
import numpy as np

if TYPE_CHECKING:
    from collections.abc import Mapping

    from .index import Span
    from .reader import BagReader

__all__ = ["FlatProgram", "FlatUnsupported", "compile_flat", "decode_flat_topics", "walk_message_records"]

# op codes of a flat program's rows (kind, byte size of one element, element count, destination)
_OP_PRIM, _OP_STRING = 0, 1
# the smallest Message record: opcode + length (9), channel, sequence, log and publish time (22)
_MIN_MESSAGE_RECORD_BYTES = 9 + 22
# body bytes before a message's payload (channel u16, sequence u32, log time u64, publish time u64)
_MESSAGE_HEAD_BYTES = 22

#: Threads decoding chunks side by side (None: ``threads.worker_threads()``, the cores this process may
#: use; 1: one chunk after the other in the calling thread). The arrays are the same whatever the number.
DECODE_THREADS: int | None = None
#: Spans decoded per thread in one window (see ``_decode_spans``): bounds the decoded spans held.
DECODE_WINDOW_PER_THREAD = 16


class FlatUnsupported(Exception):
    """This topic (or this stretch of bag) is not decoded here; the general decoder takes it."""


@dataclass(frozen=True)
class _FlatField:
    """One field returned: flattened key, numpy dtype, element count (0: a scalar, 1-D column)
    and where the program leaves it (byte offset in the row, or string slot)."""

    key: str
    dtype: str
    count: int
    row_offset: int
    string_slot: int


@dataclass(frozen=True)
class FlatProgram:
    """The walk of one flat message type, for the fields wanted.

    Attributes
    ----------
    ops : numpy.ndarray
        ``(n_ops, 4)`` int64 rows ``(kind, element bytes, element count, destination)``; the
        destination is a byte offset in the row (primitives), a string slot (strings) or -1 (stepped over).
    row_bytes : int
        Bytes of the wanted primitives of one message.
    string_slots : int
        Number of wanted strings.
    fields : tuple
        The wanted fields in the type's order (the order of the returned keys).
    """

    ops: np.ndarray
    row_bytes: int
    string_slots: int
    fields: tuple[_FlatField, ...]


def compile_flat(fielddefs: dict[str, Any], msgtype: str, keep: frozenset[str] | None,
                 prim_types: Mapping[str, tuple[str, int]]) -> FlatProgram | None:
    """The flat program of ``msgtype`` (fields in ``keep`` gathered, the rest stepped over), or None
    when the type holds a sequence or a type the decoder does not know.

    Parameters
    ----------
    fielddefs : dict
        The rosbags typestore's field definitions.
    msgtype : str
        ``pkg/msg/Type``.
    keep : frozenset of str, optional
        Flattened field names to gather (None: all).
    prim_types : mapping
        Primitive type name -> (numpy dtype, byte size).

    Returns
    -------
    FlatProgram or None
        The program, or None for a type the general decoder takes.
    """
    ops: list[tuple[int, int, int, int]] = []
    fields: list[_FlatField] = []
    state = {"row": 0, "strings": 0}
    if not _compile_fields(fielddefs, msgtype, "", keep, prim_types, ops, fields, state):
        return None
    table = np.array(ops, dtype=np.int64).reshape(-1, 4)
    return FlatProgram(table, state["row"], state["strings"], tuple(fields))


def _compile_fields(fielddefs: dict[str, Any], msgtype: str, prefix: str, keep: frozenset[str] | None,
                    prim_types: Mapping[str, tuple[str, int]], ops: list[tuple[int, int, int, int]],
                    fields: list[_FlatField], state: dict[str, int]) -> bool:
    """Append the ops and wanted fields of ``msgtype`` (keys under ``prefix``); ``state`` counts the
    row bytes and string slots used. False when the type is not flat."""
    from rosbags.interfaces import Nodetype

    for name, (kind, detail) in fielddefs[msgtype][1]:
        key = prefix + name
        wanted = keep is None or key in keep
        if kind == Nodetype.NAME:
            if not _compile_fields(fielddefs, detail, key + ".", keep, prim_types, ops, fields, state):
                return False
            continue
        if kind == Nodetype.BASE:
            typ, count = detail[0], 0
        elif kind == Nodetype.ARRAY and detail[0][0] == Nodetype.BASE and int(detail[1]) > 0:
            typ, count = detail[0][1][0], int(detail[1])
        else:
            return False  # a sequence (or an array of messages): the general decoder
        if typ == "string" and count == 0:
            slot = state["strings"] if wanted else -1
            ops.append((_OP_STRING, 4, 1, slot))
            if wanted:
                fields.append(_FlatField(key, "O", 0, -1, slot))
                state["strings"] += 1
            continue
        if typ not in prim_types:
            return False
        dtype, size = prim_types[typ]
        offset = state["row"] if wanted else -1
        ops.append((_OP_PRIM, size, max(count, 1), offset))
        if wanted:
            # a fixed array of one element comes 1-D, as the field-by-field decoder gives it
            fields.append(_FlatField(key, dtype, count if count > 1 else 0, offset, -1))
            state["row"] += size * max(count, 1)
    return True


@numba.njit(cache=True, nogil=True)
def walk_message_records(data, slot_of_channel, positions, lengths, slots, log, pub):  # pragma: no cover - compiled
    """The Message records of the channels with a slot (``slot_of_channel[cid] >= 0``) in a chunk's
    records: body offset, body length, slot, log and publish time (0 for a body too short to hold
    them) of each, as many as the arrays hold. Returns their count (also those that did not fit),
    or -1 at a record that runs past the end (or whose channel id is cut off)."""
    n = data.size
    pos = 0
    count = 0
    while pos < n:
        if n - pos < 9:
            return -1
        rlen = np.uint64(0)
        for b in range(8):
            rlen |= np.uint64(data[pos + 1 + b]) << np.uint64(8 * b)
        if rlen > np.uint64(n - pos - 9):
            return -1
        length = np.int64(rlen)
        if data[pos] == 0x05:
            if n - pos < 11:
                return -1
            cid = np.int64(data[pos + 9]) | (np.int64(data[pos + 10]) << 8)
            slot = slot_of_channel[cid]
            if slot >= 0:
                if count < positions.size:
                    body = pos + 9
                    t_log = np.uint64(0)
                    t_pub = np.uint64(0)
                    if length >= 22:
                        for b in range(8):
                            t_log |= np.uint64(data[body + 6 + b]) << np.uint64(8 * b)
                            t_pub |= np.uint64(data[body + 14 + b]) << np.uint64(8 * b)
                    positions[count] = body
                    lengths[count] = length
                    slots[count] = slot
                    log[count] = np.int64(t_log)
                    pub[count] = np.int64(t_pub)
                count += 1
        pos += 9 + length
    return count


@numba.njit(cache=True, nogil=True)
def _u32_at(data, a):  # pragma: no cover - compiled
    return (np.int64(data[a]) | (np.int64(data[a + 1]) << 8) | (np.int64(data[a + 2]) << 16)
            | (np.int64(data[a + 3]) << 24))


@numba.njit(cache=True, nogil=True)
def _walk_layout(data, origin, end, ops, at, lens):  # pragma: no cover - compiled
    """Walk one message: each op's offset from ``origin`` into ``at``, each string's length into
    ``lens``; the offset of the message's end, or -1 when the message is shorter than its type."""
    rel = np.int64(0)
    for k in range(ops.shape[0]):
        size = ops[k, 1]
        if size > 1:
            rel = (rel + (size - 1)) & ~(size - 1)
        at[k] = rel
        if ops[k, 0] == 0:
            rel += size * ops[k, 2]
            if origin + rel > end:
                return -1
        else:
            if origin + rel + 4 > end:
                return -1
            n = _u32_at(data, origin + rel)
            rel += 4 + n
            if origin + rel > end:
                return -1
            lens[k] = n
    return rel


@numba.njit(cache=True, nogil=True, inline="always")
def _copy_bytes(data, a, fields, base, nbytes):  # pragma: no cover - compiled
    """``nbytes`` bytes of ``data`` from ``a`` into ``fields`` from ``base``; 4 and 8 (the common sizes)
    with a fixed count, which the compiler unrolls."""
    if nbytes == 8:
        for b in range(8):
            fields[base + b] = data[a + b]
    elif nbytes == 4:
        for b in range(4):
            fields[base + b] = data[a + b]
    else:
        for b in range(nbytes):
            fields[base + b] = data[a + b]


@numba.njit(cache=True, nogil=True)
def _run_program(data, starts, ends, ops, fields, string_pos, string_len):  # pragma: no cover - compiled
    """Run a flat program over the messages ``data[starts[i]:ends[i]]`` (CDR with its 4-byte
    header): each wanted primitive into its block of ``fields`` (the block of the field at row
    offset ``d`` begins at byte ``d * starts.size``, one element after the other), wanted strings'
    byte offsets and lengths (terminating NUL included) into ``string_pos[i]``, ``string_len[i]``.
    Returns -1, or the index of the first message that is not plain little-endian CDR or is
    shorter than its type.

    A message whose strings have the lengths of the last one walked has its layout (every field at
    the same offset, by induction over the strings): only those lengths are read before copying."""
    n_messages = starts.size
    n_ops = ops.shape[0]
    at = np.zeros(n_ops, dtype=np.int64)
    lens = np.zeros(n_ops, dtype=np.int64)
    string_ops = np.nonzero(ops[:, 0] == 1)[0]
    wanted = np.nonzero(ops[:, 3] >= 0)[0]
    extent = np.int64(-1)  # the end offset of the layout walked last (-1: none yet)
    for i in range(n_messages):
        start = starts[i]
        end = ends[i]
        if end - start < 4 or data[start] != 0 or data[start + 1] != 1:
            return i
        origin = start + 4
        same = extent >= 0 and origin + extent <= end
        if same:
            for k in string_ops:
                if _u32_at(data, origin + at[k]) != lens[k]:
                    same = False
                    break
        if not same:
            extent = _walk_layout(data, origin, end, ops, at, lens)
            if extent < 0:
                return i
        for k in wanted:
            dest = ops[k, 3]
            a = origin + at[k]
            if ops[k, 0] == 0:
                nbytes = ops[k, 1] * ops[k, 2]
                _copy_bytes(data, a, fields, dest * n_messages + i * nbytes, nbytes)
            else:
                string_pos[i, dest] = a + 4
                string_len[i, dest] = lens[k]
    return -1


@numba.njit(cache=True, nogil=True)
def _string_runs(data, pos, length):  # pragma: no cover - compiled
    """Indices of the strings (bytes at ``pos`` of ``data``, ``length`` with the terminating NUL) that
    differ from the one before them, the first included: the starts of runs of equal strings."""
    n = pos.size
    starts = np.empty(n, dtype=np.int64)
    runs = 0
    for i in range(n):
        same = i > 0 and length[i] == length[i - 1]
        if same:
            a, b = pos[i], pos[i - 1]
            for j in range(length[i] - 1):
                if data[a + j] != data[b + j]:
                    same = False
                    break
        if not same:
            starts[runs] = i
            runs += 1
    return starts[:runs]


def _strings(data: np.ndarray, pos: np.ndarray, length: np.ndarray) -> np.ndarray:
    """The strings at byte offsets ``pos`` of ``data`` (``length`` with the terminating NUL) as an
    object array: UTF-8 (errors replaced) without trailing NULs, as the field-by-field decoder gives
    them, each run of equal strings decoded once (a chunk of setpoints holds one or two run ids)."""
    starts = _string_runs(data, pos, length)
    texts = np.empty(starts.size, dtype=object)
    for r, i in enumerate(starts.tolist()):
        a, k = int(pos[i]), int(length[i])
        texts[r] = data[a : a + k - 1].tobytes().rstrip(b"\x00").decode("utf-8", "replace") if k > 1 else ""
    return np.repeat(texts, np.diff(np.append(starts, pos.size)))


class _TopicColumns:
    """The decoded columns of one topic, filled chunk by chunk."""

    def __init__(self, program: FlatProgram, capacity: int, times: set[str], column_type) -> None:
        self.program = program
        self.times = times
        self.columns = {f.key: column_type(capacity) for f in program.fields}
        self.log = column_type(capacity)
        self.pub = column_type(capacity)
        self.count = 0
        self.latest: int | None = None
        self.ordered = True

    def decode_part(self, data: np.ndarray, positions: np.ndarray, lengths: np.ndarray, log: np.ndarray,
                    pub: np.ndarray) -> tuple[list[np.ndarray], np.ndarray, np.ndarray]:
        """The columns of this topic's messages in one chunk (log-time sorted, stable) and their log and
        publish times; the sink is left as it is (chunks are decoded side by side, added in order)."""
        order = np.argsort(log, kind="stable")
        if np.any(order[1:] < order[:-1]):
            positions, lengths, log, pub = positions[order], lengths[order], log[order], pub[order]
        prog = self.program
        starts = positions + _MESSAGE_HEAD_BYTES
        n = starts.size
        blocks = np.empty(n * prog.row_bytes, dtype=np.uint8)
        string_pos = np.empty((n, prog.string_slots), dtype=np.int64)
        string_len = np.empty((n, prog.string_slots), dtype=np.int64)
        if _run_program(data, starts, positions + lengths, prog.ops, blocks, string_pos, string_len) >= 0:
            raise FlatUnsupported("a message the flat walk cannot read")
        values = []
        for f in prog.fields:
            if f.string_slot >= 0:
                values.append(_strings(data, string_pos[:, f.string_slot], string_len[:, f.string_slot]))
            else:
                width = np.dtype(f.dtype).itemsize * max(f.count, 1)
                block = blocks[f.row_offset * n : (f.row_offset + width) * n]
                values.append(block.view(f.dtype).reshape((n, f.count) if f.count else (n,)))
        return values, log, pub

    def add_part(self, part: tuple[list[np.ndarray], np.ndarray, np.ndarray]) -> None:
        """Append a chunk's :meth:`decode_part` (chunks in the reader's order)."""
        values, log, pub = part
        for f, column in zip(self.program.fields, values, strict=True):
            self.columns[f.key].add(column)
        if "log_time_ns" in self.times:
            self.log.add(log)
        if "publish_time_ns" in self.times:
            self.pub.add(pub)
        if (self.latest is not None and log[0] < self.latest) or np.any(log[1:] < log[:-1]):
            self.ordered = False
        self.latest = int(log.max()) if self.latest is None else max(self.latest, int(log.max()))
        if not self.ordered and "log_time_ns" not in self.times:  # needed to sort at the end
            raise _NeedLogTimes
        self.count += log.size

    def result(self) -> dict[str, np.ndarray]:
        if not self.count:
            raise FlatUnsupported("no messages")  # the general path gives the empty fields
        out = {"log_time_ns": self.log.result()} if "log_time_ns" in self.times else {}
        if "publish_time_ns" in self.times:
            out["publish_time_ns"] = self.pub.result()
        out.update({key: col.result() for key, col in self.columns.items()})
        if not self.ordered:
            order = np.argsort(out["log_time_ns"], kind="stable")
            out = {key: values[order] for key, values in out.items()}
        return out


class _NeedLogTimes(Exception):
    """Chunks overlap in time and the log times were not kept: decode again keeping them."""


def _span_messages(reader: BagReader, handles: dict[int, Any], fi: int, span: Span, table: np.ndarray
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """(records, body offsets, body lengths, slots, log times, publish times) of the wanted Message
    records of one span of the reader (``table``: slot per channel id of its file), in record order."""
    data = np.frombuffer(reader._span_records(handles, fi, span), dtype=np.uint8)
    most = data.size // _MIN_MESSAGE_RECORD_BYTES + 1
    positions, lengths, slots, log, pub = (np.empty(most, dtype=np.int64) for _ in range(5))
    count = walk_message_records(data, table, positions, lengths, slots, log, pub)
    if count < 0 or count > most or np.any(lengths[:count] < _MESSAGE_HEAD_BYTES + 4):
        raise FlatUnsupported("a record the flat walk cannot read, or a message without its CDR header")
    return data, positions[:count], lengths[:count], slots[:count], log[:count], pub[:count]


def _decode_span(reader: BagReader, handles: dict[int, Any], fi: int, span: Span, table: np.ndarray,
                 sinks: list[_TopicColumns]) -> list[tuple[list[np.ndarray], np.ndarray, np.ndarray] | None]:
    """Per sink: its :meth:`_TopicColumns.decode_part` of one span (None where the span holds none of
    its messages)."""
    data, positions, lengths, slots, log, pub = _span_messages(reader, handles, fi, span, table)
    if len(sinks) == 1:
        return [sinks[0].decode_part(data, positions, lengths, log, pub) if positions.size else None]
    parts: list[tuple[list[np.ndarray], np.ndarray, np.ndarray] | None] = []
    for k, sink in enumerate(sinks):
        sel = np.nonzero(slots == k)[0]
        parts.append(sink.decode_part(data, positions[sel], lengths[sel], log[sel], pub[sel]) if sel.size else None)
    return parts


def _decode_spans(reader: BagReader, slot_by_channel: dict[tuple[int, int], int], sinks: list[_TopicColumns],
                  threads: int | None) -> None:
    """Decode every span of the reader holding a wanted channel into ``sinks``, spans side by side in
    ``threads`` threads (None: :func:`~gear_rattle_analysis.threads.worker_threads`), each span's
    columns added in the reader's order as it comes. A failure is that of the first span, in the
    reader's order, that fails (the spans after it are not decoded), as one span after the other.

    The spans go in windows of :data:`DECODE_WINDOW_PER_THREAD` per thread: a thread never runs
    more than a window ahead of the span being added, so at most a window of decoded spans is held
    (one slow span would otherwise let the others pile up behind it)."""
    from ..threads import map_in_threads, worker_threads

    tables: dict[int, np.ndarray] = {}
    for (fi, cid), slot in slot_by_channel.items():
        tables.setdefault(fi, np.full(65536, -1, dtype=np.int64))[cid] = slot
    spans = [(fi, span) for fi, span in reader.chunks if fi in tables]
    local = threading.local()  # each thread's open files (seek and read are not shared)
    opened: list[dict[int, Any]] = []
    decoded: dict[int, list] = {}
    first_failed = [len(spans)]

    def decode(k: int) -> None:
        if k > first_failed[0]:
            return  # a span before it failed: its failure is the result
        handles = getattr(local, "handles", None)
        if handles is None:
            handles = local.handles = {}
            opened.append(handles)
        fi, span = spans[k]
        try:
            decoded[k] = _decode_span(reader, handles, fi, span, tables[fi], sinks)
        except BaseException:
            first_failed[0] = min(first_failed[0], k)
            raise

    def add(done: int) -> None:
        try:
            for sink, part in zip(sinks, decoded.pop(done - 1), strict=True):
                if part is not None:
                    sink.add_part(part)
        except BaseException:
            first_failed[0] = min(first_failed[0], done - 1)
            raise

    workers = threads if threads is not None else worker_threads()
    window = max(1, DECODE_WINDOW_PER_THREAD * workers)
    try:
        for w0 in range(0, len(spans), window):
            map_in_threads(decode, range(w0, min(w0 + window, len(spans))),
                           on_each=lambda done, w0=w0: add(w0 + done), max_workers=threads)
    finally:
        for handles in opened:
            for fh in handles.values():
                fh.close()


def decode_flat_topics(reader: BagReader, programs: Mapping[str, FlatProgram], times: Mapping[str, set[str]],
                       column_type) -> dict[str, dict[str, np.ndarray]]:
    """Decode the topics of ``programs`` in one pass over the reader's chunks.

    Parameters
    ----------
    reader : BagReader
        The bag (its chunks, channels and summary counts).
    programs : mapping
        Topic -> its :class:`FlatProgram`.
    times : mapping
        Topic -> which of ``log_time_ns`` and ``publish_time_ns`` to return.
    column_type : type
        The preallocated column class of :mod:`.reader`.

    Returns
    -------
    dict
        Topic -> its columns, as :meth:`BagReader.topic_arrays` returns them.

    Raises
    ------
    FlatUnsupported
        Something in the bag this decoder does not read (the general path names it).
    """
    topics = list(programs)
    spans = [span for _, span in reader.chunks]
    # chunks overlapping in time: the log times are needed to sort at the end (else the pass restarts)
    overlapping = any(b.start_ns < a.end_ns for a, b in zip(spans, spans[1:]))
    keep_log = {t: set(times[t]) | ({"log_time_ns"} if overlapping else set()) for t in topics}
    while True:
        slot_by_channel = {key: k for k, t in enumerate(topics) for key in reader._topic_channels.get(t, [])}
        sinks = [_TopicColumns(programs[t], reader.topics[t].message_count, keep_log[t], column_type) for t in topics]
        try:
            _decode_spans(reader, slot_by_channel, sinks, DECODE_THREADS)
        except _NeedLogTimes:  # rare (chunks overlapping in time): again, with the times to sort by
            keep_log = {t: keep_log[t] | {"log_time_ns"} for t in topics}
            continue
        out = {}
        for t, sink in zip(topics, sinks, strict=True):
            out[t] = sink.result()
            if "log_time_ns" not in times[t]:
                out[t].pop("log_time_ns", None)
        return out
