"""Benchmark: the servo watchdog's reaction to a dead I/O controller (issue #6).

Issue #6: no fresh encoder sample for ``watchdog_timeout_s`` = W gives zero torque with the motor
disabled within two control periods (2 x 1 ms) after that deadline, and a latched fault.

    ./rattle exec python benchmarks/bench_watchdog.py [--trials 20] [--watchdog-s 0.005]
        [--rt-priority 0] [--batch-size 1] [--json out.json]

As in part 2 of ``bench_servo_loop.py`` (whose functions this script imports), this script plays the
rig's I/O controller over the real GRIO UDP protocol on loopback (a rigid drive model; one
ENCODER_SAMPLE per 1 ms deadline) and starts the production servo process
(``python -m gear_rattle_nodes.servo_process`` with a ROS parameter file: ``pd_servo``
``watchdog_timeout_s`` = W, ``realtime_priority``, ``batch_size``).  Per trial:

1. a forcing plan is published on ``/forcing/plan`` (a new plan id per trial); samples flow until
   the servo answers with the motor enabled (RUNNING, driving torque);
2. samples flow for a random time (``--drive-s``, uniform); a servo that faults meanwhile (e.g. a
   stall of this script longer than W) makes the trial invalid, it is repeated;
3. the controller dies: no more samples, this script only listens on its socket for
   W + ``--listen-s``;
4. latch check: samples flow again for ``--latch-s``; every TORQUE_COMMAND must be zero torque with
   the motor disabled although the plan is still running;
5. ``/pd_servo/reset_fault`` is called (rclpy service client; samples keep flowing meanwhile); the
   servo stays idle for the rest of the faulted plan, the next trial publishes a new one.

Measured per trial, from the moment the last sample was handed to ``sendto`` (CLOCK_REALTIME) to the
kernel arrival (``SO_TIMESTAMPNS``) of commands at this script's socket:

* ``fault_ms`` (a): the first TORQUE_COMMAND with ``enable`` false and ``torque_nm`` 0;
* ``after_deadline_ms`` (b): ``fault_ms`` - W, the reaction after the deadline (target <= 2 ms);
* ``torque_after_deadline`` (c): commands with enable true or a non-zero torque that arrived more
  than W after the last sample (the answer to the last sample normally arrives ~0.2 ms after it);
* ``latch_commands`` / ``latch_violations``: commands answered in step 4 / those not zero + disabled;
* ``last_answer_ms``: the (enabled) answer to the last sample; ``servo_elapsed_ms``: the servo's own
  "no encoder sample for ..." figure at the fault (from the reset reply; counted from its pick-up of
  the last sample);
* the controller's (this script's) worst send lateness and skipped slots while driving (its garbage
  collections over the run: ``controller_gc_collections``).

From the last ``sendto`` to the end of the dead window this script does nothing but wait in
``select``: with a few ms of list building at that point the servo's answer to the last sample came
0.4-2.1 ms after it instead of 0.15-0.3 ms, and (a) grew by as much (on loopback the ``sendto`` wakes
the servo's loop thread; presumably the wake-up lands on this script's busy CPU, not verified).

Summary: p50 / p95 / max of (a) and (b), trials over 2 ms (or with no fault command), trials with
torque after the deadline, latch violations, load average, per-CPU shares from /proc/stat (steal!)
over the run, and the servo process's own loop figures (its ``servo_loop_exit`` line).
``ROS_DOMAIN_ID`` = ``--domain-id`` (57), localhost-only discovery.  The servo process is stopped
(SIGINT, by PID) on every exit of this script.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import random
import re
import select
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from array import array
from pathlib import Path

import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import bench_servo_loop as bsl  # noqa: E402 - the sibling benchmark: controller socket, /proc/stat, SCHED_FIFO

REPO = bsl.REPO
PERIOD_NS = bsl.PERIOD_NS
TARGET_MS = 2.0  # issue #6: two control periods after the deadline


class CommandLog:
    """Every TORQUE_COMMAND received: kernel arrival [ns, CLOCK_REALTIME], enable, torque_nm,
    answers_sequence, in flat arrays (no tracked objects: this script's own garbage collections
    stay short however many commands a run collects)."""

    def __init__(self) -> None:
        self.t, self.enable, self.torque, self.seq = array("q"), array("b"), array("d"), array("q")

    def __len__(self) -> int:
        return len(self.t)

    def append(self, t: int, enable: bool, torque: float, seq: int) -> None:
        self.t.append(t)
        self.enable.append(enable)
        self.torque.append(torque)
        self.seq.append(seq)

    def since(self, i0: int, i1: int | None = None) -> list[tuple[int, int, float, int]]:
        """The commands ``i0:i1`` as tuples (arrival, enable 0/1, torque, answers) for the analysis of a phase."""
        return list(zip(self.t[i0:i1], self.enable[i0:i1], self.torque[i0:i1], self.seq[i0:i1]))


class Controller:
    """The rig's I/O controller: one ENCODER_SAMPLE per slot of a 1 ms grid, a rigid drive.

    Every TORQUE_COMMAND received goes into ``log`` (:class:`CommandLog`).  Sequence and hardware
    stamp follow the slot: while the controller is "dead" its clock runs on, so hardware time stays
    consistent with the wall clock.
    """

    def __init__(self, sock: socket.socket, addr, cpr: int, inertia: float, protocol, endpoint) -> None:
        self.sock, self.addr, self.cpr, self.inertia, self.P = sock, addr, cpr, inertia, protocol
        self.endpoint = endpoint  # the controller's end of the GRIO session (bench_servo_loop.bench_key)
        self.log = CommandLog()
        self.torque = 0.0
        self.enabled = False
        self.th = self.w = 0.0
        self.t0 = time.perf_counter_ns() + 50 * PERIOD_NS
        self.slot = -1
        self.skipped = 0  # slots skipped because this script itself fell > 1 period behind
        self.last_send_late_ns = 0
        self.last_sent_rt = 0  # CLOCK_REALTIME just before the last sendto
        self.last_sent_perf = 0
        self._bufs = [bytearray(2048)]
        self._cms = socket.CMSG_SPACE(16)

    def drain(self) -> None:
        P = self.P
        while True:
            try:
                nbytes, anc, _f, _src = self.sock.recvmsg_into(self._bufs, self._cms)
            except BlockingIOError:
                return
            stamp = bsl._kernel_stamp(anc) or time.time_ns()
            msg = bsl.open_pc_datagram(self.endpoint, bytes(self._bufs[0][:nbytes]), self.sock, self.addr)
            if isinstance(msg, P.TorqueCommandDatagram):
                self.log.append(stamp, bool(msg.enable), float(msg.torque_nm), int(msg.answers_sequence))
                self.enabled = bool(msg.enable)
                self.torque = msg.torque_nm if msg.enable else 0.0

    def listen_until(self, deadline_perf_ns: int) -> None:
        """Only listen (no samples) until ``deadline_perf_ns`` (perf_counter)."""
        while True:
            now = time.perf_counter_ns()
            if now >= deadline_perf_ns:
                break
            r, _, _ = select.select([self.sock], [], [], (deadline_perf_ns - now) / 1e9)
            if r:
                self.drain()
        self.drain()

    def resync(self) -> None:
        """Continue on the current slot of the grid after a dead period (not counted as skipped)."""
        self.slot = max(self.slot, (time.perf_counter_ns() - self.t0) // PERIOD_NS)

    def step(self) -> None:
        """Wait for the next deadline (taking commands meanwhile), then send one sample."""
        P = self.P
        self.slot += 1
        deadline = self.t0 + self.slot * PERIOD_NS
        behind = (time.perf_counter_ns() - deadline) // PERIOD_NS
        if behind >= 1:  # this script stalled: sample on the current slot, not a burst of old ones
            self.slot += int(behind)
            self.skipped += int(behind)
            deadline = self.t0 + self.slot * PERIOD_NS
        self.listen_until(deadline)
        self.last_send_late_ns = time.perf_counter_ns() - deadline
        dt = PERIOD_NS * 1e-9
        if self.enabled:
            self.w += dt * max(-5.5, min(5.5, self.torque)) / self.inertia
        else:
            self.w = 0.0  # motor disabled: the drive is taken to be at rest (the next plan spins up from rest)
        self.th += dt * self.w
        counts = P.wrap_int32(int(math.floor(self.th * self.cpr / (2 * math.pi))))
        d = P.EncoderSampleDatagram(sequence=P.wrap_uint32(self.slot), hardware_stamp_ns=self.slot * PERIOD_NS,
                                    counts_drive=counts, counts_driven=counts, status=P.StatusBits.MOTOR_ENABLED)
        payload = self.endpoint.seal(d)
        self.last_sent_perf = time.perf_counter_ns()
        self.last_sent_rt = time.time_ns()
        self.sock.sendto(payload, self.addr)


def _pct(values: list[float], q: float) -> float:
    return float(np.percentile(values, q)) if values else math.nan


def _servo_elapsed_ms(text: str) -> float | None:
    m = re.search(r"no encoder sample for ([0-9.eE+-]+) s", text or "")
    return float(m.group(1)) * 1e3 if m else None


def run(args) -> dict:

    from gear_rattle_analysis.params import load_rig
    from gear_rattle_nodes import protocol as P

    W = float(args.watchdog_s)
    rig = load_rig(args.rig)
    ctrl, pc_port = bsl.controller_socket()
    tmp = Path(tempfile.mkdtemp(prefix="bench_watchdog_"))
    params = bsl.servo_params_file(tmp, ctrl.getsockname()[1], pc_port, args.rig, W, args.rt_priority, args.batch_size)
    key_file, endpoint = bsl.bench_key(tmp)
    servo_out, servo_err = tmp / "servo.stdout", tmp / "servo.stderr"
    # stdout / stderr to files: a pipe nobody reads during the run could fill and block the servo
    with open(servo_out, "w") as fo, open(servo_err, "w") as fe:
        servo = subprocess.Popen([sys.executable, "-m", "gear_rattle_nodes.servo_process", "--ros-args",
                                  "--params-file", str(params)], start_new_session=True, stdout=fo, stderr=fe,
                                 env=bsl.servo_env(key_file))
    rclpy = node = executor = spinner = None
    stop_spin = threading.Event()
    out: dict = {"watchdog_timeout_s": W, "rt_priority": args.rt_priority, "batch_size": args.batch_size,
                 "target_after_deadline_ms": TARGET_MS, "servo_pid": servo.pid, "servo_logs": str(tmp)}
    try:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String

        from gear_rattle_analysis.motion import RunSchedule
        from gear_rattle_analysis.plan import ForcingPlan
        from gear_rattle_msgs.srv import ResetFault

        rclpy.init()
        node = rclpy.create_node("bench_watchdog")
        pub = node.create_publisher(String, "/forcing/plan", QoSProfile(
            depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
        reset_client = node.create_client(ResetFault, "/pd_servo/reset_fault")
        executor = SingleThreadedExecutor()
        executor.add_node(node)
        # the executor (service replies) spins in its own thread, mostly asleep in rcl_wait: the
        # controller loop below never spins (a spin_once costs 0.2-0.7 ms of interpreter time)
        end = time.monotonic() + 30.0
        while time.monotonic() < end:  # the servo's HELLO: its driver is open
            r, _, _ = select.select([ctrl], [], [], 0.1)
            if r:
                bsl.open_pc_datagram(endpoint, ctrl.recv(2048), ctrl, ("127.0.0.1", pc_port))  # SESSION answers
                if endpoint.has_session:
                    break
            if servo.poll() is not None:
                raise RuntimeError(f"servo process exited ({servo.returncode}); see {servo_err}")
        else:
            raise RuntimeError(f"no HELLO from the servo process within 30 s; see {servo_err}")
        while (pub.get_subscription_count() < 1 or not reset_client.service_is_ready()) and time.monotonic() < end + 30:
            executor.spin_once(timeout_sec=0.05)
        if pub.get_subscription_count() < 1 or not reset_client.service_is_ready():
            raise RuntimeError("servo's plan subscription / reset service not discovered within 60 s")

        def spin():
            while not stop_spin.is_set():
                executor.spin_once(timeout_sec=0.2)

        spinner = threading.Thread(target=spin, name="bench-executor", daemon=True)
        spinner.start()
        cpr = rig.rig.encoder_counts_per_rev
        inertia = rig.drive.drive_inertia_kgm2 + rig.rig.driven_inertia_kgm2
        c = Controller(ctrl, ("127.0.0.1", pc_port), cpr, inertia, P, endpoint)
        bsl._rt(args.rt_priority)  # this (main) thread only, as in bench_servo_loop
        import gc

        gc.collect()
        gc.freeze()  # as the servo process does: the set-up (rclpy, numpy) is never traversed again
        gc0 = [g["collections"] for g in gc.get_stats()]
        rng = random.Random(args.seed)
        trials: list[dict] = []
        invalid: list[dict] = []
        load0, cpu0, t_start = os.getloadavg(), bsl.cpu_times(), time.monotonic()
        attempt = 0
        max_attempts = args.trials + max(5, args.trials // 2)
        lead_s = 1.5  # first plan: discovery of the transient-local plan; later ones 0.3 s
        while len(trials) < args.trials and attempt < max_attempts:
            attempt += 1
            tr: dict = {"attempt": attempt}
            # ---- 1. plan, wait for RUNNING (an enabled command)
            plan_start = node.get_clock().now().nanoseconds + int(lead_s * 1e9)
            lead_s = 0.3
            run_s = RunSchedule(0.43, 0.0, 1.0, 2.0, 2.0, 600.0, f"wd{attempt}")
            pub.publish(String(data=ForcingPlan(f"bench_watchdog_{attempt}", plan_start, (run_s,), 1.0, 1.0).to_json()))
            t_wait = time.monotonic()
            while not c.enabled and time.monotonic() - t_wait < 5.0:  # c.enabled: the last command's enable
                c.step()
            if not c.enabled:
                tr["error"] = "the servo never enabled the motor for the plan (refused? see its log)"
            else:
                tr["wait_running_s"] = round(time.monotonic() - t_wait, 3)
                # ---- 2. drive for a random time
                drive_s = rng.uniform(args.drive_s[0], args.drive_s[1])
                tr["drive_s"] = round(drive_s, 3)
                i_run = len(c.log) - 1
                skipped0, worst_late = c.skipped, 0
                t_drive = time.monotonic()
                while time.monotonic() - t_drive < drive_s:
                    c.step()
                    worst_late = max(worst_late, c.last_send_late_ns)
                # ---- 3. the controller dies: listen only.  Nothing else runs in this script from the last
                # sendto to the end of the window: work done here delayed the servo's answer to the last
                # sample by 1-2 ms (see the module docstring)
                t_last_rt, t_last_perf, last_seq = c.last_sent_rt, c.last_sent_perf, c.slot
                i_dead = len(c.log)
                c.listen_until(t_last_perf + int((W + args.listen_s) * 1e9))
                tr["controller_send_late_max_ms"] = round(worst_late / 1e6, 3)
                tr["controller_slots_skipped"] = c.skipped - skipped0
                if any(not e for _t, e, _q, _s in c.log.since(i_run, i_dead)):
                    tr["error"] = "the servo faulted while samples flowed (a stall > W of this script or the servo)"
                else:
                    dead = c.log.since(i_dead)
                    deadline_rt = t_last_rt + int(W * 1e9)
                    fault = next(((t, s) for t, e, q, s in dead if not e and q == 0.0 and t >= t_last_rt), None)
                    answer = next((t for t, e, _q, s in dead if e and s == last_seq), None)
                    late_torque = [(t, e, q) for t, e, q, _s in dead if t > deadline_rt and (e or q != 0.0)]
                    tr["commands_while_dead"] = len(dead)
                    tr["last_answer_ms"] = round((answer - t_last_rt) / 1e6, 3) if answer else None
                    tr["fault_ms"] = round((fault[0] - t_last_rt) / 1e6, 3) if fault else None
                    tr["after_deadline_ms"] = round(tr["fault_ms"] - W * 1e3, 3) if fault else None
                    tr["torque_after_deadline"] = len(late_torque)
                    if late_torque:
                        tr["torque_after_deadline_first"] = {"at_ms": round((late_torque[0][0] - t_last_rt) / 1e6, 3),
                                                             "enable": bool(late_torque[0][1]), "torque_nm": late_torque[0][2]}
                    # ---- 4. latch: samples again, the plan still running; every command zero + disabled
                    c.resync()
                    i_latch = len(c.log)
                    t_latch = time.monotonic()
                    while time.monotonic() - t_latch < args.latch_s:
                        c.step()
                    latch = c.log.since(i_latch)
                    tr["latch_commands"] = len(latch)
                    tr["latch_violations"] = sum(1 for _t, e, q, _s in latch if e or q != 0.0)
            # ---- 5. reset (samples keep flowing; the servo stays idle for the rest of this plan)
            fut = reset_client.call_async(ResetFault.Request())
            t_reset = time.monotonic()
            while not fut.done() and time.monotonic() - t_reset < 5.0:
                c.step()
            if fut.done() and fut.result() is not None:
                msg = fut.result().message
                tr["reset_reply"] = msg
                el_ms = _servo_elapsed_ms(msg)
                tr["servo_elapsed_ms"] = round(el_ms, 3) if el_ms is not None else None
            else:
                tr["reset_reply"] = None
                tr.setdefault("error", "no reply from /pd_servo/reset_fault within 5 s")
            if servo.poll() is not None:
                raise RuntimeError(f"servo process exited ({servo.returncode}) during trial {attempt}; see {servo_err}")
            if "error" in tr:
                invalid.append(tr)
                print(f"attempt {attempt:3d}: INVALID: {tr['error']}; reset: {tr.get('reset_reply')}", flush=True)
                continue
            tr["trial"] = len(trials) + 1
            trials.append(tr)
            b = tr["after_deadline_ms"]
            print(f"trial {tr['trial']:3d}: drive {tr['drive_s']:.2f} s; fault command "
                  f"{tr['fault_ms'] if tr['fault_ms'] is not None else 'NONE'} ms after the last sample, "
                  f"{b if b is not None else 'NONE'} ms after the deadline"
                  f"{' (OVER 2 ms)' if b is None or b > TARGET_MS else ''}; answer to the last sample "
                  f"{tr['last_answer_ms']} ms"
                  f"; servo saw "
                  f"{tr['servo_elapsed_ms']} ms; torque after deadline {tr['torque_after_deadline']}; latch "
                  f"{tr['latch_violations']}/{tr['latch_commands']} enabled; controller worst late "
                  f"{tr['controller_send_late_max_ms']} ms", flush=True)
        cpu1, load1, t_end = bsl.cpu_times(), os.getloadavg(), time.monotonic()
        out["controller_gc_collections"] = [g["collections"] - n for g, n in zip(gc.get_stats(), gc0)]
        a = [t["fault_ms"] for t in trials if t["fault_ms"] is not None]
        b = [t["after_deadline_ms"] for t in trials if t["after_deadline_ms"] is not None]
        el = [t["servo_elapsed_ms"] for t in trials if t.get("servo_elapsed_ms") is not None]
        ans = [t["last_answer_ms"] for t in trials if t.get("last_answer_ms") is not None]
        share = bsl.cpu_share(cpu0, cpu1)
        out.update({
            "trials": trials, "invalid_attempts": invalid,
            "summary": {
                "trials": len(trials), "invalid_attempts": len(invalid),
                "no_fault_command": sum(1 for t in trials if t["fault_ms"] is None),
                "fault_ms": {"p50": _pct(a, 50), "p95": _pct(a, 95), "max": max(a) if a else math.nan},
                "after_deadline_ms": {"p50": _pct(b, 50), "p95": _pct(b, 95), "max": max(b) if b else math.nan},
                "trials_over_2ms": sum(1 for t in trials if t["after_deadline_ms"] is None
                                       or t["after_deadline_ms"] > TARGET_MS),
                "trials_with_torque_after_deadline": sum(1 for t in trials if t["torque_after_deadline"]),
                "latch_violations": sum(t["latch_violations"] for t in trials),
                "latch_commands": sum(t["latch_commands"] for t in trials),
                "servo_elapsed_ms": {"p50": _pct(el, 50), "max": max(el) if el else math.nan},
                "last_answer_ms": {"p50": _pct(ans, 50), "max": max(ans) if ans else math.nan},
            },
            "duration_s": round(t_end - t_start, 1), "load_average_start": load0, "load_average_end": load1,
            "cpu_share_percent": share,
            "steal_percent_max": max((v["steal"] for v in share.values()), default=math.nan),
        })
    finally:
        stop_spin.set()
        if servo.poll() is None:
            servo.send_signal(signal.SIGINT)  # by PID: zero torque first, then its exit line
            try:
                servo.wait(timeout=15)
            except subprocess.TimeoutExpired:
                servo.kill()
                servo.wait(timeout=5)
        if spinner is not None:
            spinner.join(timeout=2)
        if executor is not None:
            executor.shutdown(timeout_sec=1.0)
        if node is not None:
            node.destroy_node()
        if rclpy is not None:
            rclpy.try_shutdown()
        ctrl.close()
    out["servo_returncode"] = servo.returncode
    loop = None
    for line in servo_out.read_text(errors="replace").splitlines():
        if '"servo_loop_exit"' in line:
            try:
                loop = json.loads(line[line.index("{"):])
            except ValueError:
                pass
    out["servo_process_loop"] = loop
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--trials", type=int, default=20, help="valid trials to measure (default 20); an invalid "
                   "attempt (e.g. a servo fault before the stop) is repeated, at most max(5, trials / 2) times")
    p.add_argument("--watchdog-s", type=float, default=0.005,
                   help="pd_servo watchdog_timeout_s W [s] (default 0.005, the real rig's value)")
    p.add_argument("--rt-priority", type=int, default=0,
                   help="SCHED_FIFO priority of the servo's loop thread (pd_servo realtime_priority) and of this "
                        "script's controller loop (0: normal scheduling, the default)")
    p.add_argument("--batch-size", type=int, default=1,
                   help="batch_size of the servo process's observer streams (1: per-sample messages, the default)")
    p.add_argument("--drive-s", type=float, nargs=2, default=(1.0, 3.0), metavar=("MIN", "MAX"),
                   help="the servo drives for a uniformly random time in [MIN, MAX] s before the controller dies "
                        "(default 1 3)")
    p.add_argument("--listen-s", type=float, default=0.2,
                   help="after the last sample, listen (no samples) for W + this [s] (default 0.2)")
    p.add_argument("--latch-s", type=float, default=0.5,
                   help="samples flow again for this long [s] before the reset; every command must stay zero "
                        "torque, motor disabled (default 0.5)")
    p.add_argument("--seed", type=int, default=None, help="random seed of the drive times (default: random)")
    p.add_argument("--rig", type=Path, default=REPO / "rigs" / "seed_rig.yaml", help="rig file (default seed_rig)")
    p.add_argument("--domain-id", type=int, default=57, help="ROS_DOMAIN_ID (default 57)")
    p.add_argument("--json", type=Path, default=None, help="write all figures here")
    args = p.parse_args(argv)
    if args.trials < 1 or args.watchdog_s <= 0 or args.drive_s[0] < 0 or args.drive_s[1] < args.drive_s[0]:
        p.error("need --trials >= 1, --watchdog-s > 0 and 0 <= MIN <= MAX for --drive-s")
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["ROS_DOMAIN_ID"] = str(args.domain_id)

    def on_term(signum, _frame):
        raise SystemExit(128 + signum)  # the finally of run() stops the servo process

    signal.signal(signal.SIGTERM, on_term)
    out = run(args)
    s = out["summary"]
    print(f"watchdog W = {args.watchdog_s * 1e3:g} ms, rt priority {args.rt_priority}, batch size {args.batch_size}: "
          f"{s['trials']} trials ({s['invalid_attempts']} invalid attempts repeated) in {out['duration_s']} s")
    print(f"  fault command after the last sample  p50 / p95 / max: {s['fault_ms']['p50']:.3f} / "
          f"{s['fault_ms']['p95']:.3f} / {s['fault_ms']['max']:.3f} ms")
    print(f"  reaction after the deadline (- W)     p50 / p95 / max: {s['after_deadline_ms']['p50']:.3f} / "
          f"{s['after_deadline_ms']['p95']:.3f} / {s['after_deadline_ms']['max']:.3f} ms (target <= {TARGET_MS:g} ms)")
    print(f"  trials over {TARGET_MS:g} ms (or no fault command): {s['trials_over_2ms']}; trials with torque after "
          f"the deadline: {s['trials_with_torque_after_deadline']}; latch: {s['latch_violations']} enabled/non-zero of "
          f"{s['latch_commands']} commands")
    print(f"  servo's own 'no sample for' at the fault p50 / max: {s['servo_elapsed_ms']['p50']:.3f} / "
          f"{s['servo_elapsed_ms']['max']:.3f} ms; answer to the last sample p50 / max: "
          f"{s['last_answer_ms']['p50']:.3f} / {s['last_answer_ms']['max']:.3f} ms")
    print(f"  load average start {out['load_average_start']}, end {out['load_average_end']}; per-CPU shares % "
          f"(/proc/stat over the run): {json.dumps(out['cpu_share_percent'])}")
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
        print(f"  figures: {args.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
