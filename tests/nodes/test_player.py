"""Tests of the player: a synthetic bag played at rate 5 into a subscriber, /clock, errors."""

from __future__ import annotations

import importlib.util
import os
import re
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

_spec = importlib.util.spec_from_file_location("_bag_writer_tests", Path(__file__).with_name("test_bag_writer.py"))
bw = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bw)

from gear_rattle_analysis.bag.reader import BagReader  # noqa: E402
from gear_rattle_analysis.bag.writer import BagWriter, TypeRegistry  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.integration]


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    return env


def _synthetic_bag(path: Path, n: int = 400, period_s: float = 0.005) -> Path:
    """EncoderSample and UInt32 at 200 Hz for 2 s, written with the installed definitions."""
    reg = TypeRegistry()
    w = BagWriter(path, registry=reg, fsync=False)
    w.open()
    enc = w.add_topic("/encoder/sample", bw.ENCODER, qos=[{"reliability": "reliable", "depth": 100}])
    cnt = w.add_topic("/count", "std_msgs/msg/UInt32")
    UInt32 = reg.typestore.types["std_msgs/msg/UInt32"]
    t0 = 1_800_000_000_000_000_000
    for i in range(n):
        t = t0 + int(i * period_s * 1e9)
        w.write(enc, t, bw.encoder_bytes(reg, i, "sim"))
        w.write(cnt, t + 1000, reg.serialize(UInt32(data=i), "std_msgs/msg/UInt32"))
    w.close()
    return path


class _Sub:
    """In-process subscriber (own context) collecting raw bytes and /clock stamps."""

    def __init__(self, domain: int, topics: dict[str, type]) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from rosgraph_msgs.msg import Clock

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("test_sink", context=self.ctx)
        qos = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
        self.got: dict[str, list[tuple[float, bytes]]] = {t: [] for t in topics}
        self.clock: list[int] = []
        for topic, cls in topics.items():
            self.node.create_subscription(
                cls, topic, lambda d, t=topic: self.got[t].append((time.monotonic(), d)), qos, raw=True
            )
        self.node.create_subscription(
            Clock, "/clock", lambda m: self.clock.append(m.clock.sec * 1_000_000_000 + m.clock.nanosec), qos
        )
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.running = True
        self.thread.start()

    def _spin(self) -> None:
        while self.running:
            self.ex.spin_once(timeout_sec=0.05)

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=5)
        self.node.destroy_node()
        self.ctx.try_shutdown()


def test_play_rate_5_all_messages_in_order_equal_content_clock_monotonic(tmp_path, ros_domain_id):
    pytest.importorskip("rclpy")
    from std_msgs.msg import UInt32

    from gear_rattle_msgs.msg import EncoderSample

    bag = _synthetic_bag(tmp_path / "synthetic")
    stored = {t: [m.data for m in BagReader(bag).raw_messages([t])] for t in ("/encoder/sample", "/count")}
    sub = _Sub(ros_domain_id, {"/encoder/sample": EncoderSample, "/count": UInt32})
    try:
        t0 = time.monotonic()
        proc = subprocess.run(
            [
                sys.executable,
                "-m",
                "gear_rattle_nodes.player",
                str(bag),
                "--rate",
                "5",
                "--wait-for-subscribers-s",
                "10",
                "--delay-s",
                "0.5",
            ],
            env=_env(ros_domain_id),
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert proc.returncode == 0, proc.stderr
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and any(len(sub.got[t]) < len(stored[t]) for t in stored):
            time.sleep(0.05)
    finally:
        sub.close()
    for topic, data in stored.items():
        received = [d for _, d in sub.got[topic]]
        assert len(received) == len(data), (topic, len(received), len(data), proc.stdout, proc.stderr)
        assert received == data, f"{topic}: content or order differs"
    # rate 5: the 2 s bag plays in about 0.4 s (upper bound loose: the machine is shared)
    m = re.search(r"last pass: ([0-9.]+) s of bag in ([0-9.]+) s", proc.stdout)
    bag_s, wall_s = float(m.group(1)), float(m.group(2))
    assert bag_s == pytest.approx(2.0, abs=0.02)
    # the rate is respected (never faster than 5x); the upper bound only catches a stall
    assert 0.95 * bag_s / 5 <= wall_s < bag_s / 5 + 30.0, proc.stdout
    assert time.monotonic() - t0 < 120
    clk = sub.clock
    assert len(clk) > 10 and all(b >= a for a, b in zip(clk, clk[1:])), "clock not monotonic"
    r = BagReader(bag)
    # the first tick is the bag start (unless the /clock subscription matched a moment later)
    assert r.start_ns <= clk[0] <= r.start_ns + 200_000_000, clk[0] - r.start_ns
    assert clk[-1] >= r.end_ns - 20_000_000
    assert "published 800 messages" in proc.stdout


def test_play_start_offset_and_topic_selection(tmp_path, ros_domain_id):
    """In-process Player (no CLI): --topics and --start-offset-s."""
    pytest.importorskip("rclpy")
    from std_msgs.msg import UInt32

    from gear_rattle_nodes.player import Player, PlayerOptions

    bag = _synthetic_bag(tmp_path / "offset", n=200)
    sub = _Sub(ros_domain_id, {"/count": UInt32})
    try:
        opts = PlayerOptions(
            bag=bag, rate=10, topics=("/count",), start_offset_s=0.5, delay_s=0.2, wait_for_subscribers_s=10
        )
        player = Player(opts, context=sub.ctx)
        assert set(player.publishers) == {"/count"}
        assert player.run() == 100
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and len(sub.got["/count"]) < 100:
            time.sleep(0.05)
        player.node.destroy_node()
    finally:
        sub.close()
    values = [int.from_bytes(d[4:8], "little") for _, d in sub.got["/count"]]
    assert values == list(range(100, 200))  # 0.5 s at 200 Hz skipped
    assert sub.clock[0] == BagReader(bag).start_ns + 500_000_000


def test_play_duration_plays_only_the_window_after_the_offset(tmp_path, ros_domain_id):
    """--duration-s: the bag time [offset, offset + duration], then the clock at the window's end."""
    pytest.importorskip("rclpy")
    from std_msgs.msg import UInt32

    from gear_rattle_nodes.player import Player, PlayerOptions

    bag = _synthetic_bag(tmp_path / "window", n=200)
    sub = _Sub(ros_domain_id, {"/count": UInt32})
    try:
        opts = PlayerOptions(bag=bag, rate=10, topics=("/count",), start_offset_s=0.5, duration_s=0.25, delay_s=0.2,
                             wait_for_subscribers_s=10)
        player = Player(opts, context=sub.ctx)
        assert player.run() == 50
        deadline = time.monotonic() + 5
        while time.monotonic() < deadline and (len(sub.got["/count"]) < 50 or not sub.clock):
            time.sleep(0.05)
        player.node.destroy_node()
    finally:
        sub.close()
    values = [int.from_bytes(d[4:8], "little") for _, d in sub.got["/count"]]
    assert values == list(range(100, 150))  # /count i at i * 5 ms + 1 us: 0.5 s .. 0.75 s holds 100..149
    assert player.last_pass[0] == pytest.approx(0.25)
    assert max(sub.clock) == BagReader(bag).start_ns + 750_000_000


def test_play_errors_one_line_exit_2(tmp_path, capsys):
    pytest.importorskip("rclpy")
    from gear_rattle_nodes import player

    bag = _synthetic_bag(tmp_path / "errs", n=10)
    cases = [
        ([str(tmp_path / "missing")], "no such file or directory"),
        ([str(bag), "--topics", "/nope"], "topic /nope: not in bag"),
        ([str(bag), "--rate", "0"], "--rate must be positive"),
        ([str(bag), "--duration-s", "0"], "--duration-s = 0.0: must be a positive number"),
    ]
    torn = tmp_path / "torn"
    torn.mkdir()
    (torn / "torn_0.mcap").write_bytes((bag / "errs_0.mcap").read_bytes()[:500])
    cases.append(([str(torn)], "bag recover"))
    # a bag whose recorded definition differs from the installed one
    from rosbags.typesys import get_types_from_msg

    reg = TypeRegistry()
    reg.typestore.register(get_types_from_msg("uint64 sequence", "gear_rattle_msgs/msg/ServoCommand"))
    with BagWriter(tmp_path / "wrongtype", registry=reg, fsync=False) as w:
        cid = w.add_topic("/servo/command", "gear_rattle_msgs/msg/ServoCommand")
        w.write(cid, 1, b"\x00\x01\x00\x00" + (5).to_bytes(8, "little"))
    cases.append(
        (
            [str(tmp_path / "wrongtype")],
            "topic /servo/command: recorded gear_rattle_msgs/msg/ServoCommand differs from the installed definition",
        )
    )
    # a type that is not installed at all
    reg.typestore.register(get_types_from_msg("int32 x", "other_msgs/msg/Thing"))
    with BagWriter(tmp_path / "unknown", registry=reg, fsync=False) as w:
        cid = w.add_topic("/thing", "other_msgs/msg/Thing")
        w.write(cid, 1, b"\x00\x01\x00\x00" + (5).to_bytes(4, "little"))
    cases.append(([str(tmp_path / "unknown")], "topic /thing: message type other_msgs/msg/Thing is not installed"))
    for args, needle in cases:
        assert player.main([*args, "--delay-s", "0"]) == 2, args
        lines = capsys.readouterr().err.strip().splitlines()
        assert len(lines) == 1 and needle in lines[0], (args, lines)


def test_loop_and_record_replay_with_sim_time(tmp_path, ros_context):
    """Play with --loop into an in-process recorder on /clock time: the new bag carries bag time."""
    pytest.importorskip("rclpy")
    from rclpy.executors import SingleThreadedExecutor

    from gear_rattle_nodes import recorder as rec_mod
    from gear_rattle_nodes.player import Player, PlayerOptions

    bag = _synthetic_bag(tmp_path / "src", n=100)  # 0.5 s at 200 Hz
    rec = rec_mod.Recorder(
        rec_mod.RecorderOptions(output=tmp_path / "rerecorded", topics=("/count",), use_sim_time=True, status=False),
        context=ros_context,
    )
    rec.open()
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(rec.node)
    spinner = threading.Thread(target=rec_mod._spin, args=(ex,), daemon=True)
    spinner.start()
    player = Player(
        PlayerOptions(bag=bag, rate=2, topics=("/count",), loop=True, delay_s=0.2, clock_hz=1000),
        context=ros_context,
    )
    assert _wait_until(lambda: "/count" in rec.topics, 20), "recorder did not subscribe"
    assert player.wait_for_subscribers(10)
    runner = threading.Thread(target=player.run, daemon=True)
    runner.start()
    assert _wait_until(lambda: player.published >= 200, 20)  # two passes
    player.stop.set()
    runner.join(timeout=10)
    rec.settle()
    ex.shutdown(timeout_sec=2)
    spinner.join(timeout=5)
    assert rec.close() == 0
    player.node.destroy_node()
    rec.node.destroy_node()
    src = BagReader(bag)
    got = BagReader(tmp_path / "rerecorded").topic_arrays("/count")
    counts = np.bincount(got["data"].astype(np.int64), minlength=100)
    assert got["data"].size >= 200 and np.all(counts[:100] >= 2), "both passes recorded"
    # stamped with /clock (bag time; it restarts at every pass), not wall time. A message that
    # overtakes the first /clock of the recorder is stamped 0 (sim time not started): tolerated.
    t = got["log_time_ns"]
    in_bag_time = (t >= src.start_ns - 2_000_000) & (t <= src.end_ns + 50_000_000)
    assert np.all(in_bag_time | (t == 0)) and in_bag_time.mean() > 0.95, t


def _wait_until(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()
