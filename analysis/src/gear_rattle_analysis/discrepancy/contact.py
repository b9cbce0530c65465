"""The contact stiffness the models use: measured in forced runs that stay in contact, from the
peak penetration of re-mesh impacts, or the seed's assumed value (Eq. 43's contact)."""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .. import dte, identify
from ..params import GearRig, ModelChoices
from .run_analysis import RunAnalysis
from .thresholds import CONTACT_RUN_MAX_AMPLITUDE, CONTACT_SEPARATION_MAX_COUNTS, IMPACT_CONTRADICTS_FACTOR

__all__ = ["ContactChoice", "choose_contact", "steady_forced_residuals", "contact_stiffness", "impact_stiffness"]


@dataclass(frozen=True)
class ContactChoice:
    """The contact the models use and the two measurements it was chosen from."""

    choices: ModelChoices
    contact: identify.ContactStiffnessFit | None
    impact: identify.ImpactStiffnessFit | None
    impact_used: bool
    notes: tuple[str, ...]


def steady_forced_residuals(analyses: Sequence[RunAnalysis]) -> dict:
    """Run id -> ``(time_s, drive_angle_rad, x_rad)`` of the steady forced part (from the
    ``DEFAULT_TRANSIENT_PERIODS``-th period after the ramp), ``x`` the DTE with the run's baseline
    STE profile removed; computed once for both contact-stiffness estimates (the profile is a sum
    of some 80 harmonics per sample)."""
    out = {}
    for a in analyses:
        t = a.run.time_s
        sel = (t >= a.run.forcing_start_s + dte.DEFAULT_TRANSIENT_PERIODS / a.run.rotation_hz) & (t <= a.run.end_s)
        out[a.run.id] = (t[sel], a.run.drive_angle_rad[sel], a.dte_rad[sel] - a.tooth_rad_at(sel))
    return out


def contact_stiffness(analyses: Sequence[RunAnalysis], rig: GearRig, steady: dict) -> identify.ContactStiffnessFit | None:
    """``identify.contact_stiffness_from_forced_contact`` over the forced runs that stayed in contact.

    A run qualifies when every steady forced period's disconnection amplitude is under
    ``CONTACT_RUN_MAX_AMPLITUDE`` of the backlash (at least 4 periods) and its excursions off the
    flank exceed the baseline's by at most ``CONTACT_SEPARATION_MAX_COUNTS`` encoder counts
    (:func:`identify.separation_excess_rad`: micro-separations too brief for the amplitude); its
    window is the steady forced part, the run's own baseline STE profile removed from the DTE.
    Runs at the median rotation rate only.  Measured with the amplitude threshold alone: the
    simulated rig 259.0 N m/rad (true 259.3) and 244 with tooth errors; the foreign rig 1.18e4
    (true 1e4), 257 (true 259.3), and 1.0-3.0e3 with its tooth errors, from the runs nearest the
    rattle onset (micro-separations: 392-1090 N m/rad each), which the separation test drops.
    None with fewer than 2 such runs.
    """
    if not analyses:
        return None
    omega = float(np.median([a.run.rotation_hz for a in analyses]))
    windows = []
    for a in analyses:
        if abs(a.run.rotation_hz - omega) > 1e-6:
            continue
        amps = np.array([p.amplitude_rad for p in a.periods[dte.DEFAULT_TRANSIENT_PERIODS:]])
        if amps.size < 4 or not np.all(np.isfinite(amps)) or amps.max() >= CONTACT_RUN_MAX_AMPLITUDE * rig.backlash_rad:
            continue
        t_s, th1_s, x_s = steady[a.run.id]
        base = a.run.time_s < a.run.baseline_s
        excess = identify.separation_excess_rad(-(a.dte_rad[base] - a.tooth_rad_at(base)), t_s, -x_s,
                                                a.run.rotation_hz)
        if excess > CONTACT_SEPARATION_MAX_COUNTS * rig.encoder_resolution_rad:
            continue
        windows.append((t_s, th1_s, x_s))
    if len(windows) < 2:
        return None
    return identify.contact_stiffness_from_forced_contact(windows, omega, rig.driven_inertia_kgm2,
                                                          rig.damping_nms_per_rad)


def impact_stiffness(analyses: Sequence[RunAnalysis], rig: GearRig, choices: ModelChoices,
                     steady: dict) -> identify.ImpactStiffnessFit | None:
    """``identify.contact_stiffness_from_impacts`` over the re-mesh impacts of all steady forced parts.

    The DTE with each run's baseline STE profile removed; a flight must reach
    ``max(3 counts, 3 % of the backlash)`` below the flank.  The damping ratio is the model's
    contact's, ``c_c / (2 sqrt(k I))``.  Measured: the foreign simulator's ideal drive with 259.3
    N m/rad: 268; its 1e4 N m/rad: at least 9.6e3 (seed rig, 40,000 counts) and 5.6e3 (variant,
    20,000 counts), resolution-limited; the project's simulated rigs (259.3, a drive that yields):
    527 (seed rig) and 388 (third rig), within the factor ``IMPACT_CONTRADICTS_FACTOR``.
    """
    k0, cc0 = choices.contact_stiffness_nm_per_rad, choices.contact_damping_nms_per_rad
    inertia = rig.driven_inertia_kgm2
    if not (k0 > 0 and inertia > 0):
        return None
    q = rig.encoder_resolution_rad
    depth = max(3.0 * q, 0.03 * rig.backlash_rad)
    found = []
    for a in analyses:
        t_s, th1_s, x_s = steady[a.run.id]
        if t_s.size < 50:
            continue
        found.append(identify.impact_peaks(t_s, x_s, depth, drive_angle_rad=th1_s))
    if not found:
        return None
    return identify.contact_stiffness_from_impacts(identify.ImpactPeaks.concatenate(found), inertia,
                                                   cc0 / (2.0 * math.sqrt(k0 * inertia)), q)


def _impact_text(impact: identify.ImpactStiffnessFit) -> str:
    """The impacts' stiffness for the report's notes."""
    return (f"{'at least ' if impact.resolution_limited else ''}{impact.stiffness_nm_per_rad:.4g} N m/rad from the "
            f"penetration of {impact.n_impacts} re-mesh impacts (mean {impact.mean_peak_counts:.1f} counts at "
            f"{impact.mean_speed_rad_per_s:.2f} rad/s)")


def choose_contact(analyses: Sequence[RunAnalysis], rig: GearRig, choices: ModelChoices,
                   identify_contact: bool) -> ContactChoice:
    """Measure the contact stiffness both ways and choose the one the models use.

    Forced contact, when measured, is used (a lower bound where the deflection is under 3 standard
    errors, unless the impacts' lower bound is larger: both are lower bounds of a stiff contact and
    the larger is the tighter; foreign simulator, 1e4 N m/rad: forced contact at least 2.5-5.3e3,
    impacts 7.1-10.0e3 on 7 sets).  Without forced contact the impacts replace the assumed value
    only when more than ``IMPACT_CONTRADICTS_FACTOR`` away from it.
    """
    steady = steady_forced_residuals(analyses) if identify_contact else {}
    contact = contact_stiffness(analyses, rig, steady) if identify_contact else None
    impact = impact_stiffness(analyses, rig, choices, steady) if identify_contact else None
    k0 = choices.contact_stiffness_nm_per_rad
    if contact is not None and contact.stiffness_nm_per_rad is None and impact is not None and (
            impact.stiffness_nm_per_rad > contact.stiffness_lower_bound_nm_per_rad):
        note = (f"contact stiffness at least {contact.stiffness_lower_bound_nm_per_rad:.4g} N m/rad in "
                f"{contact.n_runs} forced runs that stayed in contact (the deflection is under 3 standard errors) "
                f"and {_impact_text(impact)}; the model and the boundary correction use the larger (the seed's "
                f"assumption: {k0:.4g})")
        return ContactChoice(choices.with_contact_stiffness(impact.stiffness_nm_per_rad), contact, impact, True, (note,))
    if contact is not None:
        k_used = contact.stiffness_nm_per_rad or contact.stiffness_lower_bound_nm_per_rad
        note = (f"contact stiffness {'measured' if contact.stiffness_nm_per_rad else 'at least'} "
                f"{k_used:.4g} N m/rad in {contact.n_runs} forced runs that stayed in contact (the seed's "
                f"assumption: {k0:.4g}); the model and the boundary correction use it")
        # the assumed contact's damping ratio kept
        return ContactChoice(choices.with_contact_stiffness(k_used), contact, impact, False, (note,))
    if impact is not None and (impact.stiffness_nm_per_rad > IMPACT_CONTRADICTS_FACTOR * k0 or (
            impact.stiffness_nm_per_rad < k0 / IMPACT_CONTRADICTS_FACTOR and not impact.resolution_limited)):
        note = (f"contact stiffness {_impact_text(impact)}, more than {IMPACT_CONTRADICTS_FACTOR:g}x from the seed's "
                f"assumption {k0:.4g} and no forced run stayed in contact to measure it; the model and the boundary "
                "correction use it")
        return ContactChoice(choices.with_contact_stiffness(impact.stiffness_nm_per_rad), contact, impact, True, (note,))
    return ContactChoice(choices, contact, impact, False, ())
