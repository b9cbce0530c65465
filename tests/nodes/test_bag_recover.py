"""Tests of ``bag recover``: torn tails, corrupt chunks, CLI errors, and (with ROS) a SIGKILLed recorder."""

from __future__ import annotations

import importlib.util
import os
import random
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

_spec = importlib.util.spec_from_file_location("_bag_writer_tests", Path(__file__).with_name("test_bag_writer.py"))
bw = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bw)

from gear_rattle_analysis.bag import BagCorruptError, BagExistsError  # noqa: E402
from gear_rattle_analysis.bag import recover as recover_mod  # noqa: E402
from gear_rattle_analysis.bag.reader import BagReader  # noqa: E402


def _chunk_ends_and_counts(closed_mcap: Path) -> list[tuple[int, int]]:
    """(end offset of chunk record, /encoder messages in it) from the summary of a closed file."""
    from mcap.reader import make_reader

    with open(closed_mcap, "rb") as fh:
        summary = make_reader(fh).get_summary()
    enc_id = next(c.id for c in summary.channels.values() if c.topic == "/encoder")
    out = []
    for ci in summary.chunk_indexes:
        off = ci.message_index_offsets.get(enc_id)
        n = 0
        if off is not None:  # message index record: opcode, length, channel id, array length, 16 B/entry
            with open(closed_mcap, "rb") as fh:
                fh.seek(off + 1 + 8 + 2)
                n = int.from_bytes(fh.read(4), "little") // 16
        out.append((ci.chunk_start_offset + ci.chunk_length, n))
    return out


@pytest.fixture(scope="module")
def torn_source(tmp_path_factory):
    """An unclosed recording (as SIGKILL leaves it) and the closed version of the same file."""
    tmp = tmp_path_factory.mktemp("src")
    reg = bw.registry(tmp)
    clock = bw.FakeClock()
    w = bw.write_encoder_bag(tmp / "rec", reg, 2000, per_chunk_s=0.1, period_s=0.001, clock=clock, close=False)
    clock.t += 1.0
    w.poll()
    snapshot = (tmp / "rec" / "rec_0.mcap").read_bytes()  # every chunk complete, no summary
    w.close()
    return snapshot, _chunk_ends_and_counts(tmp / "rec" / "rec_0.mcap")


def _torn_bag(tmp: Path, name: str, data: bytes) -> Path:
    d = tmp / name
    d.mkdir()
    (d / f"{name}_0.mcap").write_bytes(data)
    return d


@pytest.mark.parametrize("seed", [1, 2, 3, 4, 5])
def test_recover_random_cut_keeps_every_complete_chunk(tmp_path, torn_source, seed):
    snapshot, chunks = torn_source
    cut = random.Random(seed).randrange(chunks[0][0] - 100, len(snapshot))
    src = _torn_bag(tmp_path, "cut", snapshot[:cut])
    expected = sum(n for end, n in chunks if end <= cut)
    report = recover_mod.recover_bag(src)
    out = Path(report.output)
    assert out == tmp_path / "cut_recovered" and report.chunks_dropped == 0
    seq = BagReader(out).topic_arrays("/encoder", bw.ENCODER)["sequence"]
    assert np.array_equal(seq, np.arange(expected))  # contiguous from 0, nothing missing
    # opens with both rosbags and mcap readers
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    with Reader(out) as r:
        assert r.message_count == report.messages
    with open(out / "cut_recovered_0.mcap", "rb") as fh:
        assert make_reader(fh).get_summary().statistics.message_count == report.messages


def test_recover_drops_a_corrupt_chunk_and_keeps_the_rest(tmp_path, torn_source):
    snapshot, chunks = torn_source
    raw = bytearray(snapshot)
    start_of_third = chunks[1][0]
    while raw[start_of_third] != 0x06:  # skip the message index records of chunk 2
        start_of_third += 9 + int.from_bytes(raw[start_of_third + 1 : start_of_third + 9], "little")
    for k in range(100, 140):
        raw[start_of_third + k] ^= 0x5A
    src = _torn_bag(tmp_path, "rot", bytes(raw))
    report = recover_mod.recover_bag(src)
    assert report.chunks_dropped == 1
    seq = BagReader(report.output).topic_arrays("/encoder")["sequence"]
    lost = set(range(sum(n for _, n in chunks))) - set(seq.tolist())
    assert len(lost) == chunks[2][1] and seq.size == sum(n for _, n in chunks) - chunks[2][1]


def test_recover_cli_errors_and_no_partial_output(tmp_path, torn_source, capsys, monkeypatch):
    snapshot, _ = torn_source
    src = _torn_bag(tmp_path, "run", snapshot[: len(snapshot) - 333])
    assert recover_mod.main([str(src)]) == 0
    assert "recovered" in capsys.readouterr().out
    assert recover_mod.main([str(src)]) == 2  # output exists: never overwritten
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "run_recovered: exists already" in err[0]
    assert recover_mod.main([str(tmp_path / "nothing")]) == 2
    assert "no such file or directory" in capsys.readouterr().err
    junk = tmp_path / "junk"
    junk.mkdir()
    (junk / "junk_0.mcap").write_bytes(b"not an mcap file at all")
    assert recover_mod.main([str(junk)]) == 2
    assert "not an MCAP file (bad magic)" in capsys.readouterr().err
    assert not (tmp_path / "junk_recovered").exists()
    # a failure while writing leaves neither the output nor the temporary directory
    from gear_rattle_analysis.bag import writer as writer_mod

    def boom(self):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(writer_mod.BagWriter, "close", boom)
    with pytest.raises(OSError):
        recover_mod.recover_bag(src, tmp_path / "out2")
    assert not (tmp_path / "out2").exists()
    assert not [p for p in tmp_path.iterdir() if "recovering" in p.name]


def test_recover_in_place_keeps_original(tmp_path, torn_source):
    snapshot, _ = torn_source
    src = _torn_bag(tmp_path, "inpl", snapshot[:-10])
    report = recover_mod.recover_bag(src, in_place=True)
    assert report.output == str(src)
    assert (tmp_path / "inpl.torn" / "inpl_0.mcap").read_bytes() == snapshot[:-10]
    assert sorted(p.name for p in src.iterdir()) == ["inpl_0.mcap", "metadata.yaml"]
    assert BagReader(src).message_count == report.messages
    with pytest.raises(BagExistsError):
        recover_mod.recover_bag(src, in_place=True)


def test_recover_nothing_recoverable(tmp_path, torn_source):
    snapshot, chunks = torn_source
    src = _torn_bag(tmp_path, "early", snapshot[:200])
    with pytest.raises(BagCorruptError, match="nothing recoverable"):
        recover_mod.recover_bag(src)
    assert not (tmp_path / "early_recovered").exists()


LIVE_WRITER = r"""
import sys, time
from gear_rattle_analysis.bag.writer import BagWriter, TypeRegistry
reg = TypeRegistry(prefixes=[])
w = BagWriter(sys.argv[1], registry=reg, max_chunk_interval_s=None, fsync=False).open()
cid = w.add_topic("/n", "std_msgs/msg/UInt32")
for i in range(100):
    w.write(cid, 1000 + i, bytes(reg.serialize(reg.typestore.types["std_msgs/msg/UInt32"](data=i), "std_msgs/msg/UInt32")))
w.flush()
print("ready", flush=True)
time.sleep(60)
"""


def test_recover_refuses_a_bag_another_process_records(tmp_path, capsys):
    bag = tmp_path / "live"
    proc = subprocess.Popen([sys.executable, "-c", LIVE_WRITER, str(bag)], stdout=subprocess.PIPE, text=True)
    try:
        assert proc.stdout.readline().strip() == "ready"
        assert recover_mod.main([str(bag), "--in-place"]) == 2
        err = capsys.readouterr().err.strip().splitlines()
        assert len(err) == 1 and "open for writing" in err[0]
        assert not (tmp_path / "live.torn").exists() and not (bag / "metadata.yaml").exists()
    finally:
        proc.kill()
        proc.wait(timeout=10)
    # killed: the lock went with the process, the torn recording is recovered
    assert recover_mod.main([str(bag), "--in-place", "--no-fsync"]) == 0
    assert BagReader(bag).message_count == 100 and (tmp_path / "live.torn").is_dir()


# ---------------------------------------------------------------------------------------------
# With ROS: SIGKILL a recording recorder at a random moment, recover, check the sequence numbers.
# ---------------------------------------------------------------------------------------------
PUBLISHER = r"""
import sys, time, rclpy
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from std_msgs.msg import UInt32
rclpy.init()
node = Node('seq_publisher')
pub = node.create_publisher(UInt32, '/seq', QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE))
while pub.get_subscription_count() == 0:
    rclpy.spin_once(node, timeout_sec=0.01)
print('READY', flush=True)
t0 = time.monotonic()
i = 0
while True:
    target = t0 + i * 1e-3
    now = time.monotonic()
    if target > now:
        time.sleep(target - now)
    pub.publish(UInt32(data=i))
    if i == 0:
        print('FIRST', flush=True)
    i += 1
"""


def _ros_env(domain: int) -> dict[str, str]:
    env = dict(os.environ)
    env["ROS_DOMAIN_ID"] = str(domain)
    env["ROS_AUTOMATIC_DISCOVERY_RANGE"] = "LOCALHOST"
    env["PYTHONUNBUFFERED"] = "1"
    return env


@pytest.mark.ros
@pytest.mark.integration
def test_sigkill_recorder_then_recover(tmp_path, ros_domain_id):
    pytest.importorskip("rclpy")
    rng = random.Random(20261212)
    env = _ros_env(ros_domain_id)
    bag = tmp_path / "killed"
    rec = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "gear_rattle_nodes.recorder",
            "-o",
            str(bag),
            "--topics",
            "/seq",
            "--chunk-interval-s",
            "0.5",
            "--no-status",
        ],
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
    )
    pub = subprocess.Popen(
        [sys.executable, "-c", PUBLISHER], env=env, stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        assert pub.stdout.readline().strip() == "READY"
        assert pub.stdout.readline().strip() == "FIRST"
        time.sleep(rng.uniform(1.5, 3.0))
        kill_at = time.monotonic()
        rec.send_signal(signal.SIGKILL)
        rec.wait(timeout=10)
    finally:
        pub.send_signal(signal.SIGTERM)
        try:
            pub.wait(timeout=5)
        except subprocess.TimeoutExpired:
            pub.kill()
        if rec.poll() is None:
            rec.kill()
    assert not (bag / "metadata.yaml").exists()
    report = recover_mod.recover_bag(bag)
    out = Path(report.output)
    arrays = BagReader(out).topic_arrays("/seq", "std_msgs/msg/UInt32")
    seq = arrays["data"]
    assert seq.size > 500
    assert seq[0] == 0, "the first message is missing"  # the publisher starts only once the recorder listens
    assert np.array_equal(seq, np.arange(seq[0], seq[0] + seq.size)), "recovered sequence is not contiguous"
    # everything received up to 1 s before the kill is in the recovered bag
    log_s = arrays["log_time_ns"] / 1e9
    wall_kill = time.time() - (time.monotonic() - kill_at)
    print(f"SIGKILL: {seq.size} messages recovered, last one received {wall_kill - log_s[-1]:.3f} s before the kill")
    assert log_s[-1] >= wall_kill - 1.0, f"lost {wall_kill - log_s[-1]:.3f} s before the kill"
    from mcap.reader import make_reader
    from rosbags.rosbag2 import Reader

    with Reader(out) as r:
        assert r.message_count == seq.size
    with open(out / f"{out.name}_0.mcap", "rb") as fh:
        assert make_reader(fh).get_summary().statistics.message_count == seq.size
    shutil.rmtree(bag, ignore_errors=True)
