"""The two session ends without sockets: handshake, replay and window rules, HELLO replays."""

from __future__ import annotations

import pytest
from grio_support import OTHER_SCHEDULE, SCHEDULE

from gear_rattle_nodes.hardware.grio_session import ControllerEndpoint, PcEndpoint
from gear_rattle_nodes.protocol import (
    SEQUENCE_WINDOW,
    EncoderSampleDatagram,
    HeaderFlags,
    HelloDatagram,
    ProtocolError,
    Reason,
    ResetDatagram,
    SessionDatagram,
    StatusBits,
    StatusDatagram,
    StatusEvent,
    TorqueCommandDatagram,
)

SECOND_NS = 1_000_000_000


def _reason(fn, *args) -> Reason:
    with pytest.raises(ProtocolError) as info:
        fn(*args)
    return info.value.reason


def _handshake(pc: PcEndpoint, ctl: ControllerEndpoint, sequence: int, now_ns: int = 0) -> bytes:
    """HELLO with ``sequence`` from ``pc`` taken by ``ctl``; returns the HELLO's bytes."""
    hello = pc.hello(sequence, 0)
    msg = ctl.open(hello, now_ns)
    assert isinstance(msg, HelloDatagram)
    assert isinstance(pc.open(ctl.start_session(msg, 0, 0, HeaderFlags.NONE)), SessionDatagram)
    return hello


def _command(pc: PcEndpoint, sequence: int, torque_nm: float = 1.0) -> bytes:
    return pc.seal(TorqueCommandDatagram(sequence, 0, torque_nm, True, 0))


def test_handshake_gives_both_ends_the_same_keys_per_direction():
    pc, ctl = PcEndpoint(SCHEDULE), ControllerEndpoint(SCHEDULE)
    assert _reason(pc.seal, TorqueCommandDatagram(1, 0, 1.0, True, 0)) is Reason.NO_SESSION
    assert ctl.seal(EncoderSampleDatagram(0, 0, 0, 0)) is None  # nothing leaves before a session
    _handshake(pc, ctl, 0)
    assert pc.has_session and ctl.has_session and pc.pending_nonce is None
    assert ctl.open(_command(pc, 1)).torque_nm == 1.0
    sample = ctl.seal(EncoderSampleDatagram(5, 0, 1, 2, StatusBits.MOTOR_ENABLED))
    assert pc.open(sample).sequence == 5
    assert _reason(ctl.open, sample) is Reason.WRONG_DIRECTION  # a reflected datagram


def test_a_command_of_another_session_or_key_is_refused():
    pc, ctl = PcEndpoint(SCHEDULE), ControllerEndpoint(SCHEDULE)
    _handshake(pc, ctl, 0)
    old = _command(pc, 1)
    _handshake(pc, ctl, 2)  # a new session: the old session's datagrams are not valid in it
    assert _reason(ctl.open, old) is Reason.BAD_MAC
    alien_pc, alien_ctl = PcEndpoint(OTHER_SCHEDULE), ControllerEndpoint(OTHER_SCHEDULE)
    _handshake(alien_pc, alien_ctl, 0)
    assert _reason(ctl.open, _command(alien_pc, 3)) is Reason.BAD_MAC
    assert _reason(ctl.open, alien_pc.hello(9, 0)) is Reason.BAD_MAC  # HELLO made with another key
    assert ctl.open(_command(pc, 3)).sequence == 3


def test_replays_refused_and_far_ahead_never_adopted():
    pc, ctl = PcEndpoint(SCHEDULE), ControllerEndpoint(SCHEDULE)
    _handshake(pc, ctl, 100)
    assert _reason(ctl.open, _command(pc, 100)) is Reason.REPLAYED  # the window starts after the HELLO's
    first = _command(pc, 101)
    ctl.open(first)
    assert _reason(ctl.open, first) is Reason.REPLAYED
    far = _command(pc, 101 + SEQUENCE_WINDOW + 1, torque_nm=4.0)
    for _ in range(20):  # however often: never adopted
        assert _reason(ctl.open, far) is Reason.FAR_AHEAD
    assert ctl.last_pc_sequence == 101
    assert ctl.open(_command(pc, 102)).sequence == 102  # the PC is not locked out
    assert ctl.open(_command(pc, 102 + SEQUENCE_WINDOW)).sequence == 102 + SEQUENCE_WINDOW  # the window's edge
    reset = pc.seal(ResetDatagram(102 + SEQUENCE_WINDOW + 1, 0))
    assert isinstance(ctl.open(reset), ResetDatagram)
    assert _reason(ctl.open, reset) is Reason.REPLAYED  # a replayed RESET clears nothing


def test_replayed_hello_cannot_end_a_live_session():
    pc, ctl = PcEndpoint(SCHEDULE), ControllerEndpoint(SCHEDULE, session_idle_s=0.5)
    lost = pc.hello(0, 0)  # captured by an attacker, never delivered
    answered = _handshake(pc, ctl, 1)
    assert _reason(ctl.open, answered, 0) is Reason.REPLAYED  # its nonce was seen
    ctl.open(_command(pc, 2), SECOND_NS)
    keys = ctl.session
    assert _reason(ctl.open, lost, SECOND_NS + 100) is Reason.REPLAYED  # older than the live session's datagrams
    assert ctl.session is keys
    # After the session has been idle for 0.5 s any fresh HELLO starts a session (a restarted PC).
    restarted = PcEndpoint(SCHEDULE)
    assert _reason(ctl.open, restarted.hello(0, 0), SECOND_NS + 100) is Reason.REPLAYED
    assert isinstance(ctl.open(restarted.hello(0, 0), 2 * SECOND_NS), HelloDatagram)


def test_pc_refuses_unsolicited_sessions_and_replayed_status():
    pc, ctl = PcEndpoint(SCHEDULE), ControllerEndpoint(SCHEDULE)
    hello = ctl.open(pc.hello(0, 0))
    offer = ctl.start_session(hello, 0, 0, HeaderFlags.NONE)
    pc.open(offer)
    assert _reason(pc.open, offer) is Reason.UNSOLICITED  # single use
    status = ctl.seal(StatusDatagram(1, 0, StatusBits.NONE, StatusEvent.HELLO_ACK))
    pc.open(status)
    assert _reason(pc.open, status) is Reason.REPLAYED
    other = ControllerEndpoint(SCHEDULE)
    stray = other.start_session(HelloDatagram(0, 0, b"\x09" * 16), 0, 0, HeaderFlags.NONE)
    assert _reason(pc.open, stray) is Reason.UNSOLICITED
