"""Batched observer streams in real time (the real rig's settings) and the safety path with them.

Two processes, as in ``test_rig_stop.py``: ``sim_controller --clock-mode realtime`` and the servo
process with ``real_rig.yaml``'s stream settings (best effort, ``batch_size`` 20, SCHED_FIFO
requested, the loop thread pinned to CPU 0).  The test publishes a plan, waits until the servo
drives the motor, then SIGKILLs the rig (no goodbye: the wall-clock watchdog must act).  Checked:

* every EncoderSampleBatch / ServoCommandBatch holds 1..20 samples, its arrays agree in length, the
  samples of a batch are consecutive, and a command batch answers exactly the encoder batch with the
  same sequence numbers (both go out together);
* the watchdog fault: the first FAULT command has zero torque, every later one too, the reason names
  the watchdog, and it reaches the observers while the servo process still runs (a state change
  flushes the batch at once, it does not wait for 20 samples or the shutdown);
* ``/servo/status`` carries the loop's one-line figures; the loop's exit line (JSON) counts the
  ticks, the kernel-stamped socket waits and no unaccounted datagram;
* the priority and affinity requests are applied or refused with a warning, never fatal.

A second test latches a fault inside the (simulated) controller while the servo drives
(``--fault-at-s``): the servo must latch its own fault from the samples' status word (the
controller applies no torque until RESET; driving on would run the plan on a rig that does not
move as commanded), zero torque from then on.

No timing is asserted (figures are the benchmarks' job); waits only catch hangs.
"""

from __future__ import annotations

import json
import signal
import time

import it_support as support
import pytest

pytestmark = pytest.mark.ros

BATCH = 20
WATCHDOG_S = 0.05  # well above this shared machine's usual stalls; the test is about what happens, not when


def _plan_once_the_servo_answers(listener, log, plan_id: str, run_id: str, forcing_s: float, delay_ns: int):
    """Wait for the servo's first command batches, then publish a one-run forcing plan."""
    from std_msgs.msg import String

    pub = listener.node.create_publisher(String, "/forcing/plan", support.reliable_qos(1))
    assert listener.wait_for(lambda m: len(m["/servo/commands"]) > 5, 60.0), support.tail(log)
    support.publish_one_run_plan(pub, listener.node, plan_id, run_id, forcing_s, delay_ns)
    return pub


def test_realtime_batches_and_watchdog_fault(tmp_path, it_domains):
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from gear_rattle_msgs.msg import EncoderSampleBatch, RigStatus, ServoCommand, ServoCommandBatch

    domain = it_domains()
    cport, bport = support.free_udp_port(), support.free_udp_port()
    log = tmp_path / "servo.log"
    servo = support.start_servo_process(
        domain, log, cport, bport,
        bridge={"reliable_streams": False, "stream_depth": 1000, "batch_size": BATCH},
        servo={"watchdog_timeout_s": WATCHDOG_S, "reliable_streams": False, "stream_depth": 1000, "batch_size": BATCH,
               "realtime_priority": 80, "cpu_affinity": 0},
    )
    sim = support.start_realtime_sim_controller(cport, bport, domain, tmp_path / "sim.log")
    be = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
    try:
        with support.ros_context(domain) as ctx:
            listener = support.Listener(ctx, {
                "/encoder/samples": (EncoderSampleBatch, be),
                "/servo/commands": (ServoCommandBatch, be),
                "/servo/status": (RigStatus, support.reliable_qos(100, latched=False)),
            })
            try:
                _plan_once_the_servo_answers(listener, log, "rtbatch", "rt_batches", 20.0, 500_000_000)

                def driving(m):
                    return any(ServoCommand.STATE_RUNNING in b.state and max(abs(t) for t in b.torque_nm) > 1e-3
                               for b in m["/servo/commands"])

                assert listener.wait_for(driving, 30.0), support.tail(log)
                time.sleep(0.3)
                support.stop_process(sim, signal.SIGKILL)

                def faulted(m):
                    return any(ServoCommand.STATE_FAULT in b.state for b in m["/servo/commands"])

                assert listener.wait_for(faulted, 10.0), support.tail(log)
                assert servo.poll() is None  # the fault came from the running loop, not the shutdown flush
                assert listener.wait_for(
                    lambda m: any(s.level == RigStatus.LEVEL_FAULT and s.node == "pd_servo" for s in m["/servo/status"]),
                    5.0)
                enc = list(listener.msgs["/encoder/samples"])
                cmds = list(listener.msgs["/servo/commands"])
                statuses = list(listener.msgs["/servo/status"])
            finally:
                listener.close()
    finally:
        support.stop_process(sim, signal.SIGKILL)
        rc = support.stop_process(servo)
    text = log.read_text(errors="replace")
    assert rc == 0, support.tail(log)

    # batches: sizes, consistent arrays, consecutive samples, command batch i answers encoder batch i
    assert enc and cmds
    for b in enc:
        n = len(b.stamp_ns)
        assert 1 <= n <= BATCH
        assert len(b.sequence) == len(b.hardware_stamp_ns) == len(b.drive_angle_rad) == n
        assert list(b.sequence) == list(range(b.sequence[0], b.sequence[0] + n))
    by_first = {b.sequence[0]: list(b.sequence) for b in enc}
    matched = 0
    for b in cmds:
        n = len(b.stamp_ns)
        assert 1 <= n <= BATCH
        assert len(b.torque_nm) == len(b.state) == len(b.encoder_sequence) == len(b.saturated) == n
        seqs = list(b.encoder_sequence)
        if seqs and seqs[0] in by_first:
            assert by_first[seqs[0]] == seqs
            matched += 1
    assert matched >= len(cmds) // 2  # best effort on loopback: nearly all pairs arrive

    # the fault: zero torque from the first FAULT command on, the reason names the watchdog
    flat = [(s, t, r) for b in cmds for s, t, r in zip(b.state, b.torque_nm, [b.fault_reason] * len(b.state),
                                                      strict=True)]
    i_fault = next(i for i, (s, _, _) in enumerate(flat) if s == ServoCommand.STATE_FAULT)
    assert flat[i_fault - 1][0] == ServoCommand.STATE_RUNNING
    assert all(t == 0.0 for _, t, _ in flat[i_fault:])
    assert "watchdog" in flat[i_fault][2]

    # the loop's figures: in the status line and in its exit line
    assert any("loop: " in s.detail and " ticks" in s.detail for s in statuses if s.node == "pd_servo")
    exit_lines = [line for line in text.splitlines() if '"servo_loop_exit"' in line]
    assert len(exit_lines) == 1, support.tail(log)
    summary = json.loads(exit_lines[0][exit_lines[0].index("{"):])
    accepted = summary["driver"]["samples_accepted"]
    assert summary["ticks"] == accepted > 100
    assert 0 <= summary["late"] <= summary["ticks"]
    assert sum(summary[k]["max_ms"] > 0 for k in ("socket", "compute", "total")) == 3  # kernel stamps worked
    assert summary["socket"]["p50_ms"] <= summary["total"]["p50_ms"] + 0.01

    # priority and affinity: applied, or refused with a warning; the loop ran either way
    assert "SCHED_FIFO priority 80" in text or "cannot set SCHED_FIFO 80" in text
    assert "CPU affinity [0]" in text or "cannot set CPU affinity" in text


def test_a_latched_controller_fault_faults_the_servo(tmp_path, it_domains):
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from gear_rattle_msgs.msg import RigStatus, ServoCommand, ServoCommandBatch

    domain = it_domains()
    cport, bport = support.free_udp_port(), support.free_udp_port()
    log = tmp_path / "servo.log"
    servo = support.start_servo_process(
        domain, log, cport, bport, bridge={"reliable_streams": False, "batch_size": BATCH},
        servo={"watchdog_timeout_s": 0.25, "reliable_streams": False, "batch_size": BATCH},
    )
    sim = support.start_realtime_sim_controller(cport, bport, domain, tmp_path / "sim.log", ("--fault-at-s", "12"))
    be = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT)
    try:
        with support.ros_context(domain) as ctx:
            listener = support.Listener(ctx, {
                "/servo/commands": (ServoCommandBatch, be),
                "/servo/status": (RigStatus, support.reliable_qos(100, latched=False)),
            })
            try:
                _plan_once_the_servo_answers(listener, log, "rtfault", "rt_fault", 30.0, 300_000_000)
                assert listener.wait_for(
                    lambda m: any(ServoCommand.STATE_RUNNING in b.state for b in m["/servo/commands"]), 30.0
                ), support.tail(log)
                assert listener.wait_for(
                    lambda m: any(ServoCommand.STATE_FAULT in b.state for b in m["/servo/commands"]), 30.0
                ), support.tail(log)
                assert listener.wait_for(
                    lambda m: any(s.level == RigStatus.LEVEL_FAULT and s.node == "pd_servo" for s in m["/servo/status"]),
                    5.0)
                time.sleep(0.2)
                cmds = list(listener.msgs["/servo/commands"])
                statuses = list(listener.msgs["/servo/status"])
            finally:
                listener.close()
    finally:
        support.stop_process(sim, signal.SIGKILL)
        support.stop_process(servo)
    flat = [(st, t, b.fault_reason) for b in cmds for st, t in zip(b.state, b.torque_nm, strict=True)]
    i_fault = next(i for i, (st, _, _) in enumerate(flat) if st == ServoCommand.STATE_FAULT)
    assert any(st == ServoCommand.STATE_RUNNING for st, _, _ in flat[:i_fault])
    assert "CONTROLLER_FAULT" in flat[i_fault][2]
    assert all(t == 0.0 and st != ServoCommand.STATE_RUNNING for st, t, _ in flat[i_fault:])
    assert any("CONTROLLER_FAULT" in " ".join(s.faults) for s in statuses if s.node == "pd_servo")
