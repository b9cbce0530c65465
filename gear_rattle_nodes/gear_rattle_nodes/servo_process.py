"""The servo process: ``encoder_bridge`` and ``pd_servo``, two ROS nodes in ONE process and ONE loop.

Why (docs/nodes.md, "servo path"): rclpy over Fast DDS across processes has a round trip of
p50 ~0.5 ms, p99 1.4-2.8 ms, max 6-12 ms on this machine, and its timers skip missed ticks.  A
1 kHz loop with two process hops per cycle would miss deadlines.  So the only hop on the servo
path is the rig's own UDP datagram; inside the process the loop is::

    reading = bridge.read(timeout=watchdog)      # UDP datagram from the controller (driver)
    tick    = servo.update(reading, stamp)       # PD + feedforward from the locally evaluated plan
    bridge.write(tick.torque, ...)               # UDP torque command back: latency path ends here
    bridge.publish(...); servo.publish(...)      # ROS messages for observers, after the write
                                                 # (batch_size > 1: added to a batch, sent when full)
    executor.spin_once(0) every few ticks        # plan subscription, reset service, status timers

all on the main thread: no GIL hand-over, no executor wake-up between read and write.

Batched streams (``batch_size`` > 1 on both nodes, docs/nodes.md): the bridge's samples and the
servo's commands go out together as one EncoderSampleBatch and one ServoCommandBatch per
``batch_size`` ticks, at once on a servo state change, when no sample came for
``batch_idle_flush_s`` (the rig paused or stopped), and at shutdown (after the final zero-torque
command).  The flow gate counts messages, batches or not.

Run: ``python -m gear_rattle_nodes.servo_process --ros-args --params-file FILE`` (the launcher
does this with the ``encoder_bridge`` and ``pd_servo`` sections of the launch config).
SIGINT / SIGTERM: zero torque with the motor disabled is written first, then the nodes close.

Signals are taken by a dedicated thread (``signal.sigwait``; blocked in every other thread, the
DDS threads included, so no system call of theirs is interrupted), not by a Python handler that
would need the loop thread to run bytecode.  Exit deadlines after the first signal:

- the loop must leave within ``LOOP_EXIT_DEADLINE_S``; otherwise the stacks of all threads are
  dumped to stderr, zero torque is written from the signal thread and the process exits 1;
- the rclpy teardown (after zero torque and the last status messages) gets
  ``TEARDOWN_DEADLINE_S``; otherwise the stacks are dumped and the process exits with the
  loop's status, saying so (the motor is already safe);
- a second signal: zero torque, stacks, exit 1 at once;
- a C-level ``faulthandler`` timer ends the process (status 1, stacks) after
  ``HARD_EXIT_DEADLINE_S`` whatever holds the interpreter.

``SIGUSR1`` dumps the stacks of all threads (the launcher sends it before a SIGKILL).
"""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading
import time

__all__ = ["ServoLoop", "main", "LOOP_EXIT_DEADLINE_S", "TEARDOWN_DEADLINE_S", "HARD_EXIT_DEADLINE_S"]

LOOP_EXIT_DEADLINE_S = 1.0  # [s] signal -> the loop has written zero torque and left
TEARDOWN_DEADLINE_S = 2.5  # [s] loop left -> rclpy closed
HARD_EXIT_DEADLINE_S = 4.5  # [s] signal -> process gone, enforced below the interpreter (launcher allows 6 s)


class ServoLoop:
    """The read - update - write loop of one bridge and one servo (no thread of its own)."""

    def __init__(self, bridge, servo, executor=None, spin_every: int = 0, spin_max_interval_s: float = 0.01) -> None:
        self.bridge = bridge
        self.servo = servo
        self.executor = executor  # spun from the loop only when spin_every > 0 (no executor thread)
        self.spin_every = int(spin_every)
        self.spin_max_interval_s = spin_max_interval_s
        self.stop_requested = False
        self.ticks = 0
        self.publish_errors = 0
        self.last_sequence = 0
        self.loop_latency_ns: list[int] | None = None  # set to [] to record receive -> write latencies
        # batched streams: held samples go out when no sample came for this long (a read timeout
        # alone is no reason: in lockstep a descheduled rig process often takes > 1 ms per step)
        self.batch_idle_flush_s = 0.02
        bridge.on_controller_shutdown = servo.controller_shutdown
        servo.reset_hook = bridge.driver.reset_faults
        servo.stream_peers = [bridge]  # flow control counts the bridge's stream messages too

    def flush_batches(self) -> None:
        """Send the samples and commands held for the batched streams now (both, so they stay aligned)."""
        try:
            self.bridge.flush_batch()
            self.servo.flush_batch()
        except Exception as exc:  # noqa: BLE001 - an observer problem must never stop the loop
            self.publish_errors += 1
            if self.publish_errors in (1, 10, 100) or self.publish_errors % 1000 == 0:
                self.servo.get_logger().warning(f"publish failed ({self.publish_errors} so far): {exc}")

    def _spin(self) -> None:
        if self.spin_every > 0 and self.executor is not None:
            self.executor.spin_once(timeout_sec=0.0)

    def run(self) -> None:
        bridge, servo = self.bridge, self.servo
        # short reads: a fault latched while waiting (controller STATUS SHUTDOWN, seen inside read)
        # is announced within one control period, not after a whole watchdog timeout
        timeout = max(min(servo.watchdog_timeout_s, servo.period_s), 1e-4)
        last_spin = time.monotonic()
        fault_announced = False
        last_stamp = 0
        while not self.stop_requested:
            reading = bridge.read(timeout)
            if reading is None:
                if (servo.batch_pending or bridge.batch_pending) and (
                        time.monotonic() - (servo.last_rx_mono or 0.0) > self.batch_idle_flush_s):
                    self.flush_batches()  # the rig paused: observers get what is held, not at the next sample
                tick = servo.on_timeout()
                if tick is None and servo.servo.faulted and not fault_announced:
                    tick = servo.fault_tick()
                if tick is not None and not fault_announced:
                    bridge.write(0.0, False, self.last_sequence)
                    elapsed = time.monotonic() - (servo.last_rx_mono or time.monotonic())
                    stamp = last_stamp + int(elapsed * 1e9) if last_stamp else bridge.get_clock().now().nanoseconds
                    servo.publish(tick, stamp, self.last_sequence)
                    self.flush_batches()
                    servo.get_logger().error(f"FAULT: {tick.out.fault_reason}: zero torque, motor disabled")
                    fault_announced = True
                continue
            stamp = bridge.stamp_ns(reading)
            last_stamp = stamp
            servo.flow_gate(lambda: self.stop_requested)  # lockstep only: the rig waits for the recorder
            tick = servo.update(reading, stamp)
            bridge.write(tick.torque_nm, tick.enable, reading.sequence)
            if self.loop_latency_ns is not None:
                self.loop_latency_ns.append(time.monotonic_ns() - reading.receive_time_ns)
            self.last_sequence = reading.sequence
            try:
                bridge.publish(reading, stamp)
                servo.publish(tick, stamp, reading.sequence)
                if servo.batch_flush_due:  # batch full, or a state change (flushed at once)
                    bridge.flush_batch()
                    servo.flush_batch()
            except Exception as exc:  # noqa: BLE001 - an observer problem must never stop the loop
                self.publish_errors += 1
                if self.publish_errors in (1, 10, 100) or self.publish_errors % 1000 == 0:
                    servo.get_logger().warning(f"publish failed ({self.publish_errors} so far): {exc}")
            if tick.out.state == 2 and not fault_announced:
                servo.get_logger().error(f"FAULT: {tick.out.fault_reason}: zero torque, motor disabled")
                fault_announced = True
            elif tick.out.state != 2:
                fault_announced = False
            if servo.cache is not None:
                servo.cache.prefetch()  # next block of setpoints, off the latency path
            self.ticks += 1
            if self.spin_every > 0:
                now = time.monotonic()
                if self.ticks % self.spin_every == 0 or now - last_spin > self.spin_max_interval_s:
                    self._spin()
                    last_spin = now

    def safe_stop(self) -> None:
        """Zero torque, motor disabled (called first on shutdown)."""
        try:
            self.bridge.write(0.0, False, self.last_sequence)
        except Exception:  # noqa: BLE001 - the socket may be gone
            pass


def _set_realtime_priority(servo) -> None:
    """``pd_servo.realtime_priority`` > 0: SCHED_FIFO for the loop thread (needs CAP_SYS_NICE)."""
    import os

    prio = int(servo.get_parameter("realtime_priority").value)
    if prio <= 0:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        servo.get_logger().info(f"loop thread: SCHED_FIFO priority {prio}")
    except (OSError, AttributeError) as exc:
        servo.get_logger().warning(f"cannot set SCHED_FIFO {prio}: {exc}; running at normal priority")


def _spin_forever(executor, loop) -> None:
    while not loop.stop_requested:
        try:
            executor.spin_once(timeout_sec=0.1)
        except Exception:  # noqa: BLE001 - shutdown races end the thread
            if loop.stop_requested:
                return
            raise


class _SignalGuard:
    """SIGINT/SIGTERM on a dedicated thread, with exit deadlines (see the module docstring)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM)

    def __init__(self, loop: ServoLoop | None = None) -> None:
        self.loop = loop
        self.loop_exited = threading.Event()
        self.teardown_done = threading.Event()
        self.exit_status = 0
        self.first_signal: int | None = None

    @classmethod
    def block_signals(cls) -> None:
        """Block SIGINT/SIGTERM in this thread and in every thread started after (call first)."""
        signal.pthread_sigmask(signal.SIG_BLOCK, set(cls.SIGNALS))

    def start(self) -> None:
        threading.Thread(target=self._wait_signals, name="signals", daemon=True).start()

    @staticmethod
    def _say(text: str) -> None:
        sys.stderr.write(f"[servo_process] {text}\n")
        sys.stderr.flush()

    def _safe_stop(self) -> None:
        if self.loop is not None:
            self.loop.safe_stop()

    def _wait_signals(self) -> None:
        while True:
            signum = signal.sigwait(set(self.SIGNALS))
            if self.first_signal is None:
                self.first_signal = signum
                faulthandler.dump_traceback_later(HARD_EXIT_DEADLINE_S, exit=True)
                if self.loop is not None:
                    self.loop.stop_requested = True
                threading.Thread(target=self._enforce_deadlines, name="exit-deadlines", daemon=True).start()
                continue
            self._say(f"second signal ({signal.Signals(signum).name}): zero torque and exit now; stacks follow")
            self._safe_stop()
            faulthandler.dump_traceback(all_threads=True)
            os._exit(1)

    def _enforce_deadlines(self) -> None:
        if not self.loop_exited.wait(LOOP_EXIT_DEADLINE_S):
            self._say(f"the servo loop did not stop within {LOOP_EXIT_DEADLINE_S} s of the signal: "
                      "zero torque from the signal thread, exit 1; stacks follow")
            self._safe_stop()
            faulthandler.dump_traceback(all_threads=True)
            os._exit(1)
        if not self.teardown_done.wait(TEARDOWN_DEADLINE_S):
            self._say(f"rclpy teardown did not finish within {TEARDOWN_DEADLINE_S} s (zero torque was written "
                      f"before it); exiting without it, status {self.exit_status}; stacks follow")
            faulthandler.dump_traceback(all_threads=True)
            os._exit(self.exit_status)


def main(argv: list[str] | None = None) -> int:
    guard = _SignalGuard()
    guard.block_signals()  # before rclpy starts its DDS threads: they inherit the mask
    from .diagnostics import enable_stack_dumps

    enable_stack_dumps()  # stacks on SIGUSR1 (the launcher, before a SIGKILL)
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from .encoder_bridge import EncoderBridge
    from .pd_servo import PdServoNode

    rclpy.init(args=argv, signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    sys.setswitchinterval(2e-4)
    bridge = EncoderBridge(start_parameter_services=False)
    servo = PdServoNode(start_parameter_services=False)
    executor = SingleThreadedExecutor()
    executor.add_node(bridge)
    executor.add_node(servo)
    loop = ServoLoop(bridge, servo)
    guard.loop = loop
    guard.start()
    spinner = threading.Thread(target=_spin_forever, args=(executor, loop), name="ros-executor", daemon=True)
    rc = 0
    try:
        bridge.open()
        # let the plan subscription and discovery settle before the first sample is answered
        for _ in range(5):
            executor.spin_once(timeout_sec=0.01)
        spinner.start()
        _set_realtime_priority(servo)  # the loop thread only (threads started before keep theirs)
        loop.run()
    except Exception as exc:  # noqa: BLE001 - any crash still stops the motor first
        servo.get_logger().fatal(f"servo loop crashed: {exc!r}")
        rc = 1
        guard.exit_status = 1
        raise
    finally:
        loop.safe_stop()
        guard.loop_exited.set()
        servo.get_logger().info("stopped: zero torque written, motor disabled")
        try:
            from .pd_servo import TickResult

            out = servo.servo.update(servo.last_hw_t or 0.0, 0.0, 0.0, 0.0, 0.0) if servo.servo.faulted else None
            if out is None:
                from gear_rattle_analysis.servo import ServoOutput, ServoState

                out = ServoOutput(0.0, 0.0, 0.0, False, ServoState.READY, "")
            stamp = bridge.get_clock().now().nanoseconds
            servo.publish(TickResult(0.0, False, out, None, -1, 0, 0.0), stamp, loop.last_sequence)
            loop.flush_batches()  # the last samples and commands (and this zero-torque command) go out
            bridge.publish_status()
            servo.publish_status()
            time.sleep(0.05)  # the executor thread is still spinning: let the last messages go out
        except Exception:  # noqa: BLE001
            pass
        loop.stop_requested = True
        bridge.close()
        if spinner.is_alive():
            spinner.join(timeout=1.0)  # it leaves spin_once within 0.1 s; destroying nodes under it races
        executor.shutdown(timeout_sec=0.5)
        servo.destroy_node()
        bridge.destroy_node()
        rclpy.try_shutdown()
        guard.teardown_done.set()
        faulthandler.cancel_dump_traceback_later()
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv))
