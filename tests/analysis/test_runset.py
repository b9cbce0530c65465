"""Tests of the gear-rattle-runset/1 reader and writer."""

from __future__ import annotations

import dataclasses
import json
import math
import time

import numpy as np
import pytest

from gear_rattle_analysis.params import GearRig
from gear_rattle_analysis.runset import RunsetError, load_runset, read_run_csv, write_runset

RIG = GearRig(sample_rate_hz=100.0)  # 100 Hz keeps the files small and the tests fast
RES = RIG.encoder_resolution_rad


def _arrays(duration_s=25.0, fs=100.0, rate_hz=1.0, extra=False):
    n = int(round(duration_s * fs)) + 1
    t = np.arange(n) / fs
    wobble = np.where(t >= 20.0, 0.3 * np.sin(t), 0.0)  # forcing-like motion after the 20 s baseline only (Eq. 1)
    drive = np.floor((2 * math.pi * rate_hz * t + wobble) / RES) * RES + 0.4
    driven = np.floor((2 * math.pi * rate_hz * t - 0.015) / RES) * RES - 2.1
    out = {"time_s": t, "drive_angle_rad": drive, "driven_angle_rad": driven}
    if extra:
        out["torque_nm"] = np.sin(t)
    return out


def _meta(i=0, **kw):
    m = {
        "id": f"r{i:02d}",
        "file": f"r{i:02d}.csv",
        "epsilon_rad": 0.43,
        "phase_rad": 1.9503,
        "rotation_hz": 1.0,
        "baseline_s": 20.0,
        "ramp_s": 2.0,
        "forcing_s": 3.0,
    }
    m.update(kw)
    return m


@pytest.fixture()
def good(tmp_path):
    d = tmp_path / "set"
    write_runset(d, RIG, [(_meta(0), _arrays()), (_meta(1, phase_rad=4.3072), _arrays())], "two runs")
    return d


def test_round_trip(tmp_path):
    arrays = _arrays(extra=True)
    d = write_runset(tmp_path / "rt", RIG, [(_meta(0), arrays)], "round trip", extra_columns=["torque_nm"])
    rs = load_runset(d)
    assert rs.description == "round trip" and rs.rig == RIG and len(rs) == 1
    run = rs.runs[0]
    assert (run.id, run.file, run.epsilon_rad, run.phase_rad, run.rotation_hz) == ("r00", "r00.csv", 0.43, 1.9503, 1.0)
    assert (run.baseline_s, run.ramp_s, run.forcing_s) == (20.0, 2.0, 3.0)
    assert run._arrays is None  # lazy
    for k in ("time_s", "drive_angle_rad", "driven_angle_rad"):
        assert np.array_equal(getattr(run, k), arrays[k])  # exact: repr round-trips
    assert run.schedule().forcing_start_s == 22.0
    header = (d / "r00.csv").read_text().splitlines()[0]
    assert header == "time_s,drive_angle_rad,driven_angle_rad,torque_nm"
    # the runset.json file or the directory both work; eager loads everything
    rs2 = load_runset(d / "runset.json", eager=True)
    assert rs2.runs[0]._arrays is not None


def test_round_trip_fixed_point(tmp_path):
    arrays = _arrays()
    arrays["driven_angle_rad"] = -arrays["driven_angle_rad"] * 1e3  # negative and larger values
    arrays["driven_angle_rad"][5] = -0.0
    d = write_runset(tmp_path / "fx", RIG, [(_meta(0), arrays)], float_decimals=12)
    run = load_runset(d, eager=False).runs[0]
    assert np.array_equal(arrays["time_s"], read_run_csv(run.csv_path).time_s)  # i / rate reads back exactly
    got = read_run_csv(run.csv_path)
    for k in ("drive_angle_rad", "driven_angle_rad"):
        a = arrays[k]
        assert np.all(np.abs(getattr(got, k) - a) <= 5e-13 + 2 * np.spacing(np.abs(a)))
    assert (d / "r00.csv").read_text().splitlines()[1] == "0.0,0.4,2115.079644737231"
    with pytest.raises(RunsetError, match="float_decimals"):
        write_runset(tmp_path / "bad", RIG, [(_meta(0), arrays)], float_decimals=40)


def test_alignment_null_and_extra_keys(tmp_path):
    rig = dataclasses.replace(RIG, alignment_rad=None)
    d = write_runset(tmp_path / "n", rig, [(_meta(0, operator="x"), _arrays())])
    rs = load_runset(d)
    assert rs.rig.alignment_rad is None and rs.runs[0].extra == {"operator": "x"}
    assert json.loads((d / "runset.json").read_text())["rig"]["alignment_rad"] is None


def test_the_format_example_parses(tmp_path):
    doc = {
        "format": "gear-rattle-runset/1",
        "description": "free text",
        "rig": {
            "teeth": 18,
            "module_m": 0.006,
            "pressure_angle_rad": 0.3490658504,
            "centre_distance_m": 0.1115,
            "backlash_rad": 0.03,
            "eccentricity_drive_m": 4.826e-5,
            "eccentricity_driven_m": 5.588e-5,
            "alignment_rad": 3.14159,
            "damping_nms_per_rad": 0.007,
            "driven_inertia_kgm2": 2.593e-3,
            "driven_mass_kg": 0.54,
            "encoder_counts_per_rev": 40000,
            "sample_rate_hz": 1000,
        },
        "runs": [
            {
                "id": "r00",
                "file": "r00.csv",
                "epsilon_rad": 0.43,
                "phase_rad": 1.9503,
                "rotation_hz": 1.0,
                "baseline_s": 20.0,
                "ramp_s": 2.0,
                "forcing_s": 4.0,
            }
        ],
    }
    (tmp_path / "runset.json").write_text(json.dumps(doc))
    a = _arrays(26.0, fs=1000.0)
    (tmp_path / "r00.csv").write_text(
        "time_s,drive_angle_rad,driven_angle_rad\n"
        + "\n".join(
            f"{x!r},{y!r},{z!r}"
            for x, y, z in zip(a["time_s"].tolist(), a["drive_angle_rad"].tolist(), a["driven_angle_rad"].tolist())
        )
        + "\n"
    )
    rs = load_runset(tmp_path, eager=True)
    assert rs.rig.teeth == 18 and rs.runs[0].time_s.shape == (26001,)


# ----------------------------------------------------------------------------------------
# malformed inputs: one line naming file, field and value
def _edit_json(d, fn):
    p = d / "runset.json"
    doc = json.loads(p.read_text())
    fn(doc)
    p.write_text(json.dumps(doc))


def _expect(d, file_part, field, value, eager=True):
    with pytest.raises(RunsetError) as exc:
        load_runset(d, eager=eager)
    msg = str(exc.value)
    assert "\n" not in msg
    assert file_part in msg and field in msg and value in msg, msg
    return msg


def test_missing_index(tmp_path):
    _expect(tmp_path, "runset.json", "<file>", "runset.json")


def test_bad_json(good):
    (good / "runset.json").write_text("{not json")
    _expect(good, "runset.json", "<file>", "runset.json")


def test_wrong_format(good):
    _edit_json(good, lambda d: d.__setitem__("format", "gear-rattle-runset/2"))
    _expect(good, "runset.json", "format", "gear-rattle-runset/2")


def test_missing_rig_key(good):
    _edit_json(good, lambda d: d["rig"].pop("backlash_rad"))
    _expect(good, "runset.json", "rig.backlash_rad", "None")


def test_rig_value_out_of_range(good):
    _edit_json(good, lambda d: d["rig"].__setitem__("backlash_rad", 1.7))  # degrees, not rad
    _expect(good, "runset.json", "rig.backlash_rad", "1.7")


def test_missing_run_key(good):
    _edit_json(good, lambda d: d["runs"][1].pop("ramp_s"))
    _expect(good, "runset.json", "runs[1].ramp_s", "None")


def test_missing_csv_file(good):
    (good / "r01.csv").unlink()
    _expect(good, "runset.json", "runs[1].file", "r01.csv")


def test_run_value_nan(good):
    _edit_json(good, lambda d: d["runs"][0].__setitem__("epsilon_rad", float("nan")))
    _expect(good, "runset.json", "runs[0].epsilon_rad", "nan")


def test_phase_in_degrees_rejected(good):
    _edit_json(good, lambda d: d["runs"][0].__setitem__("phase_rad", 111.7))
    _expect(good, "runset.json", "runs[0].phase_rad", "111.7")


def test_baseline_too_short(good):
    _edit_json(good, lambda d: d["runs"][0].__setitem__("baseline_s", 1.5))
    _expect(good, "runset.json", "runs[0].baseline_s", "1.5")


def test_duplicate_id(good):
    _edit_json(good, lambda d: d["runs"][1].__setitem__("id", "r00"))
    _expect(good, "runset.json", "runs[1].id", "r00")


def _rewrite_csv(d, name, fn):
    p = d / name
    lines = p.read_text().splitlines()
    lines = fn(lines)
    p.write_text("\n".join(lines) + "\n")


def test_wrong_header(good):
    _rewrite_csv(good, "r01.csv", lambda ls: ["time,drive_angle_rad,driven_angle_rad"] + ls[1:])
    _expect(good, "r01.csv", "header", "time,drive_angle_rad")


def test_non_numeric_cell(good):
    def f(ls):
        ls[101] = ls[101].split(",")[0] + ",abc," + ls[101].split(",")[2]
        return ls

    _rewrite_csv(good, "r00.csv", f)
    _expect(good, "r00.csv", "drive_angle_rad (line 102)", "abc")


def test_nan_cell(good):
    def f(ls):
        c = ls[51].split(",")
        ls[51] = ",".join([c[0], c[1], "nan"])
        return ls

    _rewrite_csv(good, "r00.csv", f)
    _expect(good, "r00.csv", "driven_angle_rad (line 52)", "nan")


def test_non_monotonic_time(good):
    def f(ls):
        ls[10], ls[11] = ls[11], ls[10]
        return ls

    _rewrite_csv(good, "r00.csv", f)
    _expect(good, "r00.csv", "time_s (line 12)", "0.09")


def test_csv_too_short(good):
    _rewrite_csv(good, "r01.csv", lambda ls: ls[:-3])  # 25 s run, 25.01 s of rows -> drop 3 samples
    _expect(good, "r01.csv", "time_s", "24.97")


def test_short_by_one_sample_is_accepted(good):
    _rewrite_csv(good, "r01.csv", lambda ls: ls[:-1])
    rs = load_runset(good, eager=True)
    assert rs.runs[1].time_s[-1] == pytest.approx(24.99)


def test_angles_in_degrees_rejected(tmp_path):
    a = _arrays()
    a["drive_angle_rad"] = np.degrees(a["drive_angle_rad"]) * 1e-3  # small steps but wrong gross rate
    write_runset(tmp_path, RIG, [(_meta(0), _arrays())])
    p = tmp_path / "r00.csv"
    p.write_text(
        "time_s,drive_angle_rad,driven_angle_rad\n"
        + "\n".join(
            f"{x!r},{y!r},{z!r}"
            for x, y, z in zip(a["time_s"].tolist(), a["drive_angle_rad"].tolist(), a["driven_angle_rad"].tolist())
        )
        + "\n"
    )
    _expect(tmp_path, "r00.csv", "drive_angle_rad", "gross rate")


def test_wrapped_angle_rejected(tmp_path):
    a = _arrays()
    a["driven_angle_rad"] = np.mod(a["driven_angle_rad"], 2 * math.pi)
    write_runset(tmp_path, RIG, [(_meta(0), a)])
    _expect(tmp_path, "r00.csv", "driven_angle_rad (line", "")


def test_time_not_from_zero(tmp_path):
    a = _arrays()
    a["time_s"] = a["time_s"] + 5.0
    write_runset(tmp_path, RIG, [(_meta(0), a)])
    _expect(tmp_path, "r00.csv", "time_s (line 2)", "5.0")


def test_rotation_rate_contradicting_the_baseline_is_rejected(tmp_path):
    """A drive turning 2 % faster over the baseline than rotation_hz says is a wrong rate (or time
    axis), named with the rate measured; the 10 % gross-rate check alone let it through."""
    write_runset(tmp_path, RIG, [(_meta(0, rotation_hz=1.0), _arrays(rate_hz=1.02))])
    msg = _expect(tmp_path, "r00.csv", "rotation_hz", "1.0")
    assert "1.020000 rev/s over the baseline" in msg and "+2.000%" in msg


def test_small_rotation_rate_difference_is_corrected_and_noted(tmp_path):
    """Within the 0.1 % accepted, a rate off by more than 5e-5 is replaced by the baseline's measured
    one (the forcing phase would drift against the eccentricity sinusoid) and the report notes it;
    one within 5e-5 is kept as the file gives it."""
    from gear_rattle_analysis.inputs import runs_from_runset

    write_runset(tmp_path, RIG, [(_meta(0), _arrays(rate_hz=1.0003)), (_meta(1), _arrays(rate_hz=1.00001))])
    data = runs_from_runset(tmp_path)
    assert data.runs[0].rotation_hz == pytest.approx(1.0003, abs=2e-6)
    assert data.runs[1].rotation_hz == 1.0
    assert len(data.notes) == 1 and "r00 1 -> 1.0003" in data.notes[0], data.notes


def test_unknown_rig_keys_are_ignored_and_noted(tmp_path):
    from gear_rattle_analysis.inputs import runs_from_runset

    d = write_runset(tmp_path / "x", RIG, [(_meta(0), _arrays())])
    js = json.loads((d / "runset.json").read_text())
    js["rig"]["gear_material"] = "steel"
    (d / "runset.json").write_text(json.dumps(js))
    assert load_runset(d).ignored_rig_keys == ("gear_material",)
    assert any("gear_material" in n for n in runs_from_runset(d).notes)


def test_last_stamp_early_by_jitter_is_accepted(good):
    """The last sample may sit up to half a period early of its slot (stamp jitter) besides the one
    sample the length check allows."""
    def jitter_last(ls):
        ls = ls[:-1]
        cells = ls[-1].split(",")
        cells[0] = repr(float(cells[0]) - 0.004)  # 0.4 of the 10 ms period early
        return ls[:-1] + [",".join(cells)]

    _rewrite_csv(good, "r01.csv", jitter_last)
    assert load_runset(good, eager=True).runs[1].time_s[-1] == pytest.approx(24.986)


def test_lazy_error_only_on_access(good):
    _rewrite_csv(good, "r01.csv", lambda ls: ["bad"] + ls[1:])
    rs = load_runset(good)  # metadata fine
    rs.runs[0].load()
    with pytest.raises(RunsetError, match="header"):
        rs.runs[1].load()


def test_read_speed_one_hour(tmp_path):
    """Hour of 1 kHz data (3.6M rows): measured and reported; bound generous for a shared 2-core box."""
    n = 100_000
    t = np.arange(n) / 1000.0
    drive = np.floor(2 * math.pi * t / RES) * RES
    body = "\n".join(f"{x:.3f},{y:.9f},{y - 0.015:.9f}" for x, y in zip(t.tolist(), drive.tolist()))
    p = tmp_path / "big.csv"
    p.write_text("time_s,drive_angle_rad,driven_angle_rad\n" + body + "\n")
    t0 = time.perf_counter()
    arr = read_run_csv(p)
    dt = time.perf_counter() - t0
    rate = n / dt
    print(f"CSV read: {rate / 1e6:.2f} M rows/s -> one hour (3.6M rows) ~ {3.6e6 / rate:.1f} s")
    assert arr.time_s.shape == (n,)
    assert 3.6e6 / rate < 120.0


def test_copy_a_loaded_runset(good, tmp_path):
    """Run objects and their arrays can be written back (meta from Run.meta())."""
    rs = load_runset(good, eager=True)
    dst = write_runset(tmp_path / "copy", rs.rig, [(r, r.load()) for r in rs], rs.description)
    rs2 = load_runset(dst, eager=True)
    assert [r.meta() for r in rs2] == [r.meta() for r in rs]
    assert all(np.array_equal(a.driven_angle_rad, b.driven_angle_rad) for a, b in zip(rs, rs2))
