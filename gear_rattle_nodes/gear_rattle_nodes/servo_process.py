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
    cache.prefetch(); publish_status_due()       # next setpoint block; the 1 Hz RigStatus, one node per tick

all on the main thread: no GIL hand-over, no executor wake-up between read and write.  The ROS
executor (plan subscription, reset service, the recorder's status in lockstep) spins in a second
thread that sleeps in ``rcl_wait`` (1 s timeout, woken at teardown by a guard condition); the
nodes' status timers are cancelled so that it wakes as rarely as possible.  ``LoopStats`` measures
the loop (kernel arrival -> pick-up -> command sent, the rest of the tick, garbage collections):
one line in ``/servo/status``, one JSON line (``"event": "servo_loop_exit"``) on stdout at exit.
``pd_servo.realtime_priority`` / ``cpu_affinity``: SCHED_FIFO / CPU pinning of the loop thread.

Batched streams (``batch_size`` > 1 on both nodes, docs/nodes.md): the bridge's samples and the
servo's commands go out together as one EncoderSampleBatch and one ServoCommandBatch per
``batch_size`` ticks, at once on a servo state change, when no sample came for
``batch_idle_flush_s`` (the rig paused or stopped), and at shutdown (after the final zero-torque
command).  The flow gate counts messages, batches or not.

Run: ``python -m gear_rattle_nodes.servo_process --ros-args --params-file FILE`` (the launcher
does this with the ``encoder_bridge`` and ``pd_servo`` sections of the launch config).
SIGINT / SIGTERM / SIGHUP, or EOF on the launcher's liveness pipe (its read end named by
``RATTLE_SUPERVISOR_FD``, ``diagnostics.SUPERVISOR_FD_ENV``: the launcher died): zero torque with
the motor disabled is written first; then the samples the controller still sends are answered with
zero torque until it reports the motor disabled with 0 N m applied (``ServoLoop.confirm_stop``, at
most ``STOP_CONFIRM_TIMEOUT_S``; the log says whether it did), then the nodes close.

Signals are taken by a dedicated thread (``signal.sigwait``; blocked in every other thread, the
DDS threads included, so no system call of theirs is interrupted), not by a Python handler that
would need the loop thread to run bytecode.  Exit deadlines after the first signal (or the EOF):

- the loop must leave within ``LOOP_EXIT_DEADLINE_S``; otherwise the stacks of all threads are
  dumped to stderr, zero torque is written from the signal thread and the process exits 1;
- the rclpy teardown (after zero torque and the last status messages) gets
  ``TEARDOWN_DEADLINE_S``; otherwise the stacks are dumped and the process exits with the
  loop's status, saying so (the motor is already safe);
- a second signal: zero torque, stacks, exit 1 at once (not the SIGTERM the kernel repeats, through
  ``PR_SET_PDEATHSIG``, each time the process is re-parented while its launcher dies: a SIGTERM
  within ``PDEATHSIG_REPEAT_S`` of the first, or after the parent's pid changed);
- a C-level ``faulthandler`` timer ends the process (status 1, stacks) after
  ``HARD_EXIT_DEADLINE_S`` whatever holds the interpreter.

``SIGUSR1`` dumps the stacks of all threads (the launcher sends it before a SIGKILL).
"""

from __future__ import annotations

import faulthandler
import math
import os
import signal
import sys
import threading
import time
from array import array

__all__ = ["LoopStats", "ServoLoop", "main", "LOOP_EXIT_DEADLINE_S", "TEARDOWN_DEADLINE_S", "HARD_EXIT_DEADLINE_S",
           "STOP_CONFIRM_TIMEOUT_S"]

LOOP_EXIT_DEADLINE_S = 1.0  # [s] signal -> the loop has written zero torque and left
TEARDOWN_DEADLINE_S = 2.5  # [s] loop left -> rclpy closed
HARD_EXIT_DEADLINE_S = 4.5  # [s] signal -> process gone, enforced below the interpreter (launcher allows 6 s)
PDEATHSIG_REPEAT_S = 1.0  # [s] a SIGTERM this soon after the first is the parent-death notice repeated
STOP_CONFIRM_TIMEOUT_S = 0.5  # [s] zero torque written -> the controller reports the motor stopped (else: said so)


class LoopStats:
    """Where the loop's time goes, always on (a few clock reads per tick, ~2 us; no allocation).

    Per accepted sample, three histograms of 10 us bins up to 50 ms (the last bin holds the rest):

    * ``socket``: the datagram's kernel arrival -> picked up by ``driver.read`` (scheduling /
      wake-up of the loop thread, the GIL, a tick still busy with the previous sample); only with a
      driver that reports kernel receive stamps (``UdpRigDriver.last_socket_delay_ns``), else 0;
    * ``compute``: picked up -> torque command handed to the kernel (decode, servo update, write);
    * ``total``: kernel arrival -> command sent, the PC's share of the control period.

    A tick is *late* when ``total`` exceeds the control period.  ``after_write``: the rest of the
    tick (observer publishing, batch flushes, prefetch, executor spin), as a maximum and a mean.
    Garbage collections that ran during the loop are counted and timed per generation
    (``gc.callbacks``), since a full collection of an rclpy + numpy interpreter can take
    milliseconds.
    """

    BIN_NS = 10_000
    BINS = 5000

    def __init__(self, period_s: float) -> None:
        import gc

        self.period_ns = int(round(period_s * 1e9))
        self.hist = {name: array("I", bytes(4 * self.BINS)) for name in ("socket", "compute", "total")}
        self.max_ns = {name: 0 for name in ("socket", "compute", "total", "after_write", "publish")}
        self.ticks = 0
        self.late = 0
        self.after_write_total_ns = 0
        self.gc_runs = [0, 0, 0]
        self.gc_max_ns = [0, 0, 0]
        self.gc_total_ns = [0, 0, 0]
        self._gc_t0 = 0
        self._gc = gc

    def start(self) -> None:
        """Count garbage collections from now on (the loop calls this when it starts)."""
        if self._on_gc not in self._gc.callbacks:
            self._gc.callbacks.append(self._on_gc)

    def close(self) -> None:
        try:
            self._gc.callbacks.remove(self._on_gc)
        except ValueError:
            pass

    def _on_gc(self, phase: str, info: dict) -> None:
        if phase == "start":
            self._gc_t0 = time.perf_counter_ns()
            return
        g = int(info.get("generation", 0))
        if 0 <= g <= 2 and self._gc_t0:
            dt = time.perf_counter_ns() - self._gc_t0
            self.gc_runs[g] += 1
            self.gc_total_ns[g] += dt
            if dt > self.gc_max_ns[g]:
                self.gc_max_ns[g] = dt

    def tick(self, socket_ns: int, compute_ns: int) -> None:
        """One sample: kernel arrival -> pick-up ``socket_ns``, pick-up -> command sent ``compute_ns``."""
        socket_ns = max(int(socket_ns), 0)
        total = socket_ns + compute_ns
        last = self.BINS - 1
        h, m = self.hist, self.max_ns
        h["socket"][min(socket_ns // self.BIN_NS, last)] += 1
        h["compute"][min(compute_ns // self.BIN_NS, last)] += 1
        h["total"][min(total // self.BIN_NS, last)] += 1
        if socket_ns > m["socket"]:
            m["socket"] = socket_ns
        if compute_ns > m["compute"]:
            m["compute"] = compute_ns
        if total > m["total"]:
            m["total"] = total
        if total > self.period_ns:
            self.late += 1
        self.ticks += 1

    def after_write(self, ns: int, publish_ns: int = 0) -> None:
        """The rest of a tick after the write: ``ns`` in all, of which ``publish_ns`` observer publishing."""
        if publish_ns > self.max_ns["publish"]:
            self.max_ns["publish"] = publish_ns
        self.after_write_total_ns += ns
        if ns > self.max_ns["after_write"]:
            self.max_ns["after_write"] = ns

    def percentile_ms(self, name: str, q: float) -> float:
        """Upper edge of the bin holding quantile ``q`` (0..1) [ms] (resolution 10 us)."""
        h = self.hist[name]
        n = sum(h)
        if not n:
            return math.nan
        want = q * n
        acc = 0
        for i, c in enumerate(h):
            acc += c
            if acc >= want:
                return (i + 1) * self.BIN_NS / 1e6
        return self.BINS * self.BIN_NS / 1e6

    def brief(self) -> str:
        """One line for ``/servo/status`` (cheap: no percentiles)."""
        return (f"loop: {self.ticks} ticks, {self.late} late (> {self.period_ns / 1e6:g} ms), max socket "
                f"{self.max_ns['socket'] / 1e6:.2f} ms, compute {self.max_ns['compute'] / 1e6:.2f} ms, after write "
                f"{self.max_ns['after_write'] / 1e6:.2f} ms")

    def summary(self) -> dict:
        out: dict = {"ticks": self.ticks, "late": self.late, "period_ms": self.period_ns / 1e6}
        for name in ("socket", "compute", "total"):
            out[name] = {"p50_ms": self.percentile_ms(name, 0.5), "p99_ms": self.percentile_ms(name, 0.99),
                         "p999_ms": self.percentile_ms(name, 0.999), "max_ms": self.max_ns[name] / 1e6}
        out["after_write"] = {"mean_ms": self.after_write_total_ns / max(self.ticks, 1) / 1e6,
                              "max_ms": self.max_ns["after_write"] / 1e6,
                              "publish_max_ms": self.max_ns["publish"] / 1e6}
        out["gc"] = [{"generation": g, "runs": self.gc_runs[g], "max_ms": self.gc_max_ns[g] / 1e6,
                      "total_ms": self.gc_total_ns[g] / 1e6} for g in range(3)]
        return out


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
        self.stats = LoopStats(servo.period_s)
        servo.loop_stats = self.stats  # a one-line summary goes into /servo/status
        # batched streams: held samples go out when no sample came for this long (a read timeout
        # alone is no reason: in lockstep a descheduled rig process often takes > 1 ms per step)
        self.batch_idle_flush_s = 0.02
        bridge.on_controller_shutdown = servo.controller_shutdown
        servo.reset_hook = bridge.driver.reset_faults
        servo.stream_peers = [bridge]  # flow control counts the bridge's stream messages too
        # the 1 Hz RigStatus of both nodes is published from this loop, after a torque write (their
        # executor timers are cancelled): the executor thread then wakes only for the plan, a reset
        # request or the recorder's status, never to run Python next to the loop once a second
        self._status: list[list] = []  # [node, period_s, next_due_monotonic_s]
        now = time.monotonic()
        for i, node in enumerate((bridge, servo)):
            timer = getattr(node, "status_timer", None)
            period = float(getattr(node, "status_period_s", 0.0) or 0.0)
            if timer is not None and period > 0:
                node.destroy_timer(timer)
                node.status_timer = None
                self._status.append([node, period, now + period * (1 + 0.5 * i)])  # staggered: one per tick

    def publish_status_due(self, now: float) -> None:
        """Publish the RigStatus of at most one node whose period has elapsed (called after a write)."""
        for entry in self._status:
            if now >= entry[2]:
                entry[2] = max(entry[2] + entry[1], now + 0.5 * entry[1])
                try:
                    entry[0].publish_status()
                except Exception as exc:  # noqa: BLE001 - an observer problem must never stop the loop
                    self.publish_errors += 1
                    if self.publish_errors in (1, 10, 100) or self.publish_errors % 1000 == 0:
                        self.servo.get_logger().warning(f"status publish failed ({self.publish_errors} so far): {exc}")
                return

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
        bridge, servo, stats = self.bridge, self.servo, self.stats
        stats.start()
        driver = _SocketDelay(bridge.driver)
        # short reads: a fault latched while waiting (controller STATUS SHUTDOWN, seen inside read)
        # is announced within one control period, not after a whole watchdog timeout
        timeout = max(min(servo.watchdog_timeout_s, servo.period_s), 1e-4)
        last_spin = time.monotonic()
        fault_announced = False
        last_stamp = 0
        wd_s = servo.watchdog_timeout_s + 5e-5  # checked just after the deadline (on_timeout: elapsed > W)
        while not self.stop_requested:
            read_timeout = timeout
            rx = servo.last_rx_mono
            if rx is not None and servo.engaged and not servo.servo.faulted:
                # wake at the watchdog deadline itself, not at the first whole read timeout after it
                # (measured with benchmarks/bench_watchdog.py: the fault came ~1 ms after W, the fifth
                # 1 ms timeout plus five timer overshoots)
                left = rx + wd_s - time.monotonic()
                if left < read_timeout:
                    read_timeout = left if left > 1e-4 else 1e-4
            reading = bridge.read(read_timeout)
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
                self.publish_status_due(time.monotonic())
                continue
            stamp = bridge.stamp_ns(reading)
            last_stamp = stamp
            servo.flow_gate(lambda: self.stop_requested)  # lockstep only: the rig waits for the recorder
            tick = servo.update(reading, stamp)
            bridge.write(tick.torque_nm, tick.enable, reading.sequence)
            t_write = time.monotonic_ns()
            stats.tick(driver.last_socket_delay_ns, t_write - reading.receive_time_ns)
            if self.loop_latency_ns is not None:
                self.loop_latency_ns.append(t_write - reading.receive_time_ns)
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
            t_published = time.monotonic_ns()
            if tick.out.state == 2 and not fault_announced:
                servo.get_logger().error(f"FAULT: {tick.out.fault_reason}: zero torque, motor disabled")
                fault_announced = True
            elif tick.out.state != 2:
                fault_announced = False
            if servo.cache is not None:
                servo.cache.prefetch()  # next block of setpoints, off the latency path
            self.ticks += 1
            now = time.monotonic()
            if self._status:
                self.publish_status_due(now)
            if self.spin_every > 0:
                if self.ticks % self.spin_every == 0 or now - last_spin > self.spin_max_interval_s:
                    self._spin()
                    last_spin = now
            stats.after_write(time.monotonic_ns() - t_write, t_published - t_write)

    def safe_stop(self) -> None:
        """Zero torque, motor disabled (called first on shutdown)."""
        try:
            self.bridge.write(0.0, False, self.last_sequence)
        except Exception:  # noqa: BLE001 - the socket may be gone
            pass

    def confirm_stop(self, timeout_s: float = STOP_CONFIRM_TIMEOUT_S):
        """After :meth:`safe_stop`: zero torque until the controller reports the motor stopped.

        In lockstep the command of :meth:`safe_stop` answers a sample the controller has passed
        (the loop answered it already; the controller's stop rule applies it anyway), and the
        sample the controller waits on is answered here too.

        Returns
        -------
        MotorStopCheck
            What the controller reported (``confirmed`` only on its own word).
        """
        from .servo_stop import MotorStopCheck, stop_and_confirm

        try:
            return stop_and_confirm(self.bridge.driver, timeout_s)
        except Exception as exc:  # noqa: BLE001 - the socket may be gone
            return MotorStopCheck(False, f"cannot talk to the controller: {exc}")


class _SocketDelay:
    """``last_socket_delay_ns`` of a driver that reports kernel receive stamps, else 0."""

    def __init__(self, driver) -> None:
        self._driver = driver if hasattr(driver, "last_socket_delay_ns") else None

    @property
    def last_socket_delay_ns(self) -> int:
        return self._driver.last_socket_delay_ns if self._driver is not None else 0


def _set_realtime_priority(servo) -> None:
    """``pd_servo.realtime_priority`` > 0: SCHED_FIFO for the loop thread (needs CAP_SYS_NICE);
    ``pd_servo.cpu_affinity`` (e.g. ``"1"``): the CPUs the loop thread may run on."""
    value = servo.get_parameter("cpu_affinity").value
    if isinstance(value, (list, tuple, array)):
        cpus_text = ",".join(str(v) for v in value)
    else:
        cpus_text = "" if value is None else str(value).strip()  # an integer 0 is CPU 0
    if cpus_text:
        try:
            cpus = {int(c) for c in cpus_text.replace(" ", "").split(",") if c}
            os.sched_setaffinity(0, cpus)
            servo.get_logger().info(f"loop thread: CPU affinity {sorted(cpus)}")
        except (OSError, ValueError, AttributeError) as exc:
            servo.get_logger().warning(f"cannot set CPU affinity {cpus_text!r}: {exc}; running on any CPU")
    prio = int(servo.get_parameter("realtime_priority").value)
    if prio <= 0:
        return
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
        servo.get_logger().info(f"loop thread: SCHED_FIFO priority {prio}")
    except (OSError, AttributeError) as exc:
        servo.get_logger().warning(f"cannot set SCHED_FIFO {prio}: {exc}; running at normal priority")


def _print_loop_summary(loop: ServoLoop) -> None:
    """One JSON line on stdout: the loop's latency figures and counters (benchmarks read it)."""
    import json

    try:
        out = {"event": "servo_loop_exit", **loop.stats.summary(), "publish_errors": loop.publish_errors}
        c = loop.bridge.driver.counters if loop.bridge.driver.is_open else {}
        out["driver"] = {k: v for k, v in c.items() if v}
        sys.stdout.write(json.dumps(out) + "\n")
        sys.stdout.flush()
    except Exception:  # noqa: BLE001 - a report must never stand in the way of the exit
        pass


def _log_confirmed_stop(servo, check) -> None:
    """Say whether the controller confirmed the motor stop (``check``: a MotorStopCheck or None)."""
    if check is not None and check.confirmed:
        servo.get_logger().info(f"stopped: zero torque written, motor disabled; confirmed by the controller "
                                f"({check.detail})")
    else:
        why = check.detail if check is not None else "the driver is not open"
        servo.get_logger().error(f"stopped: zero torque written, motor disabled; NOT confirmed by the controller: {why}")


def _spin_forever(executor, loop, timeout_s: float = 1.0) -> None:
    # long waits: each spin_once builds a timeout timer and a wait set in Python (0.2-0.7 ms of
    # interpreter time next to the loop); the teardown wakes it through a guard condition
    while not loop.stop_requested:
        try:
            executor.spin_once(timeout_sec=timeout_s)
        except Exception:  # noqa: BLE001 - shutdown races end the thread
            if loop.stop_requested:
                return
            raise


class _SignalGuard:
    """SIGINT/SIGTERM/SIGHUP on a dedicated thread, the supervisor link, exit deadlines (module docstring)."""

    SIGNALS = (signal.SIGINT, signal.SIGTERM, signal.SIGHUP)

    def __init__(self, loop: ServoLoop | None = None) -> None:
        self.loop = loop
        self.loop_exited = threading.Event()
        self.teardown_done = threading.Event()
        self.exit_status = 0
        self.first_signal: int | None = None
        self.stop_reason: str | None = None
        self._lock = threading.Lock()
        self._parent_pid = os.getppid()
        self._first_signal_mono = 0.0

    @classmethod
    def block_signals(cls) -> None:
        """Block the stop signals in this thread and in every thread started after (call first)."""
        signal.pthread_sigmask(signal.SIG_BLOCK, set(cls.SIGNALS))

    def start(self) -> None:
        threading.Thread(target=self._wait_signals, name="signals", daemon=True).start()

    def watch_supervisor(self, fd: int) -> None:
        """Stop when the read end ``fd`` of the launcher's liveness pipe sees EOF (the launcher died)."""
        threading.Thread(target=self._wait_supervisor, args=(fd,), name="supervisor-link", daemon=True).start()

    @staticmethod
    def _say(text: str) -> None:
        try:
            sys.stderr.write(f"[servo_process] {text}\n")
            sys.stderr.flush()
        except (OSError, ValueError):  # the launcher (our stderr's reader) may be gone
            pass

    def _safe_stop(self) -> None:
        if self.loop is not None:
            self.loop.safe_stop()

    def request_stop(self, reason: str) -> bool:
        """Stop the loop and start the exit deadlines; False when a stop was already under way."""
        with self._lock:
            if self.stop_reason is not None:
                return False
            self.stop_reason = reason
        faulthandler.dump_traceback_later(HARD_EXIT_DEADLINE_S, exit=True)
        if self.loop is not None:
            self.loop.stop_requested = True
        threading.Thread(target=self._enforce_deadlines, name="exit-deadlines", daemon=True).start()
        return True

    def _wait_signals(self) -> None:
        while True:
            signum = signal.sigwait(set(self.SIGNALS))
            now = time.monotonic()
            if self.first_signal is None:
                # the first signal, also after a stop the supervisor link began (the launcher's death
                # brings both: EOF on the link and its SIGTERM through PR_SET_PDEATHSIG)
                self.first_signal = signum
                self._first_signal_mono = now
                self.request_stop(signal.Signals(signum).name)
                continue
            if signum == signal.SIGTERM and (os.getppid() != self._parent_pid
                                             or now - self._first_signal_mono < PDEATHSIG_REPEAT_S):
                # the launcher is dying: PR_SET_PDEATHSIG repeats its SIGTERM on each re-parenting (from
                # thread to thread of the launcher, then to a subreaper: the parent's pid changes only at
                # the last); that is the stop under way, not an impatient second signal
                continue
            self._say(f"second signal ({signal.Signals(signum).name}): zero torque and exit now; stacks follow")
            self._safe_stop()
            faulthandler.dump_traceback(all_threads=True)
            os._exit(1)

    def _wait_supervisor(self, fd: int) -> None:
        while True:
            try:
                data = os.read(fd, 64)
            except InterruptedError:
                continue
            except OSError:
                data = b""
            if not data:
                break
        if self.request_stop("the launcher (supervisor) is gone"):
            self._say("the launcher is gone (liveness pipe closed): zero torque, motor disabled, exit")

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
    wake = servo.create_guard_condition(lambda: None)  # ends the executor thread's wait at teardown
    guard.loop = loop
    guard.start()
    from .diagnostics import SUPERVISOR_FD_ENV

    supervisor_fd = os.environ.pop(SUPERVISOR_FD_ENV, "")
    if supervisor_fd.isdigit():
        guard.watch_supervisor(int(supervisor_fd))
    spinner = threading.Thread(target=_spin_forever, args=(executor, loop), name="ros-executor", daemon=True)
    rc = 0
    try:
        bridge.open()
        # let the plan subscription and discovery settle before the first sample is answered
        for _ in range(5):
            executor.spin_once(timeout_sec=0.01)
        spinner.start()
        _set_realtime_priority(servo)  # the loop thread only (threads started before keep theirs)
        import gc

        gc.collect()
        gc.freeze()  # what exists now (rclpy, numpy, the nodes) is never traversed again by a collection
        loop.run()
    except Exception as exc:  # noqa: BLE001 - any crash still stops the motor first
        servo.get_logger().fatal(f"servo loop crashed: {exc!r}")
        rc = 1
        guard.exit_status = 1
        raise
    finally:
        loop.safe_stop()
        guard.loop_exited.set()
        _log_confirmed_stop(servo, loop.confirm_stop() if bridge.driver.is_open else None)
        _print_loop_summary(loop)
        loop.stats.close()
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
            try:
                wake.trigger()
            except Exception:  # noqa: BLE001
                pass
            spinner.join(timeout=1.5)  # it leaves spin_once on the guard (else within 1 s); destroying nodes under it races
        executor.shutdown(timeout_sec=0.5)
        servo.destroy_node()
        bridge.destroy_node()
        rclpy.try_shutdown()
        guard.teardown_done.set()
        faulthandler.cancel_dump_traceback_later()
    return rc


if __name__ == "__main__":
    sys.exit(main(sys.argv))
