"""The launcher: a critical node that dies gives zero torque at the rig and a non-zero exit."""

from __future__ import annotations

import json
import os
import signal
import time

import it_support as support
import pytest

pytestmark = pytest.mark.ros


def _sim_summary(text: str) -> dict:
    for line in reversed(text.splitlines()):
        if '"event": "sim_controller_exit"' in line:
            return json.loads(line.split("] ", 1)[1])
    raise AssertionError("no sim_controller exit summary in the launch log:\n" + text[-3000:])


def _start_run_and_wait_for_torque(run: support.GraphRun, domain: int) -> None:
    from rclpy.qos import QoSProfile

    from gear_rattle_msgs.msg import ServoCommand
    from gear_rattle_msgs.srv import SetForcing

    with support.ros_context(domain) as ctx:
        listener = support.Listener(ctx, {"/servo/command": (ServoCommand, QoSProfile(depth=100))})
        try:
            cli = listener.node.create_client(SetForcing, "/forcing_generator/set_forcing")
            assert cli.wait_for_service(timeout_sec=60.0), support.tail(run.log_path)
            req = SetForcing.Request(eps_rad=0.43, phase_rad=1.0, rotation_hz=1.0, baseline_s=30.0, ramp_s=2.0,
                                     forcing_s=30.0, run_id="launcher_test")
            fut = cli.call_async(req)
            end = time.monotonic() + 30.0
            while not fut.done() and time.monotonic() < end:
                time.sleep(0.05)
            assert fut.done() and fut.result().accepted, fut.result() if fut.done() else "no answer"
            ok = listener.wait_for(
                lambda m: any(c.state == ServoCommand.STATE_RUNNING and abs(c.torque_nm) > 1e-3 for c in m["/servo/command"]),
                60.0,
            )
            assert ok, "the servo never drove the motor\n" + support.tail(run.log_path)
        finally:
            listener.close()


@pytest.mark.parametrize("victim", ["forcing", "servo"])
def test_critical_death_gives_zero_torque_and_nonzero_exit(victim, tmp_path, it_domains):
    domain = it_domains()
    run = support.GraphRun(support.MINIMAL_CONFIG, {}, domain, tmp_path / "launch.log").start()
    try:
        run.wait_started()
        _start_run_and_wait_for_torque(run, domain)
        os.kill(run.child(victim).popen.pid, signal.SIGKILL)
        rc = run.wait(60.0)
        text = run.log_text()
    finally:
        run.close()
    assert rc == 3, text[-3000:]
    assert f"critical process {victim} exited" in text
    assert "motor stopped: confirmed by the rig controller" in text
    summary = _sim_summary(text)
    assert summary["last_applied_torque_nm"] == 0.0, summary
    if victim == "servo":  # the servo cannot stop the motor itself: the launcher does, through the protocol
        assert "sent zero torque (motor disabled) to the rig controller" in text
    else:
        assert "stopped: zero torque written, motor disabled" in text
    # the motor stop came before the others were stopped
    assert text.index("motor stopped: confirmed by the rig controller") < text.index('"event": "sim_controller_exit"')


def test_a_motor_stop_the_controller_does_not_confirm_is_said_and_exits_4(tmp_path, it_domains):
    domain = it_domains()
    run = support.GraphRun(support.MINIMAL_CONFIG, {}, domain, tmp_path / "launch.log")
    run.config.safe_stop["controller_port"] = support.free_udp_port()  # nobody answers there
    run.start()
    try:
        run.wait_started()
        _start_run_and_wait_for_torque(run, domain)
        rc = run.stop(60.0)
        text = run.log_text()
    finally:
        run.close()
    assert rc == 4, text[-3000:]
    assert "motor stop NOT confirmed: the controller did not answer HELLO" in text
    assert "motor stopped: confirmed" not in text
    # the servo itself still stopped the motor, and the controller told it so
    assert "motor disabled; confirmed by the controller" in text
