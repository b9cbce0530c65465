"""A launcher process driving the simulated rig through a wire tap, for the supervisor-death tests.

``SupervisedRig`` starts, on loopback and one ROS domain: the simulated rig controller (its own
process, outside the launcher, as a real rig's controller is), a :class:`wire_tap.WireTap` between
it and the PC side, and ``python -m gear_rattle_nodes.launcher supervised_graph.yaml`` (servo process
and forcing generator) as a separate process, so that the tests can kill it.  :func:`stop_report`
reads from the recorded wire what the controller applied after a given instant.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import it_support as support
import psutil
from wire_tap import WireRecord, WireTap

__all__ = ["SUPERVISED_CONFIG", "StopReport", "SupervisedRig", "stop_report"]

SUPERVISED_CONFIG = Path(__file__).resolve().parent / "supervised_graph.yaml"
CONTROLLER_WATCHDOG_MS = 200.0  # real time: the simulated controller's watchdog (a loaded 2-core machine)


class SupervisedRig:
    """Controller + wire tap + launcher process (see the module docstring); ``close()`` ends all by PID."""

    def __init__(self, clock_mode: str, domain_id: int, workdir: Path) -> None:
        self.clock_mode = clock_mode
        self.domain_id = domain_id
        self.workdir = workdir
        self.controller_port = support.free_udp_port()
        self.bridge_port = support.free_udp_port()
        self.key_file = support.grio_key_file(workdir)
        self.tap = WireTap(self.controller_port, self.bridge_port, self.key_file)
        self.controller: subprocess.Popen | None = None
        self.launcher: subprocess.Popen | None = None
        self.children: list[psutil.Process] = []
        self.launch_log = workdir / "launch.log"

    def start(self) -> SupervisedRig:
        lockstep = self.clock_mode == "lockstep"
        args = ["--rig", str(support.SEED_RIG), "--listen", f"127.0.0.1:{self.controller_port}",
                "--peer", f"127.0.0.1:{self.tap.controller_side_port}", "--key-file", str(self.key_file),
                "--clock-mode", self.clock_mode]
        args += ["--publish-clock", "--clock-every", "20"] if lockstep else ["--watchdog-ms", str(CONTROLLER_WATCHDOG_MS)]
        self.controller = support.start_module("gear_rattle_nodes.hardware.sim_controller", args, self.domain_id,
                                               self.workdir / "controller.log")
        overrides = {
            "controller_port": self.tap.pc_side_port, "bridge_port": self.bridge_port,
            "stamp_source": "hardware" if lockstep else "synced", "sim_time": "true" if lockstep else "false",
            "watchdog_timeout_s": "1.0" if lockstep else "0.05", "key_file": str(self.key_file),
        }
        cmd = [sys.executable, "-m", "gear_rattle_nodes.launcher", str(SUPERVISED_CONFIG)]
        for key, value in overrides.items():
            cmd += ["--set", f"{key}={value}"]
        with self.launch_log.open("w") as log:
            self.launcher = subprocess.Popen(cmd, stdout=log, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                             env=support.ros_env(self.domain_id), start_new_session=True)
        end = time.monotonic() + 30.0
        parent = psutil.Process(self.launcher.pid)
        while time.monotonic() < end and len(self.children) < 2 and self.launcher.poll() is None:
            self.children = parent.children(recursive=True)
            time.sleep(0.05)
        assert len(self.children) == 2, support.tail(self.launch_log)
        return self

    def request_run(self) -> None:
        """A one-run forcing request (set_forcing) that keeps the motor driven for the rest of the test."""
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        from gear_rattle_msgs.srv import SetForcing

        with support.ros_context(self.domain_id) as ctx:
            node = rclpy.create_node("supervised_rig_client", context=ctx)
            executor = SingleThreadedExecutor(context=ctx)
            executor.add_node(node)
            try:
                cli = node.create_client(SetForcing, "/forcing_generator/set_forcing")
                assert cli.wait_for_service(timeout_sec=60.0), support.tail(self.launch_log)
                req = SetForcing.Request(eps_rad=0.43, phase_rad=1.0, rotation_hz=1.0, baseline_s=60.0, ramp_s=2.0,
                                         forcing_s=60.0, run_id="supervised")
                fut = cli.call_async(req)
                executor.spin_until_future_complete(fut, timeout_sec=30.0)
                assert fut.done() and fut.result().accepted, fut.result() if fut.done() else "no answer"
            finally:
                executor.shutdown(timeout_sec=1.0)
                node.destroy_node()

    def wait_driving(self, timeout_s: float = 60.0) -> bool:
        end = time.monotonic() + timeout_s
        while time.monotonic() < end:
            if self.tap.driving():
                return True
            time.sleep(0.05)
        return False

    def signal_launcher(self, signum: int) -> int:
        """Send ``signum`` to the launcher (by PID); returns the monotonic time of the kill [ns]."""
        t_ns = time.monotonic_ns()
        os.kill(self.launcher.pid, signum)
        return t_ns

    def wait_children_gone(self, timeout_s: float) -> tuple[list[psutil.Process], int]:
        """(node processes still alive after ``timeout_s``, monotonic time when the last one left [ns])."""
        _gone, alive = psutil.wait_procs(self.children, timeout=timeout_s)
        return alive, time.monotonic_ns()

    def close(self) -> None:
        for proc in self.children:
            try:
                proc.kill()
            except psutil.NoSuchProcess:
                pass
        if self.launcher is not None and self.launcher.poll() is None:
            self.launcher.kill()
        if self.launcher is not None:
            self.launcher.wait(timeout=10)
        if self.controller is not None:
            support.stop_process(self.controller)
        self.tap.close()


@dataclass(frozen=True)
class StopReport:
    """What the wire shows after an instant ``t0_ns``.

    Attributes
    ----------
    last_command : WireRecord or None
        The last TORQUE_COMMAND sent to the controller.
    last_enabled_command : WireRecord or None
        The last command with the motor enabled.
    first_stopped : WireRecord or None
        The first controller datagram after ``t0_ns`` reporting the motor disabled, 0 N m applied.
    last_report : WireRecord or None
        The controller's last sample or STATUS.
    """

    last_command: WireRecord | None
    last_enabled_command: WireRecord | None
    first_stopped: WireRecord | None
    last_report: WireRecord | None

    @property
    def ends_stopped(self) -> bool:
        """The controller's last word: motor disabled, 0 N m applied."""
        rep = self.last_report.controller_report if self.last_report is not None else None
        return rep is not None and not rep[0] and rep[1] == 0.0

    def stopped_by_watchdog(self) -> bool:
        """The first stopped report carries the controller's watchdog latch."""
        rep = self.first_stopped.controller_report if self.first_stopped is not None else None
        return rep is not None and bool(rep[2] & 0x0008)  # StatusBits.WATCHDOG_TRIPPED


def stop_report(records: list[WireRecord], t0_ns: int) -> StopReport:
    commands = [r for r in records if r.is_command]
    reports = [r for r in records if r.controller_report is not None]
    enabled = [r for r in commands if r.msg.enable]
    first_stopped = next((r for r in reports if r.t_ns >= t0_ns and not r.controller_report[0]
                          and r.controller_report[1] == 0.0), None)
    return StopReport(commands[-1] if commands else None, enabled[-1] if enabled else None, first_stopped,
                      reports[-1] if reports else None)
