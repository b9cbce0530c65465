"""Launch configurations and ``--set`` overrides: every bad value is refused before any process starts, with
one line naming the file (or ``option --set``), the field and the value, exit status 2."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from gear_rattle_analysis.errors import BadInputError
from gear_rattle_nodes.launcher import EXIT_CONFIG, LaunchError, load_config, main, parse_overrides

REPO = Path(__file__).resolve().parents[2]
SIM_CONFIG = REPO / "gear_rattle_nodes" / "config" / "sim_rig.yaml"
REAL_CONFIG = REPO / "gear_rattle_nodes" / "config" / "real_rig.yaml"

BASE = {
    "launch": {"name": "t", "stop_timeout_s": 2.0, "safe_stop": {"controller_host": "127.0.0.1",
                                                                 "controller_port": "${controller_port}"}},
    "variables": {"controller_port": "auto_port", "bridge_port": "auto_port", "watchdog_timeout_s": 1.0,
                  "reliable_streams": True, "batch_size": 50, "stamp_source": "hardware", "label": "x"},
    "processes": [{"name": "servo", "module": "gear_rattle_nodes.servo_process", "nodes": ["pd_servo"],
                   "args": ["--label", "${label}"]}],
    "parameters": {"pd_servo": {"ros__parameters": {"local_port": "${bridge_port}",
                                                    "watchdog_timeout_s": "${watchdog_timeout_s}",
                                                    "reliable_streams": "${reliable_streams}",
                                                    "batch_size": "${batch_size}", "stamp_source": "${stamp_source}"}}},
}


def _config(tmp_path: Path, **changes) -> Path:
    data = yaml.safe_load(yaml.safe_dump(BASE))
    for dotted, value in changes.items():
        *parents, last = dotted.split("__")
        node = data
        for key in parents:
            node = node[int(key)] if isinstance(node, list) else node[key]
        node[last] = value
    path = tmp_path / "launch.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _refused(path, overrides=None, *needles) -> str:
    with pytest.raises(LaunchError) as info:
        load_config(path, overrides)
    text = str(info.value)
    assert "\n" not in text and isinstance(info.value, BadInputError)
    for needle in needles:
        assert needle in text, (needle, text)
    return text


def test_the_shipped_configs_load(tmp_path):
    key = tmp_path / "grio.key"
    key.write_bytes(os.urandom(32))
    key.chmod(0o600)
    for path, given in ((SIM_CONFIG, {}), (REAL_CONFIG, {"pc_host": "192.168.10.1", "key_file": str(key)})):
        cfg = load_config(path, given)
        assert cfg.processes and all(isinstance(a, str) for p in cfg.processes for a in p.args)
    cfg = load_config(SIM_CONFIG, {"bag": "b", "baseline_s": "3.0", "batch_size": "1", "reliable_streams": "false",
                                   "bridge_port": "17999"})
    servo = cfg.parameters["pd_servo"]["ros__parameters"]
    assert servo["batch_size"] == 1 and servo["reliable_streams"] is False
    assert cfg.parameters["encoder_bridge"]["ros__parameters"]["local_port"] == 17999


def test_a_valid_test_config_loads(tmp_path):
    cfg = load_config(_config(tmp_path))
    assert cfg.processes[0].args == ["--label", "x"] and cfg.stop_timeout_s == 2.0
    assert 1 <= cfg.parameters["pd_servo"]["ros__parameters"]["local_port"] <= 65535


@pytest.mark.parametrize("change,needles", [
    ({"launch": [1, 2]}, ("field 'launch' = [1, 2]", "mapping")),
    ({"processes__0__nodes": 5}, ("processes[0].nodes", "= 5", "list")),
    ({"launch__stop_timeout_s": "abc"}, ("launch.stop_timeout_s", "'abc'")),
    ({"launch__stop_timeout_s": float("nan")}, ("launch.stop_timeout_s", "nan")),
    ({"launch__use_sim_time": "false"}, ("launch.use_sim_time", "'false'", "bool")),
    ({"launch__speed": 3}, ("launch.speed", "unknown key")),
    ({"processes__0__args": "--rig foo"}, ("processes[0].args", "'--rig foo'", "list")),
    ({"processes__0__critical": "yes"}, ("processes[0].critical", "true or false")),
    ({"processes__0__module": "a b"}, ("processes[0].module", "'a b'")),
    ({"processes": []}, ("field 'processes'", "non-empty list")),
    ({"variables__label": [1, 2]}, ("variables.label", "single value")),
    ({"variables__bridge_port": 0}, ("parameters.pd_servo.ros__parameters.local_port", "= 0", "[1, 65535]")),
    ({"variables__watchdog_timeout_s": 0.0}, ("watchdog_timeout_s", "> 0")),
    ({"variables__stamp_source": "sundial"}, ("stamp_source", "'sundial'", "hardware, synced, receipt")),
    ({"launch__safe_stop__pc_port": 70000}, ("launch.safe_stop.pc_port", "70000")),
    ({"parameters__pd_servo": {"ros": {}}}, ("parameters.pd_servo", "ros__parameters")),
    ({"processes__0__args": ["${nowhere}"]}, ("processes[0].args[0]", "unknown variable ${nowhere}")),
])
def test_a_malformed_config_is_refused(tmp_path, change, needles):
    path = _config(tmp_path, **change)
    _refused(path, None, str(path), *needles)


def test_a_substitution_cycle_is_refused(tmp_path):
    path = _config(tmp_path, variables__a="${b}", variables__b="x${a}")
    _refused(path, None, "variables.a", "substitution cycle: ${a} -> ${b} -> ${a}")


def test_a_substitution_that_doubles_without_bound_is_refused(tmp_path):
    chain = {f"variables__v{i}": f"${{v{i - 1}}}${{v{i - 1}}}" for i in range(1, 40)}
    path = _config(tmp_path, variables__v0="abcdefgh", **chain)
    _refused(path, None, "resolves to more than")


def test_a_config_that_is_not_utf8_or_not_a_regular_file(tmp_path):
    path = tmp_path / "launch.yaml"
    path.write_bytes(yaml.safe_dump(BASE).encode() + b"# \xff\n")
    _refused(path, None, "launch.yaml", "0xff", "not UTF-8")
    fifo = tmp_path / "fifo.yaml"
    os.mkfifo(fifo)
    _refused(fifo, None, "fifo.yaml", "not a regular file")
    _refused(tmp_path / "missing.yaml", None, "missing.yaml", "cannot read")
    nested = tmp_path / "nested.yaml"
    nested.write_text("[" * 100_000 + "]" * 100_000)
    _refused(nested, None, "nested.yaml")


@pytest.mark.parametrize("item,needles", [
    ("bridge_port=0", ("option --set", "bridge_port", "'0'", "[1, 65535]")),
    ("bridge_port=70000", ("bridge_port", "'70000'")),
    ("bridge_port=abc", ("bridge_port", "'abc'")),
    ("watchdog_timeout_s=nan", ("watchdog_timeout_s", "'nan'", "a number")),
    ("watchdog_timeout_s=.nan", ("watchdog_timeout_s", "'.nan'", "finite")),
    ("watchdog_timeout_s=.inf", ("watchdog_timeout_s", "'.inf'", "finite")),
    ("watchdog_timeout_s=0", ("watchdog_timeout_s", "> 0")),
    ("watchdog_timeout_s=abc", ("watchdog_timeout_s", "'abc'", "a number")),
    ("batch_size=2.5", ("batch_size", "'2.5'", "whole number")),
    ("batch_size=-3", ("batch_size", "'-3'")),
    ("reliable_streams=maybe", ("reliable_streams", "'maybe'", "true or false")),
    ("stamp_source=sundial", ("stamp_source", "'sundial'")),
    ("brige_port=5", ("brige_port", "not a variable")),
])
def test_a_bad_override_is_refused_before_any_node_starts(tmp_path, item, needles):
    _refused(_config(tmp_path), parse_overrides([item]), *needles)


def test_good_overrides_are_taken(tmp_path):
    cfg = load_config(_config(tmp_path), parse_overrides(["bridge_port=17001", "watchdog_timeout_s=0.005",
                                                          "reliable_streams=false", "label=a=b"]))
    params = cfg.parameters["pd_servo"]["ros__parameters"]
    assert params["local_port"] == 17001 and params["watchdog_timeout_s"] == 0.005
    assert params["reliable_streams"] is False and cfg.processes[0].args == ["--label", "a=b"]


def test_parse_overrides_refuses_an_item_without_a_name():
    for item in ("novalue", "=3"):
        with pytest.raises(LaunchError, match="option --set"):
            parse_overrides([item])


def test_main_prints_one_line_and_exits_2(tmp_path, capsys):
    assert main([str(_config(tmp_path)), "--set", "bridge_port=0", "--print-config"]) == EXIT_CONFIG
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "bridge_port" in err[0] and "'0'" in err[0]
    assert main([str(_config(tmp_path, launch=[1, 2])), "--print-config"]) == EXIT_CONFIG
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "launch.yaml" in err[0] and "field 'launch'" in err[0]


def test_launch_command_line_refuses_a_bad_set_without_starting_anything(tmp_path):
    res = subprocess.run([sys.executable, "-m", "gear_rattle_nodes.launcher", str(SIM_CONFIG), "--set",
                          "bridge_port=0"], capture_output=True, text=True, timeout=60, cwd=tmp_path)
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.splitlines() if ln.strip()]
    assert len(lines) == 1 and "bridge_port" in lines[0] and "Traceback" not in res.stderr
    assert "started" not in res.stdout


@pytest.mark.parametrize("option", ["--rate", "--start-offset-s", "--clock-hz", "--delay-s"])
def test_play_refuses_a_non_finite_option_in_one_line(tmp_path, capsys, option):
    """``rattle play``'s numeric options (parsed before any bag is opened or ROS started)."""
    from gear_rattle_nodes import player

    assert player.main([str(tmp_path / "bag"), option, "nan"]) == 2
    err = [ln for ln in capsys.readouterr().err.splitlines() if ln.strip()]
    assert len(err) == 1 and f"option {option} = nan" in err[0] and "finite" in err[0]


def test_real_rig_requires_the_pc_address_and_the_key_file(tmp_path: Path) -> None:
    """``real_rig.yaml`` declares ``pc_host`` and ``key_file`` as ``required``: refused without them, loaded
    with them, and the safe stop speaks to the controller with the same key."""
    key = tmp_path / "grio.key"
    key.write_bytes(os.urandom(32))
    key.chmod(0o600)
    for missing in ("pc_host", "key_file"):
        given = {"pc_host": "192.168.10.1", "key_file": str(key)}
        del given[missing]
        with pytest.raises(LaunchError, match=rf"variables\.{missing}' = 'required': no value: give it with --set"):
            load_config(REAL_CONFIG, given)
    config = load_config(REAL_CONFIG, {"pc_host": "192.168.10.1", "key_file": str(key)})
    assert config.safe_stop["pc_host"] == "192.168.10.1"
    assert config.safe_stop["key_file"] == str(key)
    with pytest.raises(LaunchError, match="expected a value"):
        load_config(REAL_CONFIG, {"pc_host": " ", "key_file": str(key)})
