"""Benchmark (a): the real-time 1 kHz servo loop, beside a bare rclpy round trip, in one run.

Part 1, bare rclpy: two processes over Fast DDS on loopback; the ping side publishes an
EncoderSample on 1 kHz deadlines (perf_counter, not a ROS timer), the pong side echoes it back on
another topic; round trip = ping publish -> echo received.

Part 2, the servo path: this script plays the rig's I/O controller (GRIO datagrams over UDP, the
real protocol) with a rigid drive model, sending one ENCODER_SAMPLE per 1 ms deadline; the
production servo process (``gear_rattle_nodes.servo_process``: encoder_bridge + pd_servo, one
loop, observer streams best effort with ``--batch-size``) answers each with a TORQUE_COMMAND while
following a forcing plan published to it (the script waits for the servo's plan subscription, so
the servo is RUNNING throughout: ``servo_running_fraction``).

* latency = kernel arrival of the command (``SO_TIMESTAMPNS`` on this script's socket) minus the
  time sample k was handed to ``sendto``: both UDP hops and the servo process, not this script's
  own wake-up;
* a cycle is *missed* when the command answering sample k had not arrived one period after the
  sample was sent (or never);
* when this script itself falls more than a period behind (a stall of the machine), it samples on
  the current slot of the 1 ms grid instead of sending a burst of stale samples (a real controller
  never stalls; ``controller_slots_skipped`` counts them);
* ``servo_process_loop``: the servo process's own figures (its exit line): kernel arrival -> picked
  up (``socket``), picked up -> command sent (``compute``), the rest of the tick (``after_write``),
  garbage collections;
* ``stall_probes``: one sleeper per CPU (pinned, SCHED_FIFO 90 when allowed) waking every 0.5 ms
  during the servo part: how often the machine held even a top-priority thread off its CPU > 1 ms;
* ``cpu_share_percent``: per CPU, user / nice (other users' ``nice`` jobs) / system / idle / steal
  during the servo part, from /proc/stat.

    ./rattle exec python benchmarks/bench_servo_loop.py [--duration 60] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import math
import os
import select
import signal
import socket
import struct
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
PERIOD_NS = 1_000_000


def stats(lat_ns: np.ndarray, missed: int, n: int) -> dict:
    lat_ms = lat_ns / 1e6
    return {
        "samples": int(n),
        "answered": int(lat_ns.size),
        "p50_ms": float(np.percentile(lat_ms, 50)) if lat_ms.size else math.nan,
        "p99_ms": float(np.percentile(lat_ms, 99)) if lat_ms.size else math.nan,
        "max_ms": float(lat_ms.max()) if lat_ms.size else math.nan,
        "missed_cycles": int(missed),
        "missed_fraction": float(missed / max(n, 1)),
    }


# ------------------------------------------------------------------ part 1: bare rclpy round trip
PONG = r"""
import os, rclpy, sys
from gear_rattle_msgs.msg import EncoderSample
from rclpy.qos import QoSProfile, ReliabilityPolicy
prio = int(sys.argv[1])
if prio > 0:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))
rclpy.init()
n = rclpy.create_node('bench_pong')
q = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
pub = n.create_publisher(EncoderSample, '/bench/pong', q)
n.create_subscription(EncoderSample, '/bench/ping', pub.publish, q)
try:
    rclpy.spin(n)
except BaseException:
    pass
"""


def _rt(prio: int) -> None:
    if prio > 0:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(prio))


def _wait_until(deadline_ns: int) -> None:
    while True:
        left = deadline_ns - time.perf_counter_ns()
        if left <= 0:
            return
        if left > 300_000:
            time.sleep((left - 200_000) / 1e9)


def bench_rclpy(duration_s: float, prio: int) -> dict:
    """Ping on 1 kHz deadlines from the main thread; echoes taken by an executor thread."""
    import threading

    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from gear_rattle_msgs.msg import EncoderSample

    pong = subprocess.Popen([sys.executable, "-c", PONG, str(prio)], start_new_session=True)
    rclpy.init()
    node = rclpy.create_node("bench_ping")
    q = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT)
    pub = node.create_publisher(EncoderSample, "/bench/ping", q)
    n = int(duration_s * 1000)
    sent = np.zeros(n, dtype=np.int64)
    back = np.zeros(n, dtype=np.int64)

    def on_pong(msg):
        if msg.sequence < n:
            back[msg.sequence] = time.perf_counter_ns()

    node.create_subscription(EncoderSample, "/bench/pong", on_pong, q)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    stop = threading.Event()

    def spin():
        while not stop.is_set():
            ex.spin_once(timeout_sec=0.05)

    end = time.monotonic() + 20.0
    while pub.get_subscription_count() < 1 or node.count_publishers("/bench/pong") < 1:
        ex.spin_once(timeout_sec=0.05)
        if time.monotonic() > end:
            raise RuntimeError("pong process not discovered")
    th = threading.Thread(target=spin, daemon=True)
    th.start()
    _rt(prio)
    msg = EncoderSample()
    t0 = time.perf_counter_ns() + 200 * PERIOD_NS
    for k in range(n):
        _wait_until(t0 + k * PERIOD_NS)
        msg.sequence = k
        sent[k] = time.perf_counter_ns()
        pub.publish(msg)
    time.sleep(0.5)
    stop.set()
    th.join(timeout=2)
    ex.shutdown()
    node.destroy_node()
    rclpy.try_shutdown()
    os.killpg(pong.pid, signal.SIGINT)
    pong.wait(timeout=10)
    ok = back > 0
    lat = back[ok] - sent[ok]
    # missed: the echo of ping k was not back when ping k+1 was due
    missed = int(np.count_nonzero(~ok) + np.count_nonzero(lat > PERIOD_NS))
    return stats(lat, missed, n)


# ------------------------------------------------------------------ part 2: the servo loop
_SO_TIMESTAMPNS = 35  # Linux; not exported by Python's socket module


def cpu_times() -> dict[str, list[int]]:
    """Per-CPU jiffies from /proc/stat (user nice system idle iowait irq softirq steal)."""
    out = {}
    try:
        for line in Path("/proc/stat").read_text().splitlines():
            if line.startswith("cpu") and line[3:4].isdigit():
                f = line.split()
                out[f[0]] = [int(x) for x in f[1:9]]
    except OSError:
        pass
    return out


def cpu_share(before: dict, after: dict) -> dict:
    """Share of each CPU's time [%] spent in user (nice 0), nice, system, idle and steal between two readings."""
    res = {}
    for cpu, a in after.items():
        b = before.get(cpu)
        if b is None:
            continue
        d = [x - y for x, y in zip(a, b, strict=True)]
        tot = sum(d) or 1
        res[cpu] = {"user": round(100 * d[0] / tot, 1), "nice": round(100 * d[1] / tot, 1),
                    "system": round(100 * (d[2] + d[5] + d[6]) / tot, 1), "idle": round(100 * (d[3] + d[4]) / tot, 1),
                    "steal": round(100 * d[7] / tot, 1)}
    return res


STALL_PROBE = r"""
import json, os, sys, time
cpu, dur = int(sys.argv[1]), float(sys.argv[2])
os.sched_setaffinity(0, {cpu})
try:
    os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(90))
    policy = "SCHED_FIFO 90"
except OSError:
    policy = "normal"
end = time.monotonic() + dur
late, n, worst = 0, 0, 0
prev = time.perf_counter_ns()
while time.monotonic() < end:
    time.sleep(0.0005)
    t = time.perf_counter_ns()
    d = t - prev - 500_000
    if d > 1_000_000:
        late += 1
    worst = max(worst, d)
    n += 1
    prev = t
print(json.dumps({"cpu": cpu, "policy": policy, "wakeups": n, "late_over_1ms": late, "max_late_ms": worst / 1e6}))
"""


def start_stall_probes(duration_s: float) -> list:
    """One sleeper per CPU (pinned, SCHED_FIFO 90 when allowed), waking every 0.5 ms: how often does the
    machine itself (other vCPUs of the host, interrupts) hold a top-priority thread off its CPU > 1 ms?"""
    return [subprocess.Popen([sys.executable, "-c", STALL_PROBE, str(c), str(duration_s)], stdout=subprocess.PIPE,
                             text=True) for c in sorted(os.sched_getaffinity(0))]


def collect_stall_probes(probes: list) -> list:
    out = []
    for p in probes:
        text, _ = p.communicate(timeout=60)
        try:
            out.append(json.loads(text.strip().splitlines()[-1]))
        except (ValueError, IndexError):
            out.append({"error": text[-200:]})
    return out


def _kernel_stamp(ancdata) -> int | None:
    for level, kind, data in ancdata:
        if level == socket.SOL_SOCKET and kind == _SO_TIMESTAMPNS and len(data) >= 16:
            sec, nsec = struct.unpack_from("qq", data)
            return sec * 1_000_000_000 + nsec
    return None


def controller_socket() -> tuple[socket.socket, int]:
    """This script's "controller" socket on loopback (non-blocking, command arrivals stamped by the
    kernel) and a port that is free for the servo's bridge."""
    ctrl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ctrl.bind(("127.0.0.1", 0))
    ctrl.setblocking(False)
    ctrl.setsockopt(socket.SOL_SOCKET, _SO_TIMESTAMPNS, 1)
    pc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    pc.bind(("127.0.0.1", 0))
    pc_port = pc.getsockname()[1]
    pc.close()
    return ctrl, pc_port


def bench_key(tmp: Path):
    """A fresh owner-only GRIO key file in ``tmp`` and this script's controller end of the protocol."""
    from gear_rattle_nodes.hardware.grio_session import ControllerEndpoint
    from gear_rattle_nodes.hardware.keyfile import create_key_file, load_key_file
    from gear_rattle_nodes.protocol import KeySchedule

    key_file = create_key_file(tmp / "grio.key")
    return key_file, ControllerEndpoint(KeySchedule(load_key_file(key_file)))


def servo_env(key_file: Path) -> dict[str, str]:
    """The servo process's environment: this one plus the GRIO key file for its UDP driver."""
    return {**os.environ, "GRIO_KEY_FILE": str(key_file)}


def open_pc_datagram(endpoint, data: bytes, sock: socket.socket, addr):
    """A PC datagram as the rig's controller takes it: a HELLO is answered with SESSION (``None``
    returned), a refused datagram gives ``None``, a command or RESET is returned."""
    from gear_rattle_nodes.protocol import HeaderFlags, HelloDatagram, ProtocolError

    try:
        msg = endpoint.open(data)
    except ProtocolError:
        return None
    if type(msg) is HelloDatagram:
        sock.sendto(endpoint.start_session(msg, 0, 0, HeaderFlags.NONE), addr)
        return None
    return msg


def servo_params_file(tmp: Path, controller_port: int, bridge_port: int, rig_file: Path, watchdog_s: float,
                      prio: int, batch_size: int, servo_cpus=()) -> Path:
    """ROS parameter file of the servo process: best-effort streams, the given watchdog, priority, batches."""
    import yaml

    params = tmp / "servo.params.yaml"
    params.write_text(yaml.safe_dump({
        "encoder_bridge": {"ros__parameters": {"controller_port": controller_port, "local_port": bridge_port,
                                               "stamp_source": "synced", "reliable_streams": False,
                                               "stream_depth": 1000, "batch_size": batch_size}},
        "pd_servo": {"ros__parameters": {"rig_file": str(rig_file), "watchdog_timeout_s": watchdog_s,
                                         "reliable_streams": False, "stream_depth": 1000,
                                         "realtime_priority": prio, "batch_size": batch_size,
                                         "cpu_affinity": ",".join(str(c) for c in servo_cpus or [])}},
    }))
    return params


def bench_servo(duration_s: float, rig_file: Path, prio: int, batch_size: int = 1, servo_cpus: list[int] | None = None,
                bench_cpus: list[int] | None = None, stall_probe: bool = True) -> dict:

    from gear_rattle_analysis.params import load_rig
    from gear_rattle_nodes import protocol as P

    rig = load_rig(rig_file)
    cpr = rig.rig.encoder_counts_per_rev
    inertia = rig.drive.drive_inertia_kgm2 + rig.rig.driven_inertia_kgm2
    ctrl, pc_port = controller_socket()
    tmp = Path(tempfile.mkdtemp(prefix="bench_servo_"))
    params = servo_params_file(tmp, ctrl.getsockname()[1], pc_port, rig_file, 0.5, prio, batch_size, servo_cpus)
    key_file, endpoint = bench_key(tmp)
    servo = subprocess.Popen([sys.executable, "-m", "gear_rattle_nodes.servo_process", "--ros-args", "--params-file",
                              str(params)], start_new_session=True, stdout=subprocess.PIPE, text=True,
                             env=servo_env(key_file))
    # publish a long forcing plan so that the servo is RUNNING the whole time
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from gear_rattle_analysis.motion import RunSchedule
    from gear_rattle_analysis.plan import ForcingPlan

    rclpy.init()
    node = rclpy.create_node("bench_plan")
    pub = node.create_publisher(String, "/forcing/plan", QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    addr = ("127.0.0.1", pc_port)
    th = w = 0.0
    torque = 0.0
    # wait for the servo's HELLO, then for its plan subscription: the plan must reach the servo before its
    # start (pd_servo refuses a plan first seen more than max_late_start_s after its start)
    end = time.monotonic() + 30.0
    while time.monotonic() < end:
        r, _, _ = select.select([ctrl], [], [], 0.1)
        if r:
            open_pc_datagram(endpoint, ctrl.recv(2048), ctrl, addr)  # HELLO: SESSION answers
            if endpoint.has_session:
                break
    while pub.get_subscription_count() < 1 and time.monotonic() < end + 30.0:
        rclpy.spin_once(node, timeout_sec=0.05)
    plan_start = node.get_clock().now().nanoseconds + 1_500_000_000
    run = RunSchedule(0.43, 0.0, 1.0, 2.0, 2.0, duration_s + 10.0, "bench")
    pub.publish(String(data=ForcingPlan("bench", plan_start, (run,), 1.0, 1.0).to_json()))
    for _ in range(10):  # deliver the plan (transient local) before the timed loop: no spinning in it
        rclpy.spin_once(node, timeout_sec=0.02)
    if bench_cpus:
        os.sched_setaffinity(0, set(bench_cpus))
    _rt(prio)
    n = int((duration_s + 2.0) * 1000)
    warm = 2000  # the first 2 s (plan start, spin-up) are not counted
    sent_rt = np.zeros(n, dtype=np.int64)  # CLOCK_REALTIME just before sendto (the kernel stamps are realtime)
    back_rt = np.zeros(n, dtype=np.int64)  # kernel arrival of the first command answering sample k
    enabled = np.zeros(n, dtype=bool)
    send_late = np.zeros(n, dtype=np.int64)  # how late this script (the "controller") sent sample k
    t0 = time.perf_counter_ns() + 100 * PERIOD_NS
    dt = 1e-3
    bufs = [bytearray(2048)]
    cms = socket.CMSG_SPACE(16)
    cpu0 = None

    def drain():
        nonlocal torque
        while True:
            try:
                nbytes, anc, _f, _src = ctrl.recvmsg_into(bufs, cms)
            except BlockingIOError:
                return
            msg = open_pc_datagram(endpoint, bytes(bufs[0][:nbytes]), ctrl, addr)
            if isinstance(msg, P.TorqueCommandDatagram):
                k_ans = msg.answers_sequence
                if 0 <= k_ans < n and back_rt[k_ans] == 0:
                    back_rt[k_ans] = _kernel_stamp(anc) or time.time_ns()
                    enabled[k_ans] = msg.enable
                torque = msg.torque_nm if msg.enable else 0.0

    slot = -1  # deadline index on the 1 ms grid; a stall of this script skips slots (as a real controller never would)
    skipped = 0
    probes = []
    for k in range(n):
        if k == warm:
            cpu0 = cpu_times()
            skipped_warm = skipped
            if stall_probe:
                probes = start_stall_probes(duration_s)
        slot += 1
        deadline = t0 + slot * PERIOD_NS
        behind = (time.perf_counter_ns() - deadline) // PERIOD_NS
        if behind >= 1:  # this script stalled: sample now, on the current slot, not a burst of old ones
            slot += int(behind)
            skipped += int(behind)
            deadline = t0 + slot * PERIOD_NS
        while True:  # take commands as they come until the deadline of sample k
            now = time.perf_counter_ns()
            if now >= deadline:
                break
            r, _, _ = select.select([ctrl], [], [], (deadline - now) / 1e9)
            if r:
                drain()
        drain()  # this script may itself be late: what arrived meanwhile is taken (kernel stamps are exact)
        send_late[k] = time.perf_counter_ns() - deadline
        # rigid drive: one control period with the last applied torque
        torque = max(-5.5, min(5.5, torque))
        w += dt * torque / inertia
        th += dt * w
        counts = P.wrap_int32(int(math.floor(th * cpr / (2 * math.pi))))
        d = P.EncoderSampleDatagram(sequence=k, hardware_stamp_ns=slot * PERIOD_NS, counts_drive=counts,
                                    counts_driven=counts, status=P.StatusBits.MOTOR_ENABLED)
        payload = endpoint.seal(d)
        sent_rt[k] = time.time_ns()
        ctrl.sendto(payload, addr)
    time.sleep(0.05)
    drain()
    cpu1 = cpu_times()
    os.killpg(servo.pid, signal.SIGINT)
    out_text, _ = servo.communicate(timeout=20)
    node.destroy_node()
    rclpy.try_shutdown()
    loop = None
    for line in out_text.splitlines():
        if '"servo_loop_exit"' in line:
            loop = json.loads(line)
    sl = slice(warm, n)
    ok = back_rt[sl] > 0
    lat = back_rt[sl][ok] - sent_rt[sl][ok]
    # missed: the command answering sample k had not arrived one period after sample k was sent
    missed = int(np.count_nonzero(~ok) + np.count_nonzero(lat > PERIOD_NS))
    res = stats(lat, missed, n - warm)
    res["unanswered"] = int(np.count_nonzero(~ok))
    res["servo_running_fraction"] = float(np.mean(enabled[sl]))
    late = send_late[sl] / 1e6
    res["controller_send_late_ms"] = {"p50": float(np.percentile(late, 50)), "p99": float(np.percentile(late, 99)),
                                      "max": float(late.max())}
    res["controller_slots_skipped"] = int(skipped - skipped_warm)  # this script's own stalls (> 1 ms late)
    # missed cycles grouped into events (misses less than 50 ms apart are one event)
    miss_k = np.flatnonzero(~ok | (np.where(ok, back_rt[sl] - sent_rt[sl], 0) > PERIOD_NS))
    events = int(np.count_nonzero(np.diff(miss_k) > 50) + 1) if miss_k.size else 0
    res["missed_events"] = events
    res["batch_size"] = batch_size
    res["servo_cpus"] = servo_cpus or []
    res["bench_cpus"] = bench_cpus or []
    res["cpu_share_percent"] = cpu_share(cpu0 or {}, cpu1)
    res["servo_process_loop"] = loop
    res["stall_probes"] = collect_stall_probes(probes)
    return res


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=60.0, help="seconds per part (default 60)")
    p.add_argument("--rig", type=Path, default=REPO / "rigs" / "seed_rig.yaml")
    p.add_argument("--json", type=Path, default=None, help="write the figures here")
    p.add_argument("--skip-rclpy", action="store_true")
    p.add_argument("--rt-priority", type=int, default=0,
                   help="SCHED_FIFO priority for the loop threads of both parts (0: normal scheduling)")
    p.add_argument("--batch-size", type=int, default=1,
                   help="batch_size of the servo process's observer streams (1: per-sample messages)")
    p.add_argument("--servo-cpus", type=str, default="",
                   help="comma-separated CPUs for the servo loop thread (pd_servo cpu_affinity); '' = any")
    p.add_argument("--bench-cpus", type=str, default="",
                   help="comma-separated CPUs for this script's controller loop; '' = any")
    p.add_argument("--no-stall-probe", action="store_true",
                   help="do not run the per-CPU stall probes beside the servo part (each takes ~4 %% of a CPU)")
    args = p.parse_args(argv)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DOMAIN_ID", "58")
    out = {"duration_s": args.duration, "load_average": os.getloadavg()}
    if not args.skip_rclpy:
        out["rclpy_round_trip"] = bench_rclpy(args.duration, args.rt_priority)
        print("bare rclpy round trip (2 processes, Fast DDS, 1 kHz):", json.dumps(out["rclpy_round_trip"]))
    out["rt_priority"] = args.rt_priority
    cpus = lambda text: [int(c) for c in text.split(",") if c.strip()]  # noqa: E731
    out["servo_loop"] = bench_servo(args.duration, args.rig, args.rt_priority, args.batch_size,
                                    cpus(args.servo_cpus), cpus(args.bench_cpus), not args.no_stall_probe)
    print("servo loop (UDP sample -> servo process -> UDP command, 1 kHz):", json.dumps(out["servo_loop"]))
    out["load_average_end"] = os.getloadavg()
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
