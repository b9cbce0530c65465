"""The GRIO UDP datagram protocol between the rig PC and the rig's embedded I/O controller.

No ROS import.  The full specification (byte tables, semantics, timing, versioning) is
``docs/protocol.md``; this module is its executable form and the two must agree.

Every datagram is one fixed-length, struct-packed, big-endian record::

    header (20 bytes) | payload (fixed length per message type) | MAC (16 bytes)

Header: magic ``b"GRIO"``, protocol version (uint8, :data:`PROTOCOL_VERSION` = 2), message
type (uint8, :class:`MessageType`), header flags (uint16, :class:`HeaderFlags`), sequence
number (uint32, per sender and per message stream, wraps at 2**32), hardware timestamp
(uint64, ns of the sender's clock).  The MAC is HMAC-SHA256, truncated to 16 bytes, of every
byte before it, keyed per session and per direction (:class:`KeySchedule`): a datagram is valid
only in the session and the direction it was made for, and its sequence number is authenticated.

Public front
------------
:func:`encode` turns one of the frozen datagram classes (:class:`EncoderSampleDatagram`,
:class:`TorqueCommandDatagram`, :class:`StatusDatagram`, :class:`HelloDatagram`,
:class:`ResetDatagram`, :class:`SessionDatagram`) into bytes sealed with a :class:`MacKey`;
:func:`decode` checks the bytes against the receiver's key table (:func:`pc_receive_keys`,
:func:`controller_receive_keys`) and turns them back into one of them, or raises
:class:`ProtocolError` whose :attr:`ProtocolError.reason` is a :class:`Reason`.

Examples
--------
>>> keys = KeySchedule(bytes(range(32))).session(bytes(16), bytes(16))
>>> d = EncoderSampleDatagram(sequence=7, hardware_stamp_ns=7_000_000, counts_drive=-5, counts_driven=12)
>>> decode(encode(d, keys.controller_to_pc), pc_receive_keys(KeySchedule(bytes(range(32))), keys)) == d
True
"""

from __future__ import annotations

import enum
import hashlib
import hmac
import math
import struct
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

__all__ = [
    "CONTROLLER_MESSAGES",
    "COUNTER_MODULUS",
    "DATAGRAM_SIZE_BYTES",
    "HEADER_SIZE_BYTES",
    "MAC_SIZE_BYTES",
    "MAGIC",
    "MAX_DATAGRAM_SIZE_BYTES",
    "MIN_SHARED_KEY_BYTES",
    "NONCE_SIZE_BYTES",
    "PC_MESSAGES",
    "PROTOCOL_VERSION",
    "SEQUENCE_MODULUS",
    "SEQUENCE_WINDOW",
    "Datagram",
    "EncoderSampleDatagram",
    "HeaderFlags",
    "HelloDatagram",
    "KeySchedule",
    "MacKey",
    "MessageType",
    "ProtocolError",
    "Reason",
    "ReceiveKeys",
    "ResetDatagram",
    "SessionDatagram",
    "SessionKeys",
    "StatusBits",
    "StatusDatagram",
    "StatusEvent",
    "TorqueCommandDatagram",
    "controller_receive_keys",
    "decode",
    "encode",
    "pc_receive_keys",
    "peek_message_type",
    "sequence_delta",
    "sequence_verdict",
    "wrap_int32",
    "wrap_uint32",
]

MAGIC: Final = b"GRIO"
PROTOCOL_VERSION: Final = 2
SEQUENCE_WINDOW: Final = 1000
"""Largest forward step of an authenticated sequence a receiver accepts [datagrams]: a datagram
more than this far ahead of the last accepted one is rejected (``FAR_AHEAD``), never adopted."""
MAC_SIZE_BYTES: Final = 16
"""HMAC-SHA256 truncated to 128 bits (as HMAC-SHA-256-128 of RFC 4868): a forger's chance per
datagram is 2**-128, 16 bytes fewer per datagram than the full tag."""
NONCE_SIZE_BYTES: Final = 16
"""Size of the PC's and the controller's session nonces [bytes] (random, one pair per session)."""
MIN_SHARED_KEY_BYTES: Final = 16
"""Shortest shared key accepted [bytes] (128 bits); key files made by the suite hold 32."""
SEQUENCE_MODULUS: Final = 1 << 32
"""Sequence numbers are uint32 and wrap from 2**32 - 1 to 0."""
COUNTER_MODULUS: Final = 1 << 32
"""Encoder counters are int32 two's complement: they wrap from 2**31 - 1 to -2**31."""

_HEADER = struct.Struct(">4sBBHIQ")  # magic, version, type, flags, sequence, stamp_ns
HEADER_SIZE_BYTES: Final = _HEADER.size  # 20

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
    SESSION = 6
    """controller -> PC: answer to HELLO carrying the controller's nonce; starts the session keys."""


PC_MESSAGES: Final = frozenset({MessageType.TORQUE_COMMAND, MessageType.HELLO, MessageType.RESET})
"""Message types the PC sends (and only the controller accepts)."""
CONTROLLER_MESSAGES: Final = frozenset({MessageType.ENCODER_SAMPLE, MessageType.STATUS, MessageType.SESSION})
"""Message types the controller sends (and only the PC accepts)."""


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
    """A PC datagram was rejected (malformed, unauthenticated, replayed, stale) since the previous sample."""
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
    STOP_APPLIED = 8
    """Lockstep: a stop (``enable`` 0 or zero torque) answering a sample already passed was applied."""


class Reason(enum.StrEnum):
    """Reason codes of :class:`ProtocolError`; the values name counters (``rejected_<value>``).

    :func:`decode` raises the first ten; ``REPLAYED``, ``FAR_AHEAD`` and ``UNSOLICITED`` are the
    receivers' verdicts on authenticated datagrams (sequence and session rules, docs/protocol.md).
    """

    SHORT = "short"
    """Shorter than the smallest datagram, or than the fixed length of its type."""
    LONG = "long"
    """Longer than the fixed length of its type."""
    BAD_MAGIC = "bad_magic"
    BAD_VERSION = "bad_version"
    BAD_TYPE = "bad_type"
    WRONG_DIRECTION = "wrong_direction"
    """A message type this receiver never accepts (a PC message at the PC, ...)."""
    NO_SESSION = "no_session"
    """A session message (sample, status, command, reset) before any session key exists."""
    BAD_MAC = "bad_mac"
    """The MAC does not match: forged, corrupted, or made for another session or direction."""
    NON_FINITE = "non_finite"
    """A float field is NaN or infinite."""
    BAD_FIELD = "bad_field"
    """A field has a value outside its defined set (e.g. enable not 0/1)."""
    REPLAYED = "replayed"
    """Authenticated, but its sequence is not newer than the last accepted one of its stream
    (a HELLO: its nonce was seen before)."""
    FAR_AHEAD = "far_ahead"
    """Authenticated, but its sequence is more than :data:`SEQUENCE_WINDOW` ahead of the last accepted."""
    UNSOLICITED = "unsolicited"
    """A SESSION datagram that does not answer the PC's pending HELLO."""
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
    """ENCODER_SAMPLE (controller -> PC), 60 bytes on the wire.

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
    """TORQUE_COMMAND (PC -> controller), 52 bytes on the wire.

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
    """STATUS (controller -> PC), 68 bytes on the wire.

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
    """HELLO (PC -> controller), 52 bytes on the wire; sealed with :attr:`KeySchedule.hello`.

    Attributes
    ----------
    sequence, hardware_stamp_ns : int
        Header fields (PC clock); ``sequence`` is the PC's current transmit sequence, from which
        the controller's window for the new session's commands starts.
    pc_nonce : bytes
        16 random bytes chosen by the PC for this session (never reused).
    flags : HeaderFlags
        Header flags.
    """

    sequence: int
    hardware_stamp_ns: int
    pc_nonce: bytes = bytes(NONCE_SIZE_BYTES)
    flags: HeaderFlags = HeaderFlags.NONE

    TYPE = MessageType.HELLO


@dataclass(frozen=True, slots=True)
class ResetDatagram:
    """RESET (PC -> controller), 44 bytes on the wire.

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


@dataclass(frozen=True, slots=True)
class SessionDatagram:
    """SESSION (controller -> PC), 68 bytes on the wire; sealed with :attr:`KeySchedule.session_offer`.

    The controller's answer to a HELLO: both nonces, from which both ends derive the session's
    keys (:meth:`KeySchedule.session`).  The PC takes it only if ``pc_nonce`` is the nonce of its
    pending HELLO (single use), so an old SESSION datagram replayed starts nothing.

    Attributes
    ----------
    sequence, hardware_stamp_ns : int
        Header fields (the controller's status sequence stream and clock).
    pc_nonce : bytes
        The nonce of the HELLO this answers (16 bytes).
    controller_nonce : bytes
        16 random bytes chosen by the controller for this session.
    flags : HeaderFlags
        Header flags.
    """

    sequence: int
    hardware_stamp_ns: int
    pc_nonce: bytes
    controller_nonce: bytes
    flags: HeaderFlags = HeaderFlags.NONE

    TYPE = MessageType.SESSION


Datagram = (
    EncoderSampleDatagram | TorqueCommandDatagram | StatusDatagram | HelloDatagram | ResetDatagram | SessionDatagram
)

# Payload layouts (big-endian, "x" = reserved byte, sent 0, ignored on receipt).
_P_SAMPLE = struct.Struct(">iiIId")  # counts_drive, counts_driven, status, command_answers_sequence, applied_torque
_P_COMMAND = struct.Struct(">dIB3x")  # torque_nm, answers_sequence, enable
_P_STATUS = struct.Struct(">IB3xdIIII")  # status, event, applied_torque, accepted, rejected, wd trips, samples
_P_HELLO = struct.Struct(">16s")  # pc_nonce
_P_RESET = struct.Struct(">I4x")  # clear_mask
_P_SESSION = struct.Struct(">16s16s")  # pc_nonce, controller_nonce

_PAYLOADS: dict[int, struct.Struct] = {
    MessageType.ENCODER_SAMPLE: _P_SAMPLE,
    MessageType.TORQUE_COMMAND: _P_COMMAND,
    MessageType.STATUS: _P_STATUS,
    MessageType.HELLO: _P_HELLO,
    MessageType.RESET: _P_RESET,
    MessageType.SESSION: _P_SESSION,
}
DATAGRAM_SIZE_BYTES: Final[dict[MessageType, int]] = {
    MessageType(t): HEADER_SIZE_BYTES + p.size + MAC_SIZE_BYTES for t, p in _PAYLOADS.items()
}
"""Fixed total length of each message type [bytes]: 60, 52, 68, 52, 44, 68."""
_MIN_SIZE = HEADER_SIZE_BYTES + MAC_SIZE_BYTES
MAX_DATAGRAM_SIZE_BYTES: Final = max(DATAGRAM_SIZE_BYTES.values())
_SIZES = {int(t): n for t, n in DATAGRAM_SIZE_BYTES.items()}
_N_TYPES = max(_SIZES) + 1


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


def sequence_verdict(new: int, last_accepted: int, window: int = SEQUENCE_WINDOW) -> Reason | None:
    """The bounded acceptance rule of an authenticated stream (docs/protocol.md, section 5).

    Parameters
    ----------
    new, last_accepted : int
        Sequence of the arriving datagram and of the last one accepted on its stream (uint32).
    window : int
        Largest forward step accepted (:data:`SEQUENCE_WINDOW`).

    Returns
    -------
    Reason or None
        ``None``: accept (``0 < d <= window``); ``Reason.REPLAYED`` for ``d <= 0``;
        ``Reason.FAR_AHEAD`` for ``d > window``.
    """
    d = sequence_delta(new, last_accepted)
    if d <= 0:
        return Reason.REPLAYED
    if d > window:
        return Reason.FAR_AHEAD
    return None


# --------------------------------------------------------------------------------- keys


class MacKey:
    """One HMAC-SHA256 key, prepared once (its padded key blocks hashed) for the 1 kHz path.

    Parameters
    ----------
    key : bytes
        The key (32 bytes from :class:`KeySchedule`).
    """

    __slots__ = ("_base",)

    def __init__(self, key: bytes) -> None:
        self._base = hmac.new(bytes(key), digestmod=hashlib.sha256)

    def tag(self, data: bytes | bytearray | memoryview) -> bytes:
        """The truncated MAC of ``data`` (:data:`MAC_SIZE_BYTES` bytes)."""
        h = self._base.copy()
        h.update(data)
        return h.digest()[:MAC_SIZE_BYTES]

    def __repr__(self) -> str:  # never shows key material
        return "MacKey(<secret>)"


@dataclass(frozen=True, slots=True)
class SessionKeys:
    """The two keys of one session, one per direction.

    Attributes
    ----------
    pc_to_controller : MacKey
        Seals TORQUE_COMMAND and RESET.
    controller_to_pc : MacKey
        Seals ENCODER_SAMPLE and STATUS.
    """

    pc_to_controller: MacKey
    controller_to_pc: MacKey


class KeySchedule:
    """Keys derived from the shared key: HKDF-SHA256 (RFC 5869), one output block per key.

    ``PRK = HMAC(salt=b"GRIO v2", shared_key)``; each key is ``HMAC(PRK, info || 0x01)`` with
    ``info`` = ``b"hello"`` (HELLO), ``b"session offer"`` (SESSION), and for a session with nonces
    ``n_pc``, ``n_ctl``: ``b"pc->controller" || n_pc || n_ctl`` and ``b"controller->pc" || n_pc || n_ctl``.

    Parameters
    ----------
    shared_key : bytes
        The key shared by the PC and the controller (at least :data:`MIN_SHARED_KEY_BYTES`).

    Raises
    ------
    ValueError
        The key is shorter than :data:`MIN_SHARED_KEY_BYTES`.
    """

    __slots__ = ("_prk", "hello", "session_offer")

    def __init__(self, shared_key: bytes) -> None:
        if not isinstance(shared_key, bytes | bytearray) or len(shared_key) < MIN_SHARED_KEY_BYTES:
            raise ValueError(f"the shared key must be at least {MIN_SHARED_KEY_BYTES} bytes")
        self._prk = hmac.digest(b"GRIO v2", bytes(shared_key), "sha256")
        self.hello = MacKey(self._expand(b"hello"))
        """Seals HELLO (the only PC message valid before a session)."""
        self.session_offer = MacKey(self._expand(b"session offer"))
        """Seals SESSION (the controller's answer to HELLO)."""

    def _expand(self, info: bytes) -> bytes:
        return hmac.digest(self._prk, info + b"\x01", "sha256")

    def session(self, pc_nonce: bytes, controller_nonce: bytes) -> SessionKeys:
        """The keys of the session started by these nonces."""
        for name, nonce in (("pc_nonce", pc_nonce), ("controller_nonce", controller_nonce)):
            if not isinstance(nonce, bytes) or len(nonce) != NONCE_SIZE_BYTES:
                raise ValueError(f"{name} must be {NONCE_SIZE_BYTES} bytes")
        context = pc_nonce + controller_nonce
        return SessionKeys(
            MacKey(self._expand(b"pc->controller" + context)), MacKey(self._expand(b"controller->pc" + context))
        )

    def __repr__(self) -> str:
        return "KeySchedule(<secret>)"


ReceiveKeys = Sequence[MacKey | Reason]
"""A receiver's key table, indexed by message type: the key that type must be sealed with, or the
reason it is refused (``WRONG_DIRECTION``, ``NO_SESSION``)."""


def _table(entries: dict[int, MacKey | Reason]) -> tuple[MacKey | Reason, ...]:
    return tuple(entries.get(t, Reason.BAD_TYPE) for t in range(_N_TYPES))


def pc_receive_keys(schedule: KeySchedule, session: SessionKeys | None) -> tuple[MacKey | Reason, ...]:
    """What the PC accepts: SESSION always, samples and STATUS of ``session`` (if any)."""
    own: MacKey | Reason = session.controller_to_pc if session is not None else Reason.NO_SESSION
    entries: dict[int, MacKey | Reason] = {t: Reason.WRONG_DIRECTION for t in PC_MESSAGES}
    entries.update({MessageType.ENCODER_SAMPLE: own, MessageType.STATUS: own})
    entries[MessageType.SESSION] = schedule.session_offer
    return _table(entries)


def controller_receive_keys(schedule: KeySchedule, session: SessionKeys | None) -> tuple[MacKey | Reason, ...]:
    """What the controller accepts: HELLO always, commands and RESET of ``session`` (if any)."""
    own: MacKey | Reason = session.pc_to_controller if session is not None else Reason.NO_SESSION
    entries: dict[int, MacKey | Reason] = {t: Reason.WRONG_DIRECTION for t in CONTROLLER_MESSAGES}
    entries.update({MessageType.TORQUE_COMMAND: own, MessageType.RESET: own})
    entries[MessageType.HELLO] = schedule.hello
    return _table(entries)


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


def _check_nonce(name: str, value: bytes) -> bytes:
    if not isinstance(value, bytes) or len(value) != NONCE_SIZE_BYTES:
        raise ProtocolError(Reason.OUT_OF_RANGE, f"{name} must be {NONCE_SIZE_BYTES} bytes, got {value!r}")
    return value


def _payload(m: Datagram) -> bytes:
    if isinstance(m, EncoderSampleDatagram):
        _check_int32("counts_drive", m.counts_drive)
        _check_int32("counts_driven", m.counts_driven)
        _check_uint("status", int(m.status), _UINT32_MAX)
        _check_uint("command_answers_sequence", m.command_answers_sequence, _UINT32_MAX)
        torque = _check_finite("applied_torque_nm", m.applied_torque_nm)
        return _P_SAMPLE.pack(m.counts_drive, m.counts_driven, int(m.status), m.command_answers_sequence, torque)
    if isinstance(m, TorqueCommandDatagram):
        torque = _check_finite("torque_nm", m.torque_nm)
        _check_uint("answers_sequence", m.answers_sequence, _UINT32_MAX)
        if not isinstance(m.enable, bool | int) or m.enable not in (0, 1):
            raise ProtocolError(Reason.OUT_OF_RANGE, f"enable={m.enable!r} is not a bool")
        return _P_COMMAND.pack(torque, m.answers_sequence, 1 if m.enable else 0)
    if isinstance(m, StatusDatagram):
        _check_uint("status", int(m.status), _UINT32_MAX)
        _check_uint("event", int(m.event), _UINT8_MAX)
        torque = _check_finite("applied_torque_nm", m.applied_torque_nm)
        counts = (m.commands_accepted, m.commands_rejected, m.watchdog_trips, m.samples_sent)
        for name, value in zip(("commands_accepted", "commands_rejected", "watchdog_trips", "samples_sent"), counts):
            _check_uint(name, value, _UINT32_MAX)
        return _P_STATUS.pack(int(m.status), int(m.event), torque, *counts)
    if isinstance(m, HelloDatagram):
        return _P_HELLO.pack(_check_nonce("pc_nonce", m.pc_nonce))
    if isinstance(m, ResetDatagram):
        _check_uint("clear_mask", int(m.clear_mask), _UINT32_MAX)
        return _P_RESET.pack(int(m.clear_mask))
    if isinstance(m, SessionDatagram):
        return _P_SESSION.pack(_check_nonce("pc_nonce", m.pc_nonce), _check_nonce("controller_nonce", m.controller_nonce))
    raise TypeError(f"not a GRIO datagram: {type(m).__name__}")


def encode(message: Datagram, key: MacKey) -> bytes:
    """Encode one datagram to its wire bytes, sealed with ``key``.

    Parameters
    ----------
    message : Datagram
        One of the six datagram classes.
    key : MacKey
        The sender's key for this message type: :attr:`KeySchedule.hello` for HELLO,
        :attr:`KeySchedule.session_offer` for SESSION, the session's key of the sender's
        direction (:class:`SessionKeys`) for everything else.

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
        ``message`` is not a datagram class, or ``key`` is not a :class:`MacKey`.
    """
    payload = _payload(message)
    if not isinstance(key, MacKey):
        raise TypeError(f"key must be a MacKey, got {type(key).__name__}")
    _check_uint("sequence", message.sequence, _UINT32_MAX)
    _check_uint("hardware_stamp_ns", message.hardware_stamp_ns, _UINT64_MAX)
    _check_uint("flags", int(message.flags), _UINT16_MAX)
    body = (
        _HEADER.pack(MAGIC, PROTOCOL_VERSION, message.TYPE, int(message.flags), message.sequence, message.hardware_stamp_ns)
        + payload
    )
    return body + key.tag(body)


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


def peek_message_type(data: bytes | bytearray | memoryview) -> int | None:
    """The message type byte of a datagram (unchecked; ``None`` if too short to hold one)."""
    return data[5] if len(data) > 5 else None


def decode(data: bytes | bytearray | memoryview, keys: ReceiveKeys) -> Datagram:
    """Decode, authenticate and validate one datagram.

    The checks run in this order, and the first failing one names the reason: length below
    the 36-byte minimum (``SHORT``), magic (``BAD_MAGIC``), version (``BAD_VERSION``), type
    (``BAD_TYPE``), exact length of that type (``SHORT`` / ``LONG``), the receiver's key table
    (``WRONG_DIRECTION``, ``NO_SESSION``), the MAC (``BAD_MAC``), then field values
    (``NON_FINITE``, ``BAD_FIELD``).  No field is interpreted before the MAC matched.

    Parameters
    ----------
    data : bytes-like
        One received datagram.
    keys : ReceiveKeys
        The receiver's key table (:func:`pc_receive_keys`, :func:`controller_receive_keys`).

    Returns
    -------
    Datagram
        The decoded datagram.

    Raises
    ------
    ProtocolError
        The datagram is malformed or not authentic; ``reason`` says how.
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
    key = keys[msg_type]
    if not isinstance(key, MacKey):
        raise ProtocolError(key, f"message type {msg_type} (sequence field {sequence})")
    view = memoryview(data)
    if not hmac.compare_digest(key.tag(view[: size - MAC_SIZE_BYTES]), view[size - MAC_SIZE_BYTES : size]):
        raise ProtocolError(Reason.BAD_MAC, f"MAC mismatch (type {msg_type}, sequence field {sequence})")
    return _fields(data, msg_type, sequence, stamp_ns, _HFLAGS[flags & 0x3])


def _fields(data, msg_type: int, sequence: int, stamp_ns: int, hflags: HeaderFlags) -> Datagram:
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
        (pc_nonce,) = _P_HELLO.unpack_from(data, HEADER_SIZE_BYTES)
        return HelloDatagram(sequence, stamp_ns, pc_nonce, hflags)
    if msg_type == MessageType.SESSION:
        pc_nonce, controller_nonce = _P_SESSION.unpack_from(data, HEADER_SIZE_BYTES)
        return SessionDatagram(sequence, stamp_ns, pc_nonce, controller_nonce, hflags)
    (mask,) = _P_RESET.unpack_from(data, HEADER_SIZE_BYTES)
    return ResetDatagram(sequence, stamp_ns, _status_bits(mask), hflags)
