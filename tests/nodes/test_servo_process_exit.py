"""The servo process leaves on a signal whatever its loop or rclpy is doing, zero torque first.

A CI run once showed the servo process ignore SIGINT and SIGTERM for 8 s until it was killed: its
loop sat in the lockstep flow gate (waiting up to ``flow_control_max_wait_s`` = 10 s for the
recorder) without looking at the stop request.  These tests pin the two fixes:

* ``PdServoNode.flow_gate`` returns at once when its ``should_stop`` callable says so;
* ``_SignalGuard`` (signals on their own thread, exit deadlines) ends a process whose loop never
  stops (zero torque from the signal thread, exit 1, stacks), one whose teardown hangs after the
  zero torque (exit with the loop's status, 0), one that holds the interpreter lock (the C-level
  faulthandler timer, exit 1), and exits at once on a second signal;
* the supervisor: EOF on the liveness pipe stops the process like a signal; a process started with
  ``DieWithParent`` gets SIGTERM when its parent dies, and a SIGTERM after that is not taken as an
  impatient second signal.

The child processes here are plain Python (no rclpy); timeouts only catch hangs.
"""

from __future__ import annotations

import signal
import subprocess
import sys
import textwrap
import time
import types
from pathlib import Path

import pytest

from gear_rattle_nodes import servo_process

HANG_CATCHER_S = 30.0
REPO = Path(__file__).resolve().parents[2]

CHILD = textwrap.dedent(
    """
    import os, re, sys, time
    from gear_rattle_nodes.servo_process import _SignalGuard

    class FakeLoop:
        stop_requested = False
        def safe_stop(self):
            print("SAFE_STOP", flush=True)

    guard = _SignalGuard(FakeLoop())
    guard.block_signals()
    guard.start()
    if os.environ.get("RATTLE_SUPERVISOR_FD"):
        guard.watch_supervisor(int(os.environ["RATTLE_SUPERVISOR_FD"]))
    mode = sys.argv[1]
    print("READY", flush=True)
    if mode == "stuck_loop":        # never looks at stop_requested
        while True:
            time.sleep(0.01)
    elif mode == "hung_teardown":   # stops the motor, then rclpy never returns
        while not guard.loop.stop_requested:
            time.sleep(0.01)
        guard.loop.safe_stop()
        guard.loop_exited.set()
        while True:
            time.sleep(0.01)
    elif mode == "holds_gil":       # a C call that never releases the interpreter lock
        while not guard.loop.stop_requested:
            time.sleep(0.01)
        re.match(r"(a+)+$", "a" * 64 + "b")
    elif mode == "clean":
        while not guard.loop.stop_requested:
            time.sleep(0.01)
        guard.loop.safe_stop()
        print("REASON", guard.stop_reason, flush=True)
        guard.loop_exited.set()
        guard.teardown_done.set()
        sys.exit(0)
    """
)


def _run(mode: str, signals: list[int]) -> tuple[int, str, str]:
    proc = subprocess.Popen([sys.executable, "-c", CHILD, mode], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True)
    try:
        assert proc.stdout.readline().strip() == "READY"
        for i, sig in enumerate(signals):
            if i:
                time.sleep(0.2)
            proc.send_signal(sig)
        out, err = proc.communicate(timeout=HANG_CATCHER_S)
        return proc.returncode, out, err
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()


def test_a_clean_stop_exits_0_without_complaint():
    rc, out, err = _run("clean", [signal.SIGINT])
    assert rc == 0, err
    assert out.count("SAFE_STOP") == 1
    assert "did not" not in err


def test_a_loop_that_never_stops_gets_zero_torque_from_the_signal_thread_and_exit_1():
    rc, out, err = _run("stuck_loop", [signal.SIGTERM])
    assert rc == 1
    assert "SAFE_STOP" in out
    assert "servo loop did not stop" in err
    assert "Thread" in err  # the stack dump names the threads


def test_a_hung_teardown_after_zero_torque_exits_with_the_loop_status():
    rc, out, err = _run("hung_teardown", [signal.SIGINT])
    assert rc == 0
    assert out.count("SAFE_STOP") == 1
    assert "rclpy teardown did not finish" in err


def test_a_process_holding_the_interpreter_lock_is_ended_by_the_c_level_timer():
    rc, _out, err = _run("holds_gil", [signal.SIGINT])
    assert rc == 1
    assert "Timeout" in err  # faulthandler's own report


def test_a_second_signal_stops_at_once():
    rc, out, err = _run("stuck_loop", [signal.SIGINT, signal.SIGINT])
    assert rc == 1
    assert "SAFE_STOP" in out
    assert "second signal" in err


@pytest.mark.parametrize("stop_after_s", [0.0, 0.05])
def test_the_flow_gate_returns_on_a_stop_request(stop_after_s):
    from gear_rattle_nodes.pd_servo import PdServoNode

    class Log:
        def warning(self, _text):
            pass

    node = types.SimpleNamespace(flow_topic="/recorder/status", flow_max_lag=10, flow_max_wait_s=HANG_CATCHER_S,
                                 flow_waits=0, flow_wait_s=0.0, published_streams=1000, flow_offset=0,
                                 flow_received=0, get_logger=lambda: Log())
    node.flow_lag = lambda: PdServoNode.flow_lag(node)
    t_stop = time.monotonic() + stop_after_s
    t0 = time.monotonic()
    PdServoNode.flow_gate(node, lambda: time.monotonic() >= t_stop)
    assert time.monotonic() - t0 < HANG_CATCHER_S / 2  # it would otherwise wait the whole max wait
    assert node.flow_waits == 1
    assert node.flow_lag() > node.flow_max_lag  # nothing re-based: the recorder is still behind


def test_the_deadlines_end_the_process_before_the_simulated_rig_launch_config_escalates():
    import yaml

    config = yaml.safe_load((REPO / "gear_rattle_nodes" / "config" / "sim_rig.yaml").read_text())
    motor_stop_timeout_s = config["launch"]["motor_stop_timeout_s"]
    assert servo_process.LOOP_EXIT_DEADLINE_S + servo_process.TEARDOWN_DEADLINE_S < servo_process.HARD_EXIT_DEADLINE_S
    assert servo_process.HARD_EXIT_DEADLINE_S < motor_stop_timeout_s


def test_eof_on_the_supervisor_pipe_stops_like_a_signal():
    import os

    read_end, write_end = os.pipe()
    env = dict(os.environ, RATTLE_SUPERVISOR_FD=str(read_end))
    proc = subprocess.Popen([sys.executable, "-c", CHILD, "clean"], stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, env=env, pass_fds=(read_end,))
    os.close(read_end)
    try:
        assert proc.stdout.readline().strip() == "READY"
        os.close(write_end)  # the launcher dies: the only write end goes
        out, err = proc.communicate(timeout=HANG_CATCHER_S)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, err
    assert out.count("SAFE_STOP") == 1
    assert "REASON the launcher (supervisor) is gone" in out


def test_the_parents_death_brings_sigterm_and_a_later_sigterm_is_not_a_second_signal(tmp_path):
    import os

    import psutil

    log = tmp_path / "child.err"
    parent = textwrap.dedent(
        f"""
        import os, subprocess, sys, time
        from gear_rattle_nodes.diagnostics import DieWithParent
        out, err = open({str(log) + ".out"!r}, "w"), open({str(log)!r}, "w")
        child = subprocess.Popen([sys.executable, "-c", {CHILD!r}, "hung_teardown"], stdout=out, stderr=err,
                                 preexec_fn=DieWithParent(os.getpid()))
        while "READY" not in open({str(log) + ".out"!r}).read():
            time.sleep(0.02)
        print(child.pid, flush=True)
        """
    )
    mid = subprocess.run([sys.executable, "-c", parent], capture_output=True, text=True, timeout=HANG_CATCHER_S)
    assert mid.returncode == 0, mid.stderr
    child = psutil.Process(int(mid.stdout.split()[0]))
    try:
        time.sleep(0.5)  # the SIGTERM of the parent's death has started the stop
        if child.is_running():
            os.kill(child.pid, signal.SIGTERM)  # as the kernel repeats it on each re-parenting
        child.wait(timeout=HANG_CATCHER_S)
    finally:
        if child.is_running():
            child.kill()
    err = log.read_text()
    assert "rclpy teardown did not finish" in err  # it stopped, and ended through its teardown deadline
    assert "second signal" not in err
    assert "SAFE_STOP" in (tmp_path / "child.err.out").read_text()


def test_the_flow_gate_counts_the_recorders_typed_fields_not_its_text():
    from gear_rattle_msgs.msg import RigStatus
    from gear_rattle_nodes.pd_servo import PdServoNode

    node = types.SimpleNamespace(flow_offset=None, flow_received=None, published_streams=100)
    PdServoNode._on_flow_status(node, RigStatus(datagrams_accepted=10, datagrams_rejected=2, messages_queued=5,
                                                detail="queue 999"))
    assert node.flow_received == 17  # on disk + lost + waiting, whatever the free text says
    assert node.flow_offset == 83  # what was published before the recorder's first status never counts
    PdServoNode._on_flow_status(node, RigStatus(datagrams_accepted=40, messages_queued=0, detail="queue 7"))
    assert node.flow_received == 40
