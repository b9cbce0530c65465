"""The analysis package never needs ROS: it imports, and its tests (tests/analysis) pass, in a
subprocess where rclpy (and every other ROS Python package) cannot be imported.

The subprocess (``analysis_runner.py``) installs an import blocker before anything else runs,
drops the ROS variables and the workspace's Python path from its environment, checks that
``import rclpy`` fails there, imports every module of gear_rattle_analysis and then runs pytest
on tests/analysis (the tests of tests/analysis selected in the session, which tests/conftest.py
then leaves out of the session itself, so that they run once, beside the ROS session).
"""

from __future__ import annotations

import sys
import textwrap
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
sys.path.insert(0, str(Path(__file__).resolve().parent))
from analysis_runner import run_rosless, start_analysis_tests  # noqa: E402


def test_analysis_imports_without_ros():
    proc = run_rosless(textwrap.dedent("""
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


def test_analysis_tests_pass_without_ros(analysis_nodeids, analysis_run):
    """The tests of tests/analysis selected in this session (conftest routes them here instead of
    running them twice, and starts them as soon as the session is collected: ``analysis_run``), or,
    when none were selected, all of tests/analysis but the slow ones, pass without ROS."""
    tests = REPO_ROOT / "tests" / "analysis"
    has_tests = any(tests.rglob("test_*.py")) or any(tests.rglob("*_test.py"))
    run = analysis_run
    if run is None:
        run = start_analysis_tests(analysis_nodeids if analysis_nodeids else ["-m", "not slow", "tests/analysis"])
    rc, output = run.wait(timeout_s=3000)
    print(output)  # shown with -rA / on failure: the analysis tests' own summary
    if not has_tests:
        assert rc == 5, output  # pytest: no tests collected
        return
    assert rc == 0, output
