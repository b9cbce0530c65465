"""The rclpy-free runner of tests/analysis: a pytest subprocess in which ROS cannot be imported.

The subprocess installs an import blocker before anything else runs, drops the ROS variables and
the workspace's Python path from its environment, checks that ``import rclpy`` fails there, then
runs pytest on the given targets (node ids or arguments, handed over in a file: a long selection
does not fit on a command line).  ``tests/conftest.py`` starts it as soon as the session's tests
are collected, so the ROS-free tests run beside the ROS session on the machine's other core;
``test_analysis_without_ros.py`` waits for it and reports its result.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile
import textwrap
from dataclasses import dataclass
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
BLOCKED = ["rclpy", "rcl_interfaces", "rosidl_runtime_py", "rosidl_parser", "rosidl_generator_py",
           "gear_rattle_msgs", "gear_rattle_nodes", "std_msgs", "builtin_interfaces", "action_msgs",
           "rosgraph_msgs", "ament_index_python", "rpyutils"]

PRELUDE = textwrap.dedent(
    f"""
    import importlib.abc, sys
    BLOCKED = set({BLOCKED!r})

    class _NoRos(importlib.abc.MetaPathFinder):
        def find_spec(self, name, path=None, target=None):
            if name.split(".")[0] in BLOCKED:
                raise ImportError(f"{{name}} is blocked: analysis must not import ROS")
            return None

    sys.meta_path.insert(0, _NoRos())
    try:
        import rclpy  # noqa: F401
    except ImportError:
        pass
    else:
        raise SystemExit("rclpy imported although it is blocked")
    """
)

_PYTEST_CODE = textwrap.dedent(
    """
    import json, pytest
    targets = json.loads(open(sys.argv[1], encoding="utf-8").read())
    rc = pytest.main(["-q", "-rfE", "-p", "no:cacheprovider", *targets])
    ros = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
    assert not ros, ros
    raise SystemExit(int(rc))
    """
)


def rosless_env() -> dict[str, str]:
    """This environment without ROS: no ROS_/RMW_/AMENT_/COLCON_/RATTLE_ variables, no PYTHONPATH."""
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("ROS_", "RMW_", "AMENT_", "COLCON_", "RATTLE_")) and k != "PYTHONPATH"}
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def run_rosless(code: str, timeout: float) -> subprocess.CompletedProcess:
    """Run ``code`` after the import blocker in a python without ROS; wait for it."""
    return subprocess.run([sys.executable, "-c", PRELUDE + code], cwd=REPO_ROOT, env=rosless_env(),
                          capture_output=True, text=True, timeout=timeout)


@dataclass
class AnalysisRun:
    """A running ROS-free pytest subprocess and the file its output goes to."""

    process: subprocess.Popen
    output_path: Path
    targets_path: Path

    def wait(self, timeout_s: float) -> tuple[int, str]:
        """Its exit status and its output (the last 12,000 characters)."""
        try:
            rc = self.process.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            rc = -9
        text = self.output_path.read_text(encoding="utf-8", errors="replace")
        for path in (self.output_path, self.targets_path):
            path.unlink(missing_ok=True)
        return rc, text[-12000:]

    def stop(self) -> None:
        """End it if it still runs (the session ended without waiting for it)."""
        if self.process.poll() is None:
            self.process.kill()
            self.process.wait()
        for path in (self.output_path, self.targets_path):
            path.unlink(missing_ok=True)


def start_analysis_tests(targets: list[str]) -> AnalysisRun:
    """Start pytest on ``targets`` in a python without ROS; it runs while the caller goes on."""
    fd, targets_name = tempfile.mkstemp(prefix="rattle-analysis-targets-", suffix=".json")
    with os.fdopen(fd, "w", encoding="utf-8") as fh:
        json.dump(list(targets), fh)
    out_fd, out_name = tempfile.mkstemp(prefix="rattle-analysis-tests-", suffix=".log")
    with os.fdopen(out_fd, "w") as out:
        process = subprocess.Popen([sys.executable, "-c", PRELUDE + _PYTEST_CODE, targets_name], cwd=REPO_ROOT,
                                   env=rosless_env(), stdout=out, stderr=subprocess.STDOUT, text=True)
    return AnalysisRun(process, Path(out_name), Path(targets_name))
