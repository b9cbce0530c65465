"""Blind tests of several causes at once and of an effect no candidate models.

The test keeps the truth (:class:`gear_rattle_analysis.hidden.Scenario`); the analysis gets only the
run-set directory through ``rattle analyse``.  Sizes (kept small for CI,
:func:`gear_rattle_analysis.hidden.small_sweep`): 12 runs per set (three eps levels at four forcing
phases), 4 s baseline, 1 s ramp, 10 s forcing, 12 model periods; the seed rig at 1 Hz and the other
rig (1.5 Hz, alignment not given) at its three lowest eps levels.  About 5-60 s of analysis per set on a loaded 2-core machine
(seven sets, about 4 minutes in all).
"""

from __future__ import annotations

import json

import pytest

from gear_rattle_analysis import cli, hidden
from gear_rattle_analysis.hidden import other_rig_config

MIN_COMPOUND_GAIN = 0.3


def _analyse(scenario, tmp_path, other_rig: bool = False, eps_values=None) -> dict:
    kw = hidden.small_sweep(other_rig)
    if eps_values is not None:
        kw["eps_values"] = eps_values
    data = hidden.make_scenario_runset(scenario, tmp_path / "runset", **kw)
    runset_json = (data / "runset.json").read_text()
    assert "effects" not in runset_json and "ripple" not in runset_json
    out = tmp_path / "report"
    assert cli.main(["analyse", str(data), "--out", str(out), "--quiet", "--model-periods", "12"]) == 0
    report = json.loads((out / "report.json").read_text())
    report["_markdown"] = (out / "report.md").read_text()
    return report


def _msg(scenario, report) -> str:
    return (f"hidden {scenario.effect} {scenario.effects}: report {report['cause']} {report['causes']} "
            f"{report['contributions']} gain {report['gain']}; combinations {report['discrepancy']['combinations']}")


@pytest.mark.slow
@pytest.mark.parametrize(("effects", "seed", "other_rig", "eps_values"), [
    # damping drawn low (0.87x: the onset moves down, hence the lower eps levels), tooth errors 1.4e-4 rad
    (("damping", "tooth_errors"), 12, False, (0.37, 0.39, 0.41)),
    (("coulomb_friction", "servo_tracking"), 12, False, None),
    (("coulomb_friction", "servo_tracking"), 21, True, None),
])
def test_compound_set_names_both_causes(effects, seed, other_rig, eps_values, tmp_path):
    scenario = hidden.draw_compound_scenario(effects, seed, other_rig_config() if other_rig else None)
    report = _analyse(scenario, tmp_path, other_rig, eps_values)
    msg = _msg(scenario, report)
    assert sorted(report["causes"]) == sorted(effects), msg
    assert report["cause"] == report["causes"][0], msg
    assert report["gain"] >= MIN_COMPOUND_GAIN, msg
    assert set(report["contributions"]) == set(effects), msg
    assert sum(report["contributions"].values()) == pytest.approx(1.0), msg
    assert report["contributions"][report["causes"][0]] >= report["contributions"][report["causes"][1]], msg
    # the runs' extended amplitudes are the combination's: their RMS error is the report's extended error
    assert " + ".join(sorted(effects, key=list(report["candidates"]).index)) in report["discrepancy"]["combinations"]
    assert "Named causes" in report["_markdown"] and "Several causes at once" in report["_markdown"]


@pytest.mark.slow
@pytest.mark.parametrize(("seed", "other_rig"), [(11, False), (21, True)])
def test_torque_ripple_is_unexplained_with_its_order(seed, other_rig, tmp_path):
    config = other_rig_config() if other_rig else None
    scenario = hidden.draw_ripple_scenario(seed, config)
    report = _analyse(scenario, tmp_path, other_rig)
    msg = _msg(scenario, report)
    assert report["cause"] == "unexplained" and report["causes"] == [] and report["contributions"] == {}, msg
    assert report["discrepancy"]["significant"], msg
    spectrum = report["unexplained"]["free_flight_spectrum_driven_angle"]
    z = spectrum["amplitude_over_sigma"]
    peak = spectrum["orders"][max(range(1, len(z)), key=z.__getitem__)]  # order 1 is gravity, in the model
    assert peak == scenario.effects.driven_torque_ripple_order, msg
    assert report["discrepancy"]["free_flight_residual_peak"]["order"] == peak
    assert "Unexplained: what is known" in report["_markdown"]


@pytest.mark.slow
@pytest.mark.parametrize("seed", [21, 22])
def test_friction_the_joint_fit_trades_for_damping_is_named(seed, tmp_path):
    """The other rig's small sets (12 runs of 10 s): the joint free-flight fit trades the dry drag for
    ~1.7 % more damping (friction z ~3, under its threshold), but the flights fitted with one drag at a
    time prefer friction strongly, and with the rig file's damping (which they do not contradict)
    friction is measured: named, with its value."""
    config = other_rig_config()
    scenario = hidden.draw_scenario("coulomb_friction", seed, config)
    report = _analyse(scenario, tmp_path, True)
    msg = _msg(scenario, report)
    assert report["cause"] == "coulomb_friction" and report["gain"] >= MIN_COMPOUND_GAIN, msg
    evidence = report["candidates"]["coulomb_friction"]["evidence"]
    assert "prefer friction" in evidence and "with c/I held at the rig file's" in evidence, evidence
    name, expected = scenario.expected_parameter(config, hidden.small_sweep(True)["rotation_hz"])
    assert report["parameters"][name] == pytest.approx(expected, rel=0.05), msg


@pytest.mark.slow
@pytest.mark.parametrize(("seed", "other_rig"), [(11, False), (21, True)])
def test_none_set_stays_none(seed, other_rig, tmp_path):
    scenario = hidden.draw_scenario("none", seed)
    report = _analyse(scenario, tmp_path, other_rig)
    msg = _msg(scenario, report)
    assert report["cause"] == "none" and report["causes"] == [], msg
    assert not report["discrepancy"]["significant"], msg
    assert not report["discrepancy"]["free_flight_residual_peak"]["significant"], msg


def test_the_ripple_is_a_driven_shaft_torque_at_its_order():
    """The simulated rig's driven acceleration changes by R sin(n theta2) / I with the ripple on (gears apart)."""
    import dataclasses
    import math

    from gear_rattle_analysis import rig_sim
    from gear_rattle_analysis.params import RigConfig, SimulatedEffects

    ripple_nm, order, theta2 = 0.015, 4, 0.37
    accel = []
    for eff in (SimulatedEffects(), SimulatedEffects(driven_torque_ripple_nm=ripple_nm, driven_torque_ripple_order=order)):
        cfg = dataclasses.replace(RigConfig(), effects=eff)
        p = rig_sim.truth_parameters(cfg).as_array(0.0)
        th1 = theta2 + 0.5 * cfg.rig.backlash_rad  # mid-backlash: no mesh torque
        s1, c1 = math.sin(th1 + p[7]), math.cos(th1 + p[7])
        s2, c2 = math.sin(theta2 + p[10]), math.cos(theta2 + p[10])
        z = rig_sim.np.zeros((2, 2))
        accel.append(rig_sim._rhs(th1, 6.0, theta2, 6.0, 0.0, p, z, z, s1, c1, 0.0, s2, c2, 0.0)[3])
    inertia = RigConfig().rig.driven_inertia_kgm2
    assert accel[1] - accel[0] == pytest.approx(ripple_nm * math.sin(order * theta2) / inertia, rel=1e-9)


@pytest.mark.slow
def test_torque_ripple_on_the_independent_simulator_is_unexplained(tmp_path):
    """The independent simulator (``gear_rattle_analysis.simulators.foreign_rig``, its seed rig, ideal drive, stiff contact)
    with a driven-shaft ripple of 0.012 N m at order 4: 12 runs (0.8, 0.95, 1.05 x eps_c at four
    phases), 4 s baseline, 1 s ramp, 10 s forcing."""
    from gear_rattle_analysis.simulators import foreign_rig as fr
    order = 4
    fr.write_ripple_runset(tmp_path / "runset", 0.012, order, seed=7)
    assert "ripple" not in (tmp_path / "runset" / "runset.json").read_text()
    out = tmp_path / "report"
    assert cli.main(["analyse", str(tmp_path / "runset"), "--out", str(out), "--quiet", "--model-periods", "12"]) == 0
    report = json.loads((out / "report.json").read_text())
    msg = f"report {report['cause']} gain {report['gain']:.3f}; {report['discrepancy']['free_flight_residual_peak']}"
    peak = report["discrepancy"]["free_flight_residual_peak"]
    assert peak["significant"] and peak["order"] == order, msg
    # the ripple spoils the plain free-flight fit (a negative c/I: unusable), and a lower damping fitted to
    # the amplitudes predicts the ripple's lower onset (held-out gain 0.93): resting on the amplitudes
    # alone beside a torque no candidate models, it is not named
    assert report["cause"] == "unexplained" and report["causes"] == [], msg
    assert any("order 4" in n and "rests on the amplitudes alone" in n for n in report["notes"]), report["notes"]
    # the evidence: with the order fitted alongside, the flights read the rig file's drags
    drags = report["unexplained"]["free_flight_drags_with_torque"]
    assert drags["order"] == order and drags["damping_ratio"] == pytest.approx(1.0, abs=0.05), drags
    assert abs(drags["dry_deceleration_share"]) < 0.05 and drags["torque_amplitude_rad_per_s2"] > 1.0, drags
