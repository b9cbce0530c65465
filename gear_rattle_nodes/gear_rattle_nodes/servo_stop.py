"""The servo's motor stop, confirmed by the rig controller (no ROS): zero torque, disabled, read back.

A zero-torque command is not a stopped motor until the controller says so: the command can be
lost, or (lockstep) answer a sample the controller has already passed.  :func:`stop_and_confirm` therefore answers every sample the
controller sends with zero torque and the motor disabled until the controller itself reports the
motor disabled with 0 N m applied, in a sample (its status word and applied torque) or in a STATUS
datagram.  The servo process calls it on its open driver when it stops; the launcher, once the
servo has exited, confirms through a session of its own
(:func:`gear_rattle_nodes.hardware.motor_stop.stop_motor`) and words the result with
:func:`describe_state`.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from .hardware.interface import RigDriver
from .hardware.motor_stop import motor_stopped
from .protocol import StatusBits

__all__ = ["MotorStopCheck", "describe_state", "stop_and_confirm", "CONFIRM_TIMEOUT_S"]

CONFIRM_TIMEOUT_S = 2.0
"""Default time given to the controller to confirm a stop [s]."""

_HELLO_AFTER_S = 0.1  # no sample this long: a new session (HELLO) starts disabled; STATUS and the sample follow
_LATCHES = StatusBits.CONTROLLER_FAULT | StatusBits.WATCHDOG_TRIPPED


@dataclass(frozen=True)
class MotorStopCheck:
    """Outcome of :func:`stop_and_confirm`.

    Attributes
    ----------
    confirmed : bool
        The controller reported the motor disabled with 0 N m applied.
    detail : str
        What the controller reported (or that it did not answer), one line.
    commands_sent : int
        Zero-torque, motor-disabled commands sent [1].
    """

    confirmed: bool
    detail: str
    commands_sent: int = 0


def describe_state(status: int, applied_torque_nm: float) -> tuple[bool, str]:
    """(stopped, one-line description) of a controller's status word and applied torque [N m].

    Stopped: ``MOTOR_ENABLED`` clear and exactly 0 N m applied; the description names the
    latched faults, if any (``motor disabled, 0 N m applied, latched WATCHDOG_TRIPPED``).
    """
    bits = StatusBits(int(status))
    stopped = motor_stopped(int(status), applied_torque_nm)
    text = f"motor {'enabled' if bits & StatusBits.MOTOR_ENABLED else 'disabled'}, {applied_torque_nm:g} N m applied"
    latched = bits & _LATCHES
    if latched:
        text += f", latched {latched.name}"
    return stopped, text


def stop_and_confirm(driver: RigDriver, timeout_s: float = CONFIRM_TIMEOUT_S) -> MotorStopCheck:
    """Command zero torque with the motor disabled until the controller confirms it.

    Parameters
    ----------
    driver : RigDriver
        An open driver bound to the address the controller answers.
    timeout_s : float
        How long to wait for the confirmation [s].

    Returns
    -------
    MotorStopCheck
        ``confirmed`` only when a sample or STATUS received during the call showed the motor
        disabled and 0 N m applied.
    """
    t_end = time.monotonic() + timeout_s
    hello_at: float | None = time.monotonic() + _HELLO_AFTER_S
    status_before = getattr(driver, "last_status", None)
    sent = 0
    last_seen = ""
    while True:
        left = t_end - time.monotonic()
        if left <= 0:
            break
        reading = driver.read(min(left, 0.02))
        if reading is not None:
            stopped, text = describe_state(reading.status, reading.applied_torque_nm)
            if stopped:
                return MotorStopCheck(True, f"sample {reading.sequence}: {text}", sent)
            last_seen = f"sample {reading.sequence}: {text}"
            if driver.write(0.0, False, reading.sequence):  # answers the sample the controller waits on
                sent += 1
            continue
        status = getattr(driver, "last_status", None)
        if status is not None and status is not status_before:
            stopped, text = describe_state(status.status, status.applied_torque_nm)
            event = getattr(status.event, "name", status.event)
            if stopped:
                return MotorStopCheck(True, f"STATUS {event}: {text}", sent)
            last_seen = f"STATUS {event}: {text}"
        if hello_at is not None and time.monotonic() >= hello_at and hasattr(driver, "hello"):
            driver.hello()
            hello_at = None
    if last_seen:
        return MotorStopCheck(False, f"the controller still reports {last_seen} after {timeout_s:g} s", sent)
    return MotorStopCheck(False, f"no answer from the controller within {timeout_s:g} s", sent)
