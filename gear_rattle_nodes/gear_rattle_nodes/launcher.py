"""The suite's own launcher (ROS 2 from pip has no ``launch``): ``./rattle launch CONFIG.yaml``.

A launch config (``gear_rattle_nodes/config/*.yaml``) has three blocks::

    launch:      # launcher settings: name, use_sim_time, shutdown timeouts, safe-stop target
    variables:   # ${name} substitutions used in args and parameters ("auto_port" picks a free UDP port)
    processes:   # one entry per OS process: module, args, nodes, critical, motor
    parameters:  # a ROS parameter file: node_name: {ros__parameters: {...}}

For every process the launcher writes a ROS parameter file holding only that process's nodes
(plus ``use_sim_time``) and starts ``python -m MODULE ARGS --ros-args --params-file FILE``.
Every child runs in its own session (process group), so a terminal Ctrl-C reaches only the
launcher, which then shuts the graph down in a fixed order:

1. the motor process(es) (``motor: true``, the servo) get SIGINT first: the servo writes zero
   torque to the driver before anything else stops and has the controller confirm it;
2. the launcher asks the rig controller itself (``launch.safe_stop``, from the bridge's address,
   through the production driver): it stops the motor if the controller still reports it enabled
   or a torque applied, and says "motor stopped" only on the controller's own report
   (``motor_stop.stop_and_confirm``), else "motor stop NOT confirmed";
3. after ``launch.drain_s`` (observers catch up with their queues) the other nodes get SIGINT
   (recorder included: it closes the bag), escalating to SIGTERM and SIGKILL after
   ``launch.stop_timeout_s``;
4. the rig process (``last: true``, the simulated rig) stops last.

SIGTERM and SIGHUP (the terminal closed) stop the graph like Ctrl-C.  The graph never outlives the
launcher: each child gets SIGTERM when the launcher dies, even by SIGKILL (``PR_SET_PDEATHSIG``,
:class:`~gear_rattle_nodes.diagnostics.DieWithParent`), and the motor processes hold the read end
of a liveness pipe whose EOF stops the servo.

Exit status: 0 after a stop by signal, 3 when a ``critical`` process died (after the same safe
stop), 4 when the controller did not confirm the motor stop, 130 when the shutdown had to kill
something, 2 for a bad config.
"""

from __future__ import annotations

import argparse
import os
import re
import signal
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import yaml

from .diagnostics import SUPERVISOR_FD_ENV, DieWithParent

__all__ = ["LaunchConfig", "LaunchError", "Launcher", "load_config", "main"]

EXIT_CRITICAL = 3
EXIT_CONFIG = 2
EXIT_UNCONFIRMED_STOP = 4

_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}")


class LaunchError(ValueError):
    """A launch config is malformed (one clear line naming the file and the field)."""


@dataclass
class ProcessSpec:
    name: str
    module: str
    args: list[str] = field(default_factory=list)
    nodes: list[str] = field(default_factory=list)
    critical: bool = True
    motor: bool = False
    last: bool = False
    ros_args: bool = True
    env: dict[str, str] = field(default_factory=dict)


@dataclass
class LaunchConfig:
    name: str
    source: Path
    processes: list[ProcessSpec]
    parameters: dict[str, Any]
    variables: dict[str, str]
    use_sim_time: bool = False
    stop_timeout_s: float = 5.0
    motor_stop_timeout_s: float = 2.0
    drain_s: float = 0.0
    safe_stop: dict[str, Any] = field(default_factory=dict)


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _substitute(value: Any, variables: dict[str, str], source: str, where: str) -> Any:
    if isinstance(value, str):
        def repl(match: re.Match) -> str:
            key = match.group(1)
            if key not in variables:
                raise LaunchError(f"{source}: {where}: unknown variable ${{{key}}} (known: {', '.join(variables)})")
            return str(variables[key])

        full = _VAR.fullmatch(value)
        if full:  # a whole-value substitution keeps numbers numbers
            raw = repl(full)
            try:
                return yaml.safe_load(raw) if raw.strip() else raw
            except yaml.YAMLError:
                return raw
        return _VAR.sub(repl, value)
    if isinstance(value, list):
        return [_substitute(v, variables, source, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        return {k: _substitute(v, variables, source, f"{where}.{k}") for k, v in value.items()}
    return value


def load_config(path: str | Path, overrides: dict[str, str] | None = None) -> LaunchConfig:
    """Parse and validate a launch config; ``overrides`` replace entries of ``variables``."""
    path = Path(path)
    source = str(path)
    try:
        data = yaml.safe_load(path.read_text(encoding="utf-8"))
    except OSError as exc:
        raise LaunchError(f"{source}: cannot read: {exc.strerror or exc}") from None
    except yaml.YAMLError as exc:
        raise LaunchError(f"{source}: not valid YAML: {exc}") from None
    if not isinstance(data, dict):
        raise LaunchError(f"{source}: a launch config must be a mapping")
    unknown = set(data) - {"launch", "variables", "processes", "parameters"}
    if unknown:
        raise LaunchError(f"{source}: unknown top-level key(s) {sorted(unknown)}")
    launch = data.get("launch") or {}
    variables = {str(k): v for k, v in (data.get("variables") or {}).items()}
    for key, value in (overrides or {}).items():
        variables[key] = value
    # built-ins
    variables.setdefault("config_dir", str(path.resolve().parent))
    variables.setdefault("repo_root", str(Path(__file__).resolve().parents[2]))
    variables.setdefault("python", sys.executable)
    variables.setdefault("stamp", time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()))  # unique bag names
    for key, value in list(variables.items()):
        if value == "auto_port":
            variables[key] = str(_free_udp_port())
        elif value is None:
            variables[key] = ""
        else:
            variables[key] = str(value)
    # variables may refer to earlier variables
    for _ in range(3):
        for key, value in list(variables.items()):
            if isinstance(value, str) and _VAR.search(value):
                variables[key] = str(_substitute(value, variables, source, f"variables.{key}"))
    procs_raw = data.get("processes")
    if not isinstance(procs_raw, list) or not procs_raw:
        raise LaunchError(f"{source}: 'processes' must be a non-empty list")
    processes: list[ProcessSpec] = []
    seen: set[str] = set()
    known_fields = set(ProcessSpec.__dataclass_fields__)
    for i, raw in enumerate(procs_raw):
        if not isinstance(raw, dict) or "name" not in raw or "module" not in raw:
            raise LaunchError(f"{source}: processes[{i}] needs 'name' and 'module'")
        bad = set(raw) - known_fields
        if bad:
            raise LaunchError(f"{source}: processes[{i}] ({raw['name']}): unknown key(s) {sorted(bad)}")
        raw = _substitute(raw, variables, source, f"processes[{i}]")
        spec = ProcessSpec(**raw)
        spec.args = [str(a) for a in spec.args]
        spec.env = {str(k): str(v) for k, v in spec.env.items()}
        if spec.name in seen:
            raise LaunchError(f"{source}: processes[{i}]: duplicate name {spec.name!r}")
        seen.add(spec.name)
        processes.append(spec)
    params = data.get("parameters") or {}
    if not isinstance(params, dict):
        raise LaunchError(f"{source}: 'parameters' must be a ROS parameter mapping")
    for node, block in params.items():
        if not isinstance(block, dict) or set(block) != {"ros__parameters"}:
            raise LaunchError(f"{source}: parameters.{node}: expected exactly one key 'ros__parameters'")
    params = _substitute(params, variables, source, "parameters")
    return LaunchConfig(
        name=str(launch.get("name", path.stem)),
        source=path,
        processes=processes,
        parameters=params,
        variables=variables,
        use_sim_time=bool(launch.get("use_sim_time", False)),
        stop_timeout_s=float(launch.get("stop_timeout_s", 5.0)),
        motor_stop_timeout_s=float(launch.get("motor_stop_timeout_s", 2.0)),
        drain_s=float(launch.get("drain_s", 0.0)),
        safe_stop=_substitute(dict(launch.get("safe_stop") or {}), variables, source, "launch.safe_stop"),
    )


def ros_environment(domain_id: int | str | None = None) -> dict[str, str]:
    """The environment every ROS process of the suite gets (localhost discovery only)."""
    env = dict(os.environ)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    if domain_id is not None:
        env["ROS_DOMAIN_ID"] = str(domain_id)
    env.setdefault("RMW_IMPLEMENTATION", "rmw_fastrtps_cpp")
    env["PYTHONUNBUFFERED"] = "1"
    env.setdefault("RCUTILS_COLORIZED_OUTPUT", "0")
    return env


class _Child:
    def __init__(self, spec: ProcessSpec, popen: subprocess.Popen) -> None:
        self.spec = spec
        self.popen = popen
        self.threads: list[threading.Thread] = []
        self.reported = False


class Launcher:
    """Start, supervise and stop the processes of one launch config."""

    def __init__(self, config: LaunchConfig, out=None, log_prefix_width: int = 0) -> None:
        self.config = config
        self.out = out or sys.stdout
        self.children: list[_Child] = []
        self._lock = threading.Lock()
        self._stop_reason: str | None = None
        self._critical_failure: str | None = None
        self._tmpdir = tempfile.TemporaryDirectory(prefix="rattle-launch-")
        self._link_w: int | None = None  # write end of the motor processes' liveness pipe
        self.width = log_prefix_width or max(len(p.name) for p in config.processes)

    # ---------------------------------------------------------------- output
    def _write(self, text: str) -> None:
        # a closed terminal (SIGHUP) or a gone reader must not stop the shutdown or the pumps: the
        # children's pipes are drained whatever happens to our own output
        with self._lock:
            try:
                self.out.write(text)
                self.out.flush()
            except (OSError, ValueError):
                pass

    def log(self, text: str) -> None:
        self._write(f"[{'launch':<{self.width}}] {text}\n")

    def _pump(self, name: str, stream) -> None:
        prefix = f"[{name:<{self.width}}] "
        for line in iter(stream.readline, b""):
            self._write(prefix + line.decode("utf-8", "replace").rstrip("\n") + "\n")
        stream.close()

    # ---------------------------------------------------------------- start
    def params_file(self, spec: ProcessSpec) -> Path | None:
        if not spec.ros_args:
            return None
        block: dict[str, Any] = {}
        for node in spec.nodes or [spec.name]:
            params = dict((self.config.parameters.get(node) or {}).get("ros__parameters") or {})
            params.setdefault("use_sim_time", self.config.use_sim_time)
            block[node] = {"ros__parameters": params}
        path = Path(self._tmpdir.name) / f"{spec.name}.params.yaml"
        path.write_text(yaml.safe_dump(block, sort_keys=False), encoding="utf-8")
        return path

    def command(self, spec: ProcessSpec) -> list[str]:
        cmd = [sys.executable, "-m", spec.module, *spec.args]
        pfile = self.params_file(spec)
        if pfile is not None:
            cmd += ["--ros-args", "--params-file", str(pfile)]
        return cmd

    def start(self) -> None:
        """Start every process: own session, SIGTERM when the launcher dies, the motor's liveness pipe.

        Each child asks for ``PR_SET_PDEATHSIG`` = SIGTERM between fork and exec (and exits at once
        if the launcher died before that).  The motor processes also inherit the read end of a
        pipe whose write end only the launcher holds: when the launcher dies, however, the servo
        reads EOF and stops the motor (``diagnostics.SUPERVISOR_FD_ENV``).
        """
        env = ros_environment(os.environ.get("ROS_DOMAIN_ID"))
        die_with_parent = DieWithParent(os.getpid())
        link_r, self._link_w = os.pipe()  # both ends non-inheritable: only pass_fds hands on the read end
        try:
            for spec in self.config.processes:
                self._start_one(spec, env, die_with_parent, link_r)
        finally:
            os.close(link_r)

    def _start_one(self, spec: ProcessSpec, env: dict[str, str], die_with_parent, link_r: int) -> None:
        cmd = self.command(spec)
        child_env = dict(env)
        child_env.update(spec.env)
        pass_fds: tuple[int, ...] = ()
        if spec.motor:
            child_env[SUPERVISOR_FD_ENV] = str(link_r)
            pass_fds = (link_r,)
        popen = subprocess.Popen(
            cmd,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            stdin=subprocess.DEVNULL,
            env=child_env,
            start_new_session=True,
            preexec_fn=die_with_parent,
            pass_fds=pass_fds,
        )
        child = _Child(spec, popen)
        thread = threading.Thread(target=self._pump, args=(spec.name, popen.stdout), daemon=True)
        thread.start()
        child.threads.append(thread)
        self.children.append(child)
        self.log(f"started {spec.name} (pid {popen.pid}{', critical' if spec.critical else ''})")

    # ---------------------------------------------------------------- supervise
    def request_stop(self, reason: str) -> None:
        if self._stop_reason is None:
            self._stop_reason = reason

    def poll(self) -> None:
        for child in self.children:
            code = child.popen.poll()
            if code is None or child.reported:
                continue
            child.reported = True
            if child.spec.critical:
                self._critical_failure = f"critical process {child.spec.name} exited with status {code}"
                self.log(self._critical_failure + ": safe stop")
                self.request_stop(self._critical_failure)
            else:
                self.log(f"process {child.spec.name} exited with status {code} (not critical; the graph goes on)")

    def run(self, stop_event: threading.Event | None = None) -> int:
        """Supervise until Ctrl-C/SIGTERM, a critical death or ``stop_event``; returns the exit status."""
        self.start()
        while self._stop_reason is None:
            if stop_event is not None and stop_event.is_set():
                self.request_stop("stop requested")
                break
            self.poll()
            time.sleep(0.05)
        return self.shutdown()

    # ---------------------------------------------------------------- stop
    def _confirm_motor_stop(self) -> bool:
        """Ask the rig controller whether the motor is stopped; stop it if not; log what it says.

        Talks through the production driver from the bridge's own address (``launch.safe_stop``:
        ``pc_host:pc_port``, free once the servo process has exited; the controller answers only
        there).  Any sample the controller sends while it still reports the motor enabled or a
        torque applied is answered with zero torque and the motor disabled.  Only the controller's
        own report (motor disabled, 0 N m applied) counts as a stopped motor.
        """
        target = self.config.safe_stop
        host, port = target.get("controller_host"), target.get("controller_port")
        if not host or not port:
            self.log("motor stop NOT confirmed: no launch.safe_stop controller address to ask")
            return False
        from .hardware.interface import DriverError, make_driver
        from .motor_stop import MotorStopCheck, stop_and_confirm

        params = {k: v for k, v in target.items() if k not in ("controller_host", "controller_port", "pc_host", "pc_port")}
        try:
            driver = make_driver(str(params.pop("driver", "udp")), controller_host=str(host), controller_port=int(port),
                                 local_host=str(target.get("pc_host") or "127.0.0.1"),
                                 local_port=int(target.get("pc_port") or 0), **params)
            driver.open()
        except (DriverError, TypeError, ValueError) as exc:
            check = MotorStopCheck(False, f"cannot open the driver to {host}:{port}: {exc}")
        else:
            try:
                check = stop_and_confirm(driver)
            finally:
                driver.close()
        if check.commands_sent:
            self.log(f"sent zero torque (motor disabled) to the rig controller {host}:{port} "
                     f"({check.commands_sent} command(s))")
        if check.confirmed:
            self.log(f"motor stopped: confirmed by the rig controller ({check.detail})")
        else:
            self.log(f"motor stop NOT confirmed: {check.detail} ({host}:{port})")
        return check.confirmed

    def _signal(self, child: _Child, sig: int) -> None:
        if child.popen.poll() is None:
            try:
                os.killpg(child.popen.pid, sig)
            except ProcessLookupError:
                pass

    def _wait(self, children: list[_Child], timeout: float) -> list[_Child]:
        deadline = time.monotonic() + timeout
        alive = [c for c in children if c.popen.poll() is None]
        while alive and time.monotonic() < deadline:
            time.sleep(0.02)
            alive = [c for c in alive if c.popen.poll() is None]
        return alive

    def _stop_group(self, children: list[_Child], timeout: float) -> bool:
        """SIGINT, then SIGTERM, then SIGKILL; True when nothing had to be killed."""
        for child in children:
            self._signal(child, signal.SIGINT)
        alive = self._wait(children, timeout)
        clean = not alive
        for child in alive:
            self.log(f"{child.spec.name} did not stop on SIGINT: SIGTERM")
            self._signal(child, signal.SIGTERM)
        alive = self._wait(alive, 2.0)
        for child in alive:
            # the suite's processes dump the stacks of all their threads on SIGUSR1 (faulthandler),
            # so the log says where a hang was; anything else is ended by SIGUSR1's default action
            self.log(f"{child.spec.name} did not stop on SIGTERM: stack dump (SIGUSR1), then SIGKILL")
            self._signal(child, signal.SIGUSR1)
        if alive:
            time.sleep(0.5)
        for child in alive:
            self._signal(child, signal.SIGKILL)
        self._wait(alive, 2.0)
        return clean

    def shutdown(self) -> int:
        self.log(f"shutting down: {self._stop_reason}")
        motors = [c for c in self.children if c.spec.motor]
        lasts = [c for c in self.children if c.spec.last and not c.spec.motor]
        others = [c for c in self.children if c not in motors and c not in lasts]
        clean = True
        # 1. stop the motor first
        motor_dead = any(c.popen.poll() is not None for c in motors)
        confirmed = True
        if motors:
            if motor_dead:
                self.log("the motor process is dead: the launcher stops the motor itself")
            clean &= self._stop_group(motors, self.config.motor_stop_timeout_s)
            confirmed = self._confirm_motor_stop()
        # 2. let the observers (analyser, recorder) work through what they have queued: in lockstep
        #    they may be behind the rig, and messages still in a DDS reader history are lost when
        #    a subscription is destroyed
        if self.config.drain_s > 0 and any(c.popen.poll() is None for c in others):
            self.log(f"draining for {self.config.drain_s:g} s (observers catch up)")
            time.sleep(self.config.drain_s)
        # 3. everything else (recorder closes its bag on SIGINT)
        clean &= self._stop_group(others, self.config.stop_timeout_s)
        # 4. the rig last
        clean &= self._stop_group(lasts, self.config.stop_timeout_s)
        for child in self.children:
            for thread in child.threads:
                thread.join(timeout=1.0)
        if self._link_w is not None:
            os.close(self._link_w)
            self._link_w = None
        self._tmpdir.cleanup()
        if self._critical_failure:
            self.log(f"exit {EXIT_CRITICAL}: {self._critical_failure}")
            return EXIT_CRITICAL
        self.log("all processes stopped" + ("" if clean else " (some had to be killed)"))
        if not confirmed:
            self.log(f"exit {EXIT_UNCONFIRMED_STOP}: the rig controller did not confirm the motor stop")
            return EXIT_UNCONFIRMED_STOP
        return 0 if clean else 130


def parse_overrides(items: list[str]) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        if "=" not in item:
            raise LaunchError(f"--set expects NAME=VALUE, got {item!r}")
        key, value = item.split("=", 1)
        out[key.strip()] = value
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rattle launch", description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", default=str(Path(__file__).resolve().parents[1] / "config" / "sim_rig.yaml"))
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a variable")
    parser.add_argument("--print-config", action="store_true", help="print the resolved processes and exit")
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config, parse_overrides(args.set))
    except LaunchError as exc:
        print(f"rattle launch: {exc}", file=sys.stderr)
        return EXIT_CONFIG
    launcher = Launcher(config)
    if args.print_config:
        for spec in config.processes:
            print(" ".join(launcher.command(spec)))
        return 0

    def on_signal(signum, _frame):
        launcher.request_stop("Ctrl-C" if signum == signal.SIGINT else signal.Signals(signum).name)

    # SIGHUP (the terminal closed) is a stop like Ctrl-C: the graph is shut down in order, never orphaned
    for signum in (signal.SIGINT, signal.SIGTERM, signal.SIGHUP):
        signal.signal(signum, on_signal)
    return launcher.run()


if __name__ == "__main__":
    sys.exit(main())
