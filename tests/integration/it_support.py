"""Helpers of the integration tests: run a launch config in a thread, listen on a domain."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from contextlib import contextmanager
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
SIM_CONFIG = REPO_ROOT / "gear_rattle_nodes" / "config" / "sim_rig.yaml"
MINIMAL_CONFIG = Path(__file__).resolve().parent / "minimal_graph.yaml"
SEED_RIG = REPO_ROOT / "rigs" / "seed_rig.yaml"


def ros_env(domain_id: int, **extra: str) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain_id)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    env.update(extra)
    return env


class GraphRun:
    """A launch config run by :class:`gear_rattle_nodes.launcher.Launcher` in a background thread."""

    def __init__(self, config: Path, overrides: dict[str, str], domain_id: int, log_path: Path) -> None:
        from gear_rattle_nodes.launcher import Launcher, load_config

        self.domain_id = domain_id
        self.config = load_config(config, overrides)
        self.log_path = log_path
        self._log = log_path.open("w", encoding="utf-8")
        self.launcher = Launcher(self.config, out=self._log)
        self.stop_event = threading.Event()
        self.rc: int | None = None
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        self.rc = self.launcher.run(self.stop_event)

    def start(self) -> GraphRun:
        os.environ["ROS_DOMAIN_ID"] = str(self.domain_id)  # the launcher hands its own env to children
        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self._thread.start()
        return self

    def child(self, name: str):
        return next(c for c in self.launcher.children if c.spec.name == name)

    def wait_started(self, timeout_s: float = 30.0) -> None:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end and len(self.launcher.children) < len(self.config.processes):
            time.sleep(0.05)

    def stop(self, timeout_s: float = 60.0) -> int | None:
        self.stop_event.set()
        self._thread.join(timeout=timeout_s)
        self._log.flush()
        return self.rc

    def wait(self, timeout_s: float) -> int | None:
        self._thread.join(timeout=timeout_s)
        return self.rc

    def log_text(self) -> str:
        self._log.flush()
        return self.log_path.read_text(encoding="utf-8", errors="replace")

    def close(self) -> None:
        if self._thread.is_alive():
            self.stop()
        self._log.close()


@contextmanager
def ros_context(domain_id: int):
    import rclpy
    from rclpy.context import Context

    ctx = Context()
    rclpy.init(context=ctx, domain_id=domain_id)
    try:
        yield ctx
    finally:
        if ctx.ok():
            rclpy.shutdown(context=ctx)


class Listener:
    """Collects messages of a few topics on one domain (own context, own spinning thread)."""

    def __init__(self, ctx, topics: dict[str, tuple[type, object]], name: str = "it_listener") -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.node = rclpy.create_node(name, context=ctx)
        self.msgs: dict[str, list] = {t: [] for t in topics}
        for topic, (cls, qos) in topics.items():
            self.node.create_subscription(cls, topic, self.msgs[topic].append, qos)
        self.executor = SingleThreadedExecutor(context=ctx)
        self.executor.add_node(self.node)
        self._stop = False
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while not self._stop:
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - context shut down under us
                return

    def wait_for(self, predicate, timeout_s: float) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if predicate(self.msgs):
                return True
            time.sleep(0.05)
        return predicate(self.msgs)

    def close(self) -> None:
        self._stop = True
        self._thread.join(timeout=2.0)
        self.executor.shutdown(timeout_sec=1.0)
        self.node.destroy_node()


def reliable_qos(depth: int = 1000, latched: bool = True):
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=depth, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL if latched else DurabilityPolicy.VOLATILE)


def grio_key_file(directory: Path) -> Path:
    """The GRIO key file shared by the processes of one test (``directory/grio.key``, owner-only)."""
    from gear_rattle_nodes.hardware.keyfile import create_key_file

    path = directory / "grio.key"
    return path if path.exists() else create_key_file(path)


def start_module(module: str, args: list[str], domain_id: int, log: Path, ros_params: dict | None = None,
                 node_names: list[str] | None = None, env: dict[str, str] | None = None) -> subprocess.Popen:
    """Start ``python -m module args`` (with a ROS parameter file if given) in its own session."""
    cmd = [sys.executable, "-m", module, *args]
    if ros_params is not None:
        import yaml

        pfile = log.with_suffix(".params.yaml")
        pfile.write_text(yaml.safe_dump({n: {"ros__parameters": ros_params.get(n, {})} for n in node_names}))
        cmd += ["--ros-args", "--params-file", str(pfile)]
    fh = log.open("w")
    return subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, env=ros_env(domain_id, **(env or {})),
                            start_new_session=True)


def free_udp_port() -> int:
    """A UDP port on loopback that is free now (bound and released)."""
    import socket

    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def start_servo_process(domain_id: int, log: Path, controller_port: int, bridge_port: int,
                        bridge: dict | None = None, servo: dict | None = None) -> subprocess.Popen:
    """The production servo process (encoder_bridge + pd_servo, seed rig) on loopback against a
    controller at ``controller_port``; ``bridge`` / ``servo`` add or override node parameters."""
    return start_module(
        "gear_rattle_nodes.servo_process", [], domain_id, log,
        {"encoder_bridge": {"controller_port": controller_port, "local_port": bridge_port, "stamp_source": "synced",
                            **(bridge or {})},
         "pd_servo": {"rig_file": str(SEED_RIG), **(servo or {})}},
        ["encoder_bridge", "pd_servo"], env={"GRIO_KEY_FILE": str(grio_key_file(log.parent))},
    )


def publish_one_run_plan(pub, node, plan_id: str, run_id: str, forcing_s: float, lead_ns: int,
                         wait_subscriber_s: float = 20.0) -> None:
    """Publish a one-run forcing plan (eps 0.3, 1 s baseline and ramp) starting ``lead_ns`` from now,
    once the servo subscribes (or after ``wait_subscriber_s``)."""
    import time

    from std_msgs.msg import String

    from gear_rattle_analysis.motion import RunSchedule
    from gear_rattle_analysis.plan import ForcingPlan

    end = time.monotonic() + wait_subscriber_s
    while pub.get_subscription_count() < 1 and time.monotonic() < end:
        time.sleep(0.05)
    now = node.get_clock().now().nanoseconds
    run = RunSchedule(0.3, 0.0, 1.0, forcing_s, 1.0, forcing_s, run_id)
    pub.publish(String(data=ForcingPlan(plan_id, now + lead_ns, (run,), 1.0, 1.0).to_json()))


def start_realtime_sim_controller(controller_port: int, bridge_port: int, domain_id: int, log: Path,
                                  extra_args: tuple[str, ...] = ()) -> subprocess.Popen:
    """The simulated rig's I/O controller in real time on loopback (seed rig, 200 ms watchdog)."""
    return start_module(
        "gear_rattle_nodes.hardware.sim_controller",
        ["--rig", str(SEED_RIG), "--listen", f"127.0.0.1:{controller_port}", "--peer", f"127.0.0.1:{bridge_port}",
         "--key-file", str(grio_key_file(log.parent)), "--clock-mode", "realtime", "--watchdog-ms", "200", *extra_args],
        domain_id, log,
    )


def stop_process(proc: subprocess.Popen, sig=None, timeout_s: float = 15.0) -> int:
    import signal

    if proc.poll() is None:
        os.killpg(proc.pid, sig or signal.SIGINT)
    try:
        return proc.wait(timeout=timeout_s)
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        return proc.wait()


def tail(path: Path, n: int = 40) -> str:
    try:
        return "\n".join(path.read_text(errors="replace").splitlines()[-n:])
    except OSError:
        return ""


__all__ = ["GraphRun", "Listener", "ros_context", "reliable_qos", "start_module", "stop_process", "tail"]
