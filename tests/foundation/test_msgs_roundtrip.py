"""Every gear_rattle_msgs message type goes through a real rclpy publisher and subscription
and arrives with all field values equal; the service and the action work end to end.

Publisher and subscription live in two separate rclpy contexts (two DDS participants), so the
messages cross Fast DDS discovery and transport on this host, in this test module's own
ROS_DOMAIN_ID with ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST.
"""

from __future__ import annotations

import os
import time

import pytest

from foundation_support import bag_type_names, diff, plain, rosbags_typestore, sample_message, type_names

pytestmark = pytest.mark.ros

TIMEOUT_S = 15.0
BAG_TYPES = set(bag_type_names())


class Graph:
    """Two rclpy contexts on one domain, each with a node and an executor.  The executors are
    spun from the test's own thread (spin_until): rclpy entities must not be created or
    destroyed while another thread is spinning them."""

    def __init__(self, domain_id: int):
        import rclpy
        from rclpy.context import Context
        from rclpy.executors import SingleThreadedExecutor

        os.environ["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
        self._rclpy = rclpy
        self.contexts, self.nodes, self.executors = [], [], []
        for name in ("rattle_test_a", "rattle_test_b"):
            context = Context()
            rclpy.init(context=context, domain_id=domain_id)
            node = rclpy.create_node(name, context=context)
            executor = SingleThreadedExecutor(context=context)
            executor.add_node(node)
            self.contexts.append(context)
            self.nodes.append(node)
            self.executors.append(executor)

    def spin_until(self, done, timeout_s: float = TIMEOUT_S, action=None) -> bool:
        """Spin both executors until done() is true (or timeout); call action() every ~0.2 s."""
        deadline = time.monotonic() + timeout_s
        next_action = 0.0
        while not done():
            now = time.monotonic()
            if now > deadline:
                return False
            if action is not None and now >= next_action:
                action()
                next_action = now + 0.2
            for executor in self.executors:
                executor.spin_once(timeout_sec=0.005)
        return True

    def close(self):
        for executor, node in zip(self.executors, self.nodes):
            executor.remove_node(node)
            executor.shutdown(timeout_sec=1)
            node.destroy_node()
        for context in self.contexts:
            self._rclpy.shutdown(context=context)


@pytest.fixture(scope="module")
def graph(module_ros_domain_id):
    g = Graph(module_ros_domain_id)
    yield g
    g.close()


def _qos():
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

    return QoSProfile(
        depth=10,
        history=HistoryPolicy.KEEP_LAST,
        reliability=ReliabilityPolicy.RELIABLE,
        durability=DurabilityPolicy.VOLATILE,
    )


@pytest.fixture(scope="module")
def typestore():
    return rosbags_typestore()


@pytest.mark.parametrize("type_name", type_names())
def test_message_roundtrip_pub_sub(graph, typestore, type_name):
    sent = sample_message(type_name, seed=7)
    msg_type = type(sent)
    topic = "/rattle_test/" + type_name.replace("/", "_")
    got: list = []

    pub_node, sub_node = graph.nodes
    sub = sub_node.create_subscription(msg_type, topic, got.append, _qos())
    pub = pub_node.create_publisher(msg_type, topic, _qos())
    try:
        # discovery is per participant: wait until each side sees the other
        graph.spin_until(lambda: pub.get_subscription_count() >= 1 and sub_node.count_publishers(topic) >= 1)
        assert pub.get_subscription_count() >= 1, f"subscription on {topic} not discovered"
        assert sub_node.count_publishers(topic) >= 1, f"publisher on {topic} not discovered"
        if type_name in BAG_TYPES:
            # the type hash the graph announces is the one rosbags computes for the bag metadata
            (info,) = sub_node.get_publishers_info_by_topic(topic)
            assert str(info.topic_type_hash) == typestore.hash_rihs01(type_name)
        graph.spin_until(lambda: bool(got), action=lambda: pub.publish(sent))
        assert got, f"no {type_name} received on {topic} within {TIMEOUT_S} s"
        received = got[0]
        assert type(received) is msg_type
        differences = diff(plain(sent), plain(received))
        assert not differences, f"{type_name} changed on the way: {differences}"
        assert received == sent
    finally:
        pub_node.destroy_publisher(pub)
        sub_node.destroy_subscription(sub)


def test_sample_messages_are_not_default():
    """The samples set every field (so that the round trips above mean something)."""
    for type_name in type_names():
        sample = sample_message(type_name)
        default = type(sample)()
        for field in sample.get_fields_and_field_types():
            assert plain(getattr(sample, field)) != plain(getattr(default, field)), f"{type_name}.{field}"


def test_set_forcing_service(graph):
    from gear_rattle_msgs.srv import SetForcing

    server_node, client_node = graph.nodes
    requests = []

    def handle(request, response):
        requests.append(request)
        response.accepted = request.eps_rad >= 0.0
        response.reason = request.run_id or "generated"
        return response

    service = server_node.create_service(SetForcing, "/rattle_test/set_forcing", handle)
    client = client_node.create_client(SetForcing, "/rattle_test/set_forcing")
    try:
        graph.spin_until(client.service_is_ready)
        assert client.service_is_ready(), "SetForcing service not discovered"
        request = sample_message("gear_rattle_msgs/srv/SetForcing_Request", seed=3)
        request.eps_rad = 0.43
        future = client.call_async(request)
        graph.spin_until(future.done)
        assert future.done(), "SetForcing call did not complete"
        response = future.result()
        assert response.accepted is True
        assert response.reason == request.run_id
        assert requests == [request]
    finally:
        client_node.destroy_client(client)
        server_node.destroy_service(service)


def test_run_sweep_action_with_feedback(graph):
    from rclpy.action import ActionClient, ActionServer

    from gear_rattle_msgs.action import RunSweep

    server_node, client_node = graph.nodes

    def execute(goal_handle):
        goal = goal_handle.request
        runs = [(e, p) for e in goal.eps_values_rad for p in goal.phase_values_rad]
        for i, (eps, phase) in enumerate(runs):
            feedback = RunSweep.Feedback(
                run_index=i, runs_total=len(runs), eps_rad=eps, phase_rad=phase, segment="forcing",
                fraction_done=(i + 1) / len(runs),
            )
            goal_handle.publish_feedback(feedback)
        goal_handle.succeed()
        return RunSweep.Result(success=True, message="done", runs_completed=len(runs))

    server = ActionServer(server_node, RunSweep, "/rattle_test/run_sweep", execute)
    client = ActionClient(client_node, RunSweep, "/rattle_test/run_sweep")
    feedbacks = []
    try:
        graph.spin_until(client.server_is_ready)
        assert client.server_is_ready(), "RunSweep action server not discovered"
        goal = RunSweep.Goal(eps_values_rad=[0.39, 0.43], phase_values_rad=[0.0, 0.7854, 1.5708], rotation_hz=1.0,
                             baseline_s=20.0, ramp_s=5.0, forcing_s=60.0, run_prefix="t")
        send = client.send_goal_async(goal, feedback_callback=lambda fb: feedbacks.append(fb.feedback))
        graph.spin_until(send.done)
        goal_handle = send.result()
        assert goal_handle is not None and goal_handle.accepted
        result_future = goal_handle.get_result_async()
        graph.spin_until(result_future.done)
        assert result_future.done(), "RunSweep result not received"
        result = result_future.result().result
        assert result.success and result.runs_completed == 6 and result.message == "done"
        # feedback travels on a topic of its own: give the last ones time to arrive
        graph.spin_until(lambda: len(feedbacks) >= 6, timeout_s=5.0)
        assert feedbacks, "no feedback received"
        indices = [fb.run_index for fb in feedbacks]
        assert indices == sorted(indices) and all(fb.runs_total == 6 for fb in feedbacks)
        last = feedbacks[-1]
        assert last.segment == "forcing" and 0.0 < last.fraction_done <= 1.0
    finally:
        client.destroy()
        server.destroy()
