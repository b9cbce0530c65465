"""The simulated rig: a separate process emulating the rig's embedded I/O controller.

It speaks the GRIO protocol (``docs/protocol.md``) from its own UDP socket, exactly as the real
controller does, so that the production :class:`~gear_rattle_nodes.hardware.udp_driver.UdpRigDriver`
and everything above it run unchanged in simulation::

    python -m gear_rattle_nodes.hardware.sim_controller --rig rigs/seed_rig.yaml \\
        --listen 127.0.0.1:17400 --peer 127.0.0.1:17401 --key-file KEY --clock-mode lockstep \\
        [--publish-clock] [--seed N] [--duration-s T]

Every datagram is authenticated (``docs/protocol.md``): the controller sends nothing before the
PC's first HELLO, answers each HELLO with a SESSION datagram (the session's keys), STATUS(HELLO_ACK)
and its current sample, and takes commands and RESETs only of the current session, newer than
the last accepted one and at most ``SEQUENCE_WINDOW`` ahead.

Physics: :class:`gear_rattle_analysis.rig_sim.RigSimulator` (``reset()``, ``step(torque_nm)``
advancing one control period).  The controller plays the amplifier: it clips the torque at
``drive.torque_limit_nm`` (status bit TORQUE_SATURATED) and zeroes it when the motor is disabled,
when a fault is latched or when the watchdog trips.

Clock modes
-----------
``realtime``
    One ENCODER_SAMPLE every control period (1 ms) on the wall clock: a deadline loop on
    ``time.perf_counter_ns`` (deadline k = t0 + k * period, never ``sleep(period)``, so no drift),
    waiting in ``select`` so that commands are taken as they arrive.  Each period applies the latest
    valid TORQUE_COMMAND.  Watchdog: once a command has been applied (or a RESET received), if
    none arrives for ``--watchdog-ms`` the controller zeroes the torque itself, latches
    WATCHDOG_TRIPPED and sends STATUS(WATCHDOG); only RESET clears the latch, and it leaves the
    motor disabled and the watchdog armed until the next command.
``lockstep``
    Sends the initial sample, then waits for the TORQUE_COMMAND answering the current sample
    (``answers_sequence == sequence``), advances exactly one control period and replies with the next
    sample.  Commands answering any other sample are stale and ignored, except a stop (``enable``
    0 or zero torque): it is applied at once, without a step, and answered by STATUS(STOP_APPLIED).
    While waiting it re-sends
    the current sample every ``--resend-ms`` (a lost datagram cannot dead-lock the loop; the PC's
    tracker counts the copies as duplicates).  No watchdog: sim time cannot advance without a
    command.  With ``--publish-clock`` it publishes ``rosgraph_msgs/Clock`` on ``/clock`` (every
    ``--clock-every`` steps) *before* sending the sample of that instant.

Fault injection for tests of the layers above: ``--drop-probability P`` drops sample datagrams
(seeded), ``--fault-at-s T`` latches CONTROLLER_FAULT at sim time T (cleared by RESET).

SIGINT / SIGTERM (or ``--duration-s`` of sim time reached): torque zeroed, motor disabled, a final
STATUS(SHUTDOWN) with SHUTTING_DOWN set, the counters as one JSON line on stdout, exit 0.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import select
import signal
import socket
import sys
import time
from dataclasses import dataclass
from typing import Any

from gear_rattle_analysis import topics as suite_topics

from ..protocol import (
    EncoderSampleDatagram,
    HeaderFlags,
    HelloDatagram,
    KeySchedule,
    ProtocolError,
    Reason,
    ResetDatagram,
    StatusBits,
    StatusDatagram,
    StatusEvent,
    TorqueCommandDatagram,
    wrap_int32,
    wrap_uint32,
)
from .grio_session import ControllerEndpoint
from .keyfile import KeyFileError, load_key_file

__all__ = ["SimController", "SimControllerConfig", "main", "parse_endpoint", "LATCHED_BITS"]

LATCHED_BITS = StatusBits.WATCHDOG_TRIPPED | StatusBits.CONTROLLER_FAULT
"""Status bits that stay set until a RESET clears them."""

_REJECTION_COUNTERS = {
    Reason.BAD_MAC: "commands_unauthenticated",
    Reason.NO_SESSION: "commands_unauthenticated",
    Reason.WRONG_DIRECTION: "wrong_direction",
    Reason.REPLAYED: "commands_replayed",
    Reason.FAR_AHEAD: "commands_far_ahead",
}
"""Controller counter of each refusal reason; every other reason counts as ``commands_malformed``."""


def parse_endpoint(text: str) -> tuple[str, int]:
    """Parse ``HOST:PORT`` into ``(host, port)``; raises ``argparse.ArgumentTypeError``."""
    host, sep, port = text.rpartition(":")
    if not sep or not host:
        raise argparse.ArgumentTypeError(f"expected HOST:PORT, got {text!r}")
    try:
        number = int(port)
    except ValueError:
        raise argparse.ArgumentTypeError(f"port of {text!r} is not an integer") from None
    if not 0 <= number <= 65535:
        raise argparse.ArgumentTypeError(f"port of {text!r} is outside [0, 65535]")
    try:
        address = socket.getaddrinfo(host, None, socket.AF_INET, socket.SOCK_DGRAM)[0][4][0]
    except (socket.gaierror, UnicodeError) as exc:
        raise argparse.ArgumentTypeError(f"host of {text!r} does not resolve: {exc}") from None
    return address, number


@dataclass(frozen=True)
class SimControllerConfig:
    """Settings of the simulated controller (the command-line options).

    Attributes
    ----------
    listen, peer : tuple of (str, int)
        Own UDP endpoint (receives commands, sends from it) and the PC's endpoint.
    clock_mode : str
        ``"lockstep"`` or ``"realtime"``.
    seed : int
        Seed of the physics' noise.
    duration_s : float or None
        Stop after this much simulated time [s]; ``None`` runs until a signal.
    watchdog_timeout_s : float
        Realtime mode: longest gap between torque commands before the watchdog trips [s].
    resend_interval_s : float
        Lockstep mode: re-send the current sample after this long without its command [s].
    status_period_s : float
        Periodic STATUS every this much simulated time [s]; 0 disables.
    publish_clock : bool
        Publish ``/clock`` (lockstep and realtime) through rclpy.
    clock_every : int
        Publish ``/clock`` every this many steps (>= 1).
    counts_offset : int
        Power-up value added to both hardware counters [counts] (exercises int32 wrap-around).
    initial_sequence : int
        Sequence number of the first sample (exercises uint32 wrap-around).
    drop_probability : float
        Fault injection: probability that a sample datagram is not sent (seeded by ``seed``); in
        lockstep the re-send recovers it.
    fault_at_s : float or None
        Fault injection: latch CONTROLLER_FAULT (torque zero, STATUS(FAULT)) at this sim time [s].
    """

    listen: tuple[str, int]
    peer: tuple[str, int]
    clock_mode: str = "lockstep"
    seed: int = 0
    duration_s: float | None = None
    watchdog_timeout_s: float = 0.02
    resend_interval_s: float = 0.2
    status_period_s: float = 1.0
    publish_clock: bool = False
    clock_every: int = 1
    counts_offset: int = 0
    initial_sequence: int = 0
    drop_probability: float = 0.0
    fault_at_s: float | None = None


def _default_physics(rig: Any, seed: int) -> Any:
    from gear_rattle_analysis.rig_sim import RigSimulator

    return RigSimulator(rig, seed)


class _ClockPublisher:
    """``/clock`` publisher over rclpy; measures what each publish costs."""

    def __init__(self) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rclpy.signals import SignalHandlerOptions
        from rosgraph_msgs.msg import Clock

        self._rclpy = rclpy
        self._context = Context()
        rclpy.init(context=self._context, signal_handler_options=SignalHandlerOptions.NO)
        self._node = rclpy.create_node("sim_controller_clock", context=self._context)
        self._pub = self._node.create_publisher(
            Clock, suite_topics.CLOCK.name, QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE)
        )
        self._msg = Clock()
        self.published = 0
        self.total_ns = 0
        self.max_ns = 0

    def publish(self, sim_time_ns: int) -> None:
        t0 = time.perf_counter_ns()
        self._msg.clock.sec, self._msg.clock.nanosec = divmod(sim_time_ns, 1_000_000_000)
        self._pub.publish(self._msg)
        dt = time.perf_counter_ns() - t0
        self.published += 1
        self.total_ns += dt
        self.max_ns = max(self.max_ns, dt)

    def stats(self) -> dict[str, Any]:
        mean = self.total_ns / self.published if self.published else 0.0
        return {
            "clock_published": self.published,
            "clock_publish_mean_us": mean / 1e3,
            "clock_publish_max_us": self.max_ns / 1e3,
        }

    def close(self) -> None:
        try:
            self._node.destroy_node()
        finally:
            self._rclpy.shutdown(context=self._context)


class SimController:
    """The simulated I/O controller: one UDP socket, the physics, the amplifier, the watchdog.

    Parameters
    ----------
    rig : gear_rattle_analysis.params.RigConfig
        The rig (drive torque limit, control rate, encoder resolution, physics parameters).
    settings : SimControllerConfig
        Endpoints, mode and options.
    physics : object, optional
        Anything with ``reset()`` and ``step(torque_nm)`` returning an object with ``time_s``,
        ``counts_drive``, ``counts_driven``, ``hardware_stamp_ns``; default ``RigSimulator(rig, seed)``.
    key_schedule : KeySchedule
        Keys derived from the shared key (``--key-file``).
    """

    def __init__(
        self, rig: Any, settings: SimControllerConfig, physics: Any | None = None, *, key_schedule: KeySchedule
    ) -> None:
        if settings.clock_mode not in ("lockstep", "realtime"):
            raise ValueError(f"clock_mode must be 'lockstep' or 'realtime', got {settings.clock_mode!r}")
        if settings.clock_every < 1:
            raise ValueError(f"clock_every must be >= 1, got {settings.clock_every}")
        if not 0.0 <= settings.drop_probability < 1.0:
            raise ValueError(f"drop_probability must be in [0, 1), got {settings.drop_probability}")
        self._drop_rng = random.Random(settings.seed * 7919 + 1)
        self.rig = rig
        self.s = settings
        self.lockstep = settings.clock_mode == "lockstep"
        self.period_ns = round(1e9 / rig.drive.control_rate_hz)
        self.torque_limit_nm = float(rig.drive.torque_limit_nm)
        self.physics = physics if physics is not None else _default_physics(rig, settings.seed)
        self.auth = ControllerEndpoint(key_schedule)
        self.flags = HeaderFlags.SIMULATED | (HeaderFlags.LOCKSTEP if self.lockstep else HeaderFlags.NONE)
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 20)
        self.sock.bind(settings.listen)
        self.sock.setblocking(False)
        self._wake_r, self._wake_w = socket.socketpair()
        self._wake_r.setblocking(False)
        self._wake_w.setblocking(False)
        self.stop_requested = False
        self.stop_reason = ""
        self.clock: _ClockPublisher | None = None
        # controller state
        self.sequence = wrap_uint32(settings.initial_sequence)
        self.status_sequence = 0
        self.latched = StatusBits.NONE
        self.event_bits = StatusBits.NONE  # per-sample bits (COMMAND_REJECTED)
        self.applied_torque_nm = 0.0
        self.commanded_torque_nm = 0.0
        self.enabled = False
        self.saturated = False
        self.command_received = False
        self.command_answers = 0
        self.last_command_time_ns: int | None = None
        self.watchdog_armed = False
        self.reading: Any = None
        self.c: dict[str, int] = {
            "datagrams_received": 0,
            "dropped_wrong_source": 0,
            "commands_accepted": 0,
            "commands_rejected": 0,
            "commands_stale": 0,
            "commands_replayed": 0,
            "commands_far_ahead": 0,
            "commands_unauthenticated": 0,
            "commands_malformed": 0,
            "wrong_direction": 0,
            "stops_applied": 0,
            "hellos": 0,
            "resets": 0,
            "steps": 0,
            "samples_sent": 0,
            "samples_resent": 0,
            "status_sent": 0,
            "watchdog_trips": 0,
            "saturated_steps": 0,
            "samples_dropped": 0,
            "faults": 0,
            "send_errors": 0,
            "deadline_overruns": 0,
            "deadline_resets": 0,
        }
        self.max_lateness_ns = 0
        self.total_lateness_ns = 0
        self.next_status_ns = 0

    # ----------------------------------------------------------------- signals and wake-up
    def install_signal_handlers(self) -> None:
        """SIGINT / SIGTERM request a clean stop; the self-pipe wakes the wait at once."""

        def handler(signum: int, _frame: Any) -> None:
            self.request_stop(signal.Signals(signum).name)

        signal.set_wakeup_fd(self._wake_w.fileno(), warn_on_full_buffer=False)
        signal.signal(signal.SIGINT, handler)
        signal.signal(signal.SIGTERM, handler)

    def request_stop(self, reason: str) -> None:
        if not self.stop_requested:
            self.stop_requested = True
            self.stop_reason = reason
        try:
            self._wake_w.send(b"\0")
        except OSError:
            pass

    # ----------------------------------------------------------------- sending
    def _send(self, msg: Any) -> None:
        self._send_bytes(self.auth.seal(msg))

    def _send_bytes(self, data: bytes | None) -> None:
        if data is None:  # no session: nothing leaves the controller
            return
        try:
            self.sock.sendto(data, self.s.peer)
        except OSError:
            self.c["send_errors"] += 1

    def _status_word(self) -> StatusBits:
        bits = self.latched | self.event_bits
        if self.enabled and not self.latched:
            bits |= StatusBits.MOTOR_ENABLED
        if self.saturated:
            bits |= StatusBits.TORQUE_SATURATED
        if self.command_received:
            bits |= StatusBits.COMMAND_RECEIVED
        if self.stop_requested:
            bits |= StatusBits.SHUTTING_DOWN
        return bits

    def send_sample(self, resend: bool = False) -> None:
        """Send the current sample (nothing before the first session)."""
        if not self.auth.has_session:
            return
        r = self.reading
        msg = EncoderSampleDatagram(
            sequence=self.sequence,
            hardware_stamp_ns=int(r.hardware_stamp_ns),
            counts_drive=wrap_int32(int(r.counts_drive) + self.s.counts_offset),
            counts_driven=wrap_int32(int(r.counts_driven) + self.s.counts_offset),
            status=self._status_word(),
            command_answers_sequence=self.command_answers,
            applied_torque_nm=self.applied_torque_nm,
            flags=self.flags,
        )
        self.c["samples_resent" if resend else "samples_sent"] += 1
        self.event_bits = StatusBits.NONE
        if self.s.drop_probability and self._drop_rng.random() < self.s.drop_probability:
            self.c["samples_dropped"] += 1  # injected loss: counted as sent, never leaves the socket
            return
        self._send(msg)

    def send_status(self, event: StatusEvent) -> None:
        """Send a STATUS (nothing before the first session)."""
        if not self.auth.has_session:
            return
        msg = StatusDatagram(
            sequence=self.status_sequence,
            hardware_stamp_ns=int(self.reading.hardware_stamp_ns) if self.reading is not None else 0,
            status=self._status_word(),
            event=event,
            applied_torque_nm=self.applied_torque_nm,
            commands_accepted=wrap_uint32(self.c["commands_accepted"]),
            commands_rejected=wrap_uint32(self.c["commands_rejected"]),
            watchdog_trips=wrap_uint32(self.c["watchdog_trips"]),
            samples_sent=wrap_uint32(self.c["samples_sent"]),
            flags=self.flags,
        )
        self.status_sequence = wrap_uint32(self.status_sequence + 1)
        self._send(msg)
        self.c["status_sent"] += 1

    # ----------------------------------------------------------------- amplifier and physics
    def _amplifier(self) -> None:
        """Torque actually applied from the last command, the enable and the latches."""
        if self.latched or not self.enabled or self.stop_requested:
            self.applied_torque_nm = 0.0
            self.saturated = False
            return
        t = self.commanded_torque_nm
        self.saturated = abs(t) > self.torque_limit_nm
        self.applied_torque_nm = max(-self.torque_limit_nm, min(self.torque_limit_nm, t))

    def step(self) -> None:
        """Advance one control period with the applied torque and send the new sample."""
        self._amplifier()
        if self.saturated:
            self.c["saturated_steps"] += 1
        self.reading = self.physics.step(self.applied_torque_nm)
        self.sequence = wrap_uint32(self.sequence + 1)
        self.c["steps"] += 1
        sim_ns = round(float(self.reading.time_s) * 1e9)
        if self.s.fault_at_s is not None and sim_ns >= round(self.s.fault_at_s * 1e9) and not self.c["faults"]:
            self.latch_fault()
        if self.clock is not None and self.c["steps"] % self.s.clock_every == 0:
            self.clock.publish(sim_ns)
        self.send_sample()
        if self.s.status_period_s > 0 and sim_ns >= self.next_status_ns:
            self.next_status_ns = sim_ns + round(self.s.status_period_s * 1e9)
            self.send_status(StatusEvent.PERIODIC)
        if self.s.duration_s is not None and sim_ns >= round(self.s.duration_s * 1e9):
            self.request_stop("duration")

    # ----------------------------------------------------------------- receiving
    def _reject_command(self, counter: str) -> None:
        self.c[counter] += 1
        self.c["commands_rejected"] += 1
        self.event_bits |= StatusBits.COMMAND_REJECTED

    def handle_datagram(self, data: bytes, source: tuple[str, int], now_ns: int) -> None:
        """Account for one datagram from the PC; in lockstep a valid command advances one step.

        Only authentic datagrams of the current session that pass the sequence rules
        (:class:`~.grio_session.ControllerEndpoint`) change anything; every other one is counted
        and sets ``COMMAND_REJECTED`` in the next sample.
        """
        self.c["datagrams_received"] += 1
        if source[0] != self.s.peer[0] or source[1] != self.s.peer[1]:
            self.c["dropped_wrong_source"] += 1
            return
        try:
            msg = self.auth.open(data, now_ns)
        except ProtocolError as exc:
            self._reject_command(_REJECTION_COUNTERS.get(exc.reason, "commands_malformed"))
            return
        if type(msg) is TorqueCommandDatagram:
            self._command(msg, now_ns)
        elif type(msg) is HelloDatagram:
            self._hello(msg)
        elif type(msg) is ResetDatagram:
            self._reset(msg, now_ns)

    def _command(self, msg: TorqueCommandDatagram, now_ns: int) -> None:
        stop = not msg.enable or msg.torque_nm == 0.0
        if self.lockstep and msg.answers_sequence != self.sequence and not stop:
            self._reject_command("commands_stale")
            return
        self.last_command_time_ns = now_ns
        self.commanded_torque_nm = msg.torque_nm
        self.enabled = msg.enable
        self.command_received = True
        self.watchdog_armed = True
        self.c["commands_accepted"] += 1
        if self.lockstep and msg.answers_sequence != self.sequence:
            # a stop answering a sample already passed: always safe, applied at once, no step
            self.c["stops_applied"] += 1
            self._amplifier()
            self.send_status(StatusEvent.STOP_APPLIED)
            return
        self.command_answers = msg.answers_sequence
        if self.lockstep and not self.stop_requested:
            self.step()

    def _hello(self, msg: HelloDatagram) -> None:
        """A new session: SESSION, STATUS (STARTUP once, HELLO_ACK), the current sample again.
        The motor is disabled until the new session's first command."""
        self.c["hellos"] += 1
        stamp_ns = int(self.reading.hardware_stamp_ns) if self.reading is not None else 0
        self._send_bytes(self.auth.start_session(msg, self.status_sequence, stamp_ns, self.flags))
        self.status_sequence = wrap_uint32(self.status_sequence + 1)
        self.enabled = False
        self.commanded_torque_nm = 0.0
        if self.auth.sessions_started == 1:
            self.send_status(StatusEvent.STARTUP)
        self.send_status(StatusEvent.HELLO_ACK)
        if self.reading is not None:
            self.send_sample(resend=True)

    def _reset(self, msg: ResetDatagram, now_ns: int) -> None:
        """Clear latches; forget the last command (no torque until a fresh one) and arm the watchdog."""
        self.c["resets"] += 1
        mask = msg.clear_mask or LATCHED_BITS
        self.latched &= ~mask
        self.enabled = False
        self.commanded_torque_nm = 0.0
        self._amplifier()
        self.watchdog_armed = True
        self.last_command_time_ns = now_ns
        self.send_status(StatusEvent.RESET_DONE)

    def _drain(self) -> None:
        while True:
            try:
                data, source = self.sock.recvfrom(2048)
            except (BlockingIOError, InterruptedError):
                return
            except OSError:
                self.c["send_errors"] += 1
                return
            self.handle_datagram(data, source, time.perf_counter_ns())
            if self.stop_requested:
                return

    def _wait(self, timeout_s: float) -> None:
        """Wait for a datagram or a signal at most ``timeout_s``; handle what arrived."""
        try:
            ready, _, _ = select.select([self.sock, self._wake_r], [], [], max(0.0, timeout_s))
        except InterruptedError:
            ready = []
        if self._wake_r in ready:
            try:
                while self._wake_r.recv(64):
                    pass
            except (BlockingIOError, InterruptedError):
                pass
        if self.sock in ready:
            self._drain()

    # ----------------------------------------------------------------- loops
    def latch_fault(self) -> None:
        """Latch CONTROLLER_FAULT: torque zero until RESET, STATUS(FAULT) sent."""
        self.latched |= StatusBits.CONTROLLER_FAULT
        self.c["faults"] += 1
        self.applied_torque_nm = 0.0
        self.send_status(StatusEvent.FAULT)

    def _check_watchdog(self, now_ns: int) -> None:
        if (
            self.watchdog_armed
            and not self.latched & StatusBits.WATCHDOG_TRIPPED
            and self.last_command_time_ns is not None
            and now_ns - self.last_command_time_ns > self.s.watchdog_timeout_s * 1e9
        ):
            self.latched |= StatusBits.WATCHDOG_TRIPPED
            self.c["watchdog_trips"] += 1
            self.applied_torque_nm = 0.0
            self.send_status(StatusEvent.WATCHDOG)

    def run_lockstep(self) -> None:
        last_send = time.monotonic()
        while not self.stop_requested:
            before = self.c["steps"]
            self._wait(self.s.resend_interval_s)
            now = time.monotonic()
            if self.c["steps"] != before:
                last_send = now
            elif now - last_send >= self.s.resend_interval_s and not self.stop_requested:
                self.send_sample(resend=True)
                last_send = now

    def run_realtime(self) -> None:
        period = self.period_ns
        t0 = time.perf_counter_ns()
        k = 0
        while not self.stop_requested:
            k += 1
            deadline = t0 + k * period
            while not self.stop_requested:
                now = time.perf_counter_ns()
                if now >= deadline:
                    break
                self._wait((deadline - now) * 1e-9)
            if self.stop_requested:
                break
            late = now - deadline
            self.max_lateness_ns = max(self.max_lateness_ns, late)
            self.total_lateness_ns += late
            if late > period:
                self.c["deadline_overruns"] += 1
                if late > 10 * period:  # hopelessly behind (machine stalled): restart the grid
                    self.c["deadline_resets"] += 1
                    t0, k = now, 0
            self._drain()
            self._check_watchdog(now)
            self.step()

    def run(self) -> None:
        """Reset the physics, announce STARTUP and the initial sample, run until stopped."""
        self.physics.step(0.0)  # warm-up: a JIT-compiled physics compiles here, not in the first period
        self.reading = self.physics.reset()
        if self.clock is not None:  # the clock of an instant goes out before its sample
            self.clock.publish(round(float(self.reading.time_s) * 1e9))
        self.send_sample()
        self.next_status_ns = round(self.s.status_period_s * 1e9)
        if self.lockstep:
            self.run_lockstep()
        else:
            self.run_realtime()

    def shutdown(self) -> dict[str, Any]:
        """Zero the torque, send STATUS(SHUTDOWN), close; return the exit summary."""
        self.stop_requested = True
        self.enabled = False
        self.commanded_torque_nm = 0.0
        self._amplifier()
        if self.reading is not None:
            self.send_status(StatusEvent.SHUTDOWN)
        summary: dict[str, Any] = {
            "event": "sim_controller_exit",
            "clock_mode": self.s.clock_mode,
            "stop_reason": self.stop_reason or "stopped",
            "physics": type(self.physics).__name__,
            "last_applied_torque_nm": self.applied_torque_nm,
            "sequence": self.sequence,
            "sim_time_s": float(self.reading.time_s) if self.reading is not None else 0.0,
            **self.c,
        }
        if not self.lockstep:
            n = max(1, self.c["steps"])
            summary["deadline_lateness_mean_us"] = self.total_lateness_ns / n / 1e3
            summary["deadline_lateness_max_us"] = self.max_lateness_ns / 1e3
        if self.clock is not None:
            summary.update(self.clock.stats())
            self.clock.close()
            self.clock = None
        self.close()
        return summary

    def close(self) -> None:
        """Close the sockets (idempotent); :meth:`shutdown` does this after its final STATUS."""
        for sock in (self.sock, self._wake_r, self._wake_w):
            sock.close()


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="python -m gear_rattle_nodes.hardware.sim_controller",
        description="Simulated rig I/O controller speaking the GRIO UDP protocol (docs/protocol.md).",
    )
    p.add_argument("--rig", required=True, help="rig file (YAML or JSON), e.g. rigs/seed_rig.yaml")
    p.add_argument("--listen", required=True, type=parse_endpoint, help="own HOST:PORT (commands in, samples out)")
    p.add_argument("--peer", required=True, type=parse_endpoint, help="HOST:PORT of the rig PC's driver")
    p.add_argument("--key-file", required=True, help="the shared GRIO key file (owner-only, docs/protocol.md)")
    p.add_argument(
        "--allow-any-interface", action="store_true", help="accept --listen 0.0.0.0 (listen on every interface)"
    )
    p.add_argument("--clock-mode", choices=("lockstep", "realtime"), default="lockstep")
    p.add_argument("--publish-clock", action="store_true", help="publish rosgraph_msgs/Clock on /clock via rclpy")
    p.add_argument("--clock-every", type=int, default=1, help="publish /clock every N steps (default 1)")
    p.add_argument("--seed", type=int, default=0, help="seed of the simulated noise")
    p.add_argument("--duration-s", type=float, default=None, help="stop after this much simulated time [s]")
    p.add_argument("--watchdog-ms", type=float, default=20.0, help="realtime: torque command watchdog [ms]")
    p.add_argument("--resend-ms", type=float, default=200.0, help="lockstep: re-send the waiting sample [ms]")
    p.add_argument("--status-period-s", type=float, default=1.0, help="periodic STATUS in sim time [s]; 0 = off")
    p.add_argument("--counts-offset", type=int, default=0, help="power-up value of the hardware counters [counts]")
    p.add_argument("--initial-sequence", type=int, default=0, help="sequence number of the first sample")
    p.add_argument("--drop-probability", type=float, default=0.0, help="fault injection: drop samples [0, 1)")
    p.add_argument("--fault-at-s", type=float, default=None, help="fault injection: latch a controller fault [s]")
    return p


def main(argv: list[str] | None = None) -> int:
    """Command-line entry point; returns the exit code (0 on a clean stop, 2 on bad arguments)."""
    args = build_parser().parse_args(argv)
    from ..diagnostics import enable_stack_dumps

    enable_stack_dumps()  # stacks on SIGUSR1 (the launcher, before a SIGKILL)
    from gear_rattle_analysis.params import RigFileError, load_rig

    try:
        rig = load_rig(args.rig)
    except RigFileError as exc:
        print(f"sim_controller: {exc}", file=sys.stderr)
        return 2
    for name, value in (("--watchdog-ms", args.watchdog_ms), ("--resend-ms", args.resend_ms)):
        if not math.isfinite(value) or value <= 0:
            print(f"sim_controller: {name} must be > 0, got {value}", file=sys.stderr)
            return 2
    if args.listen[0] == "0.0.0.0" and not args.allow_any_interface:
        print(
            "sim_controller: --listen 0.0.0.0 listens on every interface: give the interface's address "
            "(or --allow-any-interface)",
            file=sys.stderr,
        )
        return 2
    try:
        schedule = KeySchedule(load_key_file(args.key_file))
    except KeyFileError as exc:
        print(f"sim_controller: --key-file: {exc}", file=sys.stderr)
        return 2
    settings = SimControllerConfig(
        listen=args.listen,
        peer=args.peer,
        clock_mode=args.clock_mode,
        seed=args.seed,
        duration_s=args.duration_s,
        watchdog_timeout_s=args.watchdog_ms * 1e-3,
        resend_interval_s=args.resend_ms * 1e-3,
        status_period_s=args.status_period_s,
        publish_clock=args.publish_clock,
        clock_every=args.clock_every,
        counts_offset=args.counts_offset,
        initial_sequence=args.initial_sequence,
        drop_probability=args.drop_probability,
        fault_at_s=args.fault_at_s,
    )
    try:
        ctl = SimController(rig, settings, key_schedule=schedule)
    except (OSError, ValueError) as exc:
        print(f"sim_controller: {exc}", file=sys.stderr)
        return 2
    ctl.install_signal_handlers()
    try:
        if settings.publish_clock:
            ctl.clock = _ClockPublisher()
        print(
            f"sim_controller: {settings.clock_mode} on {settings.listen[0]}:{ctl.sock.getsockname()[1]} -> "
            f"{settings.peer[0]}:{settings.peer[1]}, rig {rig.name!r}, physics {type(ctl.physics).__name__}, "
            f"pid {os.getpid()}",
            file=sys.stderr,
            flush=True,
        )
        ctl.run()
    finally:
        summary = ctl.shutdown()
        print(json.dumps(summary, sort_keys=True), flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
