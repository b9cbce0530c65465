"""GRIO protocol: round trip of every message type, every malformed class rejected with its reason."""

from __future__ import annotations

import math
import struct
import zlib

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gear_rattle_nodes import protocol as p
from gear_rattle_nodes.protocol import (
    DATAGRAM_SIZE_BYTES,
    EncoderSampleDatagram,
    HeaderFlags,
    HelloDatagram,
    MessageType,
    ProtocolError,
    Reason,
    ResetDatagram,
    StatusBits,
    StatusDatagram,
    StatusEvent,
    TorqueCommandDatagram,
    decode,
    encode,
    sequence_delta,
    wrap_int32,
)

u32 = st.integers(0, 2**32 - 1)
u64 = st.integers(0, 2**64 - 1)
i32 = st.integers(-(2**31), 2**31 - 1)
finite = st.floats(allow_nan=False, allow_infinity=False)
flags = st.sampled_from(list(HeaderFlags))
status_bits = u32.map(StatusBits)

samples = st.builds(EncoderSampleDatagram, u32, u64, i32, i32, status_bits, u32, finite, flags)
commands = st.builds(TorqueCommandDatagram, u32, u64, finite, st.booleans(), u32, flags)
statuses = st.builds(
    StatusDatagram, u32, u64, status_bits, st.sampled_from(list(StatusEvent)), finite, u32, u32, u32, u32, flags
)
hellos = st.builds(HelloDatagram, u32, u64, u32, flags)
resets = st.builds(ResetDatagram, u32, u64, status_bits, flags)
any_datagram = st.one_of(samples, commands, statuses, hellos, resets)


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
    data = encode(msg)
    assert len(data) == DATAGRAM_SIZE_BYTES[msg.TYPE]
    assert data[:4] == b"GRIO" and data[4] == 1 and data[5] == msg.TYPE
    back = decode(data)
    assert type(back) is type(msg)
    assert _same(back, msg)
    assert encode(back) == data


def test_fixed_lengths_and_layout():
    assert {t.name: n for t, n in DATAGRAM_SIZE_BYTES.items()} == {
        "ENCODER_SAMPLE": 48,
        "TORQUE_COMMAND": 40,
        "STATUS": 56,
        "HELLO": 32,
        "RESET": 32,
    }
    # Byte-exact layout of one sample, as documented in docs/protocol.md.
    d = EncoderSampleDatagram(0x01020304, 0x1122334455667788, -2, 3, StatusBits(0x11), 0x0A0B0C0D, 1.5)
    data = encode(d)
    assert data[:20] == b"GRIO\x01\x01\x00\x00\x01\x02\x03\x04\x11\x22\x33\x44\x55\x66\x77\x88"
    assert data[20:44] == struct.pack(">iiIId", -2, 3, 0x11, 0x0A0B0C0D, 1.5)
    assert data[44:] == struct.pack(">I", zlib.crc32(data[:44]))
    c = encode(TorqueCommandDatagram(5, 6, -2.25, True, 7))
    assert c[20:36] == struct.pack(">dIB3x", -2.25, 7, 1)


@pytest.fixture
def valid():
    return {
        MessageType.ENCODER_SAMPLE: encode(EncoderSampleDatagram(1, 2, 3, 4, StatusBits.MOTOR_ENABLED, 0, 0.5)),
        MessageType.TORQUE_COMMAND: encode(TorqueCommandDatagram(1, 2, 0.5, True, 9)),
        MessageType.STATUS: encode(StatusDatagram(1, 2, StatusBits.NONE, StatusEvent.STARTUP)),
        MessageType.HELLO: encode(HelloDatagram(1, 2, 3)),
        MessageType.RESET: encode(ResetDatagram(1, 2)),
    }


def _reseal(body: bytes) -> bytes:
    body = bytes(body[:-4])
    return body + struct.pack(">I", zlib.crc32(body))


def _reason(data: bytes) -> Reason:
    with pytest.raises(ProtocolError) as info:
        decode(data)
    return info.value.reason


def test_malformed_classes_rejected_with_their_reason(valid):
    for msg_type, data in valid.items():
        assert _reason(b"") is Reason.SHORT
        assert _reason(data[:23]) is Reason.SHORT
        assert _reason(data[:-1]) is Reason.SHORT
        assert _reason(data + b"\0") is Reason.LONG
        assert _reason(data + bytes(2000)) is Reason.LONG
        assert _reason(b"GRIX" + data[4:]) is Reason.BAD_MAGIC
        assert _reason(data[:4] + b"\x02" + data[5:]) is Reason.BAD_VERSION
        assert _reason(data[:4] + b"\x00" + data[5:]) is Reason.BAD_VERSION
        assert _reason(data[:5] + b"\x00" + data[6:]) is Reason.BAD_TYPE
        assert _reason(data[:5] + b"\x09" + data[6:]) is Reason.BAD_TYPE
        for i in range(6, len(data)):  # every byte after the type is covered by the CRC
            flipped = bytearray(data)
            flipped[i] ^= 0x40
            assert _reason(bytes(flipped)) is Reason.BAD_CHECKSUM, (msg_type, i)


def test_non_finite_and_bad_fields_rejected_even_with_a_good_crc(valid):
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
    body = bytearray(encode(StatusDatagram(1, 2, StatusBits.NONE, StatusEvent.STARTUP)))
    body[24] = 200
    body[6:8] = b"\x80\x01"
    body[25:28] = b"\xff\xff\xff"
    msg = decode(_reseal(body))
    assert msg.event == 200 and not isinstance(msg.event, StatusEvent)
    assert msg.flags == HeaderFlags.SIMULATED
    cmd = bytearray(encode(TorqueCommandDatagram(1, 2, 1.0, False, 3)))
    cmd[33:36] = b"\x01\x02\x03"
    assert decode(_reseal(cmd)) == TorqueCommandDatagram(1, 2, 1.0, False, 3)


def test_encode_refuses_what_the_wire_cannot_carry():
    for bad in (math.nan, math.inf):
        with pytest.raises(ProtocolError) as info:
            encode(TorqueCommandDatagram(0, 0, bad, True, 0))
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
        HelloDatagram(0, 0, -1),
        EncoderSampleDatagram(0, 0, True, 0),
    ]
    for msg in cases:
        with pytest.raises(ProtocolError) as info:
            encode(msg)
        assert info.value.reason is Reason.OUT_OF_RANGE, msg
    with pytest.raises(TypeError):
        encode("not a datagram")  # type: ignore[arg-type]
    assert isinstance(ProtocolError(Reason.SHORT, "x"), ValueError)


@given(u32, st.integers(-(2**31), 2**31 - 1))
def test_sequence_delta_wraps(old, d):
    assert sequence_delta((old + d) % 2**32, old) == d


@given(st.integers(-(2**40), 2**40))
def test_wrap_int32(value):
    w = wrap_int32(value)
    assert -(2**31) <= w < 2**31 and (w - value) % 2**32 == 0
    assert p.wrap_uint32(value) == value % 2**32
