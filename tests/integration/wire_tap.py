"""A UDP relay between the rig PC side and the (simulated) rig controller that records the wire.

The controller is started with ``--peer 127.0.0.1:<tap.controller_side_port>``; the bridge (and
the launcher's ``safe_stop``) are given ``controller_port = tap.pc_side_port``.  Every datagram is
forwarded unchanged (the controller sees the tap as the PC, the PC sees it as the controller: both
source-address checks hold) and recorded with its arrival time, decoded and authenticated with the
shared key file: the tap follows the sessions as the two ends do (HELLO's and SESSION's nonces give
the session keys, ``KeySchedule.session``).  What the controller applied is read from its own
datagrams: the status word (``MOTOR_ENABLED``, ``WATCHDOG_TRIPPED``) and ``applied_torque_nm`` of
its samples and STATUS.
"""

from __future__ import annotations

import select
import socket
import threading
import time
from dataclasses import dataclass
from typing import Any

from gear_rattle_nodes import protocol
from gear_rattle_nodes.hardware.keyfile import load_key_file

__all__ = ["WireRecord", "WireTap"]


@dataclass(frozen=True, slots=True)
class WireRecord:
    """One datagram seen by the tap.

    ``t_ns``: arrival at the tap (``time.monotonic_ns``); ``to_controller``: the direction (PC ->
    controller); ``msg``: the decoded datagram, or the ProtocolError it raised.
    """

    t_ns: int
    to_controller: bool
    msg: Any

    @property
    def is_command(self) -> bool:
        return self.to_controller and isinstance(self.msg, protocol.TorqueCommandDatagram)

    @property
    def controller_report(self) -> tuple[bool, float, int] | None:
        """(motor enabled, applied torque [N m], status word) of a controller sample or STATUS."""
        if self.to_controller or not isinstance(self.msg, protocol.EncoderSampleDatagram | protocol.StatusDatagram):
            return None
        status = int(self.msg.status)
        return bool(status & protocol.StatusBits.MOTOR_ENABLED), float(self.msg.applied_torque_nm), status


class WireTap:
    """Relay and recorder on loopback (see the module docstring); ``close()`` ends it."""

    def __init__(self, controller_port: int, pc_port: int, key_file) -> None:
        self.schedule = protocol.KeySchedule(load_key_file(key_file))
        self.sessions: list[protocol.SessionKeys] = []  # newest first
        self.controller = ("127.0.0.1", int(controller_port))
        self.pc = ("127.0.0.1", int(pc_port))
        self._controller_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._controller_side.bind(("127.0.0.1", 0))
        self._pc_side = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self._pc_side.bind(("127.0.0.1", 0))
        self.records: list[WireRecord] = []
        self._lock = threading.Lock()
        self._stop = False
        self._thread = threading.Thread(target=self._run, name="wire-tap", daemon=True)
        self._thread.start()

    @property
    def controller_side_port(self) -> int:
        """The controller's ``--peer`` port (the tap plays the PC towards the controller)."""
        return self._controller_side.getsockname()[1]

    @property
    def pc_side_port(self) -> int:
        """The bridge's ``controller_port`` (the tap plays the controller towards the PC)."""
        return self._pc_side.getsockname()[1]

    def _decode(self, data: bytes, to_controller: bool) -> Any:
        """The datagram, authenticated with the keys of a session seen on the wire (or none)."""
        keys_of = protocol.controller_receive_keys if to_controller else protocol.pc_receive_keys
        error: protocol.ProtocolError | None = None
        for session in [*self.sessions, None]:
            try:
                msg = protocol.decode(data, keys_of(self.schedule, session))
            except protocol.ProtocolError as exc:
                error = exc
                continue
            if isinstance(msg, protocol.SessionDatagram):
                self.sessions.insert(0, self.schedule.session(msg.pc_nonce, msg.controller_nonce))
            return msg
        return error

    def _record(self, data: bytes, to_controller: bool) -> None:
        msg = self._decode(data, to_controller)
        with self._lock:
            self.records.append(WireRecord(time.monotonic_ns(), to_controller, msg))

    def _run(self) -> None:
        socks = [self._controller_side, self._pc_side]
        while not self._stop:
            ready, _, _ = select.select(socks, [], [], 0.05)
            for sock in ready:
                try:
                    data, source = sock.recvfrom(4096)
                except OSError:
                    continue
                if sock is self._controller_side and source == self.controller:
                    self._record(data, False)
                    self._pc_side.sendto(data, self.pc)
                elif sock is self._pc_side and source == self.pc:
                    self._record(data, True)
                    self._controller_side.sendto(data, self.controller)

    def snapshot(self) -> list[WireRecord]:
        with self._lock:
            return list(self.records)

    def driving(self) -> bool:
        """True once a command with the motor enabled and a torque above 1 mN m went to the controller."""
        return any(r.is_command and r.msg.enable and abs(r.msg.torque_nm) > 1e-3 for r in self.snapshot())

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2.0)
        self._controller_side.close()
        self._pc_side.close()
