"""The encoder bridge takes the GRIO key file as a parameter and refuses a bad one in one line."""

from __future__ import annotations

import os
import subprocess
import sys

import pytest

pytestmark = [pytest.mark.ros, pytest.mark.integration]


def _servo_process(ros_env: dict[str, str], *params: str) -> subprocess.CompletedProcess:
    env = {k: v for k, v in ros_env.items() if k != "GRIO_KEY_FILE"}
    args = [sys.executable, "-m", "gear_rattle_nodes.servo_process", "--ros-args"]
    for p in params:
        args += ["-p", p]
    return subprocess.run(args, env=env, capture_output=True, text=True, timeout=60)


@pytest.mark.parametrize("case", ["open_key", "missing_key", "any_interface"])
def test_a_bad_key_file_or_bind_ends_the_servo_process_in_one_line(tmp_path, ros_env, case):
    key = tmp_path / "grio.key"
    key.write_bytes(os.urandom(32))
    key.chmod(0o644 if case == "open_key" else 0o600)
    params = [f"encoder_bridge:key_file:={key if case != 'missing_key' else tmp_path / 'none.key'}",
              "encoder_bridge:local_port:=0"]
    if case == "any_interface":
        params.append("encoder_bridge:local_host:=0.0.0.0")
    proc = _servo_process(ros_env, *params)
    assert proc.returncode != 0
    assert "Traceback" not in proc.stderr, proc.stderr
    line = next(ln for ln in proc.stderr.splitlines() if ln.startswith("encoder_bridge:"))
    expected = {"open_key": str(key), "missing_key": "none.key", "any_interface": "0.0.0.0"}[case]
    assert expected in line, line
