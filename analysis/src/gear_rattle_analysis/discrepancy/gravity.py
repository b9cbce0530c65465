"""Where the driven gear's eccentric mass points (Eqs. 25-26): from the geometry unless free flight
measures it elsewhere; and when the free-flight fits must hold gravity instead of fitting it."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

from .. import identify
from ..params import GearRig, ModelChoices
from ..predict import gravity_phase_from_geometry
from .scoring import finite
from .thresholds import (
    FREE_FLIGHT_GRAVITY_MAX_CONCENTRATION,
    GRAVITY_CONTRADICTS_MIN_RAD,
    GRAVITY_CONTRADICTS_SIGMA,
    GRAVITY_MAX_RATIO,
    GRAVITY_MIN_SEGMENTS,
    GRAVITY_MIN_SIGNIFICANCE,
)

__all__ = ["GravityRegistration", "gravity_registration", "gravity_hold", "rig_gravity_rad_per_s2"]

TWO_PI = 2.0 * math.pi


@dataclass(frozen=True)
class GravityRegistration:
    """Where the driven gear's eccentric mass points, as the model uses it (Eqs. 25-26).

    ``source``: ``"geometry"`` (the rig file's Psi and the seed's Eq. 3 relation between Psi and the
    STE phase), ``"free flight"`` (measured) or ``"none"`` (Psi unknown and not measured: gravity
    left out, Eq. 43).  Phases are in the registered free-flight angle of
    :func:`~gear_rattle_analysis.discrepancy.analyse_run`, in which gravity is ``g cos(angle - phase)``.
    """

    source: str
    measured_phase_rad: float | None
    measured_phase_sigma_rad: float | None
    measured_amplitude_rad_per_s2: float | None
    measured_amplitude_sigma_rad_per_s2: float | None
    geometry_phase_rad: float | None
    rig_file_amplitude_rad_per_s2: float

    def to_json(self) -> dict:
        return {k: (finite(v) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


def rig_gravity_rad_per_s2(rig: GearRig, choices: ModelChoices) -> float:
    """The rig file's gravity amplitude on the driven gear, ``m g E2 / J`` [rad/s^2]."""
    return rig.driven_mass_kg * choices.gravity_m_per_s2 * rig.eccentricity_driven_m / rig.driven_inertia_kgm2


def gravity_registration(ff: identify.FreeFlightFit | None, rig: GearRig,
                         choices: ModelChoices) -> GravityRegistration:
    """The driven mass's gravity phase: from the geometry unless free flight measures it otherwise.

    The free-flight fit (:func:`identify.identify_free_flight`) measures the gravity term
    ``g cos(angle - phase)`` in an angle registered by each run's eccentricity sinusoid and flank
    level.  The geometry predicts ``phase = d - Psi + beta`` (``d`` of Eq. 3 from the rig file,
    :func:`gear_rattle_analysis.predict.gravity_phase_from_geometry`; the model's time offset is
    then ``d_t - phase``, :func:`gear_rattle_analysis.predict.gravity_angle_offset`).  That
    prediction rests on the seed's Eq. 7 for the STE sinusoid's phase; a rig whose STE has another
    phase (involute kinematics, in which the centre-distance change moves the two flanks oppositely
    and the runout moves them together) misplaces gravity.  The measured phase replaces the
    geometry's when it is significant (amplitude at least ``GRAVITY_MIN_SIGNIFICANCE`` standard
    errors, and within a factor ``GRAVITY_MAX_RATIO`` of the rig file's m g E2 / J) and more than
    ``GRAVITY_CONTRADICTS_SIGMA`` standard errors and ``GRAVITY_CONTRADICTS_MIN_RAD`` away, or when
    Psi is unknown.

    Measured (foreign variant rig, ``none``, 658 flights): with the paper's STE the measured phase is
    2.137 rad against the geometry's 2.098, amplitude 0.120 against the rig file's 0.118 rad/s^2;
    with the involute STE -0.157 against the true -0.110 and the geometry's 2.098, and the baseline
    model's held-out error falls from 0.66 to 0.23 mrad with the true phase.
    """
    g_rig = rig_gravity_rad_per_s2(rig, choices)
    geometry = gravity_phase_from_geometry(rig)
    fallback = "geometry" if geometry is not None else "none"
    if ff is None or ff.n_segments < GRAVITY_MIN_SEGMENTS or not g_rig > 0.0 or ff.gravity_held:
        return GravityRegistration(fallback, None, None, None, None, geometry, g_rig)
    g, phase, g_sigma, phase_sigma = ff.gravity_phasor()
    if not (math.isfinite(g_sigma) and g > GRAVITY_MIN_SIGNIFICANCE * g_sigma):
        return GravityRegistration(fallback, phase, phase_sigma, g, g_sigma, geometry, g_rig)
    if not g_rig / GRAVITY_MAX_RATIO <= g <= g_rig * GRAVITY_MAX_RATIO:
        # not the driven mass's gravity (a degenerate fit of few flights: 54 rad/s^2 against 0.11 from the
        # rig file on one run of the foreign rig), whatever its standard error: its phase is not used
        return GravityRegistration(fallback, phase, phase_sigma, g, g_sigma, geometry, g_rig)
    if geometry is not None and abs(math.remainder(phase - geometry, TWO_PI)) <= max(
            GRAVITY_CONTRADICTS_SIGMA * phase_sigma, GRAVITY_CONTRADICTS_MIN_RAD):
        return GravityRegistration("geometry", phase, phase_sigma, g, g_sigma, geometry, g_rig)
    return GravityRegistration("free flight", phase, phase_sigma, g, g_sigma, geometry, g_rig)


def gravity_hold(segments: Sequence, rig: GearRig, choices: ModelChoices) -> tuple[float, float] | None:
    """The gravity terms ``(g_c, g_s)`` [rad/s^2] to hold the free-flight fits at, or None to fit them.

    Flights that all happen at about one drive angle (runs at one forcing phase) make the gravity
    regressors nearly constant over them, collinear with the dry deceleration ``b``: fitted freely,
    the two trade (five runs of the foreign seed rig at one phase, no friction: T_f/I = 0.90 +- 0.13
    rad/s^2 and a gravity of 0.66 rad/s^2 against the rig file's 0.11; with gravity held -0.05).
    There the rig file's m g E2 / I at the geometry's phase (:func:`predict.gravity_phase_from_geometry`)
    is held, or no gravity when Psi is unknown."""
    if identify.flight_angle_concentration(segments) <= FREE_FLIGHT_GRAVITY_MAX_CONCENTRATION:
        return None
    phase = gravity_phase_from_geometry(rig)
    if phase is None or not rig.driven_inertia_kgm2 > 0:
        return (0.0, 0.0)
    g = rig_gravity_rad_per_s2(rig, choices)
    return (g * math.cos(phase), g * math.sin(phase))
