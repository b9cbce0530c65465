"""Bad input to ``rattle map`` / ``rattle analyse``: one line naming the file or option, the field and the
value, exit status 2, nothing written; resource bounds on run-sets; runs with gaps skipped with a note."""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import yaml

from gear_rattle_analysis import cli, runset
from gear_rattle_analysis.errors import BadInputError
from gear_rattle_analysis.inputs import MAX_GAP_SAMPLE_PERIODS, InputError, load_measurements
from gear_rattle_analysis.params import GearRig, RigFileError, load_rig
from gear_rattle_analysis.runset import RunsetError, write_runset

ROOT = Path(__file__).resolve().parents[2]
SEED_RIG = ROOT / "rigs" / "seed_rig.yaml"
RIG = GearRig(sample_rate_hz=100.0)  # small files
RES = RIG.encoder_resolution_rad


def _arrays(duration_s=25.0, fs=100.0):
    t = np.arange(int(round(duration_s * fs)) + 1) / fs
    wobble = np.where(t >= 20.0, 0.3 * np.sin(t), 0.0)
    drive = np.floor((2 * math.pi * t + wobble) / RES) * RES + 0.4
    driven = np.floor((2 * math.pi * t - 0.015) / RES) * RES - 2.1
    return {"time_s": t, "drive_angle_rad": drive, "driven_angle_rad": driven}


def _meta(i):
    return {"id": f"r{i:02d}", "file": f"r{i:02d}.csv", "epsilon_rad": 0.43, "phase_rad": 0.5 + i,
            "rotation_hz": 1.0, "baseline_s": 20.0, "ramp_s": 2.0, "forcing_s": 3.0}


@pytest.fixture()
def good_set(tmp_path):
    return write_runset(tmp_path / "set", RIG, [(_meta(i), _arrays()) for i in range(4)], "four runs")


def _one_line(capsys, rc, *needles):
    """rc 2 and exactly one stderr line holding every needle."""
    err = capsys.readouterr().err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert rc == 2, err
    assert len(lines) == 1, err
    for needle in needles:
        assert needle in lines[0], (needle, lines[0])
    return lines[0]


def _seed_rig_data():
    return yaml.safe_load(SEED_RIG.read_text())


def _write_rig(path: Path, data) -> Path:
    path.write_text(yaml.safe_dump(data))
    return path


def _map(rig, out, *extra):
    return cli.main(["map", "--rig", str(rig), "--eps", "0.40:0.44:3", "--phase", "0:6.2832:3", "--method",
                     "closed_form", "--out", str(out), "--quiet", *extra])


# ------------------------------------------------------------------ the base class
@pytest.mark.parametrize("cls", [RigFileError, RunsetError, InputError])
def test_every_concern_is_a_bad_input_error_with_the_four_facts(cls):
    exc = cls("some/file.yaml", "rig.teeth", 7, "too few")
    assert isinstance(exc, BadInputError) and isinstance(exc, ValueError)
    assert (exc.source, exc.field_name, exc.value, exc.reason) == ("some/file.yaml", "rig.teeth", 7, "too few")
    assert str(exc) == "some/file.yaml: field 'rig.teeth' = 7: too few"


def test_other_concerns_share_the_base_and_keep_their_formats():
    from gear_rattle_analysis.bag import BagCorruptError
    from gear_rattle_analysis.maps import MapError
    from gear_rattle_analysis.motion import MotionError
    from gear_rattle_analysis.rig_sim import RigSimError
    from gear_rattle_analysis.servo import ServoError
    from gear_rattle_analysis.synth import SynthError

    assert str(MapError("--eps", "x", "bad")) == "option --eps = 'x': bad"
    assert str(MotionError("eps_rad", 9.0, "too big")) == "motion schedule: field 'eps_rad' = 9.0: too big"
    assert str(SynthError("seed", -1, "bad")).startswith("synthesize_runset: field 'seed'")
    assert str(ServoError("kp", -1, "bad")).startswith("PD servo: field 'kp'")
    assert str(RigSimError("teeth", 2, "bad")).startswith("simulated rig: field 'teeth'")
    bag = BagCorruptError("b.mcap", "truncated", topic="/x")
    assert str(bag) == "b.mcap: topic /x: truncated" and bag.path == "b.mcap" and bag.source == "b.mcap"
    for exc in (MapError("--eps", "x", "bad"), MotionError("a", 1, "b"), SynthError("a", 1, "b"),
                ServoError("a", 1, "b"), RigSimError("a", 1, "b"), bag):
        assert isinstance(exc, BadInputError)


def test_a_long_or_unprintable_value_stays_one_short_line():
    huge = 1 << 20000  # about 6,000 digits: repr() refuses it (Python's digit limit for str)
    exc = RunsetError("r.json", "x", huge, "big")
    assert str(exc) == "r.json: field 'x' = <int>: big"
    assert len(str(RigFileError("f", "k", list(range(1000)), "long"))) < 120
    assert "\n" not in str(RigFileError("f", "k", "a\nb", "c\nd"))


# ------------------------------------------------------------------ rig files
def test_rig_file_with_a_byte_that_is_not_utf8(tmp_path, capsys):
    rig = tmp_path / "rig.yaml"
    rig.write_bytes(SEED_RIG.read_bytes() + b"\n# caf\xe9\n")
    _one_line(capsys, _map(rig, tmp_path / "m"), "rig.yaml", "<file>", "0xe9", "not UTF-8")
    assert not (tmp_path / "m").exists()


@pytest.mark.parametrize("section,key", [("rig", "backlash_rad"), ("drive", "torque_limit_nm"), ("drive", None),
                                         ("rig", None)])
def test_rig_file_missing_a_required_key_is_refused(tmp_path, capsys, section, key):
    data = _seed_rig_data()
    if key is None:
        del data[section]
    else:
        del data[section][key]
    rig = _write_rig(tmp_path / "rig.yaml", data)
    field = f"{section}.{key}" if key else section
    _one_line(capsys, _map(rig, tmp_path / "m"), "rig.yaml", f"field '{field}' = None", "missing")


def test_rig_file_with_only_its_format_is_refused(tmp_path):
    rig = tmp_path / "rig.yaml"
    rig.write_text("format: gear-rattle-rig/1\n")
    with pytest.raises(RigFileError, match="field 'rig' = None: missing section"):
        load_rig(rig)


def test_optional_sections_take_their_defaults(tmp_path):
    data = _seed_rig_data()
    for section in ("model", "effects", "noise", "name"):
        del data[section]
    cfg = load_rig(_write_rig(tmp_path / "rig.yaml", data))
    assert cfg.model.contact_stiffness_nm_per_rad == 259.3 and cfg.effects.tooth_error_rms_rad == 0.0


def test_rig_file_centre_distance_below_the_pitch_circles(tmp_path, capsys):
    data = _seed_rig_data()
    data["rig"]["centre_distance_m"] = 0.1  # module 6 mm x 18 teeth = 0.108 m
    rig = _write_rig(tmp_path / "rig.yaml", data)
    _one_line(capsys, _map(rig, tmp_path / "m"), "rig.yaml", "rig.centre_distance_m", "0.1", "0.108")
    data["rig"]["centre_distance_m"] = 0.125  # beyond the tip circles (0.12 m)
    rig = _write_rig(tmp_path / "rig.yaml", data)
    _one_line(capsys, _map(rig, tmp_path / "m"), "rig.centre_distance_m", "0.125", "0.12")


def test_runset_centre_distance_below_the_pitch_circles(good_set, tmp_path, capsys):
    js = json.loads((good_set / "runset.json").read_text())
    js["rig"]["centre_distance_m"] = 0.1
    (good_set / "runset.json").write_text(json.dumps(js))
    rc = cli.main(["analyse", str(good_set), "--out", str(tmp_path / "o"), "--quiet"])
    _one_line(capsys, rc, "runset.json", "rig.centre_distance_m", "0.1")


def _fifo_cli(tmp_path, *args):
    return subprocess.run([sys.executable, "-m", "gear_rattle_analysis.cli", *args], capture_output=True, text=True,
                          timeout=60, cwd=tmp_path)


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="needs FIFOs")
def test_a_fifo_is_refused_not_read(tmp_path):
    fifo = tmp_path / "rig.yaml"
    os.mkfifo(fifo)
    res = _fifo_cli(tmp_path, "map", "--rig", str(fifo), "--out", str(tmp_path / "m"))
    assert res.returncode == 2 and "not a regular file" in res.stderr and "Traceback" not in res.stderr
    sdir = tmp_path / "set"
    sdir.mkdir()
    os.mkfifo(sdir / "runset.json")
    res = _fifo_cli(tmp_path, "analyse", str(sdir), "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "runset.json" in res.stderr and "not a regular file" in res.stderr
    res = _fifo_cli(tmp_path, "analyse", str(sdir / "runset.json"), "--out", str(tmp_path / "o"))
    assert res.returncode == 2 and "not a regular file" in res.stderr


# ------------------------------------------------------------------ run-sets
def test_runset_nested_200000_deep(good_set, tmp_path, capsys):
    (good_set / "runset.json").write_text("[" * 200_000 + "]" * 200_000)
    rc = cli.main(["analyse", str(good_set), "--out", str(tmp_path / "o"), "--quiet"])
    _one_line(capsys, rc, "runset.json", "<file>", "nested too deeply")


def test_runset_holding_a_5000_digit_number(good_set, tmp_path, capsys):
    text = (good_set / "runset.json").read_text().replace('"ramp_s": 2.0', '"ramp_s": 1' + "0" * 5000, 1)
    (good_set / "runset.json").write_text(text)
    rc = cli.main(["analyse", str(good_set), "--out", str(tmp_path / "o"), "--quiet"])
    _one_line(capsys, rc, "runset.json", "<file>", "not valid JSON")


def test_runset_with_a_byte_that_is_not_utf8(good_set, tmp_path, capsys):
    (good_set / "runset.json").write_bytes((good_set / "runset.json").read_bytes().replace(b"four", b"f\xffur"))
    rc = cli.main(["analyse", str(good_set), "--out", str(tmp_path / "o"), "--quiet"])
    _one_line(capsys, rc, "runset.json", "0xff", "not UTF-8")


def test_runset_naming_one_csv_many_times_is_refused(good_set, tmp_path, capsys):
    js = json.loads((good_set / "runset.json").read_text())
    js["runs"] = [dict(js["runs"][0], id=f"x{i}") for i in range(1500)]
    (good_set / "runset.json").write_text(json.dumps(js))
    rc = cli.main(["analyse", str(good_set), "--out", str(tmp_path / "o"), "--quiet"])
    _one_line(capsys, rc, "runset.json", "runs[1].file", "r00.csv", "same CSV file as runs[0]")


def test_runset_naming_one_csv_through_a_link_is_refused(good_set):
    os.link(good_set / "r00.csv", good_set / "alias.csv")
    js = json.loads((good_set / "runset.json").read_text())
    js["runs"][1]["file"] = "alias.csv"
    (good_set / "runset.json").write_text(json.dumps(js))
    with pytest.raises(RunsetError, match=r"runs\[1\]\.file.*same CSV file as runs\[0\]"):
        runset.load_runset(good_set)


def test_runset_bounds_runs_and_total_csv_size(good_set, monkeypatch):
    js = json.loads((good_set / "runset.json").read_text())
    many = dict(js, runs=[dict(js["runs"][0], id=f"x{i}") for i in range(runset.MAX_RUNS + 1)])
    (good_set / "runset.json").write_text(json.dumps(many))
    with pytest.raises(RunsetError, match=f"field 'runs' = '<{runset.MAX_RUNS + 1} runs>': at most"):
        runset.load_runset(good_set)
    (good_set / "runset.json").write_text(json.dumps(js))
    assert runset.MAX_TOTAL_CSV_BYTES >= 1 << 30 and runset.MAX_RUNS >= 1000  # what a lab's sweep needs
    size = (good_set / "r00.csv").stat().st_size
    monkeypatch.setattr(runset, "MAX_TOTAL_CSV_BYTES", 3 * size + size // 2)
    with pytest.raises(RunsetError, match=r"runs\[3\]\.file.*add up to more than"):
        runset.load_runset(good_set)


# ------------------------------------------------------------------ options
def test_out_naming_an_existing_file(good_set, tmp_path, capsys):
    afile = tmp_path / "afile"
    afile.write_text("keep me")
    rc = cli.main(["analyse", str(good_set), "--out", str(afile), "--quiet"])
    _one_line(capsys, rc, "option --out", str(afile), "existing file")
    _one_line(capsys, _map(SEED_RIG, afile), "option --out", "existing file")
    _one_line(capsys, _map(SEED_RIG, afile / "sub"), "option --out", "not a directory")
    assert afile.read_text() == "keep me"


def test_model_periods_zero(good_set, tmp_path, capsys):
    rc = cli.main(["analyse", str(good_set), "--out", str(tmp_path / "o"), "--quiet", "--model-periods", "0"])
    _one_line(capsys, rc, "option --model-periods = 0", "whole number")


def test_map_simulation_with_too_few_periods_writes_nothing(tmp_path, capsys):
    rc = cli.main(["map", "--rig", str(SEED_RIG), "--eps", "0.40:0.44:3", "--phase", "0:6.2832:3", "--method",
                   "simulation", "--periods", "5", "--out", str(tmp_path / "m"), "--quiet"])
    _one_line(capsys, rc, "option --periods = 5")
    assert not (tmp_path / "m").exists()


def test_write_map_leaves_nothing_when_the_figure_fails(tmp_path, monkeypatch):
    from gear_rattle_analysis import maps

    amap = maps.AmplitudeMap(np.array([0.4, 0.5]), np.array([0.0, 1.0]), np.zeros((2, 2)), np.ones((2, 2)),
                             "closed_form", "t", 0.03)

    def broken(*_args, **_kw):
        raise RuntimeError("figure failed")

    monkeypatch.setattr(maps, "plot_map", broken)
    with pytest.raises(RuntimeError):
        maps.write_map(amap, tmp_path, "stem")
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("option,value,needle", [
    ("--rotation-hz", "0", "option --rotation-hz = 0.0"),
    ("--rotation-hz", "inf", "option --rotation-hz = inf"),
    ("--rotation-hz", "-1", "option --rotation-hz = -1.0"),
    ("--rotation-hz", "nan", "option --rotation-hz = nan"),
    ("--sv", "nan,nan", "option --sv = 'nan,nan'"),
    ("--alignment", "nan", "option --alignment = 'nan'"),
    ("--eps", "nan", "option --eps = 'nan'"),
    ("--eps", "0.4:0.5:100000000", "option --eps = '0.4:0.5:100000000'"),
    ("--phase", "nan:1:3", "option --phase = 'nan:1:3'"),
])
def test_map_option_out_of_range(tmp_path, capsys, option, value, needle):
    rc = _map(SEED_RIG, tmp_path / "m", option, value)
    _one_line(capsys, rc, needle)
    assert not (tmp_path / "m").exists()


def test_map_grid_of_1e8_by_1e8_is_refused_before_it_is_made(tmp_path, capsys):
    rc = cli.main(["map", "--rig", str(SEED_RIG), "--eps", "0.4:0.5:1e8", "--phase", "0:6:1e8", "--out",
                   str(tmp_path / "m"), "--quiet"])
    _one_line(capsys, rc, "option --eps", "1e8", "at most 2000 points")
    rc = cli.main(["map", "--rig", str(SEED_RIG), "--eps", "0.4:0.5:1000", "--phase", "0:6:1000", "--out",
                   str(tmp_path / "m"), "--quiet"])
    _one_line(capsys, rc, "--eps x --phase", "1000 x 1000 points", "250000")


# ------------------------------------------------------------------ runs with gaps
def _with_gap(arrays, t0_s, t1_s):
    keep = (arrays["time_s"] < t0_s) | (arrays["time_s"] >= t1_s)
    return {k: v[keep] for k, v in arrays.items()}


def test_a_run_with_a_gap_is_skipped_with_a_note(tmp_path):
    runs = [(_meta(i), _arrays()) for i in range(5)]
    runs[2] = (_meta(2), _with_gap(_arrays(), 21.0, 21.5))  # half a second (50 samples) missing
    d = write_runset(tmp_path / "set", RIG, runs, "one gap")
    data = load_measurements(d)
    assert [r.id for r in data.runs] == ["r00", "r01", "r03", "r04"]
    note = next(n for n in data.notes if "skipped" in n)
    assert "r02" in note and "0.51 s" in note and f"{MAX_GAP_SAMPLE_PERIODS:g} sample periods" in note


def test_a_gap_of_a_few_samples_is_kept(tmp_path):
    runs = [(_meta(0), _with_gap(_arrays(), 21.0, 21.03))]  # 3 samples missing: a 4-period step
    data = load_measurements(write_runset(tmp_path / "set", RIG, runs, "short gap"))
    assert [r.id for r in data.runs] == ["r00"] and not data.notes


def test_only_runs_with_gaps_is_one_line(tmp_path, capsys):
    runs = [(_meta(i), _with_gap(_arrays(), 5.0 + i, 6.0 + i)) for i in range(4)]
    d = write_runset(tmp_path / "set", RIG, runs, "all gaps")
    rc = cli.main(["analyse", str(d), "--out", str(tmp_path / "o"), "--quiet"])
    _one_line(capsys, rc, "set", "field 'runs'", "gap")
    assert not (tmp_path / "o").exists()


def test_a_bag_run_with_a_dropped_chunk_is_skipped(tmp_path):
    """The bag path (plan windows over the encoder stream): a dropped middle chunk skips that run."""
    from gear_rattle_analysis.inputs import _measurements_from_plan

    fs = 1000.0
    t = np.arange(0, 60.0, 1 / fs)
    th = 2 * math.pi * t
    plan = [{"id": f"p{i}", "start_s": 10.0 * i, "eps_rad": 0.4, "phase_rad": 0.0, "rotation_hz": 1.0,
             "baseline_s": 5.0, "ramp_s": 1.0, "forcing_s": 3.0} for i in range(4)]
    drop = (t < 22.0) | (t >= 23.0)  # a chunk inside the third run's window
    data = _measurements_from_plan(tmp_path / "bag", GearRig(), t[drop], th[drop], th[drop] - 0.01, plan)
    assert [r.id for r in data.runs] == ["p0", "p1", "p3"]
    assert any("p2" in n and "gap" in n for n in data.notes)
