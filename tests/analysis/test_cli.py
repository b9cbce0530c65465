"""The analysis commands as a rig engineer meets them: outputs, and one clear line for bad input."""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from gear_rattle_analysis import cli
from gear_rattle_analysis.params import RigConfig
from gear_rattle_analysis.synth import synthesize_runset

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def small_runset(tmp_path_factory):
    out = tmp_path_factory.mktemp("rs") / "runset"
    return synthesize_runset(RigConfig(), [0.42, 0.45], [0.5, 2.6, 4.7], 1.0, 3.0, 1.0, 9.0, out, seed=3)


def test_map_writes_data_and_figures(tmp_path, capsys):
    rc = cli.main(["map", "--rig", str(ROOT / "rigs" / "seed_rig.yaml"), "--alignment", "C", "--eps", "0.39:0.46:6",
                   "--phase", "0:6.2832:5", "--method", "both", "--periods", "30", "--out", str(tmp_path), "--quiet"])
    assert rc == 0
    npz = sorted(tmp_path.glob("map_*.npz"))
    assert len(npz) == 2 and len(list(tmp_path.glob("map_*.png"))) == 2 and len(list(tmp_path.glob("map_*.csv"))) == 2
    closed = np.load([p for p in npz if "closed" in p.name][0])
    sim = np.load([p for p in npz if "simulation" in p.name][0])
    assert closed["amplitude_rad"].shape == (6, 5)
    # below H_crit nothing, above it disconnections that grow with eps, at most the full backlash
    assert np.all(closed["amplitude_rad"][closed["h_over_h_crit"] < 0.99] < 1e-6)
    assert np.all(np.diff(closed["amplitude_rad"], axis=0) >= -1e-9)
    assert closed["amplitude_rad"].max() <= 0.03 + 1e-12
    # the exact simulation and the closed form agree where the disconnection is a single free flight
    mid = (closed["h_over_h_crit"] > 1.03) & (closed["h_over_h_crit"] < 1.1)
    assert np.all(np.abs(sim["amplitude_rad"][mid] - closed["amplitude_rad"][mid]) < 1.5e-3)


def test_map_sv_perturbation_brackets(tmp_path):
    maps = {}
    for v in ("-0.06", "+0.06"):
        assert cli.main(["map", "--rig", str(ROOT / "rigs" / "seed_rig.yaml"), "--eps", "0.40:0.44:5", "--phase",
                         "0:6.2832:4", "--method", "closed_form", "--sv", f"1e-3,{v}", "--out", str(tmp_path / v),
                         "--quiet"]) == 0
        maps[v] = np.load(next((tmp_path / v).glob("*.npz")))["amplitude_rad"]
    assert cli.main(["map", "--rig", str(ROOT / "rigs" / "seed_rig.yaml"), "--eps", "0.40:0.44:5", "--phase",
                     "0:6.2832:4", "--method", "closed_form", "--out", str(tmp_path / "none"), "--quiet"]) == 0
    plain = np.load(next((tmp_path / "none").glob("*.npz")))["amplitude_rad"]
    assert np.all(maps["-0.06"] >= plain - 1e-12) and maps["-0.06"].mean() > plain.mean()
    assert maps["+0.06"].mean() < maps["-0.06"].mean()


def test_analyse_report_contents(small_runset, tmp_path):
    out = tmp_path / "rep"
    assert cli.main(["analyse", str(small_runset), "--out", str(out), "--quiet", "--model-periods", "12"]) == 0
    rep = json.loads((out / "report.json").read_text())
    for key in ("cause", "candidates", "parameters", "metric", "error_baseline_rad", "error_extended_rad", "gain", "runs"):
        assert key in rep
    assert set(rep["candidates"]) == {"tooth_errors", "servo_tracking", "coulomb_friction", "damping", "backlash", "none"}
    assert len(rep["runs"]) == 6
    for r in rep["runs"]:
        assert math.isfinite(r["measured_amplitude_rad"]) and r["held_out"] is True
    for f in ("report.md", "maps.png", "maps.npz", "maps.csv", "periods.csv", "trajectories.png", "ste_spectrum.png",
              "period_distributions.png", "free_flight.png"):
        assert (out / f).exists(), f
    assert not list(tmp_path.glob(".rep.partial-*"))


def _run_cli(*args):
    return subprocess.run([sys.executable, "-m", "gear_rattle_analysis.cli", *args], capture_output=True, text=True,
                          timeout=300)


@pytest.mark.parametrize("mutate,field", [
    (lambda js: js["rig"].pop("backlash_rad"), "backlash_rad"),
    (lambda js: js["rig"].__setitem__("backlash_rad", 1.7), "backlash_rad"),
    (lambda js: js["runs"][0].__setitem__("epsilon_rad", float("nan")), "epsilon_rad"),
    (lambda js: js["runs"][0].__setitem__("file", "missing.csv"), "missing.csv"),
])
def test_analyse_rejects_malformed_runset_with_one_line(small_runset, tmp_path, mutate, field):
    import shutil

    bad = tmp_path / "bad"
    shutil.copytree(small_runset, bad)
    js = json.loads((bad / "runset.json").read_text())
    mutate(js)
    (bad / "runset.json").write_text(json.dumps(js))
    out = tmp_path / "out"
    res = _run_cli("analyse", str(bad), "--out", str(out), "--quiet")
    assert res.returncode == 2, res.stderr
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert len(lines) == 1, res.stderr
    assert field in lines[0] and "runset.json" in lines[0] or field in lines[0]
    assert "Traceback" not in res.stderr
    assert not (out / "report.json").exists()


def test_analyse_refuses_fewer_than_four_runs_with_one_line(small_runset, tmp_path):
    """Two folds need two runs each: a three-run set is refused (rc 2, one line naming the runs), not
    analysed with a fold that trains on one run (a two-run set crashed on a negative fold damping)."""
    import shutil

    few = tmp_path / "few"
    shutil.copytree(small_runset, few)
    js = json.loads((few / "runset.json").read_text())
    js["runs"] = js["runs"][:3]
    (few / "runset.json").write_text(json.dumps(js))
    res = _run_cli("analyse", str(few), "--out", str(tmp_path / "out"), "--quiet")
    lines = [ln for ln in res.stderr.strip().splitlines() if ln.strip()]
    assert res.returncode == 2 and len(lines) == 1 and "field 'runs' = 3" in lines[0] and "at least 4" in lines[0]
    assert not (tmp_path / "out" / "report.json").exists()


def test_analyse_rejects_missing_input_and_bad_rig(tmp_path):
    res = _run_cli("analyse", str(tmp_path / "nothing"), "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "nothing" in res.stderr and "Traceback" not in res.stderr
    rig = tmp_path / "rig.yaml"
    rig.write_text("format: gear-rattle-rig/1\nrig:\n  backlash_rad: 30\n")
    res = _run_cli("map", "--rig", str(rig), "--out", str(tmp_path / "m"))
    assert res.returncode == 2
    assert "rig.yaml" in res.stderr and "backlash_rad" in res.stderr and "30" in res.stderr
