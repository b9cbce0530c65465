"""The campaign's effects beyond the four candidates' own: backlash, a delayed drive, a distorted drive
(``drive_harmonic`` on the foreign rig, ``drive_cogging`` on the simulated rig) and a torque ripple on
the driven shaft that no candidate models.

SPEC validation of the new kinds (one line naming file, field and value, exit 2); that each kind
changes the simulated physics of both simulators (a set against the same task with no effect and the
same seed, which regenerates bit for bit); and the summary's scoring of the new truth labels against
the report causes they expect, on synthetic set records (no analysis runs here).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest
import yaml

from gear_rattle_analysis import cli
from gear_rattle_analysis.campaign.spec import CampaignSpecError, expand_tasks, expected_causes, load_spec, parse_spec
from gear_rattle_analysis.campaign.summary import build_summary, named_causes
from gear_rattle_analysis.campaign.tasks import generate_runset, truth_of
from gear_rattle_analysis.runset import load_runset

SHORT_GRID = {"eps_rad": [0.43, 0.48], "phase_rad": [0.3, 3.5], "baseline_s": 2.0, "ramp_s": 0.5, "forcing_s": 3.0}
BOTH = ["simulated_rig", "foreign_rig"]


def _doc(effects, simulators=None, **changes) -> dict:
    doc = {"format": "gear-rattle-campaign/1", "name": "effects", "seed": 40, "rigs": [{"name": "seed"}],
           "simulators": simulators or list(BOTH), "effects": effects, "grid": dict(SHORT_GRID)}
    doc.update(changes)
    return doc


# ----------------------------------------------------------------------------- SPEC
BAD_EFFECTS = [
    ("backlash factor out of bounds", [{"cause": "backlash", "magnitude": {"bands": [[0.9, 0.98], [1.02, 2.5]]},
                                        "count": 1}], None, "effects[0].magnitude.bands[1][1]", "2.5"),
    ("negative delay", [{"cause": "servo_delay", "magnitude": -0.01, "count": 1}], None, "effects[0].magnitude",
     "-0.01"),
    ("drive_harmonic on the simulated rig", [{"cause": "drive_harmonic", "count": 1}], None, "effects[0].cause",
     "drive_harmonic"),
    ("drive_cogging restricted to the foreign rig", [{"cause": "drive_cogging", "count": 1,
                                                      "simulators": ["foreign_rig"]}], None,
     "effects[0].simulators", "foreign_rig"),
    ("an entry's simulator not in the spec", [{"cause": "none", "count": 1, "simulators": ["foreign_rig"]}],
     ["simulated_rig"], "effects[0].simulators[0]", "foreign_rig"),
    ("ripple order without a ripple", [{"cause": "damping", "count": 1, "ripple_order": 4}], None,
     "effects[0].ripple_order", "4"),
    ("ripple order out of range", [{"cause": "driven_torque_ripple", "count": 1, "ripple_order": 1}], None,
     "effects[0].ripple_order", "1"),
    ("ripple torque out of bounds", [{"cause": "driven_torque_ripple", "magnitude": {"uniform": [0.01, 3.0]},
                                      "count": 1}], None, "effects[0].magnitude.uniform[1]", "3.0"),
    ("harmonic share out of bounds", [{"cause": "drive_harmonic", "magnitude": 0.9, "count": 1,
                                       "simulators": ["foreign_rig"]}], None, "effects[0].magnitude", "0.9"),
    ("compound magnitude of an effect not drawn", [{"cause": ["backlash", "servo_delay"], "count": 1,
                                                    "magnitude": {"backlash": 0.9, "damping": 1.1}}], None,
     "effects[0].magnitude.damping", "1.1"),
]


@pytest.mark.parametrize("case,effects,simulators,field,value", BAD_EFFECTS, ids=[c[0] for c in BAD_EFFECTS])
def test_a_bad_new_effect_is_one_line_naming_file_field_and_value(case, effects, simulators, field, value, tmp_path,
                                                                   capsys):
    spec = tmp_path / "bad.yaml"
    spec.write_text(yaml.safe_dump(_doc(effects, simulators), sort_keys=False))
    out = tmp_path / "out"
    assert cli.main(["campaign", str(spec), "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert str(spec) in err and f"'{field}'" in err and value in err, err
    assert not out.exists()


def test_a_backlash_factor_must_give_a_backlash_the_simulators_accept():
    doc = _doc([{"cause": "backlash", "magnitude": {"uniform": [0.9, 1.8]}, "count": 1}],
               rigs=[{"name": "wide", "rig": {"backlash_rad": 0.3}}])
    with pytest.raises(CampaignSpecError) as exc:
        parse_spec(doc, "s.yaml")
    assert exc.value.field_name == "effects[0].magnitude" and exc.value.value == 1.8, str(exc.value)
    assert "rig wide" in str(exc.value)


def test_new_effects_expand_with_their_simulators_defaults_and_orders(tmp_path):
    effects = [{"cause": "none", "count": 1},
               {"cause": "backlash", "count": 2},
               {"cause": "servo_delay", "magnitude": {"loguniform": [0.002, 0.05]}, "count": 2},
               {"cause": "drive_harmonic", "count": 2, "simulators": ["foreign_rig"]},
               {"cause": "drive_cogging", "count": 2, "simulators": ["simulated_rig"], "cogging_order": 3},
               {"cause": "driven_torque_ripple", "count": 1},
               {"cause": "driven_torque_ripple", "count": 1, "ripple_order": 5},
               {"cause": ["backlash", "servo_delay"], "count": 1}]
    path = tmp_path / "s.yaml"
    path.write_text(yaml.safe_dump(_doc(effects), sort_keys=False))
    tasks = expand_tasks(load_spec(path))
    per_sim = {sim: [t for t in tasks if t.simulator["name"] == sim] for sim in BOTH}
    assert len(per_sim["simulated_rig"]) == len(per_sim["foreign_rig"]) == 1 + 2 + 2 + 2 + 1 + 1 + 1
    assert {t.label for t in per_sim["simulated_rig"]} >= {"drive_cogging"}
    assert "drive_harmonic" not in {t.label for t in per_sim["simulated_rig"]}
    assert "drive_cogging" not in {t.label for t in per_sim["foreign_rig"]}
    assert [t.seed for t in tasks] == list(range(40, 40 + len(tasks)))
    by_label = {}
    for t in tasks:
        by_label.setdefault(t.label, []).append(t)
    assert all(0.85 <= t.magnitudes["backlash"] <= 0.95 or 1.05 <= t.magnitudes["backlash"] <= 1.15
               for t in by_label["backlash"])
    assert all(0.002 <= t.magnitudes["servo_delay"] <= 0.05 for t in by_label["servo_delay"])
    assert all(0.02 <= t.magnitudes["drive_harmonic"] <= 0.05 for t in by_label["drive_harmonic"])
    assert all(0.15 <= t.magnitudes["drive_cogging"] <= 0.5 and t.options == {"cogging_order": 3}
               for t in by_label["drive_cogging"])
    assert sorted(t.options["ripple_order"] for t in by_label["driven_torque_ripple"]) == [3, 3, 5, 5]
    assert set(by_label["backlash+servo_delay"][0].magnitudes) == {"backlash", "servo_delay"}
    none = by_label["none"][0]
    assert "options" not in none.to_json() and "options" not in truth_of(none.to_json())
    ripple = by_label["driven_torque_ripple"][0].to_json()
    assert truth_of(ripple)["options"] == {"ripple_order": 3}


# ----------------------------------------------------------------------------- physics
def _angles(task, out: Path) -> list[tuple[np.ndarray, np.ndarray]]:
    runset = load_runset(generate_runset(task.to_json(), out))
    return [(np.asarray(r.drive_angle_rad), np.asarray(r.driven_angle_rad)) for r in runset]


def _largest_difference_rad(a, b) -> tuple[float, float]:
    """Largest difference of the drive angle and of the relative angle (drive - driven) over the runs."""
    drive = max(float(np.abs(x[0] - y[0]).max()) for x, y in zip(a, b))
    relative = max(float(np.abs((x[0] - x[1]) - (y[0] - y[1])).max()) for x, y in zip(a, b))
    return drive, relative


NEW_KINDS = [("simulated_rig", "backlash", 0.9, {}), ("foreign_rig", "backlash", 1.1, {}),
             ("simulated_rig", "servo_delay", 0.03, {}), ("foreign_rig", "servo_delay", 0.03, {}),
             ("simulated_rig", "drive_cogging", 0.5, {}), ("foreign_rig", "drive_harmonic", 0.04, {}),
             ("simulated_rig", "driven_torque_ripple", 0.015, {}),
             ("foreign_rig", "driven_torque_ripple", 0.015, {"ripple_order": 4})]


@pytest.mark.parametrize("simulator,cause,magnitude,extra", NEW_KINDS, ids=[f"{c[0]}-{c[1]}" for c in NEW_KINDS])
def test_each_new_effect_changes_the_simulated_physics(simulator, cause, magnitude, extra, tmp_path):
    """The set against the same task without the effect (same seed, same noise): the encoders differ by
    many counts, and the effect-free task regenerates bit for bit, so the difference is the effect's."""
    doc = _doc([{"cause": cause, "magnitude": magnitude, "count": 1, **extra}], [simulator])
    task, = expand_tasks(parse_spec(doc))
    none = dataclasses.replace(task, causes=(), magnitudes={}, options={})
    with_effect, without, again = (_angles(t, tmp_path / name)
                                   for t, name in ((task, "effect"), (none, "none"), (none, "again")))
    assert _largest_difference_rad(without, again) == (0.0, 0.0)
    count_rad = 2 * np.pi / task.rig_config["rig"]["encoder_counts_per_rev"]
    drive, relative = _largest_difference_rad(with_effect, without)
    assert relative > 10 * count_rad, (drive, relative)
    if cause in ("servo_delay", "drive_cogging", "drive_harmonic"):  # the drive's own motion changes
        assert drive > 10 * count_rad, (drive, relative)


def test_the_ripple_order_reaches_the_simulator(tmp_path):
    doc = _doc([{"cause": "driven_torque_ripple", "magnitude": 0.015, "count": 1, "ripple_order": 3}], ["foreign_rig"])
    task, = expand_tasks(parse_spec(doc))
    other = dataclasses.replace(task, options={"ripple_order": 5})
    _, relative = _largest_difference_rad(_angles(task, tmp_path / "n3"), _angles(other, tmp_path / "n5"))
    assert relative > 10 * 2 * np.pi / task.rig_config["rig"]["encoder_counts_per_rev"]


# ----------------------------------------------------------------------------- scoring
def _record(i: int, causes: list[str], magnitudes: dict, report: dict, simulator: str = "foreign_rig") -> dict:
    return {"id": f"s{i:03d}", "seed": i, "truth": {"simulator": simulator, "rig": "seed", "causes": causes,
                                                    "label": "+".join(causes) or "none", "magnitudes": magnitudes},
            "named": named_causes(report), "cause": report["cause"], "gain": report.get("gain", 0.0),
            "candidates": report.get("candidates", {}), "seconds": {"total_s": 1.0, "generate_s": 0.5, "analyse_s": 0.5}}


def _report(causes: list[str], cause: str | None = None, **candidates_significant) -> dict:
    return {"causes": causes, "cause": cause or (causes[0] if causes else "none"), "gain": 0.5,
            "candidates": {k: {"significant": v} for k, v in candidates_significant.items()}}


def test_expected_causes_of_the_new_effects():
    assert expected_causes(["servo_delay"]) == expected_causes(["drive_harmonic"]) == ["servo_tracking"]
    assert expected_causes(["drive_cogging", "servo_tracking"]) == ["servo_tracking"]
    assert expected_causes(["driven_torque_ripple"]) == ["unexplained"]
    assert expected_causes(["servo_delay", "backlash"]) == ["backlash", "servo_tracking"]
    assert expected_causes([]) == []
    assert named_causes(_report([], "unexplained")) == ["unexplained"]
    assert named_causes(_report([], "none")) == [] and named_causes({"cause": "unexplained"}) == ["unexplained"]


def test_the_summary_scores_new_labels_against_the_causes_they_expect():
    sets = [
        _record(0, ["servo_delay"], {"servo_delay": 0.005}, _report([])),                      # missed
        _record(1, ["servo_delay"], {"servo_delay": 0.006}, _report(["servo_tracking"])),
        _record(2, ["servo_delay"], {"servo_delay": 0.04}, _report(["servo_tracking"])),
        _record(3, ["servo_delay"], {"servo_delay": 0.05}, _report(["servo_tracking"])),
        _record(4, ["drive_harmonic"], {"drive_harmonic": 0.03}, _report(["servo_tracking"])),
        _record(5, ["drive_cogging"], {"drive_cogging": 0.3}, _report(["servo_tracking"]), "simulated_rig"),
        _record(6, ["driven_torque_ripple"], {"driven_torque_ripple": 0.015}, _report([], "unexplained")),
        _record(7, ["driven_torque_ripple"], {"driven_torque_ripple": 0.012}, _report(["coulomb_friction"])),
        _record(8, ["backlash"], {"backlash": 0.95}, _report(["backlash"])),
        _record(9, ["backlash"], {"backlash": 1.08}, _report([])),
        _record(10, ["backlash", "servo_delay"], {"backlash": 0.9, "servo_delay": 0.03},
                _report(["servo_tracking", "backlash"])),
        _record(11, [], {}, _report([], "unexplained")),                                     # a false unexplained
        _record(12, [], {}, _report([], servo_tracking=True)),
        _record(13, [], {}, _report([])),
        _record(14, ["servo_delay"], {"servo_delay": 0.045}, _report(["servo_tracking"])),
    ]
    summary = build_summary({"name": "synthetic"}, sets, [], [s["id"] for s in sets])
    cm = summary["confusion_matrix"]
    assert cm["expected"] == {"backlash": "backlash", "backlash+servo_delay": "backlash+servo_tracking",
                              "drive_cogging": "servo_tracking", "drive_harmonic": "servo_tracking",
                              "driven_torque_ripple": "unexplained", "none": "none", "servo_delay": "servo_tracking"}
    assert cm["matrix"]["servo_delay"]["servo_tracking"] == 4 and cm["matrix"]["servo_delay"]["none"] == 1
    assert cm["matrix"]["driven_torque_ripple"]["unexplained"] == 1
    assert cm["matrix"]["backlash+servo_delay"]["backlash+servo_tracking"] == 1
    assert cm["matrix"]["none"]["unexplained"] == 1
    # right: 1, 2, 3, 4, 5, 6, 8, 10, 12, 13, 14
    assert cm["named_as_expected"]["count"] == 11 and cm["named_as_expected"]["sets"] == 15

    power = summary["detection_power"]["causes"]
    assert power["servo_delay"]["detected_as"] == "servo_tracking"
    # six sets hide a delay (the compound's included): two bins of three, split at the median 0.035 s
    assert power["servo_delay"]["overall"]["count"] == 5 and power["servo_delay"]["overall"]["sets"] == 6
    assert [(b["count"], b["sets"]) for b in power["servo_delay"]["bins"]] == [(2, 3), (3, 3)]
    assert power["servo_delay"]["bins"][0]["size_low"] == pytest.approx(0.005)
    assert power["driven_torque_ripple"]["detected_as"] == "unexplained"
    assert (power["driven_torque_ripple"]["overall"]["count"], power["driven_torque_ripple"]["overall"]["sets"]) == (1, 2)
    assert power["backlash"]["overall"]["count"] == 2 and power["backlash"]["overall"]["sets"] == 3
    assert power["backlash"]["bins"][0]["size_low"] == pytest.approx(0.05)  # |factor - 1|
    assert power["drive_harmonic"]["overall"]["count"] == power["drive_cogging"]["overall"]["count"] == 1

    fa = summary["false_alarm_rate"]["candidates"]
    # servo_tracking is expected on 8 sets (0-5, 10, 14): no false alarm on the other 7
    assert (fa["servo_tracking"]["count"], fa["servo_tracking"]["sets"]) == (0, 7)
    assert fa["servo_tracking"]["flagged_significant"] == 1
    assert (fa["coulomb_friction"]["count"], fa["coulomb_friction"]["sets"]) == (1, 15)  # set 7
    assert (fa["unexplained"]["count"], fa["unexplained"]["sets"]) == (1, 13)            # set 11
    assert fa["unexplained"]["on_none_sets"]["count"] == 1 and fa["unexplained"]["on_none_sets"]["sets"] == 3
    assert (fa["backlash"]["count"], fa["backlash"]["sets"]) == (0, 12)
    assert [s["expected_causes"] for s in summary["sets"] if s["id"] == "s010"] == [["backlash", "servo_tracking"]]
