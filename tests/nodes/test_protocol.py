"""GRIO protocol v2: round trip of every message type, the byte layout and the MAC as documented,
the key schedule, every malformed or unauthentic class rejected with its reason, the sequence rule."""

from __future__ import annotations

import hashlib
import hmac
import math
import struct

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gear_rattle_nodes import protocol as p
from gear_rattle_nodes.protocol import (
    DATAGRAM_SIZE_BYTES,
    SEQUENCE_WINDOW,
    EncoderSampleDatagram,
    HeaderFlags,
    HelloDatagram,
    KeySchedule,
    MacKey,
    MessageType,
    ProtocolError,
    Reason,
    ResetDatagram,
    SessionDatagram,
    StatusBits,
    StatusDatagram,
    StatusEvent,
    TorqueCommandDatagram,
    controller_receive_keys,
    decode,
    encode,
    pc_receive_keys,
    sequence_delta,
    sequence_verdict,
    wrap_int32,
)

u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
i32 = st.integers(-(2**31), 2**31 - 1)
finite = st.floats(allow_nan=False, allow_infinity=False)
flags = st.sampled_from(list(HeaderFlags))
status_bits = u32.map(StatusBits)
nonces = st.binary(min_size=16, max_size=16)

samples = st.builds(EncoderSampleDatagram, u32, u64, i32, i32, status_bits, u32, finite, flags)
commands = st.builds(TorqueCommandDatagram, u32, u64, finite, st.booleans(), u32, flags)
statuses = st.builds(
    StatusDatagram, u32, u64, status_bits, st.sampled_from(list(StatusEvent)), finite, u32, u32, u32, u32, flags
)
hellos = st.builds(HelloDatagram, u32, u64, nonces, flags)
resets = st.builds(ResetDatagram, u32, u64, status_bits, flags)
sessions = st.builds(SessionDatagram, u32, u64, nonces, nonces, flags)
any_datagram = st.one_of(samples, commands, statuses, hellos, resets, sessions)

SHARED = bytes(range(32))
SCHEDULE = KeySchedule(SHARED)
N_PC, N_CTL = b"\x01" * 16, b"\x02" * 16
KEYS = SCHEDULE.session(N_PC, N_CTL)
PC_TABLE = pc_receive_keys(SCHEDULE, KEYS)
CTL_TABLE = controller_receive_keys(SCHEDULE, KEYS)


def sender_key(msg_type: int) -> MacKey:
    """The key the sender of ``msg_type`` seals it with in the session ``KEYS``."""
    return {
        MessageType.HELLO: SCHEDULE.hello,
        MessageType.SESSION: SCHEDULE.session_offer,
        MessageType.TORQUE_COMMAND: KEYS.pc_to_controller,
        MessageType.RESET: KEYS.pc_to_controller,
    }.get(msg_type, KEYS.controller_to_pc)


def receiver_table(msg_type: int):
    return CTL_TABLE if msg_type in p.PC_MESSAGES else PC_TABLE


def seal(msg) -> bytes:
    return encode(msg, sender_key(msg.TYPE))


def _same(a: object, b: object) -> bool:
    """Equality that treats -0.0 and 0.0 as different (a float must survive bit-exactly)."""
    if a != b:
        return False
    for name in a.__dataclass_fields__:  # type: ignore[attr-defined]
        x, y = getattr(a, name), getattr(b, name)
        if isinstance(x, float) and math.copysign(1.0, x) != math.copysign(1.0, y):
            return False
    return True


@settings(max_examples=300, deadline=None)
@given(any_datagram)
def test_round_trip_every_type(msg):
    data = seal(msg)
    assert len(data) == DATAGRAM_SIZE_BYTES[msg.TYPE]
    assert data[:4] == b"GRIO" and data[4] == 2 and data[5] == msg.TYPE
    back = decode(data, receiver_table(msg.TYPE))
    assert type(back) is type(msg)
    assert _same(back, msg)
    assert seal(back) == data


def _hkdf_block(info: bytes) -> bytes:
    """HKDF-SHA256 (RFC 5869) with salt b"GRIO v2", one 32-byte output block: docs/protocol.md 2.3."""
    prk = hmac.new(b"GRIO v2", SHARED, hashlib.sha256).digest()
    return hmac.new(prk, info + b"\x01", hashlib.sha256).digest()


def _tag(key: bytes, body: bytes) -> bytes:
    return hmac.new(key, body, hashlib.sha256).digest()[:16]


def test_fixed_lengths_layout_and_mac():
    assert {t.name: n for t, n in DATAGRAM_SIZE_BYTES.items()} == {
        "ENCODER_SAMPLE": 60,
        "TORQUE_COMMAND": 52,
        "STATUS": 68,
        "HELLO": 52,
        "RESET": 44,
        "SESSION": 68,
    }
    # Byte-exact layout of one sample, as documented in docs/protocol.md, and its MAC computed
    # independently from the documented key derivation.
    d = EncoderSampleDatagram(0x01020304, 0x1122334455667788, -2, 3, StatusBits(0x11), 0x0A0B0C0D, 1.5)
    data = encode(d, KEYS.controller_to_pc)
    assert data[:20] == b"GRIO\x02\x01\x00\x00\x01\x02\x03\x04\x11\x22\x33\x44\x55\x66\x77\x88"
    assert data[20:44] == struct.pack(">iiIId", -2, 3, 0x11, 0x0A0B0C0D, 1.5)
    ctl_to_pc = _hkdf_block(b"controller->pc" + N_PC + N_CTL)
    assert data[44:] == _tag(ctl_to_pc, data[:44])
    c = encode(TorqueCommandDatagram(5, 6, -2.25, True, 7), KEYS.pc_to_controller)
    assert c[20:36] == struct.pack(">dIB3x", -2.25, 7, 1)
    assert c[36:] == _tag(_hkdf_block(b"pc->controller" + N_PC + N_CTL), c[:36])
    h = encode(HelloDatagram(9, 10, N_PC), SCHEDULE.hello)
    assert h[20:36] == N_PC and h[36:] == _tag(_hkdf_block(b"hello"), h[:36])
    s = encode(SessionDatagram(1, 2, N_PC, N_CTL), SCHEDULE.session_offer)
    assert s[20:52] == N_PC + N_CTL and s[52:] == _tag(_hkdf_block(b"session offer"), s[:52])
    r = encode(ResetDatagram(3, 4, StatusBits.WATCHDOG_TRIPPED), KEYS.pc_to_controller)
    assert r[20:28] == struct.pack(">I4x", 0x8)
    assert "secret" in repr(KEYS.pc_to_controller) and SHARED.hex() not in repr(SCHEDULE)


@pytest.fixture
def valid():
    return {
        MessageType.ENCODER_SAMPLE: seal(EncoderSampleDatagram(1, 2, 3, 4, StatusBits.MOTOR_ENABLED, 0, 0.5)),
        MessageType.TORQUE_COMMAND: seal(TorqueCommandDatagram(1, 2, 0.5, True, 9)),
        MessageType.STATUS: seal(StatusDatagram(1, 2, StatusBits.NONE, StatusEvent.STARTUP)),
        MessageType.HELLO: seal(HelloDatagram(1, 2, N_PC)),
        MessageType.RESET: seal(ResetDatagram(1, 2)),
        MessageType.SESSION: seal(SessionDatagram(1, 2, N_PC, N_CTL)),
    }


def _reseal(body: bytes | bytearray) -> bytes:
    """Recompute the MAC of a datagram whose fields were altered (as only a key holder could)."""
    body = bytes(body[:-16])
    return body + sender_key(body[5]).tag(body)


def _reason(data: bytes, table=None) -> Reason:
    with pytest.raises(ProtocolError) as info:
        decode(data, table if table is not None else receiver_table(data[5] if len(data) > 5 else 1))
    return info.value.reason


def test_malformed_classes_rejected_with_their_reason(valid):
    for msg_type, data in valid.items():
        assert _reason(b"") is Reason.SHORT
        assert _reason(data[:35]) is Reason.SHORT
        assert _reason(data[:-1]) is Reason.SHORT
        assert _reason(data + b"\0") is Reason.LONG
        assert _reason(data + bytes(2000)) is Reason.LONG
        assert _reason(b"GRIX" + data[4:]) is Reason.BAD_MAGIC
        assert _reason(data[:4] + b"\x01" + data[5:]) is Reason.BAD_VERSION  # version 1
        assert _reason(data[:4] + b"\x00" + data[5:]) is Reason.BAD_VERSION
        assert _reason(data[:5] + b"\x00" + data[6:]) is Reason.BAD_TYPE
        assert _reason(data[:5] + b"\x09" + data[6:]) is Reason.BAD_TYPE
        for i in range(6, len(data)):  # every byte after the type is covered by the MAC
            for bit in (0x01, 0x40):
                flipped = bytearray(data)
                flipped[i] ^= bit
                assert _reason(bytes(flipped)) is Reason.BAD_MAC, (msg_type, i)
        assert _reason(data[:-16] + bytes(16)) is Reason.BAD_MAC  # no MAC (zeros)


def test_a_datagram_is_valid_only_in_its_session_and_direction(valid):
    other_session = SCHEDULE.session(N_PC, b"\x03" * 16)  # same PC nonce, another controller nonce
    other_key = KeySchedule(bytes(range(1, 33)))
    for msg_type, data in valid.items():
        if msg_type in (MessageType.HELLO, MessageType.SESSION):
            continue
        table = receiver_table(msg_type)
        own = PC_TABLE if table is PC_TABLE else CTL_TABLE
        alien = (pc_receive_keys if own is PC_TABLE else controller_receive_keys)(SCHEDULE, other_session)
        assert _reason(data, alien) is Reason.BAD_MAC, msg_type
        alien_key = (pc_receive_keys if own is PC_TABLE else controller_receive_keys)(
            other_key, other_key.session(N_PC, N_CTL)
        )
        assert _reason(data, alien_key) is Reason.BAD_MAC, msg_type
        no_session = (pc_receive_keys if own is PC_TABLE else controller_receive_keys)(SCHEDULE, None)
        assert _reason(data, no_session) is Reason.NO_SESSION, msg_type
    # HELLO and SESSION: sealed with the schedule's fixed keys, valid for that shared key only.
    assert _reason(valid[MessageType.HELLO], controller_receive_keys(other_key, None)) is Reason.BAD_MAC
    assert _reason(valid[MessageType.SESSION], pc_receive_keys(other_key, None)) is Reason.BAD_MAC
    assert isinstance(decode(valid[MessageType.HELLO], controller_receive_keys(SCHEDULE, None)), HelloDatagram)
    # Every message reaching the wrong end is refused before its MAC is checked.
    for msg_type, data in valid.items():
        wrong = PC_TABLE if msg_type in p.PC_MESSAGES else CTL_TABLE
        assert _reason(data, wrong) is Reason.WRONG_DIRECTION, msg_type
    # A command sealed with the other direction's key (a reflected sample's key) is not valid.
    reflected = encode(TorqueCommandDatagram(1, 2, 0.5, True, 9), KEYS.controller_to_pc)
    assert _reason(reflected, CTL_TABLE) is Reason.BAD_MAC


def test_key_schedule_separates_sessions_and_refuses_short_keys():
    a, b = SCHEDULE.session(N_PC, N_CTL), SCHEDULE.session(N_CTL, N_PC)
    body = b"x" * 40
    tags = {a.pc_to_controller.tag(body), a.controller_to_pc.tag(body), b.pc_to_controller.tag(body),
            SCHEDULE.hello.tag(body), SCHEDULE.session_offer.tag(body)}
    assert len(tags) == 5 and all(len(t) == 16 for t in tags)
    assert KeySchedule(SHARED).session(N_PC, N_CTL).pc_to_controller.tag(body) == a.pc_to_controller.tag(body)
    with pytest.raises(ValueError):
        KeySchedule(bytes(15))
    with pytest.raises(ValueError):
        SCHEDULE.session(b"short", N_CTL)
    with pytest.raises(TypeError):
        encode(HelloDatagram(0, 0), b"raw key bytes")  # type: ignore[arg-type]


def test_non_finite_and_bad_fields_rejected_even_with_a_good_mac(valid):
    for bad in (math.nan, math.inf, -math.inf):
        raw = bytearray(valid[MessageType.TORQUE_COMMAND])
        raw[20:28] = struct.pack(">d", bad)
        assert _reason(_reseal(raw)) is Reason.NON_FINITE
        raw = bytearray(valid[MessageType.ENCODER_SAMPLE])
        raw[36:44] = struct.pack(">d", bad)
        assert _reason(_reseal(raw)) is Reason.NON_FINITE
        raw = bytearray(valid[MessageType.STATUS])
        raw[28:36] = struct.pack(">d", bad)
        assert _reason(_reseal(raw)) is Reason.NON_FINITE
    raw = bytearray(valid[MessageType.TORQUE_COMMAND])
    raw[32] = 2  # enable must be 0 or 1
    assert _reason(_reseal(raw)) is Reason.BAD_FIELD


def test_type_swap_is_a_length_error(valid):
    sample = valid[MessageType.ENCODER_SAMPLE]
    as_status = sample[:5] + bytes([MessageType.STATUS]) + sample[6:]
    assert _reason(as_status) is Reason.SHORT
    as_command = sample[:5] + bytes([MessageType.TORQUE_COMMAND]) + sample[6:]
    assert _reason(as_command) is Reason.LONG


def test_forward_compatible_fields_are_tolerated():
    # Unknown status event codes are kept as ints; unknown header flag bits and reserved bytes ignored.
    body = bytearray(seal(StatusDatagram(1, 2, StatusBits.NONE, StatusEvent.STARTUP)))
    body[24] = 200
    body[6:8] = b"\x80\x01"
    body[25:28] = b"\xff\xff\xff"
    msg = decode(_reseal(body), PC_TABLE)
    assert msg.event == 200 and not isinstance(msg.event, StatusEvent)
    assert msg.flags == HeaderFlags.SIMULATED
    cmd = bytearray(seal(TorqueCommandDatagram(1, 2, 1.0, False, 3)))
    cmd[33:36] = b"\x01\x02\x03"
    assert decode(_reseal(cmd), CTL_TABLE) == TorqueCommandDatagram(1, 2, 1.0, False, 3)


def test_encode_refuses_what_the_wire_cannot_carry():
    for bad in (math.nan, math.inf):
        with pytest.raises(ProtocolError) as info:
            seal(TorqueCommandDatagram(0, 0, bad, True, 0))
        assert info.value.reason is Reason.NON_FINITE
    cases = [
        EncoderSampleDatagram(2**32, 0, 0, 0),
        EncoderSampleDatagram(-1, 0, 0, 0),
        EncoderSampleDatagram(0, 2**64, 0, 0),
        EncoderSampleDatagram(0, 0, 2**31, 0),
        EncoderSampleDatagram(0, 0, 0, -(2**31) - 1),
        TorqueCommandDatagram(0, 0, 1.0, True, 2**32),
        TorqueCommandDatagram(0, 0, 1.0, 2, 0),
        StatusDatagram(0, 0, StatusBits.NONE, 256),
        HelloDatagram(0, 0, b"short"),
        SessionDatagram(0, 0, N_PC, 5),
        EncoderSampleDatagram(0, 0, True, 0),
    ]
    for msg in cases:
        with pytest.raises(ProtocolError) as info:
            seal(msg)
        assert info.value.reason is Reason.OUT_OF_RANGE, msg
    with pytest.raises(TypeError):
        encode("not a datagram", KEYS.pc_to_controller)  # type: ignore[arg-type]
    assert isinstance(ProtocolError(Reason.SHORT, "x"), ValueError)


@given(u32, st.integers(-(2**31), 2**31 - 1))
def test_sequence_delta_wraps(old, d):
    assert sequence_delta((old + d) % 2**32, old) == d


@given(st.integers(-(2**40), 2**40))
def test_wrap_int32(value):
    w = wrap_int32(value)
    assert -(2**31) <= w < 2**31 and (w - value) % 2**32 == 0
    assert p.wrap_uint32(value) == value % 2**32


@given(u32, st.integers(-(2**31), 2**31 - 1))
def test_sequence_verdict_is_the_bounded_window(last, d):
    verdict = sequence_verdict((last + d) % 2**32, last)
    if d <= 0:
        assert verdict is Reason.REPLAYED
    elif d > SEQUENCE_WINDOW:
        assert verdict is Reason.FAR_AHEAD
    else:
        assert verdict is None
    assert sequence_verdict(5, 0, window=4) is Reason.FAR_AHEAD and sequence_verdict(4, 0, window=4) is None
