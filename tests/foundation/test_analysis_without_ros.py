"""The analysis package never needs ROS: it imports, and its tests (tests/analysis) pass, in a
subprocess where rclpy (and every other ROS Python package) cannot be imported.

The subprocess installs an import blocker before anything else runs, drops the ROS variables
and the workspace's Python path from its environment, checks that ``import rclpy`` fails
there, imports every module of gear_rattle_analysis and then runs pytest on tests/analysis
(the tests of tests/analysis selected in the session, which tests/conftest.py then leaves out
of the session itself, so that they run once).
"""

from __future__ import annotations

import os
import subprocess
import sys
import textwrap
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


def _env() -> dict[str, str]:
    env = {k: v for k, v in os.environ.items()
           if not k.startswith(("ROS_", "RMW_", "AMENT_", "COLCON_", "RATTLE_")) and k != "PYTHONPATH"}
    env["PYTHONDONTWRITEBYTECODE"] = "1"
    return env


def _run(code: str, timeout: float) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", PRELUDE + code], cwd=REPO_ROOT, env=_env(),
                          capture_output=True, text=True, timeout=timeout)


def test_analysis_imports_without_ros():
    proc = _run(textwrap.dedent("""
        import importlib, pkgutil
        import gear_rattle_analysis
        names = [m.name for m in pkgutil.walk_packages(gear_rattle_analysis.__path__, "gear_rattle_analysis.")]
        for name in names:
            importlib.import_module(name)
        ros = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
        assert not ros, ros
        print("imported", len(names) + 1, "modules")
    """), timeout=300)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert "imported" in proc.stdout


def test_analysis_tests_pass_without_ros(analysis_nodeids):
    """Runs the tests of tests/analysis selected in this session (conftest routes them here
    instead of running them twice), or, when none were selected, all of tests/analysis but the
    slow ones."""
    tests = REPO_ROOT / "tests" / "analysis"
    has_tests = any(tests.rglob("test_*.py")) or any(tests.rglob("*_test.py"))
    targets = analysis_nodeids if analysis_nodeids else ["-m", "not slow", "tests/analysis"]
    proc = _run(textwrap.dedent(f"""
        import pytest
        rc = pytest.main(["-q", "-rfE", "-p", "no:cacheprovider", *{targets!r}])
        ros = sorted(m for m in sys.modules if m.split(".")[0] in BLOCKED)
        assert not ros, ros
        raise SystemExit(int(rc))
    """), timeout=3000)
    output = proc.stdout[-8000:] + proc.stderr[-4000:]
    print(output)  # shown with -rA / on failure: the analysis tests' own summary
    if not has_tests:
        assert proc.returncode == 5, output  # pytest: no tests collected
        return
    assert proc.returncode == 0, output
