"""UdpRigDriver on loopback: sessions, source filtering, authentication, rejection counters, safe
torque commands, key files and bind addresses, factory."""

from __future__ import annotations

import math
import os
import socket
import time

import pytest
from grio_support import OTHER_SCHEDULE, SCHEDULE, FakeController, answer_hello, write_key_file

from gear_rattle_nodes.hardware import (
    DriverConfigError,
    DriverError,
    EncoderReading,
    RigDriver,
    UdpRigDriver,
    driver_kinds,
    make_driver,
)
from gear_rattle_nodes.hardware.keyfile import KEY_FILE_ENV
from gear_rattle_nodes.protocol import (
    EncoderSampleDatagram,
    HelloDatagram,
    ResetDatagram,
    SessionDatagram,
    StatusBits,
    StatusDatagram,
    StatusEvent,
    TorqueCommandDatagram,
    encode,
)


def _udp(host: str = "127.0.0.1") -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((host, 0))
    s.settimeout(2.0)
    return s


def _wait_session(drv: UdpRigDriver) -> None:
    deadline = time.monotonic() + 5.0
    while not drv.has_session and time.monotonic() < deadline:
        drv.read(0.05)
    assert drv.has_session


@pytest.fixture
def rig():
    """A fake controller and an open driver with a session established with it."""
    ctl = FakeController()
    drv = UdpRigDriver("127.0.0.1", ctl.address[1], "127.0.0.1", 0, 40000, key_schedule=SCHEDULE)
    drv.open()
    pending = drv.pending_hello_nonce
    hello = ctl.accept_hello()
    assert isinstance(hello, HelloDatagram) and hello.pc_nonce == pending
    _wait_session(drv)
    try:
        yield ctl, drv
    finally:
        drv.close()
        ctl.close()


def _sample(seq: int, c1: int = 0, c2: int = 0) -> EncoderSampleDatagram:
    return EncoderSampleDatagram(seq, seq * 1_000_000, c1, c2, StatusBits.MOTOR_ENABLED, 0, 0.25)


def test_driver_is_a_rig_driver_and_reads_samples(rig):
    ctl, drv = rig
    assert isinstance(drv, RigDriver) and drv.driver_name == "udp" and drv.is_open
    ctl.send(_sample(7, 40000, -10000))
    r = drv.read(2.0)
    assert isinstance(r, EncoderReading)
    assert r.sequence == 7 and r.hardware_stamp_ns == 7_000_000
    assert r.counts_drive == 40000 and r.drive_angle_rad == pytest.approx(2 * math.pi)
    assert r.driven_angle_rad == pytest.approx(-math.pi / 2) and r.motor_enabled and not r.faulted
    assert r.applied_torque_nm == 0.25 and r.receive_time_ns > 0
    c = drv.counters
    assert c["samples_accepted"] == 1 and c["session_received"] == 1 and c["datagrams_received"] == 2
    assert c["sessions_started"] == 1 and drv.unaccounted() == 0


def test_wrong_source_address_and_port_dropped_and_counted(rig):
    ctl, drv = rig
    other_port = _udp()
    try:
        other_host = _udp("127.0.0.2")
    except OSError:  # pragma: no cover - loopback /8 not routable on this machine
        other_host = None
    try:
        other_port.sendto(ctl.seal(_sample(1)), drv.local_address)  # right host, wrong port
        if other_host is not None:
            other_host.sendto(ctl.seal(_sample(2)), drv.local_address)  # wrong host, any port
        ctl.send(_sample(3))
        r = drv.read(2.0)
        assert r is not None and r.sequence == 3  # the misdirected samples never reached the tracker
        assert r.missing_before == 0
        c = drv.counters
        assert c["dropped_wrong_source"] == (2 if other_host else 1)
        assert c["samples_accepted"] == 1 and drv.unaccounted() == 0
    finally:
        other_port.close()
        if other_host is not None:
            other_host.close()


def test_malformed_unauthentic_and_misdirected_datagrams_counted_by_reason(rig):
    ctl, drv = rig
    good = ctl.seal(_sample(5))
    flipped = bytearray(good)
    flipped[30] ^= 1
    for data in (b"", good[:10], good + b"x", b"XXXX" + good[4:], bytes(flipped), good[:-16] + bytes(16)):
        ctl.send_raw(data)
    ctl.send_raw(encode(TorqueCommandDatagram(1, 1, 1.0, True, 1), ctl.endpoint.session.pc_to_controller))
    ctl.send(StatusDatagram(1, 5, StatusBits.WATCHDOG_TRIPPED, StatusEvent.WATCHDOG))
    ctl.send_raw(good)
    ctl.send_raw(good)  # duplicate
    seen: list[StatusDatagram] = []
    drv.on_status(seen.append)
    r = drv.read(2.0)
    assert r is not None and r.sequence == 5
    assert drv.read(0.2) is None  # the duplicate is consumed, not returned
    c = drv.counters
    assert c["rejected_short"] == 2 and c["rejected_long"] == 1 and c["rejected_bad_magic"] == 1
    assert c["rejected_bad_mac"] == 2 and c["rejected_wrong_direction"] == 1
    assert c["rejected_duplicate"] == 1 and c["status_received"] == 1
    assert c["datagrams_received"] == 11 and c["datagrams_rejected"] == 8 and drv.unaccounted() == 0
    assert drv.last_status.event is StatusEvent.WATCHDOG and seen == [drv.last_status]


def test_forged_and_replayed_datagrams_never_yield_a_reading_or_a_status(rig):
    """Wrong key, another session's keys, no MAC, bit flips, replays of samples, STATUS and
    SESSION: none is accepted; the genuine stream goes on unaffected."""
    ctl, drv = rig
    ctl.send(_sample(10, 100))
    assert drv.read(2.0).sequence == 10
    forger = FakeController(OTHER_SCHEDULE)  # a key the rig does not share
    old_session = SCHEDULE.session(bytes(16), b"\x05" * 16)  # same key, another session
    try:
        forged = [
            encode(_sample(11, 9999), OTHER_SCHEDULE.session(bytes(16), bytes(16)).controller_to_pc),
            encode(_sample(11, 9999), old_session.controller_to_pc),
            encode(_sample(11, 9999), ctl.endpoint.session.pc_to_controller),  # the other direction's key
            ctl.seal(_sample(11, 9999))[:-16] + bytes(16),  # no MAC
            encode(StatusDatagram(50, 0, StatusBits.CONTROLLER_FAULT, StatusEvent.FAULT), old_session.controller_to_pc),
            encode(SessionDatagram(0, 0, b"\x01" * 16, b"\x02" * 16), SCHEDULE.session_offer),  # unsolicited
            encode(SessionDatagram(0, 0, b"\x01" * 16, b"\x02" * 16), OTHER_SCHEDULE.session_offer),
        ]
        for i in range(200):
            data = bytearray(ctl.seal(_sample(11 + i % 3, 9999)))
            data[i % len(data) if i % len(data) >= 6 else 6] ^= 1 << (i % 8)
            forged.append(bytes(data))
        status = ctl.seal(StatusDatagram(7, 0, StatusBits.NONE, StatusEvent.PERIODIC))
        ctl.send_raw(status)
        for data in forged:
            ctl.send_raw(data)
        ctl.send_raw(status)  # a replayed STATUS
        ctl.send_raw(ctl.seal(_sample(10, 100)))  # a replayed sample
        ctl.send(_sample(11, 110))
        readings = []
        while (r := drv.read(0.3)) is not None:
            readings.append(r)
        assert [(r.sequence, r.counts_drive) for r in readings] == [(11, 110)]
        c = drv.counters
        assert c["status_received"] == 1 and drv.last_status.sequence == 7
        assert c["rejected_bad_mac"] >= 200 and c["rejected_unsolicited"] == 1 and c["rejected_replayed"] == 1
        assert c["rejected_wrong_direction"] == 0 and c["rejected_duplicate"] == 1
        assert c["sessions_started"] == 1 and drv.unaccounted() == 0
    finally:
        forger.close()


def test_non_finite_torque_never_sent(rig):
    ctl, drv = rig
    for bad in (math.nan, math.inf, -math.inf, "junk"):
        assert drv.write(bad, True, 3)  # type: ignore[arg-type]
        cmd = ctl.recv()
        assert isinstance(cmd, TorqueCommandDatagram)
        assert cmd.torque_nm == 0.0 and cmd.enable is False and cmd.answers_sequence == 3
    assert drv.write(1.25, True, 4)
    cmd = ctl.recv()
    assert cmd.torque_nm == 1.25 and cmd.enable is True
    assert drv.write(1.25, False, 5)  # disabled: zero torque on the wire too
    assert ctl.recv().torque_nm == 0.0
    c = drv.counters
    assert c["commands_non_finite"] == 4 and c["commands_sent"] == 6
    with pytest.raises(ValueError):
        drv.write(0.0, True, 2**32)
    with pytest.raises(TypeError):
        drv.write(0.0, True, 1.0)  # type: ignore[arg-type]


def test_command_sequence_increments_and_reset_hello(rig):
    ctl, drv = rig
    drv.write(0.1, True, 0)
    drv.write(0.1, True, 1)
    a, b = ctl.recv(), ctl.recv()
    assert b.sequence == a.sequence + 1
    assert drv.reset_faults()
    assert isinstance(ctl.recv(), ResetDatagram)
    assert drv.hello()
    hello = ctl.recv()
    assert isinstance(hello, HelloDatagram) and hello.pc_nonce == drv.pending_hello_nonce
    assert drv.counters["resets_sent"] == 1 and drv.counters["hellos_sent"] == 2


def test_no_command_before_a_session_and_hello_repeated_until_answered(tmp_path):
    ctl = FakeController()
    drv = UdpRigDriver("127.0.0.1", ctl.address[1], "127.0.0.1", 0, 40000, key_schedule=SCHEDULE, hello_retry_s=0.05)
    drv.open()
    try:
        assert not drv.write(1.0, True, 0) and not drv.reset_faults()
        assert drv.counters["commands_no_session"] == 1
        assert drv.read(0.3) is None  # nobody answers: HELLO again, each with a fresh nonce
        nonces = set()
        while True:
            try:
                nonces.add(ctl.recv().pc_nonce)
            except TimeoutError:
                break
            ctl.sock.settimeout(0.05)
        assert len(nonces) >= 3 and drv.counters["hellos_sent"] == len(nonces)
        # A SESSION answering an earlier HELLO is refused; the pending one is taken.
        old = next(n for n in nonces if n != drv.pending_hello_nonce)
        drv.handle_datagram(encode(SessionDatagram(0, 0, old, b"\x07" * 16), SCHEDULE.session_offer), ctl.address)
        assert not drv.has_session and drv.counters["rejected_unsolicited"] == 1
        answer_hello(drv, ctl.address)
        assert drv.write(0.5, True, 0)
    finally:
        drv.close()
        ctl.close()


def test_silence_after_a_session_says_hello_again(rig):
    ctl, drv = rig
    drv._session_timeout_ns = 50_000_000  # 50 ms instead of 1 s, for the test
    ctl.send(_sample(1))
    assert drv.read(1.0) is not None
    assert drv.read(0.4) is None
    hello = ctl.recv()
    assert isinstance(hello, HelloDatagram) and drv.counters["hellos_sent"] >= 2


def test_a_new_session_delivers_the_current_sample_once_more(rig):
    """Lockstep: the controller re-sends its current sample after a HELLO and waits for it to be
    answered in the new session; the driver hands it to the loop once more (not as a duplicate)."""
    ctl, drv = rig
    ctl.send(_sample(5, 50))
    assert drv.read(1.0).sequence == 5
    assert drv.hello()
    ctl.accept_hello()
    ctl.send(_sample(5, 50))
    ctl.send(_sample(5, 50))  # a later re-send is a duplicate again
    again = drv.read(1.0)
    assert again is not None and again.sequence == 5 and again.counts_drive == 50 and again.missing_before == 0
    assert drv.read(0.2) is None
    c = drv.counters
    assert c["repeats"] == 1 and c["rejected_duplicate"] == 1 and c["sessions_started"] == 2
    assert drv.unaccounted() == 0


def test_read_timeout_and_lifecycle(tmp_path):
    ctl = FakeController()
    key_file = write_key_file(tmp_path)
    drv = make_driver(
        "udp", controller_port=ctl.address[1], local_port=0, counts_per_rev=1024, key_file=str(key_file)
    )
    with pytest.raises(DriverError):
        drv.read(0.0)
    with drv:
        ctl.accept_hello()
        _wait_session(drv)
        t0 = time.monotonic()
        assert drv.read(0.1) is None
        assert 0.09 <= time.monotonic() - t0 < 1.0
        assert drv.read(0.0) is None
        with pytest.raises(ValueError):
            drv.read(math.nan)
    last = ctl.recv()  # close() disables the motor
    assert isinstance(last, TorqueCommandDatagram) and not last.enable and last.torque_nm == 0.0
    assert not drv.is_open
    drv.close()  # idempotent
    ctl.close()


def test_key_file_refusals_name_the_file_and_mode(tmp_path, monkeypatch):
    monkeypatch.delenv(KEY_FILE_ENV, raising=False)
    with pytest.raises(DriverConfigError, match="no key file"):
        make_driver("udp")
    for mode in (0o640, 0o604, 0o660, 0o644):
        path = write_key_file(tmp_path, mode=mode, name=f"k{mode:o}")
        with pytest.raises(DriverConfigError) as info:
            make_driver("udp", key_file=str(path))
        assert str(path) in str(info.value) and f"{mode:04o}" in str(info.value) and "chmod 600" in str(info.value)
    with pytest.raises(DriverConfigError, match="cannot open"):
        make_driver("udp", key_file=str(tmp_path / "missing.key"))
    short = write_key_file(tmp_path, key=bytes(8), name="short.key")
    with pytest.raises(DriverConfigError, match="at least 16"):
        make_driver("udp", key_file=str(short))
    junk = tmp_path / "junk.key"
    junk.write_text("not hex at all")
    os.chmod(junk, 0o600)
    with pytest.raises(DriverConfigError, match="hexadecimal"):
        make_driver("udp", key_file=str(junk))
    with pytest.raises(DriverConfigError, match="regular file"):
        make_driver("udp", key_file=str(tmp_path))
    good = write_key_file(tmp_path, mode=0o400, name="ro.key")
    assert make_driver("udp", key_file=str(good)) is not None
    monkeypatch.setenv(KEY_FILE_ENV, str(good))  # the environment names the file when the config does not
    assert make_driver("udp") is not None


def test_bind_address_must_be_explicit(tmp_path):
    key = str(write_key_file(tmp_path))
    with pytest.raises(DriverConfigError, match="0.0.0.0.*every interface"):
        make_driver("udp", local_host="0.0.0.0", key_file=key)
    with pytest.raises(DriverConfigError, match="local_host is empty"):
        make_driver("udp", local_host="", key_file=key)
    drv = make_driver("udp", local_host="0.0.0.0", allow_any_interface=True, key_file=key)
    assert drv.local_address[0] == "0.0.0.0"


def test_factory_and_config_errors(tmp_path):
    key = str(write_key_file(tmp_path))
    assert "udp" in driver_kinds()
    with pytest.raises(DriverConfigError, match="unknown driver kind"):
        make_driver("ethercat")
    with pytest.raises(DriverConfigError, match="unknown parameter"):
        make_driver("udp", controler_port=5, key_file=key)
    with pytest.raises(DriverConfigError):
        make_driver("udp", controller_port=70000, key_file=key)
    with pytest.raises(DriverConfigError):
        make_driver("udp", counts_per_rev=0, key_file=key)
    with pytest.raises(DriverConfigError):
        make_driver("udp", controller_host=123, key_file=key)
    busy = _udp()
    drv = UdpRigDriver("127.0.0.1", 9, "127.0.0.1", busy.getsockname()[1], key_schedule=SCHEDULE)
    with pytest.raises(DriverError, match="cannot bind"):
        drv.open()
    busy.close()
