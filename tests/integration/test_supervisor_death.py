"""Killing the launcher never orphans the graph, and the motor ends stopped at the controller.

The rig controller runs outside the launcher (as a real rig's does), behind a wire tap that
records every datagram; the launcher (servo process + forcing generator) is its own process. With
the motor driven, the launcher gets SIGKILL (no chance to clean up: the children get SIGTERM
through ``PR_SET_PDEATHSIG`` and the servo reads EOF on its liveness pipe) or SIGHUP (a closed
terminal: an orderly stop). Checked on the wire, real time and lockstep:

* the last command to the controller is zero torque with the motor disabled;
* the controller itself then reports the motor disabled with 0 N m applied, and (real time) this
  report comes before its own watchdog trips: the servo stopped the motor, not the watchdog;
  in lockstep the controller reports it only if it accepted the stop (a stop answering a sample
  it has passed would be rejected as stale and leave the last torque applied);
* no node process is alive afterwards (by PID, psutil).

A last case kills the servo with the launcher (nobody left to stop the motor): the controller's
watchdog stops it. The times are measured by ``benchmarks/bench_supervisor_death.py``; the bounds
here only catch a hang.
"""

from __future__ import annotations

import signal

import it_support as support
import pytest
from supervised_rig import SupervisedRig, stop_report

pytestmark = pytest.mark.ros

HANG_CATCHER_S = 30.0  # node processes gone after the launcher's death (servo's own hard exit: 4.5 s)


def _drive_then(rig: SupervisedRig, signum: int, also_kill_servo: bool = False):
    rig.request_run()
    assert rig.wait_driving(), "the servo never drove the motor\n" + support.tail(rig.launch_log)
    servo = next(p for p in rig.children if "servo_process" in " ".join(p.cmdline()))
    if also_kill_servo:
        servo.kill()
    t_kill = rig.signal_launcher(signum)
    alive, _t_gone = rig.wait_children_gone(HANG_CATCHER_S)
    rc = rig.launcher.wait(timeout=HANG_CATCHER_S)
    import time

    time.sleep(0.3)  # the controller's next datagrams (real time: samples; lockstep: its re-sent sample)
    return t_kill, alive, rc


@pytest.mark.parametrize("clock_mode", ["realtime", "lockstep"])
@pytest.mark.parametrize("signame", ["SIGKILL", "SIGHUP"])
def test_the_launcher_dying_stops_the_motor_and_every_node(clock_mode, signame, tmp_path, it_domains):
    rig = SupervisedRig(clock_mode, it_domains(), tmp_path)
    try:
        rig.start()
        t_kill, alive, rc = _drive_then(rig, getattr(signal, signame))
        report = stop_report(rig.tap.snapshot(), t_kill)
        log = support.tail(rig.launch_log, 60)
    finally:
        rig.close()
    assert not alive, f"node processes outlived the launcher: {[p.pid for p in alive]}\n{log}"
    last = report.last_command.msg
    assert (last.enable, last.torque_nm) == (False, 0.0), last
    assert report.first_stopped is not None, f"the controller never reported the motor stopped\n{log}"
    assert report.first_stopped.t_ns > report.last_enabled_command.t_ns
    assert report.ends_stopped, report.last_report
    if clock_mode == "realtime":
        assert not report.stopped_by_watchdog(), "the controller's watchdog stopped the motor, not the servo"
    print(f"{clock_mode} {signame}: motor stopped at the controller "
          f"{(report.first_stopped.t_ns - t_kill) / 1e6:.1f} ms after the signal")
    if signame == "SIGHUP":
        assert rc == 0, log
        assert "shutting down: SIGHUP" in log
        assert "motor stopped: confirmed by the rig controller" in log
        assert "NOT confirmed" not in log
    else:
        assert rc == -signal.SIGKILL


def test_with_the_servo_killed_too_the_controller_watchdog_stops_the_motor(tmp_path, it_domains):
    rig = SupervisedRig("realtime", it_domains(), tmp_path)
    try:
        rig.start()
        t_kill, alive, _rc = _drive_then(rig, signal.SIGKILL, also_kill_servo=True)
        report = stop_report(rig.tap.snapshot(), t_kill)
    finally:
        rig.close()
    assert not alive
    assert report.last_command.msg.enable  # the servo died driving: nobody sent a stop
    assert report.first_stopped is not None and report.stopped_by_watchdog()
    assert report.ends_stopped
    print(f"controller watchdog: motor stopped {(report.first_stopped.t_ns - report.last_command.t_ns) / 1e6:.1f} ms "
          "after the last command")


def test_no_process_of_the_shipped_simulated_rig_graph_outlives_a_killed_launcher(tmp_path, it_domains):
    import subprocess
    import sys
    import time

    import psutil

    domain = it_domains()
    cmd = [sys.executable, "-m", "gear_rattle_nodes.launcher", str(support.SIM_CONFIG), "--set", f"bag={tmp_path / 'bag'}"]
    log = tmp_path / "launch.log"
    with log.open("w") as fh:
        launcher = subprocess.Popen(cmd, stdout=fh, stderr=subprocess.STDOUT, stdin=subprocess.DEVNULL,
                                    env=support.ros_env(domain), start_new_session=True)
    children: list[psutil.Process] = []
    try:
        end = time.monotonic() + 60.0
        while time.monotonic() < end and "ready: ~/set_forcing" not in log.read_text(errors="replace"):
            time.sleep(0.1)
        children = psutil.Process(launcher.pid).children(recursive=True)
        assert len(children) == 6, support.tail(log)
        launcher.kill()
        launcher.wait(timeout=10)
        _gone, alive = psutil.wait_procs(children, timeout=HANG_CATCHER_S)
    finally:
        for proc in children:
            try:
                proc.kill()
            except psutil.NoSuchProcess:
                pass
        if launcher.poll() is None:
            launcher.kill()
            launcher.wait(timeout=10)
    assert not alive, [(p.pid, p.name()) for p in alive]
