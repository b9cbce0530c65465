"""Tests of the run-set synthesizer."""

from __future__ import annotations

import dataclasses
import filecmp
import math

import numpy as np
import pytest

from gear_rattle_analysis.params import RigConfig, SimulatedEffects
from gear_rattle_analysis.runset import load_runset
from gear_rattle_analysis.synth import SynthError, synthesize_runset

HIDDEN = SimulatedEffects(
    tooth_error_rms_rad=7.77e-05,
    tooth_error_seed=4242,
    coulomb_friction_nm=0.00321,
    actual_damping_nms_per_rad=0.01234,
    servo_bandwidth_hz=2.345,
)
CFG = dataclasses.replace(RigConfig(), effects=HIDDEN)
KW = dict(rotation_hz=1.0, baseline_s=2.0, ramp_s=0.5, forcing_s=1.5)


@pytest.fixture(scope="module")
def synth_pair(tmp_path_factory):
    base = tmp_path_factory.mktemp("synth")
    calls = []
    a = synthesize_runset(
        CFG,
        [0.30, 0.43],
        [0.0, 1.9503],
        out_dir=base / "a",
        seed=11,
        progress=lambda d, n, rid: calls.append((d, n, rid)),
        **KW,
    )
    b = synthesize_runset(CFG, [0.30, 0.43], [0.0, 1.9503], out_dir=base / "b", seed=11, **KW)
    c = synthesize_runset(CFG, [0.30, 0.43], [0.0, 1.9503], out_dir=base / "c", seed=12, **KW)
    return a, b, c, calls


def test_loads_with_right_shape(synth_pair):
    a, _, _, calls = synth_pair
    rs = load_runset(a, eager=True)
    assert [r.id for r in rs] == ["e0.300_p0.000", "e0.300_p1.950", "e0.430_p0.000", "e0.430_p1.950"]
    assert [c[0] for c in calls] == [1, 2, 3, 4] and all(c[1] == 4 for c in calls)
    res = rs.rig.encoder_resolution_rad
    for run in rs:
        assert run.time_s.shape == (4001,) and run.time_s[0] == 0.0 and run.time_s[-1] == pytest.approx(4.0)
        assert run.phase_rad in (0.0, 1.9503) and run.rotation_hz == 1.0
        # quantised: (angle - offset) is an integer number of counts; offsets differ per shaft
        for ang in (run.drive_angle_rad, run.driven_angle_rad):
            frac = (ang - ang[0]) / res
            assert np.max(np.abs(frac - np.round(frac))) < 1e-6
        rel = run.drive_angle_rad - run.driven_angle_rad
        assert np.ptp(rel[:2000]) < 0.01  # baseline: in contact, eccentricity + a few counts
    offsets = {round(r.drive_angle_rad[0] % (2 * math.pi), 6) for r in rs}
    assert len(offsets) == 4


def test_same_seed_identical_files(synth_pair):
    a, b, c, _ = synth_pair
    names = sorted(p.name for p in a.iterdir())
    assert names == sorted(p.name for p in b.iterdir())
    match, mismatch, errors = filecmp.cmpfiles(a, b, names, shallow=False)
    assert not mismatch and not errors
    assert not filecmp.cmp(a / "e0.430_p1.950.csv", c / "e0.430_p1.950.csv", shallow=False)


def test_hidden_effects_not_in_runset_json(synth_pair):
    a, _, _, _ = synth_pair
    text = (a / "runset.json").read_text()
    for value in (
        "7.77e-05",
        "4242",
        "0.00321",
        "0.01234",
        "2.345",
        "tooth",
        "friction",
        "servo_bandwidth",
        "actual_damping",
        "contact_stiffness",
    ):
        assert value not in text, value
    rs = load_runset(a)
    assert rs.rig.damping_nms_per_rad == 0.007  # the nominal rig-file value stays
    assert rs.rig == CFG.rig


def test_rate_mismatch_rejected(tmp_path):
    cfg = dataclasses.replace(CFG, rig=dataclasses.replace(CFG.rig, sample_rate_hz=300.0))
    with pytest.raises(SynthError, match="sample_rate_hz"):
        synthesize_runset(cfg, [0.3], [0.0], out_dir=tmp_path, seed=0, **KW)


def test_decimated_sample_rate(tmp_path):
    cfg = dataclasses.replace(RigConfig(), rig=dataclasses.replace(RigConfig().rig, sample_rate_hz=500.0))
    rs = load_runset(synthesize_runset(cfg, [0.3], [0.0], out_dir=tmp_path, seed=0, **KW), eager=True)
    assert rs.runs[0].time_s.shape == (2001,) and rs.runs[0].time_s[1] == pytest.approx(0.002)
