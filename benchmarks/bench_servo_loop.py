"""Benchmark (a): the real-time 1 kHz servo loop, beside a bare rclpy round trip, in one run.

Part 1, bare rclpy: two processes over Fast DDS on loopback; the ping side publishes an
EncoderSample on 1 kHz deadlines (perf_counter, not a ROS timer), the pong side echoes it back on
another topic; round trip = ping publish -> echo received.

Part 2, the servo path: this script plays the rig's I/O controller (GRIO datagrams over UDP, the
real protocol) with a rigid drive model, sending one ENCODER_SAMPLE per 1 ms deadline; the
production servo process (``gear_rattle_nodes.servo_process``: encoder_bridge + pd_servo, one
loop) answers each with a TORQUE_COMMAND while following a forcing plan published to it.  The
latency is controller send -> command received (an upper bound of "datagram received -> torque
command sent" inside the servo process: it includes both UDP hops).  A cycle is *missed* when the
command answering sample k has not arrived before sample k+1 is due (1 ms).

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
def bench_servo(duration_s: float, rig_file: Path, prio: int) -> dict:
    import yaml

    from gear_rattle_analysis.params import load_rig
    from gear_rattle_nodes import protocol as P

    rig = load_rig(rig_file)
    cpr = rig.rig.encoder_counts_per_rev
    inertia = rig.drive.drive_inertia_kgm2 + rig.rig.driven_inertia_kgm2
    ctrl = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    ctrl.bind(("127.0.0.1", 0))
    ctrl.setblocking(False)
    pc = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    pc.bind(("127.0.0.1", 0))
    pc_port = pc.getsockname()[1]
    pc.close()
    tmp = Path(tempfile.mkdtemp(prefix="bench_servo_"))
    params = tmp / "servo.params.yaml"
    params.write_text(yaml.safe_dump({
        "encoder_bridge": {"ros__parameters": {"controller_port": ctrl.getsockname()[1], "local_port": pc_port,
                                               "stamp_source": "synced", "reliable_streams": False,
                                               "stream_depth": 10}},
        "pd_servo": {"ros__parameters": {"rig_file": str(rig_file), "watchdog_timeout_s": 0.5,
                                         "reliable_streams": False, "stream_depth": 10,
                                         "realtime_priority": prio}},
    }))
    servo = subprocess.Popen([sys.executable, "-m", "gear_rattle_nodes.servo_process", "--ros-args", "--params-file",
                              str(params)], start_new_session=True, stdout=subprocess.DEVNULL)
    # publish a long forcing plan so that the servo is RUNNING the whole time
    import rclpy
    from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
    from std_msgs.msg import String

    from gear_rattle_analysis.motion import RunSchedule
    from gear_rattle_nodes.forcing_generator import ForcingPlan

    rclpy.init()
    node = rclpy.create_node("bench_plan")
    pub = node.create_publisher(String, "/forcing/plan", QoSProfile(
        depth=1, reliability=ReliabilityPolicy.RELIABLE, durability=DurabilityPolicy.TRANSIENT_LOCAL))
    addr = ("127.0.0.1", pc_port)
    th = w = 0.0
    torque = 0.0
    # wait for the servo's HELLO
    end = time.monotonic() + 30.0
    while time.monotonic() < end:
        r, _, _ = select.select([ctrl], [], [], 0.1)
        if r:
            ctrl.recvfrom(2048)
            break
    plan_start = node.get_clock().now().nanoseconds + 1_500_000_000
    run = RunSchedule(0.43, 0.0, 1.0, 2.0, 2.0, duration_s + 10.0, "bench")
    pub.publish(String(data=ForcingPlan("bench", plan_start, (run,), 1.0, 1.0).to_json()))
    for _ in range(10):  # deliver the plan (transient local) before the timed loop: no spinning in it
        rclpy.spin_once(node, timeout_sec=0.02)
    _rt(prio)
    n = int((duration_s + 2.0) * 1000)
    lat = []
    missed = 0
    answered_k = -1
    t0 = time.perf_counter_ns() + 100 * PERIOD_NS
    sent_at = {}
    dt = 1e-3
    warm = 2000  # the first 2 s (plan start, spin-up) are not counted
    for k in range(n):
        deadline = t0 + k * PERIOD_NS
        # receive commands until the deadline of sample k
        while True:
            now = time.perf_counter_ns()
            if now >= deadline:
                break
            r, _, _ = select.select([ctrl], [], [], (deadline - now) / 1e9)
            if not r:
                continue
            try:
                data, _ = ctrl.recvfrom(2048)
            except BlockingIOError:
                continue
            t_rx = time.perf_counter_ns()
            try:
                msg = P.decode(data)
            except P.ProtocolError:
                continue
            if isinstance(msg, P.TorqueCommandDatagram):
                if msg.answers_sequence in sent_at:
                    if msg.answers_sequence >= warm:
                        lat.append(t_rx - sent_at.pop(msg.answers_sequence))
                    else:
                        sent_at.pop(msg.answers_sequence)
                    answered_k = max(answered_k, msg.answers_sequence)
                torque = msg.torque_nm if msg.enable else 0.0
        if k - 1 >= warm and answered_k < k - 1:
            missed += 1
        # rigid drive: one control period with the last applied torque
        torque = max(-5.5, min(5.5, torque))
        w += dt * torque / inertia
        th += dt * w
        counts = P.wrap_int32(int(math.floor(th * cpr / (2 * math.pi))))
        d = P.EncoderSampleDatagram(sequence=k, hardware_stamp_ns=k * PERIOD_NS, counts_drive=counts,
                                    counts_driven=counts, status=P.StatusBits.MOTOR_ENABLED)
        sent_at[k] = time.perf_counter_ns()
        ctrl.sendto(P.encode(d), addr)
    os.killpg(servo.pid, signal.SIGINT)
    servo.wait(timeout=20)
    node.destroy_node()
    rclpy.try_shutdown()
    return stats(np.array(lat, dtype=np.int64), missed, n - warm)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--duration", type=float, default=60.0, help="seconds per part (default 60)")
    p.add_argument("--rig", type=Path, default=REPO / "rigs" / "seed_rig.yaml")
    p.add_argument("--json", type=Path, default=None, help="write the figures here")
    p.add_argument("--skip-rclpy", action="store_true")
    p.add_argument("--rt-priority", type=int, default=0,
                   help="SCHED_FIFO priority for the loop threads of both parts (0: normal scheduling)")
    args = p.parse_args(argv)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ.setdefault("ROS_DOMAIN_ID", "58")
    out = {"duration_s": args.duration, "load_average": os.getloadavg()}
    if not args.skip_rclpy:
        out["rclpy_round_trip"] = bench_rclpy(args.duration, args.rt_priority)
        print("bare rclpy round trip (2 processes, Fast DDS, 1 kHz):", json.dumps(out["rclpy_round_trip"]))
    out["rt_priority"] = args.rt_priority
    out["servo_loop"] = bench_servo(args.duration, args.rig, args.rt_priority)
    print("servo loop (UDP sample -> servo process -> UDP command, 1 kHz):", json.dumps(out["servo_loop"]))
    out["load_average_end"] = os.getloadavg()
    if args.json:
        args.json.write_text(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
