"""forcing_generator: limits are enforced by the service, the action and the parameters, with reasons."""

from __future__ import annotations

import threading
import time

import it_support as support
import pytest

pytestmark = pytest.mark.ros


@pytest.fixture
def generator(it_domains):
    from rclpy.executors import MultiThreadedExecutor
    from rclpy.parameter import Parameter

    from gear_rattle_nodes.forcing_generator import ForcingGenerator

    domain = it_domains()
    with support.ros_context(domain) as ctx:
        node = ForcingGenerator(context=ctx, parameter_overrides=[
            Parameter("rig_file", value=str(support.SEED_RIG)), Parameter("baseline_s", value=1.0),
            Parameter("forcing_s", value=2.0), Parameter("ramp_s", value=1.0),
        ])
        import rclpy

        client_node = rclpy.create_node("limits_client", context=ctx)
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


def test_service_rejects_out_of_limit_forcing_with_a_reason(generator):
    from gear_rattle_msgs.srv import SetForcing

    node, cn = generator
    cli = cn.create_client(SetForcing, "/forcing_generator/set_forcing")
    assert cli.wait_for_service(timeout_sec=10)
    cases = [
        (dict(eps_rad=0.9, phase_rad=0.0, rotation_hz=1.0), "max_eps_rad"),
        (dict(eps_rad=0.4, phase_rad=0.0, rotation_hz=6.0), "max_rotation_hz"),
        (dict(eps_rad=0.8, phase_rad=0.0, rotation_hz=3.0), "acceleration"),
        (dict(eps_rad=float("nan"), phase_rad=0.0, rotation_hz=1.0), "finite"),
        (dict(eps_rad=-0.1, phase_rad=0.0, rotation_hz=1.0), ">= 0"),
    ]
    for fields, word in cases:
        res = _call(cli, SetForcing.Request(baseline_s=1.0, ramp_s=1.0, forcing_s=2.0, **fields))
        assert not res.accepted, fields
        assert word in res.reason, (fields, res.reason)
    ok = _call(cli, SetForcing.Request(eps_rad=0.43, phase_rad=1.0, rotation_hz=1.0, baseline_s=1.0, ramp_s=1.0,
                                       forcing_s=2.0, run_id="ok_run"))
    assert ok.accepted and ok.reason == "ok_run"
    busy = _call(cli, SetForcing.Request(eps_rad=0.43, phase_rad=1.0, rotation_hz=1.0))
    assert not busy.accepted and "busy" in busy.reason


def test_parameter_updates_are_validated_as_a_whole(generator):
    from rclpy.parameter import Parameter

    node, _ = generator
    # lowering the limit below the default eps is rejected (the whole set is checked)
    res = node.set_parameters([Parameter("max_eps_rad", value=0.3)])
    assert not res[0].successful and "max_eps_rad" in res[0].reason
    # an out-of-limit sweep grid is rejected
    res = node.set_parameters([Parameter("eps_values_rad", value=[0.4, 0.95])])
    assert not res[0].successful and "0.95" in res[0].reason
    # together: a limit raised and a grid that needs it, in one atomic update, is accepted
    res = node.set_parameters_atomically([Parameter("max_eps_rad", value=1.0), Parameter("eps_values_rad", value=[0.95])])
    assert res.successful, res.reason
    res = node.set_parameters([Parameter("max_acceleration_rad_per_s2", value=-1.0)])
    assert not res[0].successful and "> 0" in res[0].reason


def test_action_rejects_out_of_limit_sweep_with_a_reason(generator):
    from rclpy.action import ActionClient

    from gear_rattle_msgs.action import RunSweep

    _, cn = generator
    client = ActionClient(cn, RunSweep, "/forcing_generator/run_sweep")
    assert client.wait_for_server(timeout_sec=10)
    goal = RunSweep.Goal(eps_values_rad=[0.4, 1.2], phase_values_rad=[0.0], rotation_hz=1.0, baseline_s=1.0,
                         ramp_s=1.0, forcing_s=1.0)
    fut = client.send_goal_async(goal)
    end = time.monotonic() + 10
    while not fut.done() and time.monotonic() < end:
        time.sleep(0.01)
    handle = fut.result()
    rfut = handle.get_result_async()
    while not rfut.done() and time.monotonic() < end:
        time.sleep(0.01)
    result = rfut.result().result
    assert not result.success
    assert result.message.startswith("rejected:") and "max_eps_rad" in result.message
    client.destroy()


def test_the_rig_files_drive_limits_are_the_defaults_and_explicit_values_win(tmp_path, it_domains):
    from rclpy.parameter import Parameter

    from gear_rattle_nodes.forcing_generator import ForcingGenerator

    rig = tmp_path / "rig.yaml"
    rig.write_text(support.SEED_RIG.read_text().replace("max_eps_rad: 0.8 ", "max_eps_rad: 0.55 "))
    with support.ros_context(it_domains()) as ctx:
        node = ForcingGenerator(context=ctx, parameter_overrides=[Parameter("rig_file", value=str(rig))])
        explicit = ForcingGenerator(context=ctx, parameter_overrides=[
            Parameter("rig_file", value=str(rig)), Parameter("max_eps_rad", value=0.5)])
        try:
            assert node.get_parameter("max_eps_rad").value == 0.55
            assert explicit.get_parameter("max_eps_rad").value == 0.5
            assert node.get_parameter("rig_file").value == str(rig)
        finally:
            node.destroy_node()
            explicit.destroy_node()
