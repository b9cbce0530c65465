"""The view's launch section and its read-only Foxglove server (no ROS graph; loopback only)."""

from __future__ import annotations

import asyncio
import sys
from pathlib import Path

import pytest

sys.path.insert(0, str(Path(__file__).resolve().parent))
import view_client as vc  # noqa: E402

from gear_rattle_nodes import launcher  # noqa: E402

REPO_ROOT = Path(__file__).resolve().parents[2]
SIM_CONFIG = REPO_ROOT / "gear_rattle_nodes" / "config" / "sim_rig.yaml"
MINIMAL = """
launch: {name: t}
processes:
  - {name: a, module: gear_rattle_nodes.analyser}
"""


def _config(tmp_path: Path, view_block: str) -> Path:
    path = tmp_path / "c.yaml"
    path.write_text(MINIMAL + view_block, encoding="utf-8")
    return path


def test_the_shipped_configs_have_the_view_off_and_launch_view_adds_it_on_loopback():
    assert [p.name for p in launcher.load_config(SIM_CONFIG).processes if p.name == "view"] == []
    config = launcher.load_config(SIM_CONFIG, {"view_port": "9123"}, view=True)
    (view,) = [p for p in config.processes if p.name == "view"]
    assert view.module == "gear_rattle_nodes.view" and view.nodes == ["view"] and not view.critical and not view.motor
    assert view.args[:4] == ["--host", "127.0.0.1", "--port", "9123"]


def test_an_enabled_view_section_adds_the_process(tmp_path):
    config = launcher.load_config(_config(tmp_path, "view: {enabled: true, port: 0}\n"))
    assert [p.name for p in config.processes] == ["a", "view"]
    assert "--message-backlog" not in config.processes[1].args  # the SDK's default


def test_the_message_backlog_reaches_the_server(tmp_path, monkeypatch):
    import foxglove

    from gear_rattle_nodes import view

    config = launcher.load_config(_config(tmp_path, "view: {enabled: true, message_backlog: 5000}\n"))
    args = config.processes[1].args
    assert args[args.index("--message-backlog") + 1] == "5000"
    calls = []
    monkeypatch.setattr(foxglove, "start_server", lambda **kw: calls.append(kw) or "server")
    view.open_live_view("127.0.0.1", 0, "t", message_backlog=5000)
    view.start_view_server("127.0.0.1", 0, "t")
    assert [kw["message_backlog_size"] for kw in calls] == [5000, None]


def test_the_view_refuses_a_backlog_below_one_with_exit_2(capsys):
    from gear_rattle_nodes import view

    assert view.main(["view", "--message-backlog", "0"]) == 2
    err = capsys.readouterr().err
    assert "--message-backlog = 0" in err and err.count("\n") == 1


@pytest.mark.parametrize("block, field, reason", [
    ("view: {allow_control: true}\n", "view.allow_control", "read-only"),
    ("view: {port: 70000}\n", "view.port", "TCP port"),
    ("view: {port: eighty}\n", "view.port", "expected a int"),
    ("view: {colour: red}\n", "view.colour", "unknown key"),
    ("view: {message_backlog: 0}\n", "view.message_backlog", "at least 1"),
    ("view: {message_backlog: many}\n", "view.message_backlog", "expected a int"),
    ("view: [1]\n", "view", "expected a mapping"),
])
def test_a_bad_view_section_is_one_line_naming_the_field(tmp_path, block, field, reason):
    with pytest.raises(launcher.LaunchError) as info:
        launcher.load_config(_config(tmp_path, block))
    text = str(info.value)
    assert f"field '{field}'" in text and reason in text and "\n" not in text


def test_launch_refuses_allow_control_with_exit_2(tmp_path, capsys):
    assert launcher.main([str(_config(tmp_path, "view: {allow_control: true}\n")), "--print-config"]) == 2
    assert "view.allow_control" in capsys.readouterr().err


def test_a_non_loopback_address_prints_a_warning(monkeypatch, capsys):
    import foxglove

    from gear_rattle_nodes import view

    calls = []
    monkeypatch.setattr(foxglove, "start_server", lambda **kw: calls.append(kw) or "server")
    assert view.start_view_server("192.0.2.10", 8765, "t") == "server"
    assert "WARNING" in capsys.readouterr().err
    assert view.start_view_server("127.0.0.1", 8765, "t") == "server"
    assert view.start_view_server("localhost", 8765, "t") == "server"
    assert capsys.readouterr().err == ""
    assert all(kw["host"] in ("192.0.2.10", "127.0.0.1", "localhost") for kw in calls)
    assert view.is_loopback("::1") and not view.is_loopback("0.0.0.0")


def test_a_client_can_neither_publish_nor_call_services_nor_set_parameters():
    import foxglove

    from gear_rattle_nodes import view

    ctx = foxglove.Context()
    server = view.start_view_server("127.0.0.1", 0, "t", context=ctx)
    try:
        async def session():
            async with vc.Client(server.port) as client:
                await client.run_for(5.0, until=lambda s: bool(s.server_info))
                await client.send_json({"op": "advertise", "channels": [
                    {"id": 1, "topic": "/forcing_generator/set_forcing", "encoding": "json", "schemaName": "x"}]})
                await client.send_binary(b"\x01" + (1).to_bytes(4, "little") + b"{}")  # client message data
                await client.send_json({"op": "setParameters", "parameters": [{"name": "eps", "value": 1.0}]})
                await client.send_binary(b"\x02" + bytes(12))  # service call request
                return await client.run_for(3.0, until=lambda s: len(s.status) >= 3)

        s = asyncio.run(session())
    finally:
        server.stop()
    assert s.server_info["capabilities"] == ["time"]
    texts = " | ".join(m["message"] for m in s.status)
    assert all(m["level"] == 2 for m in s.status), texts
    assert "clientPublish" in texts and "parameters" in texts.lower(), texts


def _message_paths(node) -> list[str]:
    if isinstance(node, dict):
        return [p for v in node.values() for p in _message_paths(v)]
    if isinstance(node, list):
        return [p for v in node for p in _message_paths(v)]
    return [node] if isinstance(node, str) and node.startswith("/") else []


def test_the_layout_shows_only_channels_the_view_serves_and_every_panel_is_placed():
    import json
    import re

    from gear_rattle_analysis import view_data
    from gear_rattle_nodes.view import FORWARDED_TOPICS

    layout = json.loads((REPO_ROOT / "gear_rattle_nodes" / "config" / "foxglove_layout.json").read_text())
    served = {t.name for t in FORWARDED_TOPICS} | set(view_data.JSON_SCHEMAS) | {view_data.MAP_TOPIC}
    paths = _message_paths(layout["configById"])
    topics = {re.match(r"(/[A-Za-z0-9_/]+?)(\.|$)", p).group(1) for p in paths}
    assert topics and topics <= served, topics - served
    fields = {p.split(".", 1)[1].split("[")[0].split(".")[0] for p in paths if p.startswith("/view/") and "." in p}
    known = {f for schema in view_data.JSON_SCHEMAS.values() for f in schema["properties"]}
    assert fields <= known, fields - known
    placed = set(re.findall(r"[A-Za-z0-9 ]+![a-z_]+", json.dumps(layout["layout"])))
    assert placed == set(layout["configById"])


def test_the_real_rig_runs_the_view_under_sched_idle_and_the_simulated_one_does_not():
    real = REPO_ROOT / "gear_rattle_nodes" / "config" / "real_rig.yaml"
    spec = next(p for p in launcher.load_config(real, {"pc_host": "127.0.0.1", "key_file": "/nonexistent"},
                                                 view=True).processes if p.name == "view")
    assert "--sched-idle" in spec.args
    spec = next(p for p in launcher.load_config(SIM_CONFIG, view=True).processes if p.name == "view")
    assert "--sched-idle" not in spec.args and spec.args[spec.args.index("--nice") + 1] == "5"


def test_every_view_channel_is_created_before_its_server_starts(monkeypatch, tmp_path):
    """The SDK can advertise a channel created while a client connects and then refuse that client's
    subscription ("Unknown channel ID"): the live and the bag view create all channels first."""
    import foxglove
    import foxglove.channels

    from gear_rattle_analysis.bag.writer import BagWriter
    from gear_rattle_nodes import view

    events: list[str] = []

    real_channel, real_image = foxglove.Channel, foxglove.channels.RawImageChannel

    def recording(real):
        def make(topic, *args, **kwargs):
            events.append(f"channel {topic}")
            return real(topic, *args, **kwargs)
        return make

    real_start = foxglove.start_server
    monkeypatch.setattr(foxglove, "Channel", recording(real_channel))
    monkeypatch.setattr(foxglove.channels, "RawImageChannel", recording(real_image))
    monkeypatch.setattr(foxglove, "start_server", lambda **kw: events.append("server") or real_start(**kw))

    live = view.open_live_view("127.0.0.1", 0, "t")
    live.server.stop()
    assert set(live.channels) == {t.name for t in view.FORWARDED_TOPICS} and live.derived.server is live.server
    assert events[-1] == "server" and len(events) == len(live.channels) + len(live.derived.json) + 2, events

    events.clear()
    bag = tmp_path / "b"
    with BagWriter(bag, fsync=False) as w:
        for name in ("/a", "/b"):
            w.write(w.add_topic(name, "std_msgs/msg/String"), 1_000, b"\x00\x01\x00\x00\x01\x00\x00\x00\x00")
    played = view.BagView(bag, "127.0.0.1", 0)
    played.stop()
    assert events[-1] == "server" and len(events) == 2 + len(played.derived.json) + 2, events


def test_a_client_connecting_as_the_view_starts_receives_every_forwarded_channel():
    """A client that connects the moment the port opens is subscribed to every forwarded channel and
    gets its messages (no "Unknown channel ID" status)."""
    import socket
    import threading
    import time

    from gear_rattle_nodes import view

    for _ in range(3):
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            port = s.getsockname()[1]
        seen: dict[str, vc.Session] = {}

        def client(port=port, seen=seen):
            async def go():
                for _ in range(2000):
                    try:
                        c = await vc.Client(port).__aenter__()
                        break
                    except OSError:
                        await asyncio.sleep(0.001)
                seen["s"] = c.session
                try:
                    await c.run_for(15.0, until=lambda s: len(s.messages) >= len(view.FORWARDED_TOPICS))
                finally:
                    await c.__aexit__()

            asyncio.run(go())

        thread = threading.Thread(target=client, daemon=True)
        thread.start()
        time.sleep(0.02)
        live = view.open_live_view("127.0.0.1", port, "t")
        channels = live.channels
        try:
            for _ in range(300):  # until the client has a message of every channel (or 15 s)
                for ch in channels.values():
                    ch.log(b"\x00\x01\x00\x00", log_time=1)
                time.sleep(0.05)
                if not thread.is_alive():
                    break
            thread.join(timeout=20)
        finally:
            live.server.stop()
        session = seen["s"]
        assert not [m for m in session.status if "nknown channel" in m.get("message", "")], session.status
        assert set(session.messages) == set(channels), set(channels) - set(session.messages)
