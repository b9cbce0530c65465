"""Last-resort motor stop straight to the rig controller, through a GRIO session of its own (no ROS).

The launcher calls :func:`stop_motor` when the servo process is dead or did not stop in time: it
binds the PC's endpoint (free once the servo is dead: the controller accepts only that source),
says HELLO (a new session starts with the motor disabled), sends zero-torque commands with
``enable = 0`` answering the controller's current sample, and reads the controller's answer to
confirm the stop: a sample or STATUS received after the commands with ``MOTOR_ENABLED`` clear and
zero applied torque.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

from ..protocol import StatusBits, StatusDatagram
from .udp_driver import UdpRigDriver

__all__ = ["StopReport", "motor_stopped", "stop_motor"]

_STOP_COMMANDS = 3


def motor_stopped(status: int, applied_torque_nm: float) -> bool:
    """The controller's report means the motor is stopped: ``MOTOR_ENABLED`` clear and exactly 0 N m applied."""
    return not int(status) & int(StatusBits.MOTOR_ENABLED) and applied_torque_nm == 0.0


@dataclass(frozen=True, slots=True)
class StopReport:
    """What :func:`stop_motor` achieved.

    Attributes
    ----------
    session : bool
        The controller answered the HELLO (a session was established).
    commands_sent : int
        Zero-torque, motor-disabled commands handed to the kernel.
    confirmed : bool
        The controller reported, after those commands, the motor disabled and zero torque.
    applied_torque_nm : float or None
        Torque the controller last reported [N m] (``None``: it reported nothing).
    status : StatusBits or None
        Status word the controller last reported.
    """

    session: bool
    commands_sent: int
    confirmed: bool
    applied_torque_nm: float | None
    status: StatusBits | None

    def summary(self) -> str:
        """One line for a log."""
        if self.confirmed:
            return "stop confirmed by the controller (motor disabled, 0 N m)"
        if not self.session:
            return "NOT confirmed: the controller did not answer HELLO"
        if self.status is None:
            return "NOT confirmed: no report from the controller after the stop commands"
        return f"NOT confirmed: last report applied_torque_nm={self.applied_torque_nm}, status=0x{int(self.status):x}"


def stop_motor(
    controller_host: str,
    controller_port: int,
    pc_host: str,
    pc_port: int,
    key_file: str,
    *,
    timeout_s: float = 2.0,
    allow_any_interface: bool = False,
) -> StopReport:
    """Disable the motor through a fresh authenticated session and confirm it from the controller.

    Parameters
    ----------
    controller_host, controller_port : str, int
        The controller's endpoint.
    pc_host, pc_port : str, int
        The PC endpoint the controller accepts datagrams from (the bridge's).
    key_file : str
        The shared key file (empty: ``GRIO_KEY_FILE``).
    timeout_s : float
        How long to wait for the session (the controller takes the new HELLO once the dead
        servo's session has been idle for 0.5 s), and then for the confirmation [s].
    allow_any_interface : bool
        Accept ``pc_host = "0.0.0.0"``.

    Returns
    -------
    StopReport
        Whether the stop was sent and confirmed.

    Raises
    ------
    DriverError
        The key file or an address is refused, or the PC endpoint cannot be bound.
    """
    drv = UdpRigDriver(
        controller_host,
        controller_port,
        pc_host,
        pc_port,
        1,
        key_file,
        allow_any_interface,
        hello_retry_s=0.1,
        receive_buffer_bytes=None,
        kernel_timestamps=False,
    )
    reports: list[StatusDatagram] = []
    drv.on_status(reports.append)
    drv.open()
    try:
        deadline = time.monotonic() + timeout_s
        while drv.last_reading is None and time.monotonic() < deadline:
            drv.read(0.05)
        if not drv.has_session:
            return StopReport(False, 0, False, None, None)
        answers = drv.last_reading.sequence if drv.last_reading is not None else 0
        sent = sum(drv.write(0.0, False, answers) for _ in range(_STOP_COMMANDS))
        mark = len(reports)
        last: tuple[float, StatusBits] | None = None
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            reading = drv.read(0.05)
            for report in [reading] + reports[mark:]:
                if report is None:
                    continue
                last = (report.applied_torque_nm, report.status)
                if motor_stopped(int(report.status), report.applied_torque_nm):
                    return StopReport(True, sent, True, report.applied_torque_nm, report.status)
            mark = len(reports)
        return StopReport(True, sent, False, last[0] if last else None, last[1] if last else None)
    finally:
        drv.close()
