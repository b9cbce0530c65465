"""Blind tests of the drive as measured and of the backlash as a cause.

Each test builds a run-set with one hidden effect (the project's simulated rig through
:func:`gear_rattle_analysis.hidden.drive_backlash_scenario`, the independent simulator through
``benchmarks/bench_attribution_drive.foreign_set``), keeps the truth, and gives the analysis the run-set
directory only (``rattle analyse DIR --out OUT``).  Effects: a cogging torque on the drive motor at twice
the drive angle (harmonic distortion of the drive motion), a pure lag of the drive, a backlash other
than the rig file's in both directions, on the seed rig, the other rig and the independent simulator;
small effects on both sides of the detection limits.  Sizes: the seed rig's 20-run sweep (14 s of
forcing) or the other rig's 16 runs; the independent simulator's 24 runs of 20 s.
"""

from __future__ import annotations

import importlib.util
import json
import math
from pathlib import Path

import numpy as np
import pytest

from gear_rattle_analysis import cli, hidden, identify
from gear_rattle_analysis.hidden import drive_backlash_scenario, make_scenario_runset
from gear_rattle_analysis.params import RigConfig

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"
OTHER_RIG_RUNSET = dict(baseline_s=6.0, ramp_s=1.5, forcing_s=16.0, eps_values=hidden.OTHER_RIG_EPS_RAD,
                        rotation_hz=hidden.OTHER_RIG_ROTATION_HZ, alignment_in_runset=False)


@pytest.fixture(scope="module")
def bench():
    """``benchmarks/bench_attribution_drive.py`` (its foreign-simulator run-sets), imported by path."""
    spec = importlib.util.spec_from_file_location("bench_attribution_drive", BENCHMARKS / "bench_attribution_drive.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _analyse(runset: Path, tmp_path: Path) -> dict:
    text = (runset / "runset.json").read_text()
    assert "effects" not in text and "cogging" not in text and "actual_backlash" not in text
    out = tmp_path / "report"
    assert cli.main(["analyse", str(runset), "--out", str(out), "--quiet"]) == 0
    return json.loads((out / "report.json").read_text())


def _own(kind: str, magnitude: float, seed: int, tmp_path: Path, rig: str = "seed", **kw):
    config = RigConfig() if rig == "seed" else hidden.other_rig_config()
    scenario = drive_backlash_scenario(kind, magnitude, seed, config)
    run_kw = {} if rig == "seed" else dict(OTHER_RIG_RUNSET)
    run_kw.update(kw)
    return scenario, config, _analyse(make_scenario_runset(scenario, tmp_path / "runset", config, **run_kw), tmp_path)


def _msg(report: dict) -> str:
    c = report["candidates"]
    return (f"cause {report['cause']} gain {report['gain']:.3f}; servo: {c['servo_tracking']['evidence']}; "
            f"backlash: {c['backlash']['evidence']}")


def test_an_impact_is_told_from_a_free_flights_turning_point():
    """A free flight turning 1 mrad short of the back flank (symmetric parabola, 40 rad/s^2) is no impact;
    a gear arriving at 0.4 rad/s, penetrating 1 mrad over a 50 Hz contact and carried back at 0.05 rad/s
    is one, read at its peak and arrival speed."""
    fs, backlash, w = 1000.0, 0.03, 2 * math.pi * 50.0
    t = np.arange(1000) / fs
    turning = backlash - 1e-3 - 0.5 * 40.0 * (t - 0.5) ** 2
    t_c, pen = 0.5, 1e-3
    t_end = t_c + math.pi / w
    impact = np.where(t < t_c, backlash + 0.4 * (t - t_c),
                      np.where(t < t_end, backlash + pen * np.sin(w * (t - t_c)), backlash - 0.05 * (t - t_end)))
    kw = dict(sample_rate_hz=fs, near_rad=0.75 * backlash, quarter_samples=5, window_samples=8,
              min_asymmetry_rad_per_s=0.12)
    peaks, _ = identify.far_flank_impacts(turning, [slice(0, 1000)], **kw)
    assert peaks.size == 0
    peaks, speeds = identify.far_flank_impacts(impact, [slice(0, 1000)], **kw)
    assert peaks.tolist() == pytest.approx([backlash + pen], abs=2e-5)
    assert speeds.tolist() == pytest.approx([0.4], rel=0.05)


@pytest.mark.slow
@pytest.mark.parametrize("torque_nm,seed", [(0.5, 11), (0.15, 14)])
def test_a_cogging_drive_is_named_servo_tracking_with_its_harmonics(torque_nm, seed, tmp_path):
    """Cogging at twice the drive angle.  0.5 N m: harmonics 2 and 3 of the forcing 2.5-2.9 % off the
    command, the fundamental 0.3 %; the extension with the runs' own drive motion explains most of the
    error (the fundamental's ratio alone made it worse: score -0.19, cause none).  0.15 N m: 0.76-0.86 %,
    over the calibrated limit of 0.52 % (twice the systematic error ``SYSTEMATIC_SERVO_SHARE``)."""
    _, _, report = _own("cogging", torque_nm, seed, tmp_path)
    msg = _msg(report)
    assert report["cause"] == "servo_tracking", msg
    assert 2 in report["parameters"]["drive_harmonics_used"], msg
    assert report["gain"] >= 0.3, msg


@pytest.mark.slow
def test_a_cogging_drive_under_the_limit_is_not_named(tmp_path):
    """0.03 N m of cogging moves the drive's forcing by ~0.15 %, under the calibrated limit (0.52 %): none."""
    _, _, report = _own("cogging", 0.03, 15, tmp_path)
    msg = _msg(report)
    assert report["candidates"]["servo_tracking"]["significant"] is False, msg
    assert report["cause"] == "none", msg


@pytest.mark.slow
def test_a_pure_lag_of_the_drive_is_measured_and_named(tmp_path):
    """The drive's fluctuation 50 ms late: a lag of 2 pi Omega T = 0.314 rad at the forcing frequency."""
    _, _, report = _own("lag", 0.05, 13, tmp_path)
    msg = _msg(report)
    assert report["cause"] == "servo_tracking", msg
    assert report["parameters"]["drive_tracking_lag_rad"] == pytest.approx(2 * math.pi * 0.05, rel=0.02), msg
    assert report["parameters"]["drive_tracking_gain"] == pytest.approx(1.0, abs=0.005), msg


@pytest.mark.slow
@pytest.mark.parametrize("factor,seed", [(0.9, 11), (1.1, 12), (0.97, 16), (1.03, 17)])
def test_a_backlash_other_than_the_rig_files_is_measured_and_named(factor, seed, tmp_path):
    """The true backlash 10 % and 3 % under and over the rig file's.  Measured within 1 % (the calibrated
    limit is 1.1 encoder counts, 0.6 % of the seed rig's backlash).  A smaller backlash lowers the traversing runs'
    amplitudes, which the extension predicts; a larger one stays under the metric's clip at 95 % of the
    rig file's backlash, so the name rests on the direct evidence there."""
    scenario, config, report = _own("backlash", factor, seed, tmp_path)
    msg = _msg(report)
    assert report["cause"] == "backlash", msg
    assert report["parameters"]["backlash_rad"] == pytest.approx(scenario.effects.actual_backlash_rad, rel=0.01), msg
    if factor == 0.9:
        assert report["gain"] >= 0.3, msg
    else:
        assert report["gain"] > -0.2, msg


@pytest.mark.slow
def test_without_a_back_flank_impact_the_backlash_is_not_measurable(tmp_path):
    """Runs under the onset and just above it never strike the back flank: not measurable, not named."""
    _, _, report = _own("backlash", 0.9, 18, tmp_path, eps_values=(0.41, 0.43))
    msg = _msg(report)
    assert report["candidates"]["backlash"]["significant"] is False, msg
    assert "not measurable" in report["candidates"]["backlash"]["evidence"], msg
    assert report["cause"] != "backlash", msg


@pytest.mark.slow
def test_the_backlash_is_measured_on_another_rig(tmp_path):
    """The other rig (0.02 rad backlash, 16,384 counts, 1.5 Hz, Psi not given) with a 10 % smaller one.
    Measured within two encoder counts (3.8 % of its backlash; measured +2.6 %).  Its traversing runs
    read the backlash plus 1-2 mrad of static deflection and penetration, over the metric's clip: named on
    the direct evidence."""
    scenario, _, report = _own("backlash", 0.9, 21, tmp_path, rig="other")
    msg = _msg(report)
    assert report["cause"] == "backlash", msg
    assert report["parameters"]["backlash_rad"] == pytest.approx(scenario.effects.actual_backlash_rad, rel=0.038), msg
    assert report["gain"] > -0.2, msg


@pytest.mark.slow
def test_the_independent_simulators_drive_distortion_is_named(bench, tmp_path):
    """The independent simulator's ideal drive with a second harmonic of 3 % of eps (12 % of the forcing)."""
    fr = bench.fr
    runset = bench.foreign_set(fr.Hidden(effect="servo_tracking", drive_harmonic2_fraction=0.03,
                                         drive_harmonic2_phase_rad=0.7), tmp_path, 1)
    report = _analyse(runset, tmp_path)
    msg = _msg(report)
    assert report["cause"] == "servo_tracking", msg
    assert report["parameters"]["drive_harmonics_used"] == [2], msg
    assert report["parameters"]["drive_harmonic_departures"][1] == pytest.approx(4 * 0.03, rel=0.02), msg
    assert report["gain"] >= 0.3, msg


@pytest.mark.slow
def test_the_independent_simulators_backlash_is_measured(bench, tmp_path):
    """The independent simulator (stiff contact, 1e4 N m/rad) with a 10 % smaller backlash."""
    runset = bench.foreign_set(bench.fr.Hidden(effect="backlash", backlash_rad=0.027), tmp_path, 3)
    report = _analyse(runset, tmp_path)
    msg = _msg(report)
    assert report["cause"] == "backlash", msg
    assert report["parameters"]["backlash_rad"] == pytest.approx(0.027, rel=0.01), msg
