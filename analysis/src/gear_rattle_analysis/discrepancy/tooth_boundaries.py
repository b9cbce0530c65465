"""The tooth-error candidate's boundaries: the contact boundary (the static transmission error the
model's contact follows, :class:`gear_rattle_analysis.identify.ToothErrorProfile`) measured in the
unforced baselines (pooled over runs, corrected for the contact's and the drive's deflection) and
in the forced runs' contact phases, and the noise each is denoised against.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from .. import dte, identify
from ..params import GearRig, ModelChoices
from .run_analysis import RunAnalysis
from .thresholds import BOUNDARY_NOISE_MIN_RUNS, FORCED_CONTACT_BOUNDARY, PROFILE_POOL_MIN_CORRELATION

__all__ = ["BaselineProfiles", "baseline_profiles", "contact_boundary", "boundary_noise_power",
           "baseline_grid_rate_hz", "forced_contact_wanted", "forced_contact_boundary"]

TWO_PI = 2.0 * math.pi


@dataclass
class BaselineProfiles:
    """The baselines' tooth-harmonic content, per run in its own drive-angle frame.

    ``relative``: the STE residual ``Y`` (pooled over runs at the same rotation rate, or each
    run's own when the runs disagree); ``drive``: the drive's deviation from uniform rotation
    ``Theta1`` (likewise); ``single_*``: each run's own fits; ``correlation`` and
    ``consistency_sigma``: per run, how well its own ``Y`` agrees with the pooled one
    (``identify.profile_correlation``, ``identify.profile_consistency_sigma``);
    ``compliance``: rotation rate -> the drive's fitted dynamic stiffness or None.
    """

    relative: dict
    drive: dict
    single_relative: dict
    single_drive: dict
    consistency_sigma: np.ndarray
    correlation: np.ndarray
    pooled: bool
    compliance: dict


def baseline_profiles(analyses: Sequence[RunAnalysis], rig: GearRig) -> BaselineProfiles:
    """Pool the runs' baseline profiles per rotation rate (``identify.pooled_tooth_error_profile``).

    Runs are pooled per rotation rate: the baseline measures the profile through the contact and
    the drive, whose responses depend on the speed.  The registration is each run's eccentricity
    phase.  Pooling is used when the runs' own profiles agree with the pooled one (median
    correlation at least ``PROFILE_POOL_MIN_CORRELATION``).
    """
    from ..compliant_drive import identify_drive_compliance

    groups: dict[float, list[RunAnalysis]] = {}
    for a in analyses:
        groups.setdefault(round(a.run.rotation_hz, 6), []).append(a)
    rel, drv, s_rel, s_drv, sig, corr, comp_pooled, comp_single = {}, {}, {}, {}, [], [], {}, {}
    for key, group in groups.items():
        th, res, dev, reg = [], [], [], []
        for a in group:
            base = a.run.time_s < a.run.baseline_s
            t = a.run.time_s[base]
            th1 = a.run.drive_angle_rad[base]
            u1 = th1 - TWO_PI * a.run.rotation_hz * t
            th.append(th1)
            res.append(a.dte_rad[base])
            dev.append(u1 - u1.mean())
            reg.append(a.fit.phase_rad)
        kmax = max((int(x.tooth.harmonics.max()) for x in group if x.tooth.harmonics.size), default=None)
        pooled_y, pooled_d = identify.pooled_tooth_error_profiles(th, [res, dev], reg, rig.teeth, kmax)  # own harmonics
        for a, t_, d_ in zip(group, th, dev, strict=True):
            rel[a.run.id] = identify.rotated_profile(pooled_y, a.fit.phase_rad)
            drv[a.run.id] = identify.rotated_profile(pooled_d, a.fit.phase_rad)
            s_rel[a.run.id] = a.tooth
            s_drv[a.run.id] = identify.tooth_error_profile(t_, d_, rig.teeth, kmax)
            sig.append(identify.profile_consistency_sigma(a.tooth, rel[a.run.id]))
            corr.append(identify.profile_correlation(a.tooth, rel[a.run.id]))
        rot = group[0].run.rotation_hz
        comp_pooled[key] = identify_drive_compliance(pooled_y, pooled_d, rot, rig.driven_inertia_kgm2,
                                                     rig.damping_nms_per_rad)
        comp_single[key] = identify_drive_compliance(group[0].tooth, s_drv[group[0].run.id], rot,
                                                     rig.driven_inertia_kgm2, rig.damping_nms_per_rad)
    sig_arr, corr_arr = np.asarray(sig, dtype=float), np.asarray(corr, dtype=float)
    pooled = bool(corr_arr.size) and float(np.median(corr_arr)) >= PROFILE_POOL_MIN_CORRELATION
    if not pooled:
        rel, drv = s_rel, s_drv
    return BaselineProfiles(rel, drv, s_rel, s_drv, sig_arr, corr_arr, pooled, comp_pooled if pooled else comp_single)


def contact_boundary(relative, drive, rotation_hz: float, rig: GearRig, choices: ModelChoices, compliant: bool):
    """The contact boundary of a baseline's profiles under the model's contact: with the drive's measured
    motion (:func:`compliant_drive.boundary_from_baseline`) or the drive ideal
    (:func:`identify.contact_boundary_profile`)."""
    k, cc = choices.contact_stiffness_nm_per_rad, choices.contact_damping_nms_per_rad
    if compliant:
        from ..compliant_drive import boundary_from_baseline

        return boundary_from_baseline(relative, drive, rotation_hz, rig.driven_inertia_kgm2, rig.damping_nms_per_rad,
                                      k, cc)
    return identify.contact_boundary_profile(relative, rotation_hz, rig.driven_inertia_kgm2, rig.damping_nms_per_rad,
                                             k, cc)




def boundary_noise_power(analyses: Sequence[RunAnalysis], rig: GearRig, choices: ModelChoices, bp: BaselineProfiles,
                          boundary: dict, compliant: bool) -> dict:
    """Run id -> expected noise power per harmonic of its contact boundary (for identify.denoised_profile).

    The larger of the white-noise propagation (:func:`identify.boundary_noise_power`) and, for a
    pooled profile with at least ``BOUNDARY_NOISE_MIN_RUNS`` runs at the rate, the runs' own
    boundaries' scatter about the pooled one (:func:`identify.pooled_noise_power`), which would
    catch noise the formula misses (torque noise, non-white quantisation).  Measured on the second
    simulated rig (seed 21, 16 runs): the boundary's harmonics above the true profile's read
    0.4-2.3e-5 rad each, the formula's noise amplitude there is 0.5-1.2e-5; the scatter reads only
    0.33-0.44 of the formula's power in every band of 16 harmonics, because part of the noise is the
    same in every run (encoder quantisation at a whole number of counts per sample repeats each
    revolution), which the scatter cannot see: the formula is the binding one there.
    """
    k, cc = choices.contact_stiffness_nm_per_rad, choices.contact_damping_nms_per_rad
    inertia, c = rig.driven_inertia_kgm2, rig.damping_nms_per_rad
    out = {a.run.id: identify.boundary_noise_power(bp.relative[a.run.id], a.run.rotation_hz, inertia, c, k, cc,
                                                   drive_measured=compliant) for a in analyses}
    if not bp.pooled:
        return out
    groups: dict[float, list[RunAnalysis]] = {}
    for a in analyses:
        groups.setdefault(round(a.run.rotation_hz, 6), []).append(a)
    for group in groups.values():
        if len(group) < BOUNDARY_NOISE_MIN_RUNS:
            continue
        own = [contact_boundary(bp.single_relative[a.run.id], bp.single_drive[a.run.id], a.run.rotation_hz, rig,
                                 choices, compliant) for a in group]
        scatter = identify.pooled_noise_power(own, [boundary[a.run.id] for a in group])
        for a in group:
            n = out[a.run.id].copy()
            m = min(n.size, scatter.size)
            n[:m] = np.maximum(n[:m], scatter[:m])
            out[a.run.id] = n
    return out




def baseline_grid_rate_hz(rig: GearRig, rotation_hz: float) -> float:
    """How fast a uniformly turning encoder's reading sweeps its grid phase [Hz]: ``nu f_s``, ``nu`` the
    distance of the counts per sample ``N Omega / f_s`` from the nearest whole number.

    The reading's quantisation error is then a sawtooth at this frequency (0: the same grid phase at
    every sample, the error a constant).  Below the tooth band's top (``K Omega``, K the baseline
    profile's highest harmonic) its harmonics fall among the profile's and repeat every revolution.
    Seed rig at 1 Hz: 40 counts per sample, 0 Hz; 40,960 counts: 40 Hz, still inside 81 Hz."""
    per_sample = rig.encoder_counts_per_rev * rotation_hz / rig.sample_rate_hz
    return abs(per_sample - round(per_sample)) * rig.sample_rate_hz


def forced_contact_wanted(analyses: Sequence[RunAnalysis], rig: GearRig, use_compliant: bool, kmax: int) -> str | None:
    """None when the baselines may misread the mesh and the forced runs' contact phases are to be tried,
    else why not.  The misreading measured (seed case C, ``benchmarks/bench_quantised_profile.py``)
    is the drive's yield to the mesh read by an encoder that does not dither: both conditions are
    required.  Where the drive does not yield (the foreign simulator's ideal drive) the baselines'
    boundary was the closer one (correlation 0.9993 against 0.9970 with the true profile, RMS error
    3.8 % against 7.8 %, foreign seed rig, tooth seed 0; a development experiment, not in benchmarks/)."""
    if not FORCED_CONTACT_BOUNDARY:
        return "switched off"
    if not use_compliant:
        return "the drive's yield to the mesh is not measured in the baselines, so its reading cannot mislead them"
    rates = {round(a.run.rotation_hz, 6) for a in analyses}
    in_band = [r for r in rates if baseline_grid_rate_hz(rig, r) < kmax * r]
    if not in_band:
        return ("the baselines' encoders sweep their grid phase faster than the tooth band "
                f"({', '.join(f'{baseline_grid_rate_hz(rig, r):.0f} Hz at {r:g} Hz' for r in sorted(rates))})")
    return None


def forced_contact_boundary(analyses: Sequence[RunAnalysis], rig: GearRig, choices: ModelChoices, harmonics: np.ndarray,
                             drive):
    """The contact boundary from the forced runs' contact phases (:func:`compliant_drive.boundary_from_forced_contact`),
    in the registered angle, or None where they do not determine it (too few contact samples, part of
    the revolution never in contact).  All runs are pooled: the boundary is geometry, the same at
    every speed (the mesh's dynamics are in the fit's transfer).  ``drive``: the drive's compliance
    (None: an ideal drive)."""
    from ..compliant_drive import ForcedRunSamples, boundary_from_forced_contact

    samples = []
    for a in analyses:
        t = a.run.time_s
        sel = (t >= a.run.forcing_start_s + dte.DEFAULT_TRANSIENT_PERIODS / a.run.rotation_hz) & (t <= a.run.end_s)
        if int(sel.sum()) < 64 or not a.run.eps_rad > 0:
            continue
        samples.append(ForcedRunSamples(t[sel], a.run.drive_angle_rad[sel], a.dte_rad[sel], a.fit.phase_rad,
                                        a.run.rotation_hz, a.run.eps_rad))
    if not samples:
        return None
    return boundary_from_forced_contact(samples, harmonics, drive, rig.driven_inertia_kgm2, rig.damping_nms_per_rad,
                                        choices.contact_stiffness_nm_per_rad, choices.contact_damping_nms_per_rad,
                                        rig.encoder_resolution_rad)
