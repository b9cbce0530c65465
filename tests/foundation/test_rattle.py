"""The ./rattle entry point, README and CI script keep their promises."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path

REPO_ROOT = Path(__file__).resolve().parents[2]
RATTLE = REPO_ROOT / "rattle"


def _rattle(*args: str, timeout: float = 600) -> subprocess.CompletedProcess:
    env = {k: v for k, v in os.environ.items() if k not in ("RATTLE_FORCE_SETUP",)}
    return subprocess.run([str(RATTLE), *args], cwd=REPO_ROOT, env=env, capture_output=True, text=True,
                          timeout=timeout)


def test_readme_starts_with_the_two_commands():
    lines = (REPO_ROOT / "README.md").read_text().splitlines()
    assert lines[:4] == ["```", "./rattle demo", "./rattle test", "```"]


def test_ci_runs_rattle_test_only():
    ci = (REPO_ROOT / ".ci" / "run").read_text().splitlines()
    commands = [line.strip() for line in ci if line.strip() and not line.lstrip().startswith("#")]
    assert commands[-1] == "exec ./rattle test"
    assert os.access(REPO_ROOT / ".ci" / "run", os.X_OK) and os.access(RATTLE, os.X_OK)


def test_help_lists_the_subcommands():
    proc = _rattle("--help")
    assert proc.returncode == 0, proc.stderr
    for name in ("setup", "test", "exec", "env", "demo"):
        assert f"\n  {name} " in proc.stdout, name
    if (REPO_ROOT / "analysis" / "src" / "gear_rattle_analysis" / "cli.py").exists():
        assert "\n  map " in proc.stdout and "\n  analyse " in proc.stdout


def test_second_run_starts_quickly_and_exports_the_ros_environment():
    first = _rattle("setup")  # whatever is stale now gets done here
    assert first.returncode == 0, first.stderr
    t0 = time.monotonic()
    proc = _rattle("env")
    elapsed = time.monotonic() - t0
    assert proc.returncode == 0, proc.stderr
    # the behaviour checked is "no setup step re-runs" (next assertion); the time bound only catches a
    # hang or a silent re-setup (minutes), it is no speed target (those live in benchmarks/)
    assert elapsed < 30.0, f"./rattle with nothing changed took {elapsed:.2f} s"
    assert "[rattle]" not in proc.stderr, f"setup step ran although nothing changed: {proc.stderr}"
    assert "export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST" in proc.stdout
    assert "ros2_ws/install/gear_rattle_msgs" in proc.stdout


def test_unknown_subcommand_fails():
    proc = _rattle("no-such-subcommand")
    assert proc.returncode != 0
    assert "unknown subcommand" in proc.stderr
