"""Soak benchmark: the whole suite on the simulated rig for minutes at 1 kHz; lost samples and memory.

Launches ``gear_rattle_nodes/config/sim_rig.yaml`` with the launcher as a child process
(``python -m gear_rattle_nodes.cli launch CONFIG --set ...``: simulated rig, servo, forcing
generator, analyser, predictor, recorder), keeps the forcing generator busy with back-to-back runs
through ``/forcing_generator/set_forcing`` (eps fixed, the phase stepping through 8 values, each run
baseline -> ramp -> forcing) for ``--minutes`` (``--basis``: wall or simulated time), samples the
RSS of every process of the launcher's tree once per second (psutil; processes identified by
``-m MODULE`` in their command line), then stops the graph with SIGINT to the launcher's PID only, waits for its exit and reads
the recorded bag::

    ./rattle exec python benchmarks/soak.py [--minutes 10] [--clock-mode realtime|lockstep]
        [--out DIR] [--domain-id ID] [--batch-size N] [--realtime-priority P] [--set NAME=VALUE ...]

Clock modes:

``realtime`` (default)
    the simulated controller sends one sample per wall millisecond; the suite runs as on the real
    rig (``real_rig.yaml``): best-effort 1 kHz streams, no lockstep flow control; but a servo
    watchdog of 0.25 s instead of 5 ms (stalls here trip 5 ms at once, and a tripped servo idles for
    the rest of its run), and ``stamp_source=hardware`` (the sim rig's nodes run on its ``/clock``, which is the
    controller's hardware clock; ``synced`` stamps would be wall-clock times that never meet the plan). ``--minutes`` counts wall time (``--basis auto``). A loaded machine
    cannot hold the 1 ms deadline: the controller then restarts its deadline grid and its (simulated)
    time falls behind the wall clock; the report gives the achieved rate and the controller's
    overrun / reset counters.
``lockstep``
    ``sim_rig.yaml`` as shipped (reliable streams, recorder flow control); 1 kHz of simulated time,
    as fast as the graph goes; ``--minutes`` counts simulated time (60000 samples per minute).

``--basis wall|sim`` overrides what ``--minutes`` counts in either mode.

Streams: ``--batch-size`` samples per message, default the shipped configs' value (real time 20, as
``real_rig.yaml``: EncoderSampleBatch on ``/encoder/samples``, ServoCommandBatch on ``/servo/commands``;
lockstep 50); ``--batch-size 1`` gives the per-sample topics (``/encoder/sample``, ``/servo/command``, with
``/clock`` every 20 steps). The bag is read back per sample either way (``BagReader.encoder_samples``).
``--realtime-priority N`` runs the servo loop thread SCHED_FIFO (pd_servo ``realtime_priority``).

If the recorder subscribed to the best-effort encoder stream as RELIABLE (it does when it sees the
topic through the analyser's subscription before the bridge's publisher: nothing gets recorded), the
graph is relaunched (``--start-attempts``, 3) and the retry is reported.

Printed: durations (wall, simulated), EncoderSample messages in the bag, sequence numbers missing
(gaps in ``EncoderSample.sequence``, uint32 wrap), duplicates, out-of-order steps, whether the forcing was applied (servo RUNNING share, max torque) and what the
analyser and predictor published (counts in the bag), the recorder's own
loss accounting (its end-of-recording summary in the launch log; else its last ``/recorder/status``),
the bridge's driver counters (last ``/encoder/status``), the controller's exit counters, servo faults
seen (each reset through ``/pd_servo/reset_fault`` so the next run drives again), per process: peak
RSS, RSS at 1 min and at the end, least-squares RSS slope over the second half of the soak [MB/min,
MB = 10^6 bytes], CPU seconds; the launcher's exit code; and two verdicts:

* ``zero lost samples``: no sequence number missing in the bag and the recorder reports 0 lost;
* ``memory bounded``: RSS slope over the last half < 1 MB/min for every process.

Exit status 0 when both pass, 1 when one fails, 2 when the soak could not run (no graph, bag
unreadable). ``--out DIR`` keeps bag, launch log, ``rss.csv`` and ``summary.json`` (else a temporary
directory is removed at the end).

ROS: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST; the domain id is the first free one of 80-89, or
``--domain-id`` (any of 0-232), held with the same ``/tmp/gear_rattle_ros_domain_<id>.lock`` flock as
the test fixtures.
"""

from __future__ import annotations

import argparse
import csv
import fcntl
import json
import math
import os
import re
import shutil
import signal
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
CONFIG = REPO / "gear_rattle_nodes" / "config" / "sim_rig.yaml"
MB = 1e6
SLOPE_LIMIT_MB_PER_MIN = 1.0
DOMAIN_RANGE = range(80, 90)

#: overrides of the launch config per clock mode (realtime: what real_rig.yaml uses)
MODE_OVERRIDES = {
    "realtime": {
        "clock_mode": "realtime",
        # not "synced": sim_rig.yaml runs every node on /clock (use_sim_time, not a variable), and the
        # simulated controller's hardware clock is that /clock; synced stamps are wall-clock epoch
        # times, which never meet the plan's sim times (the servo stayed idle, the analyser never fit)
        "stamp_source": "hardware",
        "reliable_streams": "false",
        "flow_control_topic": "",
        # the real rig's 0.005 s trips within a second here (scheduling stalls of 20-110 ms on this shared
        # 2-core machine) and a tripped servo stays idle for the rest of its run: no forcing would be
        # soaked. --set watchdog_timeout_s=0.005 for the real-rig value.
        "watchdog_timeout_s": "0.25",
    },
    "lockstep": {"clock_mode": "lockstep"},
}
#: ``--batch-size`` default per clock mode: the shipped configs' (real_rig.yaml 20, sim_rig.yaml 50)
DEFAULT_BATCH = {"realtime": 20, "lockstep": 50}
#: per-sample streams (``--batch-size 1``) also need these (see docs/nodes.md, "Batched streams")
PER_SAMPLE_OVERRIDES = {"realtime": {"clock_every": "20"},
                        "lockstep": {"clock_every": "20", "flow_control_max_lag": "2000"}}
PHASES = [0.0, 0.7854, 1.5708, 2.3562, 3.1416, 3.9270, 4.7124, 5.4978]


def log(text: str) -> None:
    print(f"[soak] {time.strftime('%H:%M:%S')} {text}", flush=True)


# ---------------------------------------------------------------------------- domain id
def acquire_domain(requested: int | None) -> tuple[int, int | None]:
    """A ROS domain id in 80-89, held by an exclusive flock (released when the process exits)."""
    ids = [requested] if requested is not None else list(DOMAIN_RANGE)
    for domain_id in ids:
        if not 0 <= domain_id <= 232:
            raise SystemExit("soak: --domain-id must be in 0-232 (ROS_DOMAIN_ID)")
        fd = os.open(f"/tmp/gear_rattle_ros_domain_{domain_id}.lock", os.O_CREAT | os.O_RDWR, 0o666)
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            os.close(fd)
            continue
        return domain_id, fd
    raise SystemExit(f"soak: no free ROS domain id among {ids} (lock files /tmp/gear_rattle_ros_domain_*.lock)")


# ---------------------------------------------------------------------------- RSS sampling
class RssSampler(threading.Thread):
    """Once per second: RSS and CPU time of the launcher and every process below it."""

    def __init__(self, launcher_pid: int, module_names: dict[str, str], t0: float) -> None:
        super().__init__(name="rss-sampler", daemon=True)
        import psutil

        self.psutil = psutil
        self.root = psutil.Process(launcher_pid)
        self.module_names = module_names
        self.t0 = t0
        self.stop_event = threading.Event()
        self.samples: list[tuple[float, str, int, int, float]] = []  # (t_s, name, pid, rss, cpu_s)
        self.procs: dict[int, object] = {}
        self.names: dict[int, str] = {}
        self.lock = threading.Lock()

    def identify(self, proc) -> str:
        if proc.pid == self.root.pid:
            return "launcher"
        try:
            cmd = proc.cmdline()
        except (self.psutil.NoSuchProcess, self.psutil.AccessDenied, self.psutil.ZombieProcess):
            return f"pid{proc.pid}"
        if "-m" in cmd:
            i = cmd.index("-m")
            if i + 1 < len(cmd):
                module = cmd[i + 1]
                return self.module_names.get(module, module)
        return Path(cmd[0]).name if cmd else f"pid{proc.pid}"

    def tree(self) -> list:
        try:
            kids = self.root.children(recursive=True)
        except self.psutil.NoSuchProcess:
            return []
        return [self.root, *kids]

    def sample_once(self) -> None:
        t = time.monotonic() - self.t0
        for proc in self.tree():
            cached = self.procs.get(proc.pid)
            if cached is None:
                self.procs[proc.pid] = cached = proc
                self.names[proc.pid] = self.identify(proc)
            try:
                with cached.oneshot():
                    rss = cached.memory_info().rss
                    cpu = cached.cpu_times()
            except (self.psutil.NoSuchProcess, self.psutil.ZombieProcess, self.psutil.AccessDenied):
                continue
            with self.lock:
                self.samples.append((t, self.names[proc.pid], proc.pid, rss, cpu.user + cpu.system))

    def run(self) -> None:
        next_t = time.monotonic()
        while not self.stop_event.is_set():
            self.sample_once()
            next_t += 1.0
            self.stop_event.wait(max(0.0, next_t - time.monotonic()))

    def rebase(self, t0: float) -> None:
        """Make times relative to ``t0`` (the start of the forcing); earlier samples get t < 0."""
        with self.lock:
            shift = t0 - self.t0
            self.samples = [(t - shift, *rest) for t, *rest in self.samples]
            self.t0 = t0

    def pids(self) -> dict[int, str]:
        return dict(self.names)


def rss_table(samples: list[tuple[float, str, int, int, float]], soak_s: float) -> list[dict]:
    """Per process: peak, at 1 min, at the end, slope over the second half of [0, soak_s]."""
    by_key: dict[tuple[str, int], list[tuple[float, int, float]]] = {}
    for t, name, pid, rss, cpu in samples:
        by_key.setdefault((name, pid), []).append((t, rss, cpu))
    rows = []
    for (name, pid), rows_ in sorted(by_key.items(), key=lambda kv: kv[0]):
        t = np.array([r[0] for r in rows_])
        rss = np.array([r[1] for r in rows_], dtype=float) / MB
        cpu = np.array([r[2] for r in rows_])
        inside = t >= 0
        at1 = float("nan")
        if soak_s >= 60.0 and np.any(inside):
            k = int(np.argmin(np.abs(t - 60.0)))
            at1 = float(rss[k])
        half = (t >= soak_s / 2) & (t <= soak_s + 0.5)
        slope = float("nan")
        if np.count_nonzero(half) >= 3 and np.ptp(t[half]) > 0:
            slope = float(np.polyfit(t[half] / 60.0, rss[half], 1)[0])
        rows.append(
            {
                "process": name,
                "pid": pid,
                "samples": int(len(t)),
                "rss_start_mb": float(rss[inside][0]) if np.any(inside) else float(rss[0]),
                "rss_peak_mb": float(rss.max()),
                "rss_1min_mb": at1,
                "rss_end_mb": float(rss[-1]),
                "slope_last_half_mb_per_min": slope,
                "cpu_s": float(cpu[-1] - cpu[0]),
            }
        )
    return rows


# ---------------------------------------------------------------------------- sequence numbers
def sequence_stats(seq: np.ndarray) -> dict:
    """Missing, duplicate and out-of-order samples from uint32 sequence numbers in bag order."""
    seq = np.asarray(seq, dtype=np.int64)
    n = int(len(seq))
    if n == 0:
        return {
            "count": 0,
            "unique": 0,
            "missing": 0,
            "duplicates": 0,
            "out_of_order": 0,
            "gaps": 0,
            "first": None,
            "last": None,
            "largest_gap": 0,
        }
    d = np.diff(seq) % (1 << 32)
    d = np.where(d >= (1 << 31), d - (1 << 32), d)  # signed step in uint32 space
    unwrapped = seq[0] + np.concatenate([[0], np.cumsum(d)])
    uniq = np.unique(unwrapped)
    span = int(uniq[-1] - uniq[0] + 1)
    steps = np.diff(uniq)
    return {
        "count": n,
        "unique": int(len(uniq)),
        "missing": span - int(len(uniq)),
        "duplicates": n - int(len(uniq)),
        "out_of_order": int(np.count_nonzero(d < 0)),
        "gaps": int(np.count_nonzero(steps > 1)),
        "largest_gap": int(steps.max() - 1) if len(steps) else 0,
        "first": int(seq[0]),
        "last": int(seq[-1]),
        "wraps": int(np.count_nonzero(np.diff(seq) < -(1 << 31))),
    }


# ---------------------------------------------------------------------------- launch log parsing
_REC_TOPIC = re.compile(
    r"\[recorder\]\s+(?P<topic>\S+) \[(?P<type>[^\]]+)\]: (?P<written>\d+) written, (?P<queue>\d+) dropped \(queue full\), "
    r"(?P<fault>\d+) lost \(fault\), (?P<gaps>\d+) missing \(sequence gaps\)"
)


def parse_launch_log(text: str) -> dict:
    out: dict = {
        "recorder_topics": {},
        "sim_controller_exit": None,
        "servo_loop_exit": None,
        "killed": [],
        "exits": [],
        "recorder_bag_line": None,
    }
    for line in text.splitlines():
        m = _REC_TOPIC.search(line)
        if m:
            out["recorder_topics"][m["topic"]] = {k: int(m[k]) for k in ("written", "queue", "fault", "gaps")}
            continue
        if "[recorder] bag " in line:
            out["recorder_bag_line"] = line.split("[recorder] ", 2)[-1].strip()
        if '"event": "sim_controller_exit"' in line:
            try:
                out["sim_controller_exit"] = json.loads(line[line.index("{") :])
            except ValueError:
                pass
        if '"event": "servo_loop_exit"' in line:
            try:
                out["servo_loop_exit"] = json.loads(line[line.index("{") :])
            except ValueError:
                pass
        if "did not stop on" in line:
            out["killed"].append(line.strip())
        if "exited with status" in line:
            out["exits"].append(line.strip())
    return out


# ---------------------------------------------------------------------------- the ROS side
class GraphClient:
    """set_forcing / reset_fault client and the status topics, in its own context and thread."""

    def __init__(self, domain_id: int) -> None:
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import String

        from gear_rattle_msgs.msg import RigStatus
        from gear_rattle_msgs.srv import ResetFault, SetForcing

        self.SetForcing, self.ResetFault = SetForcing, ResetFault
        self.ctx = Context()
        rclpy.init(context=self.ctx, domain_id=domain_id)
        self.node = rclpy.create_node("soak_benchmark", context=self.ctx)
        status_qos = QoSProfile(
            depth=10,
            reliability=ReliabilityPolicy.BEST_EFFORT,
            durability=DurabilityPolicy.VOLATILE,
            history=HistoryPolicy.KEEP_LAST,
        )
        plan_qos = QoSProfile(
            depth=1,
            reliability=ReliabilityPolicy.RELIABLE,
            durability=DurabilityPolicy.TRANSIENT_LOCAL,
            history=HistoryPolicy.KEEP_LAST,
        )
        self.lock = threading.Lock()
        self.recorder_status = None
        self.recorder_sim_ns = 0
        self.encoder_status = None
        self.servo_status = None
        self.servo_faults: list[str] = []
        self._fault_pending = False
        self.plans: dict[str, tuple[int, int]] = {}  # plan_id -> (start_ns, end_ns)
        self.node.create_subscription(RigStatus, "/recorder/status", self._on_recorder, status_qos)
        self.node.create_subscription(RigStatus, "/encoder/status", self._on_encoder, status_qos)
        self.node.create_subscription(RigStatus, "/servo/status", self._on_servo, status_qos)
        self.node.create_subscription(String, "/forcing/plan", self._on_plan, plan_qos)
        self.forcing_cli = self.node.create_client(SetForcing, "/forcing_generator/set_forcing")
        self.reset_cli = self.node.create_client(ResetFault, "/pd_servo/reset_fault")
        self.executor = SingleThreadedExecutor(context=self.ctx)
        self.executor.add_node(self.node)
        self._stop = False
        self._thread = threading.Thread(target=self._spin, name="ros-spin", daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop:
            try:
                self.executor.spin_once(timeout_sec=0.1)
            except Exception:  # noqa: BLE001 - context shut down under us
                return

    def _on_recorder(self, msg) -> None:
        with self.lock:
            self.recorder_status = msg
            self.recorder_sim_ns = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec

    def _on_encoder(self, msg) -> None:
        with self.lock:
            self.encoder_status = msg

    def _on_servo(self, msg) -> None:
        with self.lock:
            was_fault = self.servo_status is not None and self.servo_status.level == msg.LEVEL_FAULT
            self.servo_status = msg
            if msg.level == msg.LEVEL_FAULT and not was_fault:
                self.servo_faults.append("; ".join(msg.faults) or "fault")
                self._fault_pending = True

    def _on_plan(self, msg) -> None:
        from gear_rattle_analysis.plan import ForcingPlan

        try:
            plan = ForcingPlan.from_json(msg.data)
        except Exception:  # noqa: BLE001
            return
        with self.lock:
            self.plans[plan.plan_id] = (int(plan.start_time_ns), int(plan.end_time_ns))

    def sim_now_ns(self) -> int:
        with self.lock:
            return self.recorder_sim_ns

    def take_fault(self) -> bool:
        with self.lock:
            pending, self._fault_pending = self._fault_pending, False
            return pending

    def call(self, client, request, timeout_s: float = 20.0):
        fut = client.call_async(request)
        end = time.monotonic() + timeout_s
        while not fut.done() and time.monotonic() < end:
            time.sleep(0.02)
        return fut.result() if fut.done() else None

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2.0)
        try:
            self.executor.shutdown(timeout_sec=1.0)
            self.node.destroy_node()
        finally:
            self.ctx.try_shutdown()


# ---------------------------------------------------------------------------- main
def fmt(v, nd=1) -> str:
    if v is None:
        return "n/a"
    if isinstance(v, float):
        return "n/a" if math.isnan(v) else f"{v:.{nd}f}"
    return str(v)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(
        description=__doc__.splitlines()[0],
        formatter_class=argparse.RawDescriptionHelpFormatter,
        epilog=__doc__.split("\n\n", 1)[1],
    )
    p.add_argument("--minutes", type=float, default=10.0, help="soak length [min] (wall or simulated: --basis)")
    p.add_argument("--clock-mode", choices=("realtime", "lockstep"), default="realtime")
    p.add_argument(
        "--basis",
        choices=("auto", "wall", "sim"),
        default="auto",
        help="what --minutes counts: wall time, or simulated (controller) time = 60000 samples per "
        "minute; auto: wall in realtime, sim in lockstep",
    )
    p.add_argument("--out", type=Path, default=None, help="keep bag, launch log, rss.csv, summary.json here")
    p.add_argument("--domain-id", type=int, default=None,
                   help="ROS_DOMAIN_ID (0-232, held with the same lock files; default: the first free one of 80-89)")
    p.add_argument("--eps", type=float, default=0.43, help="forcing amplitude of every run [rad]")
    p.add_argument("--rotation-hz", type=float, default=1.0)
    p.add_argument("--baseline-s", type=float, default=20.0, help="per run")
    p.add_argument("--ramp-s", type=float, default=2.0, help="per run")
    p.add_argument("--forcing-s", type=float, default=60.0, help="per run")
    p.add_argument(
        "--max-wall-minutes",
        type=float,
        default=None,
        help="stop the soak after this much wall time anyway (default: 3 x minutes + 2)",
    )
    p.add_argument(
        "--set",
        action="append",
        default=[],
        metavar="NAME=VALUE",
        help="extra launch config variable (after the clock mode's own)",
    )
    p.add_argument(
        "--start-attempts",
        type=int,
        default=3,
        help="relaunch when the recorder subscribed to the encoder stream with incompatible QoS",
    )
    p.add_argument(
        "--batch-size",
        type=int,
        default=None,
        help="samples per stream message (1: per-sample /encoder/sample, /servo/command; > 1: batches on "
        "/encoder/samples, /servo/commands); default the shipped value: 20 in realtime (real_rig.yaml), 50 in lockstep",
    )
    p.add_argument(
        "--realtime-priority",
        type=int,
        default=0,
        help="pd_servo realtime_priority: SCHED_FIFO priority of the servo loop thread (0: normal scheduling)",
    )
    p.add_argument("--config", type=Path, default=CONFIG, help=argparse.SUPPRESS)
    args = p.parse_args(argv)
    if args.batch_size is None:
        args.batch_size = DEFAULT_BATCH[args.clock_mode]
    if args.batch_size < 1:
        p.error("--batch-size must be >= 1")
    basis = args.basis if args.basis != "auto" else ("wall" if args.clock_mode == "realtime" else "sim")

    t_script = time.monotonic()
    domain_id, _lock_fd = acquire_domain(args.domain_id)
    os.environ["ROS_DOMAIN_ID"] = str(domain_id)
    os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    os.environ["PYTHONUNBUFFERED"] = "1"

    from gear_rattle_nodes.launcher import LaunchError, load_config, parse_overrides

    keep = args.out is not None
    out_dir = args.out.resolve() if keep else Path(tempfile.mkdtemp(prefix="rattle_soak_"))
    out_dir.mkdir(parents=True, exist_ok=True)
    bag = out_dir / "bag"
    if bag.exists():
        print(f"soak: {bag} exists (the recorder refuses an existing bag): choose another --out", file=sys.stderr)
        return 2
    overrides = dict(MODE_OVERRIDES[args.clock_mode])
    overrides["batch_size"] = str(args.batch_size)
    if args.batch_size == 1:
        overrides.update(PER_SAMPLE_OVERRIDES[args.clock_mode])
    overrides["realtime_priority"] = str(args.realtime_priority)
    overrides["bag"] = str(bag)
    sample_topic = "/encoder/sample" if args.batch_size == 1 else "/encoder/samples"
    try:
        overrides.update(parse_overrides(args.set))
        config = load_config(args.config, overrides)  # validates and gives module -> launch name
    except LaunchError as exc:
        print(f"soak: {exc}", file=sys.stderr)
        return 2
    module_names = {spec.module: spec.name for spec in config.processes}
    expected = [spec.name for spec in config.processes]

    log(f"domain {domain_id}, clock mode {args.clock_mode}, {args.minutes:g} {basis} min, output {out_dir}")

    interrupted = threading.Event()

    def on_sigint(_signum, _frame):
        if interrupted.is_set():
            log("second interrupt: still stopping the graph, please wait")
        interrupted.set()

    signal.signal(signal.SIGINT, on_sigint)
    signal.signal(signal.SIGTERM, on_sigint)

    def start_graph(bag_path: Path, log_path: Path):
        ov = dict(overrides, bag=str(bag_path))
        cmd = [sys.executable, "-m", "gear_rattle_nodes.cli", "launch", str(args.config)]
        for k, v in ov.items():
            cmd += ["--set", f"{k}={v}"]
        log("launch: " + " ".join(cmd[2:]))
        fh = log_path.open("w", encoding="utf-8")
        # own session: a Ctrl-C on this terminal reaches only this script, which then stops the graph
        proc = subprocess.Popen(
            cmd,
            stdout=fh,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            start_new_session=True,
            env=dict(os.environ),
        )
        smp = RssSampler(proc.pid, module_names, time.monotonic())
        smp.start()
        return proc, smp, fh

    def recorder_qos_race(cl) -> str | None:
        """The recorder subscribed RELIABLE to the best-effort encoder stream: nothing will be recorded."""
        from rclpy.qos import ReliabilityPolicy

        pubs = cl.node.get_publishers_info_by_topic(sample_topic)
        subs = [i for i in cl.node.get_subscriptions_info_by_topic(sample_topic) if i.node_name == "recorder"]
        if (
            pubs
            and subs
            and all(pp.qos_profile.reliability == ReliabilityPolicy.BEST_EFFORT for pp in pubs)
            and any(ss.qos_profile.reliability == ReliabilityPolicy.RELIABLE for ss in subs)
        ):
            return (
                f"recorder subscribed {sample_topic} RELIABLE, the bridge publishes BEST_EFFORT (incompatible "
                "QoS: the recorder saw the topic through a subscriber before the publisher, recorder._subscribe)"
            )
        return None

    client = None
    soak_start = soak_end = None
    sim_start_ns = sim_end_ns = None
    runs: list[dict] = []
    rejections: list[str] = []
    problem = None
    startup_s = None
    start_failures: list[str] = []
    launcher = sampler = None
    launch_log_path = out_dir / "launch.log"
    try:
        client = GraphClient(domain_id)
        for attempt in range(1, args.start_attempts + 1):
            problem = None
            launcher, sampler, launch_log = start_graph(bag, launch_log_path)
            # --- wait for the graph: the service, the bridge's publisher, recorder and analyser subscribed
            t_wait = time.monotonic()
            race = None
            subs = 0
            while not interrupted.is_set() and launcher.poll() is None:
                subs = client.node.count_subscribers(sample_topic)
                pubs = client.node.count_publishers(sample_topic)
                if client.forcing_cli.service_is_ready() and subs >= 2 and pubs >= 1 and client.sim_now_ns() > 0:
                    time.sleep(1.0)  # discovery settles, then check what the recorder asked for
                    race = recorder_qos_race(client)
                    break
                if time.monotonic() - t_wait > 180:
                    problem = f"graph not ready after 180 s (encoder subscribers {subs})"
                    break
                time.sleep(0.2)
            startup_s = time.monotonic() - t_wait
            if launcher.poll() is not None:
                problem = f"launcher exited with {launcher.returncode} during start-up"
            if race is None or interrupted.is_set() or problem is not None:
                break
            start_failures.append(f"attempt {attempt}: {race}")
            log(f"start attempt {attempt}: {race}; restarting the graph")
            sampler.stop_event.set()
            sampler.join(timeout=5.0)
            launcher.send_signal(signal.SIGINT)
            try:
                launcher.wait(timeout=120.0)
            except subprocess.TimeoutExpired:
                problem = "launcher did not exit within 120 s of SIGINT (start-up retry)"
                break
            launch_log.close()
            shutil.copyfile(launch_log_path, out_dir / f"launch_attempt{attempt}.log")
            shutil.rmtree(bag, ignore_errors=True)
            if attempt == args.start_attempts:
                problem = f"{race} in all {attempt} start attempts"
                launcher = None
                break
            with client.lock:  # forget the old graph's state
                client.recorder_sim_ns, client.recorder_status, client.plans = 0, None, {}
                client.servo_status, client.servo_faults, client._fault_pending = None, [], False
            time.sleep(3.0)  # let discovery forget the old endpoints
        if launcher is not None and problem is None and not interrupted.is_set():
            log(f"graph ready after {startup_s:.1f} s; forcing starts")
            time.sleep(1.0)
            soak_target_ns = int(args.minutes * 60e9)
            max_wall_s = 60.0 * (args.max_wall_minutes if args.max_wall_minutes is not None else 3 * args.minutes + 2)
            next_run_after_ns = 0  # sim time after which the next run may be requested
            k = 0
            last_report = 0.0
            while True:
                now_ns = client.sim_now_ns()
                if interrupted.is_set():
                    problem = "interrupted"
                    break
                if launcher.poll() is not None:
                    problem = f"launcher exited with {launcher.returncode} during the soak"
                    break
                if soak_start is not None:
                    if basis == "sim" and now_ns - sim_start_ns >= soak_target_ns:
                        break
                    if basis == "wall" and time.monotonic() - soak_start >= soak_target_ns * 1e-9:
                        break
                    if basis == "sim" and time.monotonic() - soak_start > max_wall_s:
                        problem = (
                            f"wall-time guard: {max_wall_s / 60:.1f} min reached before {args.minutes:g} simulated min"
                        )
                        break
                if client.take_fault() and client.reset_cli.service_is_ready():
                    res = client.call(client.reset_cli, client.ResetFault.Request(node=""))
                    log(f"servo fault ({client.servo_faults[-1]}); reset_fault: {res.message if res else 'no answer'}")
                if now_ns >= next_run_after_ns:
                    req = client.SetForcing.Request(
                        eps_rad=args.eps,
                        phase_rad=PHASES[k % len(PHASES)],
                        rotation_hz=args.rotation_hz,
                        baseline_s=args.baseline_s,
                        ramp_s=args.ramp_s,
                        forcing_s=args.forcing_s,
                        run_id=f"soak{k:03d}",
                    )
                    res = client.call(client.forcing_cli, req)
                    if res is None:
                        problem = "set_forcing: no answer in 20 s"
                        break
                    if res.accepted:
                        if soak_start is None:
                            soak_start = time.monotonic()
                            sampler.rebase(soak_start)
                            sim_start_ns = client.sim_now_ns()
                        runs.append(
                            {
                                "run_id": res.reason,
                                "phase_rad": req.phase_rad,
                                "sim_request_s": now_ns * 1e-9,
                                "wall_s": time.monotonic() - soak_start,
                            }
                        )
                        k += 1
                        # the plan's end time from /forcing/plan (latched); the busy reply says it too
                        end = time.monotonic() + 5.0
                        while time.monotonic() < end:
                            with client.lock:
                                plans = dict(client.plans)
                            if len(plans) >= k:
                                break
                            time.sleep(0.05)
                        ends = sorted(e for _, e in plans.values())
                        next_run_after_ns = (ends[-1] if ends else now_ns + int(10e9)) + int(0.3e9)
                        log(
                            f"run {res.reason} accepted (phase {req.phase_rad:.3f}); plan ends at sim "
                            f"t = {next_run_after_ns * 1e-9:.1f} s"
                        )
                    else:
                        m = re.search(r"runs until t = ([0-9.]+) s", res.reason)
                        if m:
                            next_run_after_ns = int(float(m.group(1)) * 1e9) + int(0.3e9)
                        else:
                            rejections.append(res.reason)
                            problem = f"set_forcing rejected: {res.reason}"
                            break
                if soak_start is not None and time.monotonic() - last_report >= 30.0:
                    last_report = time.monotonic()
                    with client.lock:
                        rs = client.recorder_status
                    wall = time.monotonic() - soak_start
                    sim = (client.sim_now_ns() - sim_start_ns) * 1e-9
                    log(
                        f"soak: wall {wall:6.0f} s, sim {sim:6.0f} s (target {soak_target_ns * 1e-9:.0f} s {basis}); recorder "
                        f"written {rs.datagrams_accepted if rs else '?'}, lost {rs.datagrams_rejected if rs else '?'}, "
                        f"gaps {rs.sequence_gaps if rs else '?'}"
                    )
                time.sleep(0.2)
            if soak_start is not None:
                soak_end = time.monotonic()
                sim_end_ns = client.sim_now_ns()
    finally:
        # --- stop: sampler first (RSS "at the end" = before the shutdown), then SIGINT to the launcher only
        launcher_rc = None
        t_stop = time.monotonic()
        if sampler is not None:
            sampler.stop_event.set()
            sampler.join(timeout=5.0)
        pids_seen = sampler.pids() if sampler is not None else {}
        if launcher is None:
            pass
        elif launcher.poll() is None:
            log(f"SIGINT to the launcher (pid {launcher.pid})")
            launcher.send_signal(signal.SIGINT)
        try:
            launcher_rc = launcher.wait(timeout=180.0) if launcher is not None else None
        except subprocess.TimeoutExpired:
            launcher_rc = None
            problem = (problem + "; " if problem else "") + "launcher did not exit within 180 s of SIGINT"
            log(problem + ": SIGKILL to the processes it started (by pid), then to the launcher")
            for pid in pids_seen:
                if pid != launcher.pid:
                    try:
                        os.kill(pid, signal.SIGKILL)
                    except ProcessLookupError:
                        pass
            launcher.kill()
            launcher.wait()
        stop_s = time.monotonic() - t_stop
        if launcher is not None:
            launch_log.close()
        if client is not None:
            with client.lock:
                rec_status, enc_status, servo_faults = (
                    client.recorder_status,
                    client.encoder_status,
                    list(client.servo_faults),
                )
            client.close()
        else:
            rec_status = enc_status = None
            servo_faults = []
    if launcher is None:
        print(f"soak: could not start the graph: {problem}", file=sys.stderr)
        for line in start_failures:
            print(f"soak:   {line}", file=sys.stderr)
        return 2
    log(f"launcher exited with {launcher_rc} after {stop_s:.1f} s")

    # --- the bag
    parsed = parse_launch_log(launch_log_path.read_text(encoding="utf-8", errors="replace"))
    seq = None
    bag_error = None
    enc = {}
    activity = None
    t_read = time.monotonic()
    try:
        from gear_rattle_analysis.bag.reader import BagReader

        reader = BagReader(bag)
        enc = reader.encoder_samples()  # per sample, from /encoder/sample and/or the batched /encoder/samples
        seq = sequence_stats(enc["sequence"])
        counts = {name: info.message_count for name, info in reader.topics.items()}
        cmd_arr = reader.servo_commands()
        state = cmd_arr["state"]
        activity = {
            "servo_commands": int(len(state)),
            "servo_running_fraction": float(np.mean(state == 1)) if len(state) else 0.0,
            "servo_fault_samples": int(np.count_nonzero(state == 2)),
            "max_abs_torque_nm": float(np.max(np.abs(cmd_arr["torque_nm"]))) if len(state) else 0.0,
            "eccentricity_fits": int(counts.get("/analysis/eccentricity", 0)),
            "measurements": int(counts.get("/analysis/measurement", 0)),
            "predictions": int(counts.get("/analysis/prediction", 0)),
        }
        del cmd_arr, state
    except Exception as exc:  # noqa: BLE001 - report any bag problem as one line
        bag_error = f"{type(exc).__name__}: {exc}"
    read_s = time.monotonic() - t_read

    soak_s = (soak_end - soak_start) if soak_start is not None and soak_end is not None else 0.0
    sim_s = ((sim_end_ns - sim_start_ns) * 1e-9) if sim_start_ns is not None and sim_end_ns is not None else 0.0
    rows = rss_table(sampler.samples, soak_s)
    for name in expected + ["launcher"]:
        if not any(r["process"] == name for r in rows):
            rows.append(
                {
                    "process": name,
                    "pid": None,
                    "samples": 0,
                    "rss_start_mb": float("nan"),
                    "rss_peak_mb": float("nan"),
                    "rss_1min_mb": float("nan"),
                    "rss_end_mb": float("nan"),
                    "slope_last_half_mb_per_min": float("nan"),
                    "cpu_s": float("nan"),
                }
            )
    order = {n: i for i, n in enumerate(["launcher", *expected])}
    rows.sort(key=lambda r: (order.get(r["process"], 99), r["pid"] or 0))

    rec_enc = parsed["recorder_topics"].get(sample_topic)
    rec_all_lost = None
    if parsed["recorder_topics"]:
        rec_all_lost = sum(v["queue"] + v["fault"] + v["gaps"] for v in parsed["recorder_topics"].values())
    elif rec_status is not None:
        rec_all_lost = int(rec_status.datagrams_rejected + rec_status.sequence_gaps)
    rec_enc_lost = (rec_enc["queue"] + rec_enc["fault"] + rec_enc["gaps"]) if rec_enc else None

    hw = enc.get("hardware_stamp_ns") if enc else None
    bag_sim_span_s = float((int(hw[-1]) - int(hw[0])) * 1e-9) if hw is not None and len(hw) > 1 else 0.0

    # --- verdicts
    lost_ok = (
        seq is not None and seq["count"] > 0 and seq["missing"] == 0 and (rec_enc_lost is None or rec_enc_lost == 0)
    )
    slopes = [r["slope_last_half_mb_per_min"] for r in rows if r["samples"] > 0]
    mem_ok = (
        bool(slopes)
        and all(not math.isnan(s) and s < SLOPE_LIMIT_MB_PER_MIN for s in slopes)
        and all(r["samples"] > 0 for r in rows)
    )

    # --- report
    print()
    print("=" * 100)
    print(
        f"SOAK  clock mode {args.clock_mode}, target {args.minutes:g} {'wall' if basis == 'wall' else 'simulated'} min, "
        f"1 kHz nominal, ROS domain {domain_id}"
    )
    print("=" * 100)
    if problem:
        print(f"note: {problem}")
    for line in start_failures:
        print(f"start-up retry: {line}")
    print(f"start-up (launch -> graph ready)      {fmt(startup_s)} s")
    print(f"soak duration, wall                   {soak_s:.1f} s ({soak_s / 60:.2f} min)")
    ratio = sim_s / soak_s if soak_s else float("nan")
    print(
        f"soak duration, simulated (/clock)     {sim_s:.1f} s  (sim/wall {ratio:.3f}: about {1000 * ratio:.0f} "
        f"samples per wall second)"
    )
    print(
        f"shutdown (SIGINT -> launcher exit)    {stop_s:.1f} s;  bag read {read_s:.1f} s;  "
        f"total wall {time.monotonic() - t_script:.1f} s"
    )
    print(
        f"forcing runs requested                {len(runs)} (eps {args.eps:g}, baseline {args.baseline_s:g} s, "
        f"ramp {args.ramp_s:g} s, forcing {args.forcing_s:g} s)"
    )
    print(
        f"servo faults (reset automatically)    {len(servo_faults)}" + (f": {servo_faults[:3]}" if servo_faults else "")
    )
    if bag_error:
        print(f"bag                                   {bag}: {bag_error}")
    else:
        print(f"bag                                   {bag}" + ("" if keep else " (temporary, removed)"))
        print(
            f"encoder samples in the bag            {seq['count']}  ({counts.get(sample_topic, 0)} messages on {sample_topic}; sequence {seq['first']} .. {seq['last']}, "
            f"hardware-stamp span {bag_sim_span_s:.1f} s, {seq['count'] / bag_sim_span_s if bag_sim_span_s else 0:.1f} per sim s)"
        )
        print(
            f"sequence numbers missing              {seq['missing']}  in {seq['gaps']} gap(s), largest {seq['largest_gap']}"
        )
        print(f"duplicates / out-of-order steps       {seq['duplicates']} / {seq['out_of_order']}")
        a = activity
        print(
            f"forcing applied (bag /servo/command)  servo RUNNING in {100 * a['servo_running_fraction']:.1f} % of "
            f"{a['servo_commands']} commands, FAULT in {a['servo_fault_samples']}, max |torque| "
            f"{a['max_abs_torque_nm']:.2f} N m"
        )
        print(
            f"analyser / predictor output (bag)     {a['eccentricity_fits']} eccentricity fits, {a['measurements']} "
            f"measurements, {a['predictions']} predictions"
        )
    if rec_enc is not None:
        print(
            f"recorder, {sample_topic:<27s}{rec_enc['written']} messages written, {rec_enc['queue']} dropped (queue), "
            f"{rec_enc['fault']} lost (fault), {rec_enc['gaps']} missing (DDS sequence gaps)"
        )
        print(f"recorder, all topics lost             {rec_all_lost}")
    elif rec_status is not None:
        print(
            f"recorder (last /recorder/status)      {rec_status.datagrams_accepted} written, {rec_status.datagrams_rejected} "
            f"dropped, {rec_status.sequence_gaps} missing (no end-of-recording summary in the launch log)"
        )
    else:
        print("recorder's lost count                 not available (no summary in the launch log, no status received)")
    if parsed["recorder_bag_line"]:
        print(f"recorder summary                      {parsed['recorder_bag_line']}")
    if enc_status is not None:
        print(
            f"encoder bridge (last /encoder/status) {enc_status.datagrams_accepted} accepted, {enc_status.datagrams_rejected} "
            f"rejected, {enc_status.sequence_gaps} sequence gaps (driver: controller -> bridge; status of up to 1 s "
            f"before the stop, so it may trail the bag by up to ~1000)"
        )
    sc = parsed["sim_controller_exit"]
    if sc:
        keys = [
            k
            for k in (
                "sequence",
                "steps",
                "samples_sent",
                "samples_dropped",
                "deadline_overruns",
                "deadline_resets",
                "deadline_lateness_mean_us",
                "deadline_lateness_max_us",
                "watchdog_trips",
                "commands_stale",
                "send_errors",
            )
            if k in sc
        ]
        print("sim controller exit                   " + ", ".join(f"{k} {fmt(sc[k])}" for k in keys))
    sl = parsed["servo_loop_exit"]
    if sl:
        t = sl["total"]
        drv = sl.get("driver", {})
        print(
            f"servo loop (its own figures)          {sl['ticks']} ticks, {sl['late']} late (> {sl['period_ms']:g} ms); "
            f"kernel arrival -> command sent p50 {t['p50_ms']:.2f} / p99 {t['p99_ms']:.2f} / max {t['max_ms']:.2f} ms "
            f"(socket wait max {sl['socket']['max_ms']:.2f}, compute max {sl['compute']['max_ms']:.2f}, after write max "
            f"{sl['after_write']['max_ms']:.2f} ms)"
        )
        print(
            f"bridge driver at exit                 {drv.get('samples_accepted', 0)} accepted, "
            f"{drv.get('samples_missing', 0)} missing in {drv.get('sequence_gaps', 0)} gap(s) (lost before the "
            f"bridge: controller send / UDP socket), {drv.get('datagrams_rejected', 0)} rejected"
        )
    for line in parsed["killed"] + parsed["exits"]:
        print(f"launch log: {line}")
    print()
    hdr = f"{'process':<10} {'pid':>7} {'n':>5} {'RSS start':>10} {'peak':>9} {'@1 min':>9} {'end':>9} {'slope 2nd half':>15} {'CPU':>8}"
    print(hdr)
    print(f"{'':<10} {'':>7} {'':>5} {'[MB]':>10} {'[MB]':>9} {'[MB]':>9} {'[MB]':>9} {'[MB/min]':>15} {'[s]':>8}")
    print("-" * len(hdr))
    for r in rows:
        print(
            f"{r['process']:<10} {fmt(r['pid']):>7} {r['samples']:>5} {fmt(r['rss_start_mb']):>10} {fmt(r['rss_peak_mb']):>9} "
            f"{fmt(r['rss_1min_mb']):>9} {fmt(r['rss_end_mb']):>9} {fmt(r['slope_last_half_mb_per_min'], 3):>15} "
            f"{fmt(r['cpu_s']):>8}"
        )
    print("-" * len(hdr))
    print(
        "(MB = 10^6 bytes; RSS sampled once per wall second; t = 0 at the first accepted run; slope: least squares over "
        "the samples with t >= half the soak)"
    )
    print(f"launcher exit code: {launcher_rc}")
    print()
    print(
        f"{'PASS' if lost_ok else 'FAIL'}: zero lost samples (bag sequence numbers contiguous: "
        f"{'n/a' if seq is None else seq['missing']} missing; recorder lost on {sample_topic}: {fmt(rec_enc_lost)} messages)"
    )
    worst = max((s for s in slopes if not math.isnan(s)), default=float("nan"))
    print(
        f"{'PASS' if mem_ok else 'FAIL'}: RSS slope over the last half < {SLOPE_LIMIT_MB_PER_MIN:g} MB/min for every "
        f"process (worst {fmt(worst, 3)} MB/min)"
    )

    summary = {
        "clock_mode": args.clock_mode,
        "minutes": args.minutes,
        "basis": basis,
        "domain_id": domain_id,
        "problem": problem,
        "soak_wall_s": soak_s,
        "soak_sim_s": sim_s,
        "shutdown_s": stop_s,
        "total_wall_s": time.monotonic() - t_script,
        "runs": runs,
        "servo_faults": servo_faults,
        "start_failures": start_failures,
        "bag": str(bag),
        "bag_error": bag_error,
        "sequence": seq,
        "bag_hardware_span_s": bag_sim_span_s,
        "activity": activity,
        "recorder_topics": parsed["recorder_topics"],
        "recorder_lost_all_topics": rec_all_lost,
        "sim_controller_exit": sc,
        "servo_loop_exit": parsed["servo_loop_exit"],
        "batch_size": args.batch_size,
        "realtime_priority": args.realtime_priority,
        "launcher_exit_code": launcher_rc,
        "processes": rows,
        "pass_zero_lost": lost_ok,
        "pass_memory_bounded": mem_ok,
        "encoder_status": None
        if enc_status is None
        else {
            "accepted": int(enc_status.datagrams_accepted),
            "rejected": int(enc_status.datagrams_rejected),
            "sequence_gaps": int(enc_status.sequence_gaps),
        },
    }
    if keep:
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2, default=str), encoding="utf-8")
        with (out_dir / "rss.csv").open("w", newline="") as fh:
            w = csv.writer(fh)
            w.writerow(["t_s", "process", "pid", "rss_bytes", "cpu_s"])
            w.writerows(sampler.samples)
        print(f"kept: {out_dir} (bag/, launch.log, rss.csv, summary.json)")
    else:
        shutil.rmtree(out_dir, ignore_errors=True)
    if bag_error or seq is None:
        return 2
    return 0 if (lost_ok and mem_ok) else 1


if __name__ == "__main__":
    sys.exit(main())
