"""Blind tests of the calibrated detection limits: small drag effects on both sides of them.

Each test builds a run-set of the project's simulated rig with one hidden drag effect (the seed rig's
20-run sweep, 14 s of forcing), keeps the truth, and gives the analysis the run-set directory only.
The sizes sit on both sides of the calibrated limits (``thresholds.SIGMA_FACTOR_*`` and
``SYSTEMATIC_*``; on this rig about 0.4 % for the damping and 0.3 % of the viscous drag for friction):
under the fixed limits there were (5 %, 2 %) and well over the new ones, and a tenth of them; the
report states the limit it used.
"""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from gear_rattle_analysis import cli
from gear_rattle_analysis.discrepancy import thresholds as th
from gear_rattle_analysis.hidden import Scenario, make_scenario_runset
from gear_rattle_analysis.params import RigConfig, SimulatedEffects

RIG = RigConfig().rig
#: the seed rig's viscous drag at its 1 Hz gross speed [N m]: the unit of the friction's share
DRAG_NM = RIG.damping_nms_per_rad * 2 * 3.141592653589793 * 1.0


def _analyse(effects: SimulatedEffects, seed: int, tmp_path: Path) -> dict:
    runset = make_scenario_runset(Scenario("hidden", 0.0, effects, seed), tmp_path / "runset")
    text = (runset / "runset.json").read_text()
    assert "effects" not in text and "actual_damping" not in text and "friction" not in text
    out = tmp_path / "report"
    assert cli.main(["analyse", str(runset), "--out", str(out), "--quiet"]) == 0
    return json.loads((out / "report.json").read_text())


def _msg(report: dict, name: str) -> str:
    c = report["candidates"][name]
    return f"cause {report['cause']} gain {report['gain']:.3f}; {name}: z {c['statistic']}, {c['evidence']}"


@pytest.mark.slow
def test_a_damping_two_percent_off_is_named(tmp_path):
    """Damping 2 % low: under the flat 5 % a fixed limit needed, over this rig's calibrated limit (the
    free flight's standard error times SIGMA_FACTOR_DAMPING and the systematic error: about 0.4 %)."""
    report = _analyse(SimulatedEffects(actual_damping_nms_per_rad=0.98 * RIG.damping_nms_per_rad), 41, tmp_path)
    msg = _msg(report, "damping")
    cand = report["candidates"]["damping"]
    assert cand["significant"] and cand["detection"]["limit"] < 0.02 / 2, msg
    assert report["cause"] == "damping", msg
    measured = cand["parameters"]["damping_nms_per_rad"] / RIG.damping_nms_per_rad
    assert measured == pytest.approx(0.98, abs=0.003), msg


@pytest.mark.slow
def test_a_friction_of_one_and_a_half_percent_of_the_drag_is_named(tmp_path):
    """1.5 % of the viscous drag at the gross speed: under the fixed 2 % floor, over the calibrated limit."""
    report = _analyse(SimulatedEffects(coulomb_friction_nm=0.015 * DRAG_NM), 43, tmp_path)
    msg = _msg(report, "coulomb_friction")
    cand = report["candidates"]["coulomb_friction"]
    assert cand["significant"] and cand["detection"]["limit"] < 0.015, msg
    assert report["cause"] == "coulomb_friction", msg


@pytest.mark.slow
@pytest.mark.parametrize("name, share, seed", [("damping", 0.001, 42), ("coulomb_friction", 0.0005, 44)])
def test_a_drag_effect_under_its_limit_is_not_named(name, share, seed, tmp_path):
    """Damping 0.1 % off, friction 0.05 % of the drag: under their limits on this rig."""
    effects = (SimulatedEffects(actual_damping_nms_per_rad=(1 + share) * RIG.damping_nms_per_rad) if name == "damping"
               else SimulatedEffects(coulomb_friction_nm=share * DRAG_NM))
    report = _analyse(effects, seed, tmp_path)
    msg = _msg(report, name)
    cand = report["candidates"][name]
    assert not cand["significant"] and cand["detection"]["limit"] > share, msg
    assert report["cause"] == "none", msg


@pytest.mark.slow
def test_every_candidate_reports_its_calibrated_false_alarm_rate(tmp_path):
    report = _analyse(SimulatedEffects(), 45, tmp_path)
    assert report["cause"] == "none"
    for name in ("damping", "coulomb_friction", "servo_tracking", "tooth_errors", "backlash"):
        c = report["candidates"][name]
        k, n = th.CALIBRATED_FALSE_ALARMS[name]
        assert c["false_alarm_rate"] == pytest.approx(k / n) and c["false_alarm_sets"] == n
        assert c["false_alarm_ci95"][0] <= c["false_alarm_rate"] <= c["false_alarm_ci95"][1] <= 0.05
        assert c["threshold"] == th.DETECTION_Z and c["detection"]["systematic"] > 0
