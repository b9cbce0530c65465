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


@pytest.mark.parametrize("block, field, reason", [
    ("view: {allow_control: true}\n", "view.allow_control", "read-only"),
    ("view: {port: 70000}\n", "view.port", "TCP port"),
    ("view: {port: eighty}\n", "view.port", "expected a int"),
    ("view: {colour: red}\n", "view.colour", "unknown key"),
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
