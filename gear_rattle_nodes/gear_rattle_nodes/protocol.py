"""The GRIO UDP datagram protocol between the rig PC and the rig's embedded I/O controller.

No ROS import.  The full specification (byte tables, semantics, timing, versioning) is
``docs/protocol.md``; this module is its executable form and the two must agree.

Every datagram is one fixed-length, struct-packed, big-endian record::

    header (20 bytes) | payload (fixed length per message type) | CRC-32 (4 bytes)

Header: magic ``b"GRIO"``, protocol version (uint8, :data:`PROTOCOL_VERSION` = 1), message
type (uint8, :class:`MessageType`), header flags (uint16, :class:`HeaderFlags`), sequence
number (uint32, per sender and per message stream, wraps at 2**32), hardware timestamp
(uint64, ns of the sender's clock).  The CRC is ``zlib.crc32`` of every byte before it.

Public front
------------
:func:`encode` turns one of the frozen datagram classes (:class:`EncoderSampleDatagram`,
:class:`TorqueCommandDatagram`, :class:`StatusDatagram`, :class:`HelloDatagram`,
:class:`ResetDatagram`) into bytes; :func:`decode` turns bytes back into one of them or raises
:class:`ProtocolError` whose :attr:`ProtocolError.reason` is a :class:`Reason`.

Examples
--------
>>> d = EncoderSampleDatagram(sequence=7, hardware_stamp_ns=7_000_000, counts_drive=-5, counts_driven=12)
>>> decode(encode(d)) == d
True
"""

from __future__ import annotations

import enum
import math
import struct
import zlib
from dataclasses import dataclass
from typing import Final

__all__ = [
    "COUNTER_MODULUS",
    "CRC_SIZE_BYTES",
    "DATAGRAM_SIZE_BYTES",
    "HEADER_SIZE_BYTES",
    "MAGIC",
    "MAX_DATAGRAM_SIZE_BYTES",
    "PROTOCOL_VERSION",
    "SEQUENCE_MODULUS",
    "Datagram",
    "EncoderSampleDatagram",
    "HeaderFlags",
    "HelloDatagram",
    "MessageType",
    "ProtocolError",
    "Reason",
    "ResetDatagram",
    "StatusBits",
    "StatusDatagram",
    "StatusEvent",
    "TorqueCommandDatagram",
    "decode",
    "encode",
    "sequence_delta",
    "wrap_int32",
    "wrap_uint32",
]

MAGIC: Final = b"GRIO"
PROTOCOL_VERSION: Final = 1
SEQUENCE_MODULUS: Final = 1 << 32
"""Sequence numbers are uint32 and wrap from 2**32 - 1 to 0."""
COUNTER_MODULUS: Final = 1 << 32
"""Encoder counters are int32 two's complement: they wrap from 2**31 - 1 to -2**31."""

_HEADER = struct.Struct(">4sBBHIQ")  # magic, version, type, flags, sequence, stamp_ns
_CRC = struct.Struct(">I")
HEADER_SIZE_BYTES: Final = _HEADER.size  # 20
CRC_SIZE_BYTES: Final = _CRC.size  # 4

_INT32_MIN, _INT32_MAX = -(1 << 31), (1 << 31) - 1
_UINT8_MAX, _UINT16_MAX, _UINT32_MAX, _UINT64_MAX = 0xFF, 0xFFFF, 0xFFFFFFFF, 0xFFFFFFFFFFFFFFFF


class MessageType(enum.IntEnum):
    """Message type byte of the header; the direction is part of the definition."""

    ENCODER_SAMPLE = 1
    """controller -> PC: one sample of both shaft encoders, once per control period."""
    TORQUE_COMMAND = 2
    """PC -> controller: motor torque demand answering one encoder sample."""
    STATUS = 3
    """controller -> PC: state, counters and the event that caused it (startup, shutdown, ...)."""
    HELLO = 4
    """PC -> controller: start a session; the controller answers with STATUS and the current sample."""
    RESET = 5
    """PC -> controller: clear latched faults (watchdog trip, controller fault)."""


class HeaderFlags(enum.IntFlag):
    """Header flag bits (uint16).  Unknown bits are sent as zero and ignored on receipt."""

    NONE = 0
    SIMULATED = 0x0001
    """The sender is a simulated controller (sim_controller), not the rig's hardware."""
    LOCKSTEP = 0x0002
    """The controller's clock advances one control period per answered sample, not on the wall clock."""


class StatusBits(enum.IntFlag):
    """Controller status word (uint32) carried by ENCODER_SAMPLE and STATUS."""

    NONE = 0
    MOTOR_ENABLED = 0x0001
    """The amplifier is enabled and applies the commanded torque."""
    TORQUE_SATURATED = 0x0002
    """The amplifier clipped the commanded torque at its limit during this period."""
    CONTROLLER_FAULT = 0x0004
    """Latched controller fault (motor disabled until RESET)."""
    WATCHDOG_TRIPPED = 0x0008
    """Latched: no torque command within the watchdog timeout; torque zeroed until RESET."""
    COMMAND_RECEIVED = 0x0010
    """At least one valid TORQUE_COMMAND was applied since start or RESET."""
    COMMAND_REJECTED = 0x0020
    """A TORQUE_COMMAND was rejected (malformed, stale or non-finite) since the previous sample."""
    SHUTTING_DOWN = 0x0040
    """The controller is stopping: torque is zero, this is among its last datagrams."""


class StatusEvent(enum.IntEnum):
    """Why a STATUS datagram was sent.  Receivers must accept codes they do not know."""

    STARTUP = 1
    PERIODIC = 2
    HELLO_ACK = 3
    WATCHDOG = 4
    FAULT = 5
    RESET_DONE = 6
    SHUTDOWN = 7


class Reason(enum.StrEnum):
    """Reason codes of :class:`ProtocolError`; the values name counters (``rejected_<value>``)."""

    SHORT = "short"
    """Shorter than the smallest datagram, or than the fixed length of its type."""
    LONG = "long"
    """Longer than the fixed length of its type."""
    BAD_MAGIC = "bad_magic"
    BAD_VERSION = "bad_version"
    BAD_TYPE = "bad_type"
    BAD_CHECKSUM = "bad_checksum"
    NON_FINITE = "non_finite"
    """A float field is NaN or infinite."""
    BAD_FIELD = "bad_field"
    """A field has a value outside its defined set (e.g. enable not 0/1)."""
    OUT_OF_RANGE = "out_of_range"
    """Encoding only: a value does not fit its wire type."""


class ProtocolError(ValueError):
    """A datagram cannot be decoded (or a value cannot be encoded).

    Parameters
    ----------
    reason : Reason
        Machine-readable reason code.
    detail : str
        Human-readable detail (field name, value).
    """

    def __init__(self, reason: Reason, detail: str) -> None:
        self.reason = reason
        self.detail = detail
        super().__init__(f"{reason.name}: {detail}")


# ---------------------------------------------------------------------------------------------
# Datagram classes.  Header fields (sequence, hardware_stamp_ns, flags) come first in each.
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True, slots=True)
class EncoderSampleDatagram:
    """ENCODER_SAMPLE (controller -> PC), 48 bytes on the wire.

    Attributes
    ----------
    sequence : int
        Sample sequence number (uint32, +1 per control period, wraps at 2**32).
    hardware_stamp_ns : int
        Controller clock at the sampling instant [ns since controller start] (uint64).
    counts_drive, counts_driven : int
        Raw int32 quadrature counters of the drive and driven shaft [counts]; they wrap at 2**31.
    status : StatusBits
        Controller status word.
    command_answers_sequence : int
        ``answers_sequence`` of the TORQUE_COMMAND applied during the period that ended at this
        sample (uint32; 0 before the first command, see ``StatusBits.COMMAND_RECEIVED``).
    applied_torque_nm : float
        Torque the amplifier applied during that period, after the watchdog and clipping [N m].
    flags : HeaderFlags
        Header flags.
    """

    sequence: int
    hardware_stamp_ns: int
    counts_drive: int
    counts_driven: int
    status: StatusBits = StatusBits.NONE
    command_answers_sequence: int = 0
    applied_torque_nm: float = 0.0
    flags: HeaderFlags = HeaderFlags.NONE

    TYPE = MessageType.ENCODER_SAMPLE


@dataclass(frozen=True, slots=True)
class TorqueCommandDatagram:
    """TORQUE_COMMAND (PC -> controller), 40 bytes on the wire.

    Attributes
    ----------
    sequence : int
        Command sequence number of the PC (uint32, its own stream, wraps at 2**32).
    hardware_stamp_ns : int
        PC monotonic clock when the command was sent [ns] (uint64).
    torque_nm : float
        Motor torque demand [N m]; must be finite.
    enable : bool
        Amplifier enable; ``False`` means zero torque whatever ``torque_nm`` says.
    answers_sequence : int
        Sequence of the ENCODER_SAMPLE this command answers (uint32).
    flags : HeaderFlags
        Header flags.
    """

    sequence: int
    hardware_stamp_ns: int
    torque_nm: float
    enable: bool
    answers_sequence: int
    flags: HeaderFlags = HeaderFlags.NONE

    TYPE = MessageType.TORQUE_COMMAND


@dataclass(frozen=True, slots=True)
class StatusDatagram:
    """STATUS (controller -> PC), 56 bytes on the wire.

    Attributes
    ----------
    sequence : int
        Status sequence number (uint32, separate stream from the samples).
    hardware_stamp_ns : int
        Controller clock [ns].
    status : StatusBits
        Controller status word.
    event : StatusEvent or int
        Why this STATUS was sent (unknown codes are kept as plain ints).
    applied_torque_nm : float
        Torque the amplifier applies now [N m].
    commands_accepted, commands_rejected, watchdog_trips, samples_sent : int
        Controller counters since start, modulo 2**32.
    flags : HeaderFlags
        Header flags.
    """

    sequence: int
    hardware_stamp_ns: int
    status: StatusBits
    event: StatusEvent | int
    applied_torque_nm: float = 0.0
    commands_accepted: int = 0
    commands_rejected: int = 0
    watchdog_trips: int = 0
    samples_sent: int = 0
    flags: HeaderFlags = HeaderFlags.NONE

    TYPE = MessageType.STATUS


@dataclass(frozen=True, slots=True)
class HelloDatagram:
    """HELLO (PC -> controller), 32 bytes on the wire.

    Attributes
    ----------
    sequence, hardware_stamp_ns : int
        Header fields (PC clock).
    session_id : int
        Nonce chosen by the PC for this session (uint32); echoed nowhere, logged by the controller.
    flags : HeaderFlags
        Header flags.
    """

    sequence: int
    hardware_stamp_ns: int
    session_id: int = 0
    flags: HeaderFlags = HeaderFlags.NONE

    TYPE = MessageType.HELLO


@dataclass(frozen=True, slots=True)
class ResetDatagram:
    """RESET (PC -> controller), 32 bytes on the wire.

    Attributes
    ----------
    sequence, hardware_stamp_ns : int
        Header fields (PC clock).
    clear_mask : StatusBits
        Latched bits to clear; ``StatusBits.NONE`` (0) clears all latched faults.
    flags : HeaderFlags
        Header flags.
    """

    sequence: int
    hardware_stamp_ns: int
    clear_mask: StatusBits = StatusBits.NONE
    flags: HeaderFlags = HeaderFlags.NONE

    TYPE = MessageType.RESET


Datagram = EncoderSampleDatagram | TorqueCommandDatagram | StatusDatagram | HelloDatagram | ResetDatagram

# Payload layouts (big-endian, "x" = reserved byte, sent 0, ignored on receipt).
_P_SAMPLE = struct.Struct(">iiIId")  # counts_drive, counts_driven, status, command_answers_sequence, applied_torque
_P_COMMAND = struct.Struct(">dIB3x")  # torque_nm, answers_sequence, enable
_P_STATUS = struct.Struct(">IB3xdIIII")  # status, event, applied_torque, accepted, rejected, wd trips, samples
_P_HELLO = struct.Struct(">I4x")  # session_id
_P_RESET = struct.Struct(">I4x")  # clear_mask

_PAYLOADS: dict[int, struct.Struct] = {
    MessageType.ENCODER_SAMPLE: _P_SAMPLE,
    MessageType.TORQUE_COMMAND: _P_COMMAND,
    MessageType.STATUS: _P_STATUS,
    MessageType.HELLO: _P_HELLO,
    MessageType.RESET: _P_RESET,
}
DATAGRAM_SIZE_BYTES: Final[dict[MessageType, int]] = {
    MessageType(t): HEADER_SIZE_BYTES + p.size + CRC_SIZE_BYTES for t, p in _PAYLOADS.items()
}
"""Fixed total length of each message type [bytes]: 48, 40, 56, 32, 32."""
_MIN_SIZE = HEADER_SIZE_BYTES + CRC_SIZE_BYTES
MAX_DATAGRAM_SIZE_BYTES: Final = max(DATAGRAM_SIZE_BYTES.values())
_SIZES = {int(t): n for t, n in DATAGRAM_SIZE_BYTES.items()}


def wrap_int32(value: int) -> int:
    """Reduce an integer to the int32 two's-complement range (what a hardware counter holds)."""
    return ((value + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)


def wrap_uint32(value: int) -> int:
    """Reduce an integer modulo 2**32 (sequence numbers)."""
    return value & 0xFFFFFFFF


def sequence_delta(new: int, old: int) -> int:
    """Signed distance from ``old`` to ``new`` in uint32 sequence space.

    Parameters
    ----------
    new, old : int
        Sequence numbers in [0, 2**32).

    Returns
    -------
    int
        ``d`` in [-2**31, 2**31) with ``new == (old + d) mod 2**32``: 1 for the next sequence,
        0 for a duplicate, negative for an older (stale, reordered) one.
    """
    return ((new - old + (1 << 31)) & 0xFFFFFFFF) - (1 << 31)


# --------------------------------------------------------------------------------- encoding


def _check_uint(name: str, value: int, maximum: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not 0 <= value <= maximum:
        raise ProtocolError(Reason.OUT_OF_RANGE, f"{name}={value!r} is not an integer in [0, {maximum}]")


def _check_int32(name: str, value: int) -> None:
    if isinstance(value, bool) or not isinstance(value, int) or not _INT32_MIN <= value <= _INT32_MAX:
        raise ProtocolError(Reason.OUT_OF_RANGE, f"{name}={value!r} is not an int32 (wrap it with wrap_int32)")


def _check_finite(name: str, value: float) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ProtocolError(Reason.OUT_OF_RANGE, f"{name}={value!r} is not a number") from None
    if not math.isfinite(value):
        raise ProtocolError(Reason.NON_FINITE, f"{name}={value!r}")
    return value


def _seal(msg_type: int, flags: int, sequence: int, stamp_ns: int, payload: bytes) -> bytes:
    _check_uint("sequence", sequence, _UINT32_MAX)
    _check_uint("hardware_stamp_ns", stamp_ns, _UINT64_MAX)
    _check_uint("flags", int(flags), _UINT16_MAX)
    body = _HEADER.pack(MAGIC, PROTOCOL_VERSION, msg_type, int(flags), sequence, stamp_ns) + payload
    return body + _CRC.pack(zlib.crc32(body))


def encode(message: Datagram) -> bytes:
    """Encode one datagram to its wire bytes.

    Parameters
    ----------
    message : Datagram
        One of the five datagram classes.

    Returns
    -------
    bytes
        The datagram, of length ``DATAGRAM_SIZE_BYTES[message.TYPE]``.

    Raises
    ------
    ProtocolError
        ``OUT_OF_RANGE`` if a field does not fit its wire type, ``NON_FINITE`` for a NaN or
        infinite float (the sender must replace it; the protocol never carries one).
    TypeError
        ``message`` is not a datagram class.
    """
    m = message
    if isinstance(m, EncoderSampleDatagram):
        _check_int32("counts_drive", m.counts_drive)
        _check_int32("counts_driven", m.counts_driven)
        _check_uint("status", int(m.status), _UINT32_MAX)
        _check_uint("command_answers_sequence", m.command_answers_sequence, _UINT32_MAX)
        torque = _check_finite("applied_torque_nm", m.applied_torque_nm)
        payload = _P_SAMPLE.pack(m.counts_drive, m.counts_driven, int(m.status), m.command_answers_sequence, torque)
    elif isinstance(m, TorqueCommandDatagram):
        torque = _check_finite("torque_nm", m.torque_nm)
        _check_uint("answers_sequence", m.answers_sequence, _UINT32_MAX)
        if not isinstance(m.enable, bool | int) or m.enable not in (0, 1):
            raise ProtocolError(Reason.OUT_OF_RANGE, f"enable={m.enable!r} is not a bool")
        payload = _P_COMMAND.pack(torque, m.answers_sequence, 1 if m.enable else 0)
    elif isinstance(m, StatusDatagram):
        _check_uint("status", int(m.status), _UINT32_MAX)
        _check_uint("event", int(m.event), _UINT8_MAX)
        torque = _check_finite("applied_torque_nm", m.applied_torque_nm)
        for name in ("commands_accepted", "commands_rejected", "watchdog_trips", "samples_sent"):
            _check_uint(name, getattr(m, name), _UINT32_MAX)
        payload = _P_STATUS.pack(
            int(m.status),
            int(m.event),
            torque,
            m.commands_accepted,
            m.commands_rejected,
            m.watchdog_trips,
            m.samples_sent,
        )
    elif isinstance(m, HelloDatagram):
        _check_uint("session_id", m.session_id, _UINT32_MAX)
        payload = _P_HELLO.pack(m.session_id)
    elif isinstance(m, ResetDatagram):
        _check_uint("clear_mask", int(m.clear_mask), _UINT32_MAX)
        payload = _P_RESET.pack(int(m.clear_mask))
    else:
        raise TypeError(f"not a GRIO datagram: {type(message).__name__}")
    return _seal(m.TYPE, m.flags, m.sequence, m.hardware_stamp_ns, payload)


# --------------------------------------------------------------------------------- decoding

_HFLAGS = tuple(HeaderFlags(i) for i in range(4))  # only the defined bits survive decoding
_STATUS_CACHE: dict[int, StatusBits] = {}


def _status_bits(value: int) -> StatusBits:
    """``StatusBits(value)``, cached: IntFlag construction costs microseconds per call."""
    bits = _STATUS_CACHE.get(value)
    if bits is None:
        bits = StatusBits(value)
        if len(_STATUS_CACHE) < 4096:
            _STATUS_CACHE[value] = bits
    return bits


def decode(data: bytes | bytearray | memoryview) -> Datagram:
    """Decode and validate one datagram.

    The checks run in this order, and the first failing one names the reason: length below
    the 24-byte minimum (``SHORT``), magic (``BAD_MAGIC``), version (``BAD_VERSION``), type
    (``BAD_TYPE``), exact length of that type (``SHORT`` / ``LONG``), CRC-32 (``BAD_CHECKSUM``),
    then field values (``NON_FINITE``, ``BAD_FIELD``).

    Parameters
    ----------
    data : bytes-like
        One received datagram.

    Returns
    -------
    Datagram
        The decoded datagram.

    Raises
    ------
    ProtocolError
        The datagram is malformed; ``reason`` says how.
    """
    n = len(data)
    if n < _MIN_SIZE:
        raise ProtocolError(Reason.SHORT, f"{n} bytes < {_MIN_SIZE}")
    magic, version, msg_type, flags, sequence, stamp_ns = _HEADER.unpack_from(data, 0)
    if magic != MAGIC:
        raise ProtocolError(Reason.BAD_MAGIC, f"magic {bytes(magic)!r}")
    if version != PROTOCOL_VERSION:
        raise ProtocolError(Reason.BAD_VERSION, f"version {version}, expected {PROTOCOL_VERSION}")
    size = _SIZES.get(msg_type)
    if size is None:
        raise ProtocolError(Reason.BAD_TYPE, f"message type {msg_type}")
    if n != size:
        raise ProtocolError(
            Reason.SHORT if n < size else Reason.LONG, f"{n} bytes for type {msg_type}, expected {size}"
        )
    (crc,) = _CRC.unpack_from(data, size - CRC_SIZE_BYTES)
    if zlib.crc32(memoryview(data)[: size - CRC_SIZE_BYTES]) != crc:
        raise ProtocolError(Reason.BAD_CHECKSUM, f"CRC-32 mismatch (sequence field {sequence})")
    hflags = _HFLAGS[flags & 0x3]
    if msg_type == MessageType.ENCODER_SAMPLE:
        c1, c2, status, answers, torque = _P_SAMPLE.unpack_from(data, HEADER_SIZE_BYTES)
        if not math.isfinite(torque):
            raise ProtocolError(Reason.NON_FINITE, f"applied_torque_nm={torque!r}")
        return EncoderSampleDatagram(sequence, stamp_ns, c1, c2, _status_bits(status), answers, torque, hflags)
    if msg_type == MessageType.TORQUE_COMMAND:
        torque, answers, enable = _P_COMMAND.unpack_from(data, HEADER_SIZE_BYTES)
        if not math.isfinite(torque):
            raise ProtocolError(Reason.NON_FINITE, f"torque_nm={torque!r}")
        if enable > 1:
            raise ProtocolError(Reason.BAD_FIELD, f"enable={enable}, expected 0 or 1")
        return TorqueCommandDatagram(sequence, stamp_ns, torque, enable == 1, answers, hflags)
    if msg_type == MessageType.STATUS:
        status, event, torque, acc, rej, trips, sent = _P_STATUS.unpack_from(data, HEADER_SIZE_BYTES)
        if not math.isfinite(torque):
            raise ProtocolError(Reason.NON_FINITE, f"applied_torque_nm={torque!r}")
        try:
            event = StatusEvent(event)
        except ValueError:
            pass  # unknown event codes are kept as ints (versioning rules, docs/protocol.md)
        return StatusDatagram(sequence, stamp_ns, _status_bits(status), event, torque, acc, rej, trips, sent, hflags)
    if msg_type == MessageType.HELLO:
        (session_id,) = _P_HELLO.unpack_from(data, HEADER_SIZE_BYTES)
        return HelloDatagram(sequence, stamp_ns, session_id, hflags)
    (mask,) = _P_RESET.unpack_from(data, HEADER_SIZE_BYTES)
    return ResetDatagram(sequence, stamp_ns, _status_bits(mask), hflags)
