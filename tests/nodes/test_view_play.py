"""``rattle play BAG --view``: a small bag served to a Foxglove client with its time range and playback
controls (play at a speed, the end, a seek), its messages byte for byte, and the derived channels."""

from __future__ import annotations

import asyncio
import json
import re
import subprocess
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import view_client as vc  # noqa: E402

from gear_rattle_analysis.bag.reader import BagReader  # noqa: E402
from gear_rattle_analysis.bag.writer import BagWriter, TypeRegistry  # noqa: E402
from gear_rattle_analysis.motion import RunSchedule  # noqa: E402
from gear_rattle_analysis.plan import ForcingPlan  # noqa: E402

T0_NS = 1_800_000_000_000_000_000
MEASUREMENT = "gear_rattle_msgs/msg/DisconnectionMeasurement"
AMPLITUDES_RAD = [0.001, 0.002, 0.0035, 0.003, 0.0028]


def _bag(path: Path) -> Path:
    """A plan and five measurements of one run, 0.2 s apart."""
    reg = TypeRegistry()
    reg.ensure(MEASUREMENT)
    types = reg.typestore.types
    plan = ForcingPlan("p1", T0_NS, (RunSchedule(0.4, 0.0, 1.0, 1.0, 0.5, 3.0, "r000"),), spinup_s=0.5, rampdown_s=0.5)
    Time, Header = types["builtin_interfaces/msg/Time"], types["std_msgs/msg/Header"]
    with BagWriter(path, registry=reg, fsync=False) as w:
        plan_topic = w.add_topic("/forcing/plan", "std_msgs/msg/String")
        meas_topic = w.add_topic("/analysis/measurement", MEASUREMENT)
        w.write(plan_topic, T0_NS, reg.serialize(types["std_msgs/msg/String"](data=plan.to_json()), "std_msgs/msg/String"))
        for k, amp in enumerate(AMPLITUDES_RAD):
            t = T0_NS + (k + 1) * 200_000_000
            stamp = Time(sec=t // 10**9, nanosec=t % 10**9)
            msg = types[MEASUREMENT](header=Header(stamp=stamp, frame_id=""), run_id="r000", period_index=k,
                                     period_start_time=stamp, amplitude_rad=amp, phase_rel_rad=1.0, eps_rad=0.4,
                                     far_flank_hit=False)
            w.write(meas_topic, t, reg.serialize(msg, MEASUREMENT))
    return path


@pytest.fixture
def served(tmp_path):
    bag = _bag(tmp_path / "bag")
    proc = subprocess.Popen([sys.executable, "-m", "gear_rattle_nodes.player", str(bag), "--view", "--view-port", "0"],
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, start_new_session=True)
    line = proc.stdout.readline()
    match = re.search(r"ws://127\.0\.0\.1:(\d+)", line)
    try:
        assert match, line + proc.stdout.read() if proc.poll() is not None else line
        yield bag, int(match.group(1))
    finally:
        proc.send_signal(2)
        try:
            out = proc.communicate(timeout=20)[0]
        except subprocess.TimeoutExpired:
            proc.kill()
            out = proc.communicate()[0]
        assert proc.returncode == 0, out


def test_the_bag_is_served_with_its_range_and_plays_seeks_and_ends(served):
    bag, port = served
    reader = BagReader(bag)

    async def session():
        async with vc.Client(port) as client:
            await client.run_for(10.0, until=lambda s: {"/forcing/plan", "/analysis/measurement"} <= set(s.topics()))
            await client.run_for(0.5)  # the subscriptions go out
            await client.send_binary(vc.playback_control(True, 4.0, None, "play"))
            await client.run_for(15.0, until=lambda s: any(p[0] == 3 for p in s.playback_states))
            await client.send_binary(vc.playback_control(False, 1.0, T0_NS + 500_000_000, "seek"))
            return await client.run_for(5.0, until=lambda s: any(p[4] == "seek" for p in s.playback_states))

    s = asyncio.run(session())
    info = s.server_info
    assert "playbackControl" in info["capabilities"] and "clientPublish" not in info["capabilities"]
    start, end = reader.start_ns, reader.end_ns
    assert info["dataStartTime"] == {"sec": start // 10**9, "nsec": start % 10**9}
    assert info["dataEndTime"] == {"sec": end // 10**9, "nsec": end % 10**9}
    channels = s.topics()
    meas = channels["/analysis/measurement"]
    assert (meas["encoding"], meas["schemaEncoding"], meas["schemaName"]) == ("cdr", "ros2msg", MEASUREMENT)
    assert meas["schema"] == reader.types.definition(MEASUREMENT)
    # the stored bytes, at their log times
    stored = [(m.log_time_ns, m.data) for m in reader.raw_messages(["/analysis/measurement"])]
    assert s.messages["/analysis/measurement"] == stored
    periods = s.json_messages("/view/periods")
    assert [p["measured_amplitude_rad"] for p in periods] == AMPLITUDES_RAD
    runs = s.json_messages("/view/runs")[-1]["runs"]
    assert runs[0]["measured_mean_rad"] == pytest.approx(sum(AMPLITUDES_RAD[3:]) / 2)  # after 3 transient periods
    assert "/view/map" in s.messages
    play = next(p for p in s.playback_states if p[4] == "play")
    assert play[0] == 0 and play[2] == pytest.approx(4.0)  # playing at 4x
    ended = next(p for p in s.playback_states if p[0] == 3)
    assert ended[1] == end
    seek = next(p for p in s.playback_states if p[4] == "seek")
    assert seek[0] == 1 and seek[1] == T0_NS + 500_000_000 and seek[3] is True  # paused there, did_seek


def test_a_missing_bag_is_one_line_and_exit_2(tmp_path):
    proc = subprocess.run([sys.executable, "-m", "gear_rattle_nodes.player", str(tmp_path / "nope"), "--view"],
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    assert proc.stderr.count("\n") == 1 and "nope" in proc.stderr and "Traceback" not in proc.stderr


def test_the_derived_channels_have_json_schemas(served):
    _, port = served

    async def session():
        async with vc.Client(port, subscribe=False) as client:
            return await client.run_for(10.0, until=lambda s: "/view/periods" in s.topics())

    channels = asyncio.run(session()).topics()
    schema = json.loads(channels["/view/periods"]["schema"])
    assert "measured_amplitude_rad" in schema["properties"] and "predicted_amplitude_rad" in schema["properties"]
    assert channels["/view/map"]["schemaName"] == "foxglove.RawImage"
