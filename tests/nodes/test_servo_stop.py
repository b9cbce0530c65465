"""``servo_stop.stop_and_confirm``: a stop counts only when the controller reports it.

Fake drivers play three controllers: a lockstep one that applies only a command answering the
sample it waits on (so a zero-torque command answering an older sample changes nothing), one that
keeps the motor enabled whatever it is sent, and a silent one (the first is a controller without
the stop rule of docs/protocol.md: the worst case for the servo).  No ROS, no sockets.
"""

from __future__ import annotations

from gear_rattle_nodes.hardware.interface import EncoderReading
from gear_rattle_nodes.protocol import StatusBits, StatusDatagram, StatusEvent
from gear_rattle_nodes.servo_stop import stop_and_confirm

ENABLED = StatusBits.MOTOR_ENABLED | StatusBits.COMMAND_RECEIVED


def _reading(sequence: int, status: StatusBits, torque_nm: float) -> EncoderReading:
    return EncoderReading(hardware_stamp_ns=sequence * 1_000_000, sequence=sequence, raw_counts_drive=0,
                          raw_counts_driven=0, counts_drive=0, counts_driven=0, drive_angle_rad=0.0,
                          driven_angle_rad=0.0, counts_per_rev=40000, status=status, applied_torque_nm=torque_nm)


class LockstepController:
    """Waits on sample ``sequence``; a command answering it is applied and the next sample sent."""

    def __init__(self, sequence: int, torque_nm: float) -> None:
        self.sequence = sequence
        self.enabled, self.torque_nm = True, torque_nm
        self.outbox = [_reading(sequence, ENABLED, torque_nm)]  # the sample not yet read by the servo
        self.commands: list[tuple[float, bool, int]] = []
        self.last_status = None

    def read(self, timeout_s: float):
        return self.outbox.pop(0) if self.outbox else None

    def write(self, torque_nm: float, enable: bool, answers_sequence: int) -> bool:
        self.commands.append((torque_nm, enable, answers_sequence))
        if answers_sequence == self.sequence:  # older samples: stale, rejected
            self.enabled, self.torque_nm = enable, torque_nm if enable else 0.0
            self.sequence += 1
            status = ENABLED if self.enabled else StatusBits.COMMAND_RECEIVED
            self.outbox.append(_reading(self.sequence, status, self.torque_nm))
        return True


class StuckController(LockstepController):
    def write(self, torque_nm: float, enable: bool, answers_sequence: int) -> bool:
        self.commands.append((torque_nm, enable, answers_sequence))
        self.sequence += 1
        self.outbox.append(_reading(self.sequence, ENABLED, 1.5))
        return True


class SilentController:
    def __init__(self) -> None:
        self.hellos = 0
        self.last_status = None

    def read(self, timeout_s: float):
        return None

    def write(self, torque_nm: float, enable: bool, answers_sequence: int) -> bool:
        return True

    def hello(self) -> bool:
        self.hellos += 1
        return True


def test_the_sample_the_controller_waits_on_is_answered_and_the_stop_confirmed():
    ctl = LockstepController(sequence=42, torque_nm=2.5)
    ctl.write(0.0, False, 41)  # the servo's first stop answers the sample it saw last: stale
    assert ctl.enabled and ctl.torque_nm == 2.5
    check = stop_and_confirm(ctl, timeout_s=1.0)
    assert check.confirmed, check
    assert check.commands_sent == 1
    assert ctl.commands[-1] == (0.0, False, 42)
    assert not ctl.enabled and ctl.torque_nm == 0.0
    assert "sample 43: motor disabled, 0 N m applied" in check.detail


def test_a_controller_that_stays_enabled_is_reported_not_confirmed():
    check = stop_and_confirm(StuckController(sequence=7, torque_nm=1.5), timeout_s=0.1)
    assert not check.confirmed
    assert "still reports" in check.detail and "motor enabled, 1.5 N m applied" in check.detail
    assert check.commands_sent > 0


def test_a_silent_controller_is_asked_with_hello_and_reported_not_confirmed():
    ctl = SilentController()
    check = stop_and_confirm(ctl, timeout_s=0.3)
    assert not check.confirmed
    assert ctl.hellos == 1
    assert check.detail == "no answer from the controller within 0.3 s"


def test_a_status_datagram_can_confirm_the_stop():
    class StatusOnly(SilentController):
        def hello(self) -> bool:
            self.last_status = StatusDatagram(sequence=1, hardware_stamp_ns=0, status=StatusBits.SHUTTING_DOWN,
                                              event=StatusEvent.HELLO_ACK, applied_torque_nm=0.0)
            return True

    check = stop_and_confirm(StatusOnly(), timeout_s=1.0)
    assert check.confirmed
    assert check.detail.startswith("STATUS HELLO_ACK: motor disabled, 0 N m applied")


def test_a_latched_watchdog_counts_as_stopped_and_is_named():
    ctl = LockstepController(3, 0.0)
    ctl.outbox = [_reading(3, StatusBits.COMMAND_RECEIVED | StatusBits.WATCHDOG_TRIPPED, 0.0)]
    check = stop_and_confirm(ctl, timeout_s=1.0)
    assert check.confirmed
    assert check.commands_sent == 0
    assert check.detail == "sample 3: motor disabled, 0 N m applied, latched WATCHDOG_TRIPPED"
