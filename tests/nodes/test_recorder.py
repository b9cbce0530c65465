"""Tests of the recorder node: clean stop on SIGINT/SIGTERM, topic selection, loss report, faults."""

from __future__ import annotations

import importlib.util
import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

_spec = importlib.util.spec_from_file_location("_bag_writer_tests", Path(__file__).with_name("test_bag_writer.py"))
bw = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bw)

from gear_rattle_analysis.bag.reader import BagReader  # noqa: E402

pytestmark = [pytest.mark.ros, pytest.mark.integration]


def _env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env.update(ROS_DOMAIN_ID=str(domain), ROS_AUTOMATIC_DISCOVERY_RANGE="LOCALHOST", PYTHONUNBUFFERED="1")
    return env


class _Graph:
    """In-process node (own context) with publishers and an optional status subscriber."""

    def __init__(self, domain: int) -> None:
        import rclpy
        from rclpy.executors import SingleThreadedExecutor

        self.ctx = rclpy.Context()
        rclpy.init(context=self.ctx, domain_id=domain)
        self.node = rclpy.create_node("test_source", context=self.ctx)
        self.ex = SingleThreadedExecutor(context=self.ctx)
        self.ex.add_node(self.node)
        self.running = True
        self.thread = threading.Thread(target=self._spin, daemon=True)
        self.thread.start()

    def _spin(self) -> None:
        while self.running:
            self.ex.spin_once(timeout_sec=0.05)

    def publisher(self, cls, topic):
        from rclpy.qos import QoSProfile, ReliabilityPolicy

        return self.node.create_publisher(cls, topic, QoSProfile(depth=2000, reliability=ReliabilityPolicy.RELIABLE))

    def close(self) -> None:
        self.running = False
        self.thread.join(timeout=5)
        self.node.destroy_node()
        self.ctx.try_shutdown()


def _wait(cond, timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


def _encoder(i: int):
    from gear_rattle_msgs.msg import EncoderSample

    m = EncoderSample()
    m.header.frame_id = "sim" if i % 2 else "rig"
    m.header.stamp.sec = i // 1000
    m.sequence = i
    m.hardware_stamp_ns = 1_000_000 * i
    m.counts_drive = 4 * i
    m.drive_angle_rad = 1e-3 * i
    return m


def _publish_1khz(pubs_and_makers, n: int) -> None:
    t0 = time.monotonic()
    for i in range(n):
        target = t0 + i * 1e-3
        while (now := time.monotonic()) < target:
            time.sleep(max(0.0, target - now - 2e-4))
        for pub, make in pubs_and_makers:
            pub.publish(make(i))


@pytest.mark.parametrize("stop_signal", [signal.SIGINT, signal.SIGTERM])
def test_record_then_stop_keeps_every_message(tmp_path, stop_signal, ros_domain_id):
    pytest.importorskip("rclpy")
    from rclpy.serialization import deserialize_message
    from std_msgs.msg import UInt32

    domain = ros_domain_id
    bag = tmp_path / "rec"
    # SIGINT run: explicit --topics; SIGTERM run: the default selection (gear_rattle_msgs types only)
    args = ["--topics", "/seq", "/encoder/sample"] if stop_signal == signal.SIGINT else []
    g = _Graph(domain)
    enc_pub = g.publisher(type(_encoder(0)), "/encoder/sample")
    seq_pub = g.publisher(UInt32, "/seq")
    proc = subprocess.Popen(
        [sys.executable, "-m", "gear_rattle_nodes.recorder", "-o", str(bag), *args],
        env=_env(domain),
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    try:
        want = [enc_pub, seq_pub] if stop_signal == signal.SIGINT else [enc_pub]
        assert _wait(lambda: all(p.get_subscription_count() > 0 for p in want), 30), "recorder did not subscribe"
        time.sleep(0.3)
        n = 1000
        _publish_1khz([(enc_pub, _encoder), (seq_pub, lambda i: UInt32(data=i))], n)
        if stop_signal == signal.SIGINT:
            time.sleep(0.3)
        proc.send_signal(stop_signal)  # SIGTERM right after the burst: the queue must be drained
        out, _ = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
        g.close()
    assert proc.returncode == 0, out
    assert "complete" in out and f"/encoder/sample [gear_rattle_msgs/msg/EncoderSample]: {n} written" in out, out
    assert "0 dropped (queue full)" in out and "0 missing (sequence gaps)" in out
    r = BagReader(bag)
    meta = yaml.safe_load((bag / "metadata.yaml").read_text())["rosbag2_bagfile_information"]
    assert meta["relative_file_paths"] == ["rec_0.mcap"] and meta["message_count"] == r.message_count
    enc = r.topic_arrays("/encoder/sample", "gear_rattle_msgs/msg/EncoderSample")
    assert np.array_equal(enc["sequence"], np.arange(n))
    assert np.allclose(enc["drive_angle_rad"], 1e-3 * np.arange(n))
    stored = [m.data for m in r.raw_messages(["/encoder/sample"])]
    cls = type(_encoder(0))  # compare decoded messages: CDR padding bytes are not defined
    assert [deserialize_message(d, cls) for d in stored[:50]] == [_encoder(i) for i in range(50)]
    if stop_signal == signal.SIGINT:
        assert np.array_equal(r.topic_arrays("/seq")["data"], np.arange(n))
    else:
        assert "/seq" not in r.topics  # not a suite type: not in the default selection
    hashes = {
        t["topic_metadata"]["name"]: t["topic_metadata"]["type_description_hash"]
        for t in meta["topics_with_message_count"]
    }
    assert hashes["/encoder/sample"] == bw.TypeRegistry().type_hash("gear_rattle_msgs/msg/EncoderSample")


def test_unwritable_output_is_one_fault_line_exit_2(tmp_path, capsys, ros_domain_id):
    pytest.importorskip("rclpy")
    from gear_rattle_nodes import recorder as rec_mod

    (tmp_path / "file").write_text("x")
    assert rec_mod.main(["-o", str(tmp_path / "file" / "bag")]) == 2
    faults = [ln for ln in capsys.readouterr().err.splitlines() if "FAULT" in ln]
    assert len(faults) == 1 and "cannot create bag" in faults[0] and "file/bag" in faults[0]
    (tmp_path / "exists").mkdir()
    assert rec_mod.main(["-o", str(tmp_path / "exists")]) == 2
    faults = [ln for ln in capsys.readouterr().err.splitlines() if "FAULT" in ln]
    assert len(faults) == 1 and "exists already" in faults[0]


def test_disk_full_stops_the_recording_not_the_graph(tmp_path, monkeypatch, ros_context):
    """A disk that fills mid-run (simulated ENOSPC): one FAULT line, a FAULT status, the file cut
    back to its last complete chunk, the subscriptions still drained (publishers never wait), and
    counts that a recovery confirms."""
    pytest.importorskip("rclpy")
    import rclpy
    from rclpy.executors import SingleThreadedExecutor

    from gear_rattle_analysis.bag.recover import recover_bag
    from gear_rattle_msgs.msg import RigStatus
    from gear_rattle_nodes import recorder as rec_mod

    disk = bw._disk_of(monkeypatch, 12_000)
    rec = rec_mod.Recorder(
        rec_mod.RecorderOptions(
            output=tmp_path / "full", topics=("/encoder/sample",), chunk_interval_s=0.05, fsync=False
        ),
        context=ros_context,
    )
    statuses: list = []
    src = rclpy.create_node("src", context=ros_context)
    src.create_subscription(RigStatus, rec_mod.STATUS_TOPIC, statuses.append, 10)
    pub = src.create_publisher(type(_encoder(0)), "/encoder/sample", 1000)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(rec.node)
    ex.add_node(src)
    rec.open()

    def spin_until(cond, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not cond():
            ex.spin_once(timeout_sec=0.02)
        return cond()

    assert spin_until(lambda: pub.get_subscription_count() > 0, 20)
    statuses.clear()
    rec.publish_status()  # before any message: where the servo's flow control takes its offset
    assert spin_until(lambda: bool(statuses), 5)
    first = statuses[0]
    i = 0
    while rec.fault is None and i < 5000:
        pub.publish(_encoder(i))
        ex.spin_once(timeout_sec=0.001)
        i += 1
        if i % 50 == 0:
            time.sleep(0.06)  # let a chunk close
    assert rec.fault is not None and "No space left on device" in rec.fault and disk["written"] == 12_000
    assert spin_until(lambda: any(s.level == RigStatus.LEVEL_FAULT for s in statuses), 10)
    fault = next(s for s in statuses if s.level == RigStatus.LEVEL_FAULT)
    assert fault.node == "recorder" and "No space left on device" in fault.faults[0]
    assert "recording stopped" in fault.detail
    sent = i
    for k in range(sent, sent + 200):  # still taking (and dropping) what is published
        pub.publish(_encoder(k))
    assert spin_until(lambda: rec.topics["/encoder/sample"].received >= sent + 200 and not rec.queue, 10)
    state = rec.topics["/encoder/sample"]
    mcap = tmp_path / "full" / "full_0.mcap"
    assert mcap.stat().st_size == rec.bag.durable_offset  # cut back to the last complete chunk
    assert rec.close() == 1
    lost = rec.lost()["/encoder/sample"]
    assert lost["dropped_fault"] >= 200 and lost["written"] + lost["dropped_fault"] == lost["received"]
    assert "FAULT" in rec.summary_lines()[0]
    statuses.clear()
    rec.publish_status()
    assert spin_until(lambda: bool(statuses), 5)
    last = statuses[-1]
    waiting = last.messages_queued
    assert last.datagrams_accepted + last.datagrams_rejected + waiting == state.received  # every message taken
    # the lockstep servo's flow control, fed these statuses, sees the recorder caught up: no wait
    import types

    from gear_rattle_nodes.pd_servo import PdServoNode

    servo = types.SimpleNamespace(flow_offset=None, flow_received=None, published_streams=0)
    PdServoNode._on_flow_status(servo, first)
    servo.published_streams = state.received
    PdServoNode._on_flow_status(servo, last)
    assert PdServoNode.flow_lag(servo) == 0
    monkeypatch.undo()
    report = recover_bag(tmp_path / "full", fsync=False)
    assert 0 < report.messages == state.written == last.datagrams_accepted  # the count on disk is true
    rec.node.destroy_node()
    src.destroy_node()


@pytest.mark.parametrize("args", [["--max-queue", "0"], ["--chunk-interval-s", "nan"], ["--chunk-interval-s", "-1"],
                                  ["--chunk-interval-s", "inf"], ["--qos-depth", "0"], ["--chunk-size", "0"],
                                  ["--max-duration-s", "nan"]])
def test_bad_recorder_arguments_are_one_line_exit_2(tmp_path, capsys, args):
    from gear_rattle_nodes import recorder as rec_mod

    assert rec_mod.main(["-o", str(tmp_path / "bag"), *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("rattle record: error: ") and args[0] in err[0] and args[1] in err[0]
    assert not (tmp_path / "bag").exists()


def test_loss_accounting_queue_overflow_and_sequence_gaps(tmp_path, ros_context):
    """The callback and writer thread count queue overflow and publication-sequence gaps."""
    pytest.importorskip("rclpy")

    from gear_rattle_nodes import recorder as rec_mod

    rec = rec_mod.Recorder(
        rec_mod.RecorderOptions(output=tmp_path / "acc", topics=("/none",), status=False), context=ros_context
    )
    rec.open()
    cid = rec.bag.add_topic("/fake", "std_msgs/msg/UInt32")
    state = rec_mod._TopicState("/fake", "std_msgs/msg/UInt32", cid)
    rec.topics["/fake"], rec._by_channel[cid] = state, state
    callback = rec._make_callback(state)
    gid = {"implementation_identifier": "x", "data": b"\x01" * 16}
    for k, pseq in enumerate([1, 2, 5, 6, 7, 10]):  # 3, 4, 8, 9 never arrived
        info = {
            "received_timestamp": 1000 + k,
            "source_timestamp": 900 + k,
            "publication_sequence_number": pseq,
            "publisher_gid": gid,
        }
        callback(b"\x00\x01\x00\x00" + pseq.to_bytes(4, "little"), info)
    assert _wait(lambda: state.written == 6, 5)
    rec.options.max_queue = 0  # from now on every message overflows the queue
    full = rec._make_callback(state)
    for k in range(5):
        full(b"\x00\x01\x00\x00\x00\x00\x00\x00", {"received_timestamp": 2000 + k, "source_timestamp": 0})
    assert rec.close() == 0
    lost = rec.lost()["/fake"]
    assert lost == {"received": 11, "written": 6, "dropped_queue": 5, "dropped_fault": 0, "gaps": 4}
    assert "6 written, 5 dropped (queue full), 0 lost (fault), 4 missing (sequence gaps)" in rec.summary_lines()[1]
    from gear_rattle_analysis.bag.reader import BagReader as _R

    arr = _R(tmp_path / "acc").topic_arrays("/fake")
    assert arr["data"].tolist() == [1, 2, 5, 6, 7, 10] and arr["publish_time_ns"].tolist() == list(range(900, 906))
    rec.node.destroy_node()


# -- batched streams ------------------------------------------------------------------------------
def _batches(n: int, sizes: list[int]):
    """EncoderSampleBatch and ServoCommandBatch messages holding samples 0..n-1 in batches of ``sizes``,
    and the equal per-sample EncoderSample / ServoCommand messages."""
    from gear_rattle_msgs.msg import EncoderSample, EncoderSampleBatch, ServoCommand, ServoCommandBatch

    singles_e, singles_c, batches_e, batches_c = [], [], [], []
    for i in range(n):
        stamp = 5_000_000_000 + 1_000_000 * i
        e = EncoderSample()
        e.header.frame_id = "sim"
        e.header.stamp.sec, e.header.stamp.nanosec = divmod(stamp, 1_000_000_000)
        e.hardware_stamp_ns, e.sequence, e.counts_per_rev = 1_000_000 * i, 7 + i, 40000
        e.counts_drive, e.counts_driven = 3 * i, -2 * i
        e.drive_angle_rad, e.driven_angle_rad = 1e-3 * i, -5e-4 * i
        c = ServoCommand()
        c.header.stamp = e.header.stamp
        c.torque_nm, c.unsaturated_torque_nm, c.tracking_error_rad = 0.01 * i, 0.02 * i, 1e-5 * i
        c.saturated = i % 3 == 0
        c.state = ServoCommand.STATE_FAULT if i >= n - 5 else ServoCommand.STATE_RUNNING
        c.fault_reason = "watchdog" if c.state == ServoCommand.STATE_FAULT else ""
        c.encoder_sequence = e.sequence
        singles_e.append(e)
        singles_c.append(c)
    k = 0
    for size in sizes:
        es, cs = singles_e[k:k + size], singles_c[k:k + size]
        k += size
        b = EncoderSampleBatch()
        b.header.frame_id, b.header.stamp, b.counts_per_rev = "sim", es[-1].header.stamp, 40000
        b.stamp_ns = [m.header.stamp.sec * 1_000_000_000 + m.header.stamp.nanosec for m in es]
        for f in ("hardware_stamp_ns", "sequence", "counts_drive", "counts_driven", "drive_angle_rad",
                  "driven_angle_rad"):
            setattr(b, f, [getattr(m, f) for m in es])
        batches_e.append(b)
        bc = ServoCommandBatch()
        bc.header.stamp = cs[-1].header.stamp
        bc.stamp_ns = list(b.stamp_ns)
        for f in ("torque_nm", "unsaturated_torque_nm", "tracking_error_rad", "saturated", "state",
                  "encoder_sequence"):
            setattr(bc, f, [getattr(m, f) for m in cs])
        bc.fault_reason = next((m.fault_reason for m in cs if m.fault_reason), "")
        batches_c.append(bc)
    assert k == n
    return singles_e, singles_c, batches_e, batches_c


def _write_bag(path: Path, topics: dict[str, tuple[str, list]]) -> Path:
    from rclpy.serialization import serialize_message

    from gear_rattle_analysis.bag.writer import BagWriter

    with BagWriter(path) as w:
        cids = {t: w.add_topic(t, typ) for t, (typ, _) in topics.items()}
        t = 1_000_000_000
        for topic, (_typ, msgs) in topics.items():
            for k, m in enumerate(msgs):
                w.write(cids[topic], t + k, serialize_message(m), t + k, k)
    return path


ENC_KEYS = ("stamp_ns", "header.stamp.sec", "header.stamp.nanosec", "header.frame_id", "hardware_stamp_ns",
            "sequence", "counts_drive", "counts_driven", "counts_per_rev", "drive_angle_rad", "driven_angle_rad")
CMD_KEYS = ("stamp_ns", "header.stamp.sec", "header.stamp.nanosec", "torque_nm", "unsaturated_torque_nm",
            "tracking_error_rad", "saturated", "state", "fault_reason", "encoder_sequence")


@pytest.mark.parametrize("sizes", [[50] * 6, [50, 50, 13, 50, 1, 36]], ids=["equal", "ragged"])
def test_batched_and_per_sample_bags_read_the_same_per_sample(tmp_path, sizes):
    """BagReader.encoder_samples / servo_commands: a bag of batches (all of one size, which the
    vectorised decoder reads as 2-D arrays, or ragged ones) gives exactly the arrays of the same
    samples recorded one message per sample; a bag with both forms gives both."""
    pytest.importorskip("rclpy")
    from gear_rattle_analysis.bag.streams import encoder_samples, servo_commands

    n = sum(sizes)
    se, sc, be, bc = _batches(n, sizes)
    single = BagReader(_write_bag(tmp_path / "single", {
        "/encoder/sample": ("gear_rattle_msgs/msg/EncoderSample", se),
        "/servo/command": ("gear_rattle_msgs/msg/ServoCommand", sc)}))
    batched = BagReader(_write_bag(tmp_path / "batched", {
        "/encoder/samples": ("gear_rattle_msgs/msg/EncoderSampleBatch", be),
        "/servo/commands": ("gear_rattle_msgs/msg/ServoCommandBatch", bc)}))
    for read, keys in ((encoder_samples, ENC_KEYS), (servo_commands, CMD_KEYS)):
        a, b = read(single), read(batched)
        for key in keys:
            assert a[key].shape == (n,) and b[key].shape == (n,), key
            assert a[key].tolist() == b[key].tolist(), key
    assert batched.encoder_samples()["sequence"].tolist() == list(range(7, 7 + n))
    # only some fields decoded (the analysis reads two): the same values, none of the others
    picked = ("drive_angle_rad", "counts_per_rev")
    for reader in (single, batched):
        few, full = reader.encoder_samples(fields=picked), reader.encoder_samples()
        assert set(few) == {*picked, "stamp_ns", "header.stamp.sec", "header.stamp.nanosec"}
        assert all(few[k].tolist() == full[k].tolist() for k in few)
    assert servo_commands(batched)["fault_reason"].tolist()[-6:] == [""] + ["watchdog"] * 5
    both = BagReader(_write_bag(tmp_path / "both", {
        "/encoder/sample": ("gear_rattle_msgs/msg/EncoderSample", se[:10]),
        "/encoder/samples": ("gear_rattle_msgs/msg/EncoderSampleBatch", be)}))
    assert sorted(both.encoder_samples()["sequence"].tolist()) == sorted(list(range(7, 17)) + list(range(7, 7 + n)))
    from gear_rattle_analysis.bag import BagTopicError

    with pytest.raises(BagTopicError, match="/encoder/sample.*nor /encoder/samples"):
        encoder_samples(BagReader(_write_bag(tmp_path / "none", {
            "/servo/command": ("gear_rattle_msgs/msg/ServoCommand", sc[:3])})))


def test_recorder_records_batched_streams_without_loss(tmp_path, ros_context):
    """The recorder is generic: EncoderSampleBatch / ServoCommandBatch arrive complete, in order,
    and read back per sample equal to what was published."""
    pytest.importorskip("rclpy")
    import rclpy
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    from gear_rattle_nodes import recorder as rec_mod

    sizes = [50] * 40 + [17]
    n = sum(sizes)
    _se, _sc, be, bc = _batches(n, sizes)
    rec = rec_mod.Recorder(rec_mod.RecorderOptions(output=tmp_path / "rec", topics=("/encoder/samples", "/servo/commands"),
                                                   chunk_interval_s=0.05, fsync=False, status=False),
                           context=ros_context)
    src = rclpy.create_node("src", context=ros_context)
    qos = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)
    pe = src.create_publisher(type(be[0]), "/encoder/samples", qos)
    pc = src.create_publisher(type(bc[0]), "/servo/commands", qos)
    ex = SingleThreadedExecutor(context=ros_context)
    ex.add_node(rec.node)
    ex.add_node(src)
    rec.open()

    def spin_until(cond, timeout):
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline and not cond():
            ex.spin_once(timeout_sec=0.02)
        return cond()

    assert spin_until(lambda: rec.discover() or (pe.get_subscription_count() > 0 and pc.get_subscription_count() > 0), 20)
    for e, c in zip(be, bc):
        pe.publish(e)
        pc.publish(c)
        ex.spin_once(timeout_sec=0.0)
    assert spin_until(lambda: all(s.received == len(sizes) for s in rec.topics.values()), 20)
    assert rec.close() == 0
    assert {t: (v["written"], v["gaps"], v["dropped_queue"]) for t, v in rec.lost().items()} == {
        "/encoder/samples": (len(sizes), 0, 0), "/servo/commands": (len(sizes), 0, 0)}
    r = BagReader(tmp_path / "rec")
    enc, cmd = r.encoder_samples(), r.servo_commands()
    assert enc["sequence"].tolist() == list(range(7, 7 + n))
    assert np.allclose(enc["drive_angle_rad"], 1e-3 * np.arange(n))
    assert cmd["encoder_sequence"].tolist() == list(range(7, 7 + n))
    assert cmd["saturated"].tolist() == [i % 3 == 0 for i in range(n)]
    rec.node.destroy_node()
    src.destroy_node()
