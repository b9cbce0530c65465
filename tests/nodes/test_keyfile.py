"""Key files: created owner-only and never overwritten; the launch configurations name them (the
simulated rig makes a fresh one, the real rig requires one and an explicit interface address)."""

from __future__ import annotations

import os
import stat
from pathlib import Path

import pytest

from gear_rattle_nodes.hardware.keyfile import (
    KeyFileError,
    create_key_file,
    create_temporary_key_file,
    load_key_file,
)
from gear_rattle_nodes.launcher import LaunchError, load_config

CONFIG_DIR = Path(__file__).resolve().parents[2] / "gear_rattle_nodes" / "config"


def _mode(path: Path) -> int:
    return stat.S_IMODE(os.stat(path).st_mode)


def test_created_key_is_owner_only_random_and_never_overwritten(tmp_path):
    old_umask = os.umask(0)  # even with a permissive umask
    try:
        a = create_key_file(tmp_path / "a.key")
    finally:
        os.umask(old_umask)
    b = create_key_file(tmp_path / "b.key")
    assert _mode(a) == 0o600 and _mode(b) == 0o600
    ka, kb = load_key_file(a), load_key_file(b)
    assert len(ka) == 32 and ka != kb
    with pytest.raises(KeyFileError, match="already exists"):
        create_key_file(a)
    assert load_key_file(a) == ka
    with pytest.raises(KeyFileError, match="no key file"):
        load_key_file("")


def test_temporary_key_file_lives_in_a_private_directory():
    path = create_temporary_key_file()
    assert _mode(path) == 0o600 and _mode(path.parent) == 0o700 and len(load_key_file(path)) == 32


def test_sim_rig_config_makes_a_key_and_hands_it_to_every_end():
    config = load_config(CONFIG_DIR / "sim_rig.yaml")
    key_file = config.variables["key_file"]
    assert _mode(Path(key_file)) == 0o600 and len(load_key_file(key_file)) == 32
    rig = next(p for p in config.processes if p.name == "sim_rig")
    assert rig.args[rig.args.index("--key-file") + 1] == key_file
    assert config.parameters["encoder_bridge"]["ros__parameters"]["key_file"] == key_file
    assert config.safe_stop["key_file"] == key_file
    assert load_config(CONFIG_DIR / "sim_rig.yaml").variables["key_file"] != key_file  # one per launch
    for spec in config.processes:  # the key itself is on no command line
        assert load_key_file(key_file).hex() not in " ".join(spec.args)


def test_real_rig_config_requires_the_key_file_and_the_interface_address(tmp_path):
    with pytest.raises(LaunchError, match=r"key_file|pc_host"):
        load_config(CONFIG_DIR / "real_rig.yaml")
    with pytest.raises(LaunchError, match=r"key_file"):
        load_config(CONFIG_DIR / "real_rig.yaml", {"pc_host": "192.168.10.1"})
    with pytest.raises(LaunchError, match=r"pc_host"):
        load_config(CONFIG_DIR / "real_rig.yaml", {"key_file": str(tmp_path / "k")})
    config = load_config(CONFIG_DIR / "real_rig.yaml", {"pc_host": "192.168.10.1", "key_file": "/etc/grio.key"})
    assert config.parameters["encoder_bridge"]["ros__parameters"]["local_host"] == "192.168.10.1"
    assert config.safe_stop["key_file"] == "/etc/grio.key" and config.safe_stop["pc_host"] == "192.168.10.1"
    assert config.parameters["encoder_bridge"]["ros__parameters"]["key_file"] == "/etc/grio.key"
