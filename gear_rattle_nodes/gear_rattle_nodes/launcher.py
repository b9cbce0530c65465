"""The suite's own launcher (ROS 2 from pip has no ``launch``): ``./rattle launch CONFIG.yaml``.

A launch config (``gear_rattle_nodes/config/*.yaml``) has three blocks::

    launch:      # launcher settings: name, use_sim_time, shutdown timeouts, safe-stop target
    variables:   # ${name} substitutions used in args and parameters ("auto_port" picks a free UDP port,
                 #   "auto_key_file" makes a fresh owner-only GRIO key file, removed at exit; "required" has
                 #   no default: --set NAME=VALUE must give it)
    processes:   # one entry per OS process: module, args, nodes, critical, motor
    parameters:  # a ROS parameter file: node_name: {ros__parameters: {...}}
    view:        # optional: the Foxglove view process (enabled, host, port, allow_control: false, sched_idle,
                 #   message_backlog); --view adds it

For every process the launcher writes a ROS parameter file holding only that process's nodes
(plus ``use_sim_time``) and starts ``python -m MODULE ARGS --ros-args --params-file FILE``.
Every child runs in its own session (process group), so a terminal Ctrl-C reaches only the
launcher, which then shuts the graph down in a fixed order:

1. the motor process(es) (``motor: true``, the servo) get SIGINT first: the servo writes zero
   torque to the driver before anything else stops and has the controller confirm it;
2. the launcher asks the rig controller itself (``launch.safe_stop``, from the bridge's address,
   through the production driver): it stops the motor if the controller still reports it enabled
   or a torque applied, and says "motor stopped" only on the controller's own report
   (``hardware.motor_stop.stop_motor``), else "motor stop NOT confirmed";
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
import math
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

from gear_rattle_analysis.errors import BadInputError, read_input_text

from .diagnostics import SUPERVISOR_FD_ENV, DieWithParent

__all__ = ["LaunchConfig", "LaunchError", "Launcher", "ProcessSpec", "load_config", "main", "parse_overrides"]

EXIT_CRITICAL = 3
EXIT_CONFIG = 2
EXIT_UNCONFIRMED_STOP = 4

_VAR = re.compile(r"\$\{([A-Za-z_][A-Za-z0-9_]*)\}")


class LaunchError(BadInputError, ValueError):
    """A launch config or a ``--set`` override is malformed: one line naming the file, the field and the value.

    ``"<source>: field '<field>' = <value>: <reason>"``; ``source`` is the config file or ``option --set``.
    """

    def __init__(self, source: object, field_name: str, value: Any, reason: str) -> None:
        super().__init__(source, field_name, value, reason)


@dataclass
class ProcessSpec:
    """One OS process of a launch config (``processes[i]``)."""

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
    """A validated launch config: processes, ROS parameters, resolved variables and launcher settings."""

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


# bounds on a launch config: a regular file of UTF-8 YAML of at most this size, resolved values of at most
# MAX_VALUE_CHARS (a chain of ${a}${a} doubling per variable would otherwise grow without bound)
MAX_CONFIG_BYTES = 1 << 20
MAX_VALUE_CHARS = 1 << 16
# settings of the ``launch:`` block: name -> (type, default); timeouts in [0, MAX_TIMEOUT_S] s
_LAUNCH_KEYS: dict[str, tuple[type, Any]] = {
    "name": (str, None), "use_sim_time": (bool, False), "stop_timeout_s": (float, 5.0),
    "motor_stop_timeout_s": (float, 2.0), "drain_s": (float, 0.0), "safe_stop": (dict, None),
}
REQUIRED = "required"
"""A variable declared ``NAME: required`` has no default: the launch is refused unless ``--set NAME=VALUE`` gives it."""
_SAFE_STOP_KEYS = ("controller_host", "controller_port", "pc_host", "pc_port", "key_file")
MAX_TIMEOUT_S = 3600.0
_BUILTIN_VARIABLES = ("config_dir", "repo_root", "python", "stamp")
_MODULE = re.compile(r"[A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*")
# values the nodes refuse, checked by name in variables (--set) and in parameters before any node starts:
# name -> (test, what is expected); a name ending in "_port" is a UDP port
_CHOICES = {"stamp_source": ("hardware", "synced", "receipt"), "clock_mode": ("lockstep", "realtime")}


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_number(value: Any) -> bool:
    return (_is_int(value) or isinstance(value, float)) and math.isfinite(value)


def _node_rule(name: str) -> tuple[Any, str] | None:
    """The check a node applies to a parameter or variable called ``name``, or None."""
    if name.endswith("_port"):
        return (lambda v: _is_int(v) and 1 <= v <= 65535), "a UDP port, a whole number in [1, 65535]"
    if name in _CHOICES:
        return (lambda v: v in _CHOICES[name]), "one of " + ", ".join(_CHOICES[name])
    if name == "watchdog_timeout_s":
        return (lambda v: _is_number(v) and v > 0), "a finite time > 0 s"
    if name in ("clock_every", "batch_size", "stream_depth"):
        return (lambda v: _is_int(v) and v >= 1), "a whole number >= 1"
    return None


def _check_node_value(source: object, where: str, name: str, value: Any) -> None:
    rule = _node_rule(name)
    if rule is not None and not rule[0](value):
        raise LaunchError(source, where, value, f"expected {rule[1]}")
    if isinstance(value, float) and not math.isfinite(value):
        raise LaunchError(source, where, value, "must be finite")


def _as_yaml_scalar(text: str) -> Any:
    """A substituted or overriding value as the YAML scalar it spells (numbers stay numbers)."""
    if not text.strip():
        return text
    try:
        value = yaml.safe_load(text)
    except yaml.YAMLError:
        return text
    return value if isinstance(value, str | int | float | bool) else text


def _free_udp_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _substitute(value: Any, variables: dict[str, str], source: str, where: str) -> Any:
    """``value`` with every ``${name}`` replaced by its (resolved) variable; a whole-value substitution
    keeps numbers numbers.  Raises LaunchError for an unknown variable."""
    if isinstance(value, str):
        def repl(match: re.Match) -> str:
            key = match.group(1)
            if key not in variables:
                raise LaunchError(source, where, value, f"unknown variable ${{{key}}} (known: {', '.join(variables)})")
            return str(variables[key])

        full = _VAR.fullmatch(value)
        if full:
            return _as_yaml_scalar(repl(full))
        return _VAR.sub(repl, value)
    if isinstance(value, list):
        return [_substitute(v, variables, source, f"{where}[{i}]") for i, v in enumerate(value)]
    if isinstance(value, dict):
        return {k: _substitute(v, variables, source, f"{where}.{k}") for k, v in value.items()}
    return value


def _resolve_variables(variables: dict[str, str], source: str) -> dict[str, str]:
    """Variables that refer to others, resolved in dependency order; a cycle or an unknown name is refused."""
    deps = {key: set(_VAR.findall(value)) for key, value in variables.items()}
    for key, names in deps.items():
        unknown = sorted(names - set(variables))
        if unknown:
            raise LaunchError(source, f"variables.{key}", variables[key],
                              f"unknown variable ${{{unknown[0]}}} (known: {', '.join(variables)})")
    resolved: dict[str, str] = {}
    pending = dict(deps)
    while pending:
        ready = [key for key, names in pending.items() if names <= resolved.keys()]
        if not ready:
            raise LaunchError(source, f"variables.{min(pending)}", variables[min(pending)],
                              "substitution cycle: " + _cycle(min(pending), pending))
        for key in ready:
            value = _VAR.sub(lambda m: resolved[m.group(1)], variables[key])
            if len(value) > MAX_VALUE_CHARS:
                raise LaunchError(source, f"variables.{key}", variables[key],
                                  f"resolves to more than {MAX_VALUE_CHARS} characters")
            resolved[key] = value
            del pending[key]
    return resolved


def _cycle(start: str, pending: dict[str, set[str]]) -> str:
    """``${a} -> ${b} -> ${a}``: a cycle through unresolved variables, found from ``start``."""
    path = [start]
    while True:
        nxt = min(n for n in pending[path[-1]] if n in pending)
        if nxt in path:
            loop = path[path.index(nxt):] + [nxt]
            return " -> ".join(f"${{{k}}}" for k in loop)
        path.append(nxt)


def _override(name: str, value: Any, declared: dict[str, Any], source: str) -> str:
    """An override (``--set NAME=VALUE``) checked against the config's own value of NAME: the same type
    (a number for a number, a bool for a bool, a port for ``auto_port``), finite, and what a node accepts."""
    where = "option --set"
    if name not in declared and name not in _BUILTIN_VARIABLES:
        raise LaunchError(where, name, value, f"not a variable of {source} (known: {', '.join(declared)})")
    if isinstance(value, bool):
        text = "true" if value else "false"
    else:
        text = str(value)
    parsed = _as_yaml_scalar(text)
    old = declared.get(name)
    if old == REQUIRED:
        if not text.strip():
            raise LaunchError(where, name, value, "expected a value (the config requires it)")
        _check_node_value(where, name, name, parsed)
        return text
    if old == "auto_port":
        if parsed != "auto_port" and not (_is_int(parsed) and 1 <= parsed <= 65535):
            raise LaunchError(where, name, value, "expected auto_port or a UDP port in [1, 65535]")
        return text
    if isinstance(old, bool) and not isinstance(parsed, bool):
        raise LaunchError(where, name, value, f"expected true or false, as the config's {name}: {old}")
    if _is_int(old) and not _is_int(parsed):
        raise LaunchError(where, name, value, f"expected a whole number, as the config's {name}: {old}")
    if isinstance(old, float) and not (_is_int(parsed) or isinstance(parsed, float)):
        raise LaunchError(where, name, value, f"expected a number, as the config's {name}: {old}")
    if _is_int(parsed) or isinstance(parsed, float):
        if not math.isfinite(parsed):
            raise LaunchError(where, name, value, "must be finite")
        if _is_number(old) and old >= 0 and parsed < 0:
            raise LaunchError(where, name, value, f"must be >= 0, as the config's {name}: {old}")
    _check_node_value(where, name, name, parsed)
    return text


def _read_config(path: Path, source: str) -> dict:
    """The parsed YAML mapping of a launch config: a regular file of bounded size, UTF-8."""
    text = read_input_text(path, MAX_CONFIG_BYTES, lambda *fact: LaunchError(source, *fact))
    try:
        data = yaml.safe_load(text)
    except yaml.YAMLError as exc:
        mark = getattr(exc, "problem_mark", None)
        where = f" (line {mark.line + 1})" if mark is not None else ""
        raise LaunchError(source, "<file>", path.name, f"not valid YAML{where}") from None
    except (RecursionError, ValueError):  # nesting beyond the parser's stack, a number beyond int's digits
        raise LaunchError(source, "<file>", path.name, "not a launch config YAML (nested too deeply or unparsable)") from None
    if not isinstance(data, dict):
        raise LaunchError(source, "<top>", type(data).__name__, "a launch config must be a mapping")
    unknown = sorted(str(k) for k in set(data) - {"launch", "variables", "processes", "parameters", "view"})
    if unknown:
        raise LaunchError(source, unknown[0], data.get(unknown[0]),
                          "unknown top-level key (known: launch, variables, processes, parameters, view)")
    return data


def _declared_variables(data: dict, source: str) -> dict[str, Any]:
    raw = data.get("variables")
    if raw is None:
        return {}
    if not isinstance(raw, dict):
        raise LaunchError(source, "variables", raw, "expected a mapping of name: value")
    for key, value in raw.items():
        if not isinstance(key, str) or not _VAR.fullmatch("${" + key + "}"):
            raise LaunchError(source, f"variables.{key}", value, "a variable name is a letter or _ then letters, digits, _")
        if value is not None and not isinstance(value, str | int | float | bool):
            raise LaunchError(source, f"variables.{key}", value, "expected a single value (string, number, bool)")
    return raw


def _variables(path: Path, declared: dict[str, Any], overrides: dict[str, Any], source: str) -> dict[str, str]:
    variables = dict(declared)
    for key, value in overrides.items():
        variables[key] = _override(key, value, declared, source)
    variables.setdefault("config_dir", str(path.resolve().parent))
    variables.setdefault("repo_root", str(Path(__file__).resolve().parents[2]))
    variables.setdefault("python", sys.executable)
    variables.setdefault("stamp", time.strftime("%Y%m%dT%H%M%SZ", time.gmtime()))  # unique bag names
    for key, value in list(variables.items()):
        if value == "auto_port":
            variables[key] = str(_free_udp_port())
        elif value == "auto_key_file":  # a fresh owner-only GRIO key for the simulated rig
            from gear_rattle_nodes.hardware.keyfile import create_temporary_key_file

            variables[key] = str(create_temporary_key_file())
        elif value is None:
            variables[key] = ""
        elif value == REQUIRED:
            raise LaunchError(source, f"variables.{key}", value, f"no value: give it with --set {key}=VALUE")
        else:
            variables[key] = str(value)
    return _resolve_variables(variables, source)


def _list_of(source: str, where: str, value: Any, what: str, item_ok) -> list:
    if value is None:
        return []
    if not isinstance(value, list):
        raise LaunchError(source, where, value, f"expected a list of {what}")
    for j, item in enumerate(value):
        if not item_ok(item):
            raise LaunchError(source, f"{where}[{j}]", item, f"expected {what}")
    return value


def _process(i: int, raw: Any, variables: dict[str, str], source: str) -> ProcessSpec:
    where = f"processes[{i}]"
    if not isinstance(raw, dict) or "name" not in raw or "module" not in raw:
        raise LaunchError(source, where, raw, "needs 'name' and 'module'")
    known = set(ProcessSpec.__dataclass_fields__)
    bad = sorted(str(k) for k in set(raw) - known)
    if bad:
        raise LaunchError(source, f"{where}.{bad[0]}", raw.get(bad[0]),
                          f"unknown key (known: {', '.join(ProcessSpec.__dataclass_fields__)})")
    raw = _substitute(raw, variables, source, where)
    name, module = raw["name"], raw["module"]
    if not isinstance(name, str) or not name.strip():
        raise LaunchError(source, f"{where}.name", name, "expected a non-empty string")
    if not isinstance(module, str) or not _MODULE.fullmatch(module):
        raise LaunchError(source, f"{where}.module", module, "expected a Python module name (a.b.c)")
    scalar = lambda v: isinstance(v, str | int | float | bool)  # noqa: E731
    args = _list_of(source, f"{where}.args", raw.get("args"), "command-line words (strings or numbers)", scalar)
    nodes = _list_of(source, f"{where}.nodes", raw.get("nodes"), "node names (strings)",
                     lambda v: isinstance(v, str) and bool(v.strip()))
    flags = {}
    for key in ("critical", "motor", "last", "ros_args"):
        if key in raw and not isinstance(raw[key], bool):
            raise LaunchError(source, f"{where}.{key}", raw[key], "expected true or false")
        if key in raw:
            flags[key] = raw[key]
    env = raw.get("env") or {}
    if not isinstance(env, dict) or not all(isinstance(k, str) and scalar(v) for k, v in env.items()):
        raise LaunchError(source, f"{where}.env", env, "expected a mapping of NAME: value")
    return ProcessSpec(name=name, module=module, args=[str(a) for a in args], nodes=list(nodes),
                       env={k: str(v) for k, v in env.items()}, **flags)


def _check_parameter_values(source: str, where: str, block: Any) -> None:
    if isinstance(block, dict):
        for key, value in block.items():
            if isinstance(value, dict | list):
                _check_parameter_values(source, f"{where}.{key}", value)
            else:
                _check_node_value(source, f"{where}.{key}", str(key), value)
    elif isinstance(block, list):
        for value in block:
            if isinstance(value, float) and not math.isfinite(value):
                raise LaunchError(source, where, value, "must be finite")


def _parameters(data: dict, variables: dict[str, str], source: str) -> dict[str, Any]:
    params = data.get("parameters") or {}
    if not isinstance(params, dict):
        raise LaunchError(source, "parameters", params, "expected a ROS parameter mapping node: {ros__parameters: ...}")
    for node, block in params.items():
        if not isinstance(block, dict) or set(block) != {"ros__parameters"}:
            raise LaunchError(source, f"parameters.{node}", block, "expected exactly one key 'ros__parameters'")
        if not isinstance(block["ros__parameters"], dict | type(None)):
            raise LaunchError(source, f"parameters.{node}.ros__parameters", block["ros__parameters"],
                              "expected a mapping of parameter: value")
    params = _substitute(params, variables, source, "parameters")
    _check_parameter_values(source, "parameters", params)
    return params


def _launch_settings(data: dict, path: Path, variables: dict[str, str], source: str) -> dict[str, Any]:
    launch = data.get("launch")
    launch = {} if launch is None else launch
    if not isinstance(launch, dict):
        raise LaunchError(source, "launch", launch, "expected a mapping of launcher settings")
    settings: dict[str, Any] = {}
    for key, value in launch.items():
        if key not in _LAUNCH_KEYS:
            raise LaunchError(source, f"launch.{key}", value, f"unknown key (known: {', '.join(_LAUNCH_KEYS)})")
        kind = _LAUNCH_KEYS[key][0]
        if kind is float:
            if not (_is_number(value) and 0.0 <= value <= MAX_TIMEOUT_S):
                raise LaunchError(source, f"launch.{key}", value, f"expected a time in [0, {MAX_TIMEOUT_S:g}] s")
            value = float(value)
        elif value is not None and not isinstance(value, kind):
            raise LaunchError(source, f"launch.{key}", value, f"expected a {kind.__name__}")
        settings[key] = value
    safe_stop = _substitute(dict(settings.pop("safe_stop", None) or {}), variables, source, "launch.safe_stop")
    for key, value in safe_stop.items():
        if key not in _SAFE_STOP_KEYS:
            raise LaunchError(source, f"launch.safe_stop.{key}", value, f"unknown key (known: {', '.join(_SAFE_STOP_KEYS)})")
        if value not in (None, ""):
            if key.endswith("_host") and not isinstance(value, str):
                raise LaunchError(source, f"launch.safe_stop.{key}", value, "expected a host name or address")
            _check_node_value(source, f"launch.safe_stop.{key}", key, value)
    settings["safe_stop"] = safe_stop
    settings["name"] = settings.get("name") or path.stem
    return settings


_VIEW_KEYS = {"enabled": bool, "host": str, "port": int, "allow_control": bool, "sched_idle": bool,
              "message_backlog": int}


def _view_process(data: dict, variables: dict[str, str], source: str, force: bool) -> ProcessSpec | None:
    """The view process of a ``view:`` section (or of ``--view`` alone), None when it is off."""
    raw = data.get("view")
    raw = {} if raw is None else raw
    if not isinstance(raw, dict):
        raise LaunchError(source, "view", raw, f"expected a mapping ({', '.join(_VIEW_KEYS)})")
    view = _substitute(dict(raw), variables, source, "view")
    for key, value in view.items():
        kind = _VIEW_KEYS.get(key)
        if kind is None:
            raise LaunchError(source, f"view.{key}", value, f"unknown key (known: {', '.join(_VIEW_KEYS)})")
        if kind is int and isinstance(value, str) and value.strip().isdigit():
            value = view[key] = int(value)
        if kind is bool and isinstance(value, str) and value.lower() in ("true", "false"):
            value = view[key] = value.lower() == "true"
        if not isinstance(value, kind) or (kind is int and isinstance(value, bool)):
            raise LaunchError(source, f"view.{key}", value, f"expected a {kind.__name__}")
    if view.get("allow_control", False):
        raise LaunchError(source, "view.allow_control", True,
                          "the view is read-only: nothing that moves the rig can be done through it")
    port = view.get("port", 8765)
    if not 0 <= port <= 65535:
        raise LaunchError(source, "view.port", port, "expected a TCP port in [0, 65535] (0 = any free port)")
    backlog = view.get("message_backlog")
    if backlog is not None and backlog < 1:
        raise LaunchError(source, "view.message_backlog", backlog, "expected at least 1 message per client")
    if not (force or view.get("enabled", False)):
        return None
    args = ["--host", str(view.get("host", "127.0.0.1")), "--port", str(port)]
    if variables.get("rig_file"):
        args += ["--rig-file", variables["rig_file"]]
    if variables.get("observer_nice"):
        args += ["--nice", variables["observer_nice"]]
    if view.get("sched_idle", False):
        args.append("--sched-idle")
    if backlog is not None:
        args += ["--message-backlog", str(backlog)]
    return ProcessSpec(name="view", module="gear_rattle_nodes.view", args=args, nodes=["view"], critical=False)


def load_config(path: str | Path, overrides: dict[str, Any] | None = None, view: bool = False) -> LaunchConfig:
    """Parse and validate a launch config; ``overrides`` replace entries of ``variables``.

    Everything is checked before any process starts: the file (a regular file of UTF-8 YAML), every
    block's type, the variables (no unknown name, no cycle), the overrides (a variable of the config,
    the type of its configured value, finite, not negative where the configured value is not) and the
    values the nodes refuse (UDP ports in [1, 65535], ``watchdog_timeout_s`` > 0, the enumerations
    ``stamp_source`` and ``clock_mode``, whole ``batch_size``, ``stream_depth``, ``clock_every`` >= 1).
    The ``view:`` section (or ``view=True``, ``--view``) adds the Foxglove view process ``view``.

    Raises
    ------
    LaunchError
        One line naming the file (or ``option --set``), the field and the value.
    """
    path = Path(path)
    source = str(path)
    data = _read_config(path, source)
    variables = _variables(path, _declared_variables(data, source), dict(overrides or {}), source)
    try:
        procs_raw = data.get("processes")
        if not isinstance(procs_raw, list) or not procs_raw:
            raise LaunchError(source, "processes", procs_raw, "expected a non-empty list of processes")
        processes: list[ProcessSpec] = []
        for i, raw in enumerate(procs_raw):
            spec = _process(i, raw, variables, source)
            if any(p.name == spec.name for p in processes):
                raise LaunchError(source, f"processes[{i}].name", spec.name, "duplicate process name")
            processes.append(spec)
        view_spec = _view_process(data, variables, source, view)
        if view_spec is not None and not any(p.name == view_spec.name for p in processes):
            processes.append(view_spec)
        params = _parameters(data, variables, source)
        settings = _launch_settings(data, path, variables, source)
    except RecursionError:
        raise LaunchError(source, "<file>", path.name, "nested too deeply") from None
    return LaunchConfig(source=path, processes=processes, parameters=params, variables=variables, **settings)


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
        pipe whose write end only the launcher holds: however the launcher dies, the servo reads
        EOF and stops the motor (``diagnostics.SUPERVISOR_FD_ENV``).  All children are forked
        before the threads that pump their output start (no other thread of the launcher runs
        while a child is between fork and exec).

        The kernel ties ``PR_SET_PDEATHSIG`` to the starting *thread*: call this (or :meth:`run`)
        from a thread that lives until :meth:`shutdown` has returned.
        """
        env = ros_environment(os.environ.get("ROS_DOMAIN_ID"))
        die_with_parent = DieWithParent(os.getpid())
        link_r, self._link_w = os.pipe()  # both ends non-inheritable: only pass_fds hands on the read end
        try:
            for spec in self.config.processes:
                self.children.append(_Child(spec, self._spawn(spec, env, die_with_parent, link_r)))
        finally:
            os.close(link_r)
            for child in self.children:
                thread = threading.Thread(target=self._pump, args=(child.spec.name, child.popen.stdout), daemon=True)
                thread.start()
                child.threads.append(thread)
                critical = ", critical" if child.spec.critical else ""
                self.log(f"started {child.spec.name} (pid {child.popen.pid}{critical})")

    def _spawn(self, spec: ProcessSpec, env: dict[str, str], die_with_parent, link_r: int) -> subprocess.Popen:
        cmd = self.command(spec)
        child_env = dict(env)
        child_env.update(spec.env)
        pass_fds: tuple[int, ...] = ()
        if spec.motor:
            child_env[SUPERVISOR_FD_ENV] = str(link_r)
            pass_fds = (link_r,)
        return subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                env=child_env, start_new_session=True, preexec_fn=die_with_parent, pass_fds=pass_fds)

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
        """Have the rig controller confirm the motor stop; stop it if needed; log what it says.

        :func:`gear_rattle_nodes.hardware.motor_stop.stop_motor` opens an authenticated session of
        its own from the bridge's address (``launch.safe_stop``: ``pc_host:pc_port``, free once the
        servo process has exited; the controller answers only there; the shared key file
        ``key_file``), sends zero torque with the motor disabled and reads the controller's answer.
        Only the controller's own report (motor disabled, 0 N m applied) counts as a stopped motor.
        """
        target = self.config.safe_stop
        host, port = target.get("controller_host"), target.get("controller_port")
        if not host or not port:
            self.log("motor stop NOT confirmed: no launch.safe_stop controller address to ask")
            return False
        from .hardware.motor_stop import stop_motor
        from .servo_stop import describe_state

        try:
            report = stop_motor(str(host), int(port), str(target.get("pc_host") or "127.0.0.1"),
                                int(target.get("pc_port") or 0), str(target.get("key_file") or ""))
        except Exception as exc:  # noqa: BLE001 - the stop check must not raise
            self.log(f"motor stop NOT confirmed: cannot talk to the rig controller {host}:{port}: {exc}")
            return False
        if report.commands_sent:
            self.log(f"sent zero torque (motor disabled) to the rig controller {host}:{port} "
                     f"({report.commands_sent} command(s))")
        if report.confirmed:
            _stopped, text = describe_state(int(report.status), float(report.applied_torque_nm))
            self.log(f"motor stopped: confirmed by the rig controller ({text})")
        else:
            self.log(f"motor stop NOT confirmed: {report.summary().removeprefix('NOT confirmed: ')} ({host}:{port})")
        return report.confirmed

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
    """``["NAME=VALUE", ...]`` (the ``--set`` options) as a mapping; raises LaunchError for an item without ``=``
    or with an empty name."""
    out: dict[str, str] = {}
    for item in items:
        key, sep, value = item.partition("=")
        if not sep or not key.strip():
            raise LaunchError("option --set", "--set", item, "expected NAME=VALUE")
        out[key.strip()] = value
    return out


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="rattle launch", description=__doc__.splitlines()[0])
    parser.add_argument("config", nargs="?", default=str(Path(__file__).resolve().parents[1] / "config" / "sim_rig.yaml"))
    parser.add_argument("--set", action="append", default=[], metavar="NAME=VALUE", help="override a variable")
    parser.add_argument("--print-config", action="store_true", help="print the resolved processes and exit")
    parser.add_argument("--view", action="store_true",
                        help="add the Foxglove view process (the config's view: section, default 127.0.0.1:8765)")
    args = parser.parse_args(argv)
    try:
        config = load_config(args.config, parse_overrides(args.set), view=args.view)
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
