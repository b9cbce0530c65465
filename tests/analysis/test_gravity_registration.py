"""Where the model puts the driven gear's gravity (Eqs. 25-26): the rig geometry unless free flight
measures it elsewhere (``discrepancy.gravity.gravity_registration``)."""

from __future__ import annotations

import dataclasses
import math

import pytest

from gear_rattle_analysis import discrepancy, identify
from gear_rattle_analysis.discrepancy.gravity import gravity_registration
from gear_rattle_analysis.discrepancy.run_analysis import model_inputs
from gear_rattle_analysis.geometry import eccentricity_ste
from gear_rattle_analysis.params import ModelChoices, RigConfig


def _flight_fit(amplitude, phase, sigma, n_segments=100):
    return identify.FreeFlightFit(3.0, 0.0, amplitude * math.cos(phase), amplitude * math.sin(phase), 0.005, 0.03,
                                  n_segments, 10000, (5.0, 9.0), 1e-5, sigma, sigma)


def test_the_gravity_phasor_and_its_errors():
    fit = _flight_fit(0.12, -2.5, 0.003)
    g, phase, g_sigma, phase_sigma = fit.gravity_phasor()
    assert g == pytest.approx(0.12, rel=1e-12) and phase == pytest.approx(-2.5, abs=1e-12)
    assert g_sigma == pytest.approx(0.003, rel=1e-12)  # equal component errors: isotropic
    assert phase_sigma == pytest.approx(0.003 / 0.12, rel=1e-12)


def test_the_geometry_is_kept_unless_free_flight_contradicts_it():
    rig = RigConfig().rig
    choices = ModelChoices()
    _, d_geo = eccentricity_ste(rig)
    geometry = math.remainder(d_geo - rig.alignment_rad + rig.half_backlash_rad, 2 * math.pi)
    g_rig = rig.driven_mass_kg * choices.gravity_m_per_s2 * rig.eccentricity_driven_m / rig.driven_inertia_kgm2
    reg = gravity_registration
    # agreeing within the 0.3 rad floor: geometry
    r = reg(_flight_fit(g_rig, geometry + 0.25, 0.003), rig, choices)
    assert r.source == "geometry" and r.geometry_phase_rad == pytest.approx(geometry)
    assert r.rig_file_amplitude_rad_per_s2 == pytest.approx(g_rig)
    # 0.35 rad off but only 2 standard errors: geometry
    assert reg(_flight_fit(g_rig, geometry + 0.35, 0.02), rig, choices).source == "geometry"
    # 0.35 rad off and many standard errors: measured
    r = reg(_flight_fit(g_rig, geometry + 0.35, 0.003), rig, choices)
    assert r.source == "free flight" and r.measured_phase_rad == pytest.approx(math.remainder(geometry + 0.35, 2 * math.pi))
    # far off but not significant (amplitude under 4 standard errors): geometry
    assert reg(_flight_fit(0.1 * g_rig, geometry + 2.0, 0.004), rig, choices).source == "geometry"
    # too few flights, or none: geometry
    assert reg(_flight_fit(g_rig, geometry + 2.0, 0.003, n_segments=5), rig, choices).source == "geometry"
    assert reg(None, rig, choices).source == "geometry"
    # Psi unknown: measured when significant, else gravity left out
    no_psi = dataclasses.replace(rig, alignment_rad=None)
    assert reg(_flight_fit(g_rig, 1.0, 0.003), no_psi, choices).source == "free flight"
    r = reg(_flight_fit(0.1 * g_rig, 1.0, 0.004), no_psi, choices)
    assert r.source == "none" and r.geometry_phase_rad is None
    assert r.to_json()["source"] == "none"
    # significant and far off, but 6x the rig file's m g E2 / I (a degenerate fit of few flights:
    # 54 against 0.11 rad/s^2 on one run): not gravity, its phase unused; 4x is still taken
    assert reg(_flight_fit(6 * g_rig, geometry + 2.0, 0.003), rig, choices).source == "geometry"
    assert reg(_flight_fit(4 * g_rig, geometry + 2.0, 0.003), rig, choices).source == "free flight"
    assert reg(_flight_fit(6 * g_rig, 1.0, 0.003), no_psi, choices).source == "none"
    # gravity held in the fit (flights at one angle): nothing measured, geometry
    held = dataclasses.replace(_flight_fit(g_rig, geometry + 2.0, 0.003), gravity_held=True)
    assert reg(held, rig, choices).source == "geometry"


def test_the_models_gravity_offset_follows_the_registration():
    """offset = d_t - phase: the geometry's own phase gives back predict.gravity_angle_offset."""
    rig = RigConfig().rig
    _, d_geo = eccentricity_ste(rig)
    geometry = d_geo - rig.alignment_rad + rig.half_backlash_rad

    class _Fit:
        amplitude_rad, time_phase_rad = 1e-3, 0.7

    class _Run:
        rotation_hz, eps_rad, phase_rad = 1.0, 0.4, 1.0

    a = discrepancy.RunAnalysis.__new__(discrepancy.RunAnalysis)
    a.run, a.fit, a.drive_zero_rad, a.gravity_phase_rad = _Run(), _Fit(), 0.0, None
    geo = model_inputs(a, rig, ModelChoices()).gravity_angle_offset_rad
    a.gravity_phase_rad = geometry
    measured = model_inputs(a, rig, ModelChoices()).gravity_angle_offset_rad
    assert math.remainder(geo - measured, 2 * math.pi) == pytest.approx(0.0, abs=1e-12)
