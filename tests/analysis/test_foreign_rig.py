"""Blind tests on run-sets from the independent simulator (``gear_rattle_analysis.simulators.foreign_rig``).

The project's own hidden-effect tests (``test_hidden_effects.py``) use the project's simulated rig,
the same physics as the analysis' model.  These use a simulator written from the paper alone, with
a different drive (ideal displacement source), contact (1e4 N m/rad, 312 Hz instead of 50 Hz),
tooth-error shape (per-tooth pitch staircase) and run-set writer: they fail when the analysis is
tuned to its own simulator.  The scenarios are built by ``bench_foreign_runsets.build_scenario``
(the benchmark that prints the full confusion matrix); the truth stays in this process.

Chosen seeds: on the seed rig, tooth errors 1 and 2, the two weakest of the wide sweep's four
(held-out gains 0.12 / 0.15 with a fitted boundary scale, 0.50 / 0.53 with a measured-scale boundary
and the contact stiffness taken from runs without micro-separations), and ``none`` seed 0; on the variant
rig (24 teeth, 0.02 rad backlash, 20,000 counts, 1.5 Hz, involute STE), tooth errors seed 1, the
weaker of two (0.10 with the seed's assumed contact, 0.37 with the stiffness from impacts).
Stated tolerances: tooth-error RMS within 30 % (as in ``test_hidden_effects.py``), gain >= 0.3,
and for ``none`` |gain| < 0.15.
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from gear_rattle_analysis import cli

BENCHMARKS = Path(__file__).resolve().parents[2] / "benchmarks"
WIDE_EPS_FACTORS = (0.8, 0.95, 1.05, 1.12, 1.22, 1.32)  # the wide sweep, multiples of eps_c
DURATIONS_S = (6.0, 1.0, 20.0)  # baseline, ramp, forcing


@pytest.fixture(scope="module")
def foreign():
    sys.path.insert(0, str(BENCHMARKS))
    try:
        import bench_foreign_runsets as bench
    finally:
        sys.path.remove(str(BENCHMARKS))
    return bench


def _scenario(bench, rig_name: str, effect: str, seed: int, out: Path) -> dict:
    return bench.build_scenario(effect, seed, rig_name, DURATIONS_S, out, eps_factors=WIDE_EPS_FACTORS)


@pytest.mark.slow
@pytest.mark.parametrize("rig_name,effect,seed", [("seed", "tooth_errors", 1), ("seed", "tooth_errors", 2),
                                                  ("seed", "none", 0), ("variant", "tooth_errors", 1)])
def test_the_foreign_simulators_hidden_effect_is_found(foreign, rig_name, effect, seed, tmp_path):
    info = _scenario(foreign, rig_name, effect, seed, tmp_path)
    runset = Path(info["runset"])
    assert "tooth" not in (runset / "runset.json").read_text()
    out = tmp_path / "report"
    assert cli.main(["analyse", str(runset), "--out", str(out), "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    msg = (f"foreign {rig_name} rig, hidden {effect} seed {seed}: report {report['cause']} gain {report['gain']:.3f}; "
           f"hidden {info['hidden']}")
    print(msg)
    if effect == "none":
        assert report["cause"] == "none", msg
        assert abs(report["gain"]) < 0.15, msg
        # the seed rig's simulator keeps the band's width (Eq. 7 shifts both flanks): the test keeps it too
        assert report["back_flank"]["used"] is False, report["back_flank"]
        # its stiff contact (1e4 N m/rad) deflects under 3 standard errors in the forced contact runs (at
        # least 5.3e3) and penetrates under 2 counts at the impacts (at least 9.8e3): the model takes the
        # larger bound, asserted within 30 % of the truth
        k_true = foreign.rig_and_physics(rig_name)[1].contact_stiffness_nm_per_rad
        assert report["contact_stiffness"]["used_nm_per_rad"] == pytest.approx(k_true, rel=0.3), report["contact_stiffness"]
        return
    assert report["cause"] == "tooth_errors", msg
    assert report["parameters"]["tooth_error_rms_rad"] == pytest.approx(info["tooth_rms_pos_flank"], rel=0.30), msg
    assert report["gain"] >= 0.3, msg


@pytest.mark.slow
def test_the_variants_gravity_is_placed_where_free_flight_measures_it(foreign, tmp_path):
    """The variant's involute STE puts the eccentricity sinusoid at another phase than the seed's
    Eq. 7, so the rig geometry misplaces the driven mass's gravity by 2.2 rad; free flight measures
    it.  Truth: the positive flank's sinusoid phase (centre-distance and runout parts of
    ``foreign_rig.ste_ecc_table``) - Psi + beta.  Measured: -0.157 rad against -0.110, and
    the baseline model's held-out error 0.23 mrad (0.66 with the geometry's phase); asserted: within
    0.15 rad; ``none`` named, |gain| < 0.15."""
    import cmath
    import math

    info = _scenario(foreign, "variant", "none", 0, tmp_path)
    out = tmp_path / "report"
    assert cli.main(["analyse", info["runset"], "--out", str(out), "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    rig, _, _ = foreign.rig_and_physics("variant")
    g = foreign.fr.eccentricity_terms(rig)
    s_pos = (g["involute_cd_ste_rad"] * cmath.exp(1j * g["d_rad"]) + rig.eccentricity_drive_m / g["R_m"]
             + rig.eccentricity_driven_m / g["R_m"] * cmath.exp(1j * rig.alignment_rad))
    truth = cmath.phase(s_pos) - rig.alignment_rad + 0.5 * rig.backlash_rad
    grav = report["gravity"]
    msg = f"gravity {grav}, truth phase {truth:.3f}; cause {report['cause']} gain {report['gain']}"
    assert grav["source"] == "free flight", msg
    assert abs(math.remainder(grav["measured_phase_rad"] - truth, 2 * math.pi)) < 0.15, msg
    assert report["cause"] == "none" and abs(report["gain"]) < 0.15, msg
    # the involute's back flank recedes where the front one does (the band widens with the centre
    # distance, Eq. 6): measured 0.317 -> 0.100 mrad on the 11 runs near it, and the baseline
    # error over all runs 0.224 -> 0.095 mrad; asserted: the varying band used, and under 0.15 mrad
    assert report["back_flank"]["used"] is True, report["back_flank"]
    assert report["error_baseline_rad"] < 1.5e-4, msg


def test_the_back_flanks_geometry_is_the_independent_simulators_involute(foreign):
    """geometry.backlash_variation against the band of the foreign simulator's involute kinematics
    (s_pos - s_neg, written from the paper and standard gear geometry by another hand): same amplitude
    and phase in the drive's geometric angle, for the variant rig and the seed rig at three alignments."""
    import dataclasses
    import math

    import numpy as np

    from gear_rattle_analysis import geometry
    from gear_rattle_analysis.params import GearRig

    fr = foreign.fr
    variant, phys, _ = foreign.rig_and_physics("variant")
    rigs = [variant] + [dataclasses.replace(foreign.rig_and_physics("seed")[0], alignment_rad=p) for p in (0.3, 3.1416, 4.9)]
    n = 720
    th = 2 * math.pi * np.arange(n) / n
    for r in rigs:
        s_pos, _, s_neg, _ = fr.ste_ecc_table(r, dataclasses.replace(phys, ste_model="involute"), n)
        band = s_pos - s_neg  # full backlash less its nominal value
        ours = GearRig(**{f.name: getattr(r, f.name) for f in dataclasses.fields(GearRig)})
        amp, phase = geometry.backlash_variation(ours)
        assert np.max(np.abs(band - amp * np.sin(th + phase))) < 1e-3 * amp, r


@pytest.mark.slow
def test_the_variants_servo_lag_is_found_above_its_back_flank(foreign, tmp_path):
    """The variant's servo-tracking seed 0: a 4-8 Hz low-pass drive whose effect on the amplitudes was
    under the constant band's floor (held-out gain 0.248 with the constant band, the extension's error
    0.136 mrad against the baseline's 0.181); 0.408 with the back flank following the centre distance.  Asserted: named, the drive's gain and lag at the forcing frequency within 0.5 % and 2 %
    (direct evidence; measured 0.3392 rad against 0.3392), the varying band used, and a
    gain >= 0.3."""
    info = _scenario(foreign, "variant", "servo_tracking", 0, tmp_path)
    out = tmp_path / "report"
    assert cli.main(["analyse", info["runset"], "--out", str(out), "--quiet"]) == 0
    report = json.loads((out / "report.json").read_text())
    msg = f"cause {report['cause']} gain {report['gain']}, back flank {report['back_flank']}"
    assert report["cause"] == "servo_tracking", msg
    assert report["parameters"]["drive_tracking_gain"] == pytest.approx(info["truth_param"], rel=5e-3), msg
    assert report["parameters"]["drive_tracking_lag_rad"] == pytest.approx(info["servo_phase_lag_rad"], rel=0.02), msg
    assert report["back_flank"]["used"] is True, msg
    assert report["gain"] >= 0.3, msg
