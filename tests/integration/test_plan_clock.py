"""A plan never starts in the rig's past: the generator waits for /clock, the servo refuses a late plan.

The failure these guard against (seen in CI): in lockstep the forcing generator accepted the sweep
before its first ``/clock`` message, so its time was 0 and the plan started at t = 0.2 s while the
rig's clock was seconds further.  The servo then engaged half-way through the first run: the
setpoint stepped by the motion already due, the drive lurched, the first run's eccentricity fit
and every measurement of that run were wrong.
"""

from __future__ import annotations

import threading
import time

import it_support as support
import pytest

pytestmark = pytest.mark.ros


@pytest.fixture
def sim_time_generator(it_domains):
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter

    from gear_rattle_nodes.forcing_generator import ForcingGenerator

    domain = it_domains()
    with support.ros_context(domain) as ctx:
        node = ForcingGenerator(context=ctx, parameter_overrides=[
            Parameter("rig_file", value=str(support.SEED_RIG)), Parameter("use_sim_time", value=True),
            Parameter("clock_wait_s", value=0.5), Parameter("baseline_s", value=1.0),
            Parameter("forcing_s", value=2.0), Parameter("ramp_s", value=1.0),
        ])
        import rclpy

        client_node = rclpy.create_node("plan_clock_client", context=ctx)
        ex = MultiThreadedExecutor(num_threads=4, context=ctx)
        ex.add_node(node)
        ex.add_node(client_node)
        stop = threading.Event()

        def spin():
            while not stop.is_set():
                ex.spin_once(timeout_sec=0.05)

        th = threading.Thread(target=spin, daemon=True)
        th.start()
        try:
            yield node, client_node
        finally:
            stop.set()
            th.join(timeout=5)
            ex.shutdown(timeout_sec=2)
            node.destroy_node()
            client_node.destroy_node()


def _call(client, request, timeout=10.0):
    fut = client.call_async(request)
    end = time.monotonic() + timeout
    while not fut.done() and time.monotonic() < end:
        time.sleep(0.01)
    assert fut.done(), "no answer"
    return fut.result()


def test_a_sim_time_generator_plans_only_once_the_clock_runs(sim_time_generator):
    from rosgraph_msgs.msg import Clock

    from gear_rattle_msgs.srv import SetForcing

    node, cn = sim_time_generator
    cli = cn.create_client(SetForcing, "/forcing_generator/set_forcing")
    assert cli.wait_for_service(timeout_sec=10)
    request = SetForcing.Request(eps_rad=0.43, phase_rad=1.0, rotation_hz=1.0, baseline_s=1.0, ramp_s=1.0,
                                 forcing_s=2.0, run_id="r")
    t0 = time.monotonic()
    res = _call(cli, request)
    assert not res.accepted
    assert "no /clock" in res.reason and "clock_wait_s" in res.reason, res.reason
    assert time.monotonic() - t0 >= 0.5  # it waited clock_wait_s for the clock
    assert node._plan is None  # noqa: SLF001 - nothing planned

    sim_time_s = 7.0
    pub = cn.create_publisher(Clock, "/clock", 10)
    msg = Clock()
    msg.clock.sec = int(sim_time_s)
    stop = threading.Event()

    def tick():  # /clock at 20 Hz, held at 7 s
        while not stop.is_set():
            pub.publish(msg)
            time.sleep(0.05)

    th = threading.Thread(target=tick, daemon=True)
    th.start()
    try:
        end = time.monotonic() + 10.0
        while node._now_ns() <= 0 and time.monotonic() < end:  # noqa: SLF001
            time.sleep(0.02)
        res = _call(cli, request)
    finally:
        stop.set()
        th.join(timeout=2)
    assert res.accepted, res.reason
    plan = node._plan  # noqa: SLF001
    assert plan.start_time_ns == pytest.approx((sim_time_s + node.p("start_delay_s")) * 1e9, abs=1e6)


def _reading(t_s: float, angle_rad: float):
    from gear_rattle_nodes.hardware.interface import EncoderReading

    counts = int(round(angle_rad / (2 * 3.141592653589793) * 40000))
    return EncoderReading(hardware_stamp_ns=int(t_s * 1e9), sequence=int(t_s * 1000), raw_counts_drive=counts,
                          raw_counts_driven=counts, counts_drive=counts, counts_driven=counts,
                          drive_angle_rad=angle_rad, driven_angle_rad=angle_rad, counts_per_rev=40000)


@pytest.mark.parametrize("late_s, engages", [(0.1, True), (3.0, False)])
def test_the_servo_refuses_a_plan_first_seen_half_run(it_domains, late_s, engages):
    from rclpy.parameter import Parameter
    from std_msgs.msg import String

    from gear_rattle_analysis.plan import ForcingPlan, build_sweep
    from gear_rattle_nodes.pd_servo import PdServoNode

    plan_start_s = 10.0
    sweep = build_sweep([0.43], [1.0], 1.0, 3.0, 1.0, 4.0, 2.0)
    plan = ForcingPlan.from_sweep("plan1", int(plan_start_s * 1e9), sweep, 2.0)
    with support.ros_context(it_domains()) as ctx:
        node = PdServoNode(context=ctx, parameter_overrides=[Parameter("rig_file", value=str(support.SEED_RIG)),
                                                             Parameter("watchdog_timeout_s", value=10.0)])
        try:
            node._on_plan(String(data=plan.to_json()))  # noqa: SLF001 - the subscription's callback
            t = plan_start_s + late_s
            enabled = []
            for _ in range(50):  # 50 ms of samples from the moment the plan is first seen
                tick = node.update(_reading(t, 1.0), int(t * 1e9))
                enabled.append(tick.enable)
                assert abs(tick.torque_nm) <= node.torque_limit_nm
                t += 0.001
            if engages:
                assert all(enabled)
                assert node.aborted_plan is None and not node.refused_plan
            else:
                assert not any(enabled)  # the motor stays off: the setpoint would have stepped by rad
                assert node.aborted_plan == "plan1"
                assert "refused" in node.refused_plan and "max_late_start_s" in node.refused_plan
                # ... for the whole plan; the next plan engages
                nxt = ForcingPlan.from_sweep("plan2", int(t * 1e9), sweep, 2.0)
                node._on_plan(String(data=nxt.to_json()))  # noqa: SLF001
                tick = node.update(_reading(t + 0.001, 1.0), int((t + 0.001) * 1e9))
                assert tick.enable
        finally:
            node.destroy_node()
