"""UdpRigDriver on loopback: source filtering, rejection counters, safe torque commands, factory."""

from __future__ import annotations

import math
import socket
import time

import pytest

from gear_rattle_nodes.hardware import (
    DriverConfigError,
    DriverError,
    EncoderReading,
    RigDriver,
    UdpRigDriver,
    driver_kinds,
    make_driver,
)
from gear_rattle_nodes.protocol import (
    EncoderSampleDatagram,
    HelloDatagram,
    ResetDatagram,
    StatusBits,
    StatusDatagram,
    StatusEvent,
    TorqueCommandDatagram,
    decode,
    encode,
)


def _udp(host: str = "127.0.0.1") -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    s.bind((host, 0))
    s.settimeout(2.0)
    return s


@pytest.fixture
def rig():
    """A fake controller socket and an open driver talking to it."""
    ctl = _udp()
    drv = UdpRigDriver("127.0.0.1", ctl.getsockname()[1], "127.0.0.1", 0, 40000)
    drv.open()
    hello = decode(ctl.recv(2048))
    assert isinstance(hello, HelloDatagram) and hello.session_id == drv.session_id
    try:
        yield ctl, drv
    finally:
        drv.close()
        ctl.close()


def _sample(seq: int, c1: int = 0, c2: int = 0) -> bytes:
    return encode(EncoderSampleDatagram(seq, seq * 1_000_000, c1, c2, StatusBits.MOTOR_ENABLED, 0, 0.25))


def test_driver_is_a_rig_driver_and_reads_samples(rig):
    ctl, drv = rig
    assert isinstance(drv, RigDriver) and drv.driver_name == "udp" and drv.is_open
    ctl.sendto(_sample(7, 40000, -10000), drv.local_address)
    r = drv.read(2.0)
    assert isinstance(r, EncoderReading)
    assert r.sequence == 7 and r.hardware_stamp_ns == 7_000_000
    assert r.counts_drive == 40000 and r.drive_angle_rad == pytest.approx(2 * math.pi)
    assert r.driven_angle_rad == pytest.approx(-math.pi / 2) and r.motor_enabled and not r.faulted
    assert r.applied_torque_nm == 0.25 and r.receive_time_ns > 0
    c = drv.counters
    assert c["samples_accepted"] == 1 and c["datagrams_received"] == 1 and drv.unaccounted() == 0


def test_wrong_source_address_and_port_dropped_and_counted(rig):
    ctl, drv = rig
    other_port = _udp()
    try:
        other_host = _udp("127.0.0.2")
    except OSError:  # pragma: no cover - loopback /8 not routable on this machine
        other_host = None
    try:
        other_port.sendto(_sample(1), drv.local_address)  # right host, wrong port
        if other_host is not None:
            other_host.sendto(_sample(2), drv.local_address)  # wrong host, any port
        ctl.sendto(_sample(3), drv.local_address)
        r = drv.read(2.0)
        assert r is not None and r.sequence == 3  # the forged samples never reached the tracker
        assert r.missing_before == 0
        c = drv.counters
        assert c["dropped_wrong_source"] == (2 if other_host else 1)
        assert c["samples_accepted"] == 1 and drv.unaccounted() == 0
    finally:
        other_port.close()
        if other_host is not None:
            other_host.close()


def test_malformed_and_misdirected_datagrams_counted_by_reason(rig):
    ctl, drv = rig
    good = _sample(5)
    bad_crc = bytearray(good)
    bad_crc[30] ^= 1
    for data in (b"", good[:10], good + b"x", b"XXXX" + good[4:], bytes(bad_crc)):
        ctl.sendto(data, drv.local_address)
    ctl.sendto(encode(TorqueCommandDatagram(1, 1, 1.0, True, 1)), drv.local_address)  # wrong direction
    ctl.sendto(encode(StatusDatagram(0, 5, StatusBits.WATCHDOG_TRIPPED, StatusEvent.WATCHDOG)), drv.local_address)
    ctl.sendto(good, drv.local_address)
    ctl.sendto(good, drv.local_address)  # duplicate
    seen: list[StatusDatagram] = []
    drv.on_status(seen.append)
    r = drv.read(2.0)
    assert r is not None and r.sequence == 5
    assert drv.read(0.2) is None  # the duplicate is consumed, not returned
    c = drv.counters
    assert c["rejected_short"] == 2 and c["rejected_long"] == 1 and c["rejected_bad_magic"] == 1
    assert c["rejected_bad_checksum"] == 1 and c["rejected_wrong_direction"] == 1
    assert c["rejected_duplicate"] == 1 and c["status_received"] == 1
    assert c["datagrams_received"] == 9 and c["datagrams_rejected"] == 7 and drv.unaccounted() == 0
    assert drv.last_status.event is StatusEvent.WATCHDOG and seen == [drv.last_status]


def test_non_finite_torque_never_sent(rig):
    ctl, drv = rig
    for bad in (math.nan, math.inf, -math.inf, "junk"):
        assert drv.write(bad, True, 3)  # type: ignore[arg-type]
        cmd = decode(ctl.recv(2048))
        assert isinstance(cmd, TorqueCommandDatagram)
        assert cmd.torque_nm == 0.0 and cmd.enable is False and cmd.answers_sequence == 3
    assert drv.write(1.25, True, 4)
    cmd = decode(ctl.recv(2048))
    assert cmd.torque_nm == 1.25 and cmd.enable is True
    assert drv.write(1.25, False, 5)  # disabled: zero torque on the wire too
    assert decode(ctl.recv(2048)).torque_nm == 0.0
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
    a, b = decode(ctl.recv(2048)), decode(ctl.recv(2048))
    assert b.sequence == a.sequence + 1
    assert drv.reset_faults()
    assert isinstance(decode(ctl.recv(2048)), ResetDatagram)
    assert drv.hello()
    assert isinstance(decode(ctl.recv(2048)), HelloDatagram)
    assert drv.counters["resets_sent"] == 1 and drv.counters["hellos_sent"] == 2


def test_read_timeout_and_lifecycle():
    ctl = _udp()
    drv = make_driver("udp", controller_port=ctl.getsockname()[1], local_port=0, counts_per_rev=1024)
    with pytest.raises(DriverError):
        drv.read(0.0)
    with drv:
        t0 = time.monotonic()
        assert drv.read(0.1) is None
        assert 0.09 <= time.monotonic() - t0 < 1.0
        assert drv.read(0.0) is None
        with pytest.raises(ValueError):
            drv.read(math.nan)
        ctl.recv(2048)  # HELLO
    last = decode(ctl.recv(2048))  # close() disables the motor
    assert isinstance(last, TorqueCommandDatagram) and not last.enable and last.torque_nm == 0.0
    assert not drv.is_open
    drv.close()  # idempotent
    ctl.close()


def test_factory_and_config_errors():
    assert "udp" in driver_kinds()
    with pytest.raises(DriverConfigError, match="unknown driver kind"):
        make_driver("ethercat")
    with pytest.raises(DriverConfigError, match="unknown parameter"):
        make_driver("udp", controler_port=5)
    with pytest.raises(DriverConfigError):
        make_driver("udp", controller_port=70000)
    with pytest.raises(DriverConfigError):
        make_driver("udp", counts_per_rev=0)
    with pytest.raises(DriverConfigError):
        make_driver("udp", controller_host=123)
    busy = _udp()
    drv = UdpRigDriver("127.0.0.1", 9, "127.0.0.1", busy.getsockname()[1])
    with pytest.raises(DriverError, match="cannot bind"):
        drv.open()
    busy.close()
