"""What the model gets wrong: the science loop of issue 5 (DESIGN.md, "The science loop").

Given measured runs and the rig file only:

1. **identify** per run: the eccentricity sinusoid and flank level from the baseline
   (:func:`gear_rattle_analysis.dte.fit_eccentricity`), the STE left beyond it
   (:func:`~gear_rattle_analysis.identify.tooth_error_profile`), the drive motion achieved
   (:func:`~gear_rattle_analysis.identify.drive_tracking`), and the driven gear's free flight
   during disconnections (:func:`~gear_rattle_analysis.identify.identify_free_flight`);
2. **predict** every run with the paper's model (Eq. 43, stiff contact, rig-file damping, the
   commanded Eq. 1 forcing and the run's own eccentricity sinusoid): the *baseline model*;
3. **compare** per run and per period (measured mean amplitude over the steady periods);
4. **score** each candidate effect by 2-fold cross-validation: the runs are split into two
   folds (alternating over the (eps, phase) ordering); every parameter fitted across runs
   (damping, friction, the servo's tracking ratio) is identified on one fold and used to
   predict the other, so every extended prediction is of a run not used to fit it.  Per-run
   measured inputs (the run's own eccentricity sinusoid; the tooth-error profile and the drive's
   response to the mesh, pooled over the runs' unforced baselines; never the forced response)
   are used as measured boundary data.
   ``score = 1 - RMS error(extended) / RMS error(baseline)`` over all runs;
5. **name** the cause: a candidate is eligible when its identified parameter departs from the
   nominal model by more than its detection limit (statistically, 4 standard errors, and
   practically, a stated fraction) and its score is at least ``MIN_GAIN``; the eligible one
   with the highest score is named.  Failing that, a candidate measured *directly* in the data
   (the STE spectrum, the drive encoder against the command, or the free flight; not a fit to
   the amplitudes) beyond its detection limit is named if it is the only one and its extension
   does not make the held-out error worse by more than ``MIN_GAIN``, with a note that its
   extension does not confirm it; otherwise ``none``;
6. **extend** the model with it (parameters identified on all runs for the report) and give
   the gain on held-out predictions.

Detection limits (the smallest effects this analysis names; below them it says ``none``):
damping differing by 5 % from the rig file; dry friction above 3 % of the viscous drag at the
gross rotation speed; drive tracking ratio off unity by 0.5 %; tooth-error STE more than 8
standard deviations above noise in the chi-square of its Fourier profile and at least
0.3 encoder counts RMS (4.7e-5 rad on the seed rig: at an integer number of counts per sample the
quantisation error is not white and leaves a repeatable pattern of ~0.15 counts RMS).  Runs whose measured and predicted amplitudes are both at the full backlash carry no
information on the cause: amplitudes are compared up to 95 % of the backlash (the far-flank level).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from . import dte, geometry, identify
from .params import GearRig, ModelChoices
from .predict import (
    BOUNDARY_ENSEMBLE_PAIRS,
    BOUNDARY_RELATIVE_UNCERTAINTY,
    DriveMotion,
    EncoderGrid,
    RunModelInputs,
    gravity_angle_offset,
    gravity_phase_from_geometry,
    mean_over_boundary_uncertainty,
    predict_mean_fast,
    predict_run,
)

__all__ = [
    "CANDIDATES",
    "MeasuredRun",
    "RunAnalysis",
    "CandidateResult",
    "DiscrepancyResult",
    "analyse_run",
    "analyse_runs",
]

TWO_PI = 2.0 * math.pi
CANDIDATES = ("tooth_errors", "servo_tracking", "coulomb_friction", "damping")
METRIC = (
    "RMS over runs of (predicted - measured) run amplitude, both clipped at 95 % of the backlash (far flank), rad; a run's amplitude is the mean over its "
    "steady-state forcing periods (from the 4th complete period after the ramp: periods are delimited at "
    "forcing phase 2 pi Omega t + phi = -2.0 rad) of the largest excursion away from the positive-drive flank "
    "of the 12-sample moving average of the dynamic transmission error (the flank: the eccentricity sinusoid, "
    "and the run's baseline STE profile where it shows tooth errors; a model with the profile from its own "
    "contact trajectory without forcing); predictions are read through encoders like the run's where its "
    "angles sit on whole counts (the mean over 8 grid phases); extended-model predictions are 2-fold "
    "cross-validated (parameters identified on the other fold)"
)


@dataclass(frozen=True)
class MeasuredRun:
    """One measured run: commanded forcing (Eq. 1 with the run-set's eps(t) profile) and both angles."""

    id: str
    eps_rad: float
    phase_rad: float
    rotation_hz: float
    baseline_s: float
    ramp_s: float
    forcing_s: float
    time_s: np.ndarray = field(repr=False)
    drive_angle_rad: np.ndarray = field(repr=False)
    driven_angle_rad: np.ndarray = field(repr=False)

    @property
    def forcing_start_s(self) -> float:
        return self.baseline_s + self.ramp_s

    @property
    def end_s(self) -> float:
        return min(self.baseline_s + self.ramp_s + self.forcing_s, float(self.time_s[-1]))


@dataclass
class RunAnalysis:
    """What the data alone say about one run."""

    run: MeasuredRun
    fit: dte.EccentricityFit
    phase_rel_rad: float
    periods: list[dte.PeriodMeasurement]
    mean_amplitude_rad: float
    standard_error_rad: float
    n_steady_periods: int
    tracking: identify.DriveTracking
    tooth: identify.ToothErrorProfile
    flights: list[tuple[np.ndarray, np.ndarray]]
    drive_zero_rad: float
    dte_rad: np.ndarray = field(repr=False)
    min_driven_speed_rad_per_s: float = float("nan")
    run_half_backlash: float = 0.015
    # phase of the eccentric driven mass's gravity in the registered free-flight angle, when measured
    # and used in place of the rig geometry's (_gravity_registration); None: from the geometry
    gravity_phase_rad: float | None = None
    # the run's encoders, when its angles sit on whole counts: predictions are read through them
    encoder_grid: EncoderGrid | None = None
    # the centre distance's change of the backlash, (amplitude, time phase), when the far-flank runs
    # show it (_back_flank); None: the seed's band of constant width
    backlash_variation: tuple[float, float] | None = None

    @property
    def amplitudes_rad(self) -> np.ndarray:
        return np.array([p.amplitude_rad for p in self.periods if p.period_index >= dte.DEFAULT_TRANSIENT_PERIODS])


# a run's baseline profile is taken as its flank where it is this many standard errors above noise and
# its debiased RMS above the quantisation pattern's floor (the tooth-error candidate's thresholds)
TOOTH_FLANK_MIN_SIGMA = 8.0


def tooth_error_floor_rad(rig: GearRig) -> float:
    """RMS under which a baseline profile is not told from quantisation: integer counts per sample are
    not white, they leave a repeatable pattern of ~0.15 counts RMS (simulated rig, no tooth errors)."""
    return max(1.5e-5, 0.3 * rig.encoder_resolution_rad)


def tooth_errors_on_flank(tooth: identify.ToothErrorProfile, rig: GearRig) -> bool:
    """Whether a run's baseline profile is the flank its amplitudes are measured from."""
    return bool(tooth.significance_sigma > TOOTH_FLANK_MIN_SIGMA and tooth.rms_debiased_rad > tooth_error_floor_rad(rig))


def analyse_run(run: MeasuredRun, rig: GearRig) -> RunAnalysis:
    """Step 1 for one run: baseline fit, DTE, per-period amplitudes, STE residual, tracking, free flights."""
    t, th1, th2 = run.time_s, run.drive_angle_rad, run.driven_angle_rad
    base = t < run.baseline_s
    fit = dte.fit_eccentricity(th1[base], (th1 - th2)[base], t[base], run.rotation_hz)
    x = dte.dynamic_transmission_error(fit, th1, th2)
    exc = dte.moving_average(-x, dte.smoothing_samples(rig.sample_rate_hz))
    residual = x[base]
    tooth = identify.tooth_error_profile(th1[base], residual - residual.mean(), rig.teeth)
    # the amplitude is the excursion from the positive flank (0 in permanent contact): where the baseline
    # shows tooth errors that flank is the baseline's own relative angle, not the eccentricity sinusoid
    # (models with the profile are measured from their own flank likewise, predict.model_flank_rad)
    flank_profile = tooth_errors_on_flank(tooth, rig)
    exc_flank = (dte.moving_average(-(x - tooth(th1)), dte.smoothing_samples(rig.sample_rate_hz))
                 if flank_profile else exc)
    periods = dte.per_period_amplitudes(t, exc_flank, run.forcing_start_s, run.rotation_hz, run.phase_rad,
                                        rig.backlash_rad, end_s=run.end_s)
    mean, se, n = dte.steady_state_mean(periods)
    steady_start = run.forcing_start_s + dte.DEFAULT_TRANSIENT_PERIODS / run.rotation_hz
    forced = (t >= steady_start) & (t <= run.end_s)
    if forced.sum() < 16:
        forced = t >= run.forcing_start_s
    tracking = identify.drive_tracking(t[forced], th1[forced], run.rotation_hz, run.eps_rad, run.phase_rad)
    margin = max(8.0 * rig.encoder_resolution_rad, 5.0 * fit.residual_rms_rad, 0.02 * rig.backlash_rad)
    flights = []
    idx = np.nonzero(t >= run.forcing_start_s)[0]
    if idx.size:
        i0 = idx[0]
        segs = identify.free_flight_segments(t[i0:], exc[i0:], rig.backlash_rad, margin, raw_excursion_rad=-x[i0:])
        # gravity regressors need the driven angle on a zero common to all runs: the eccentricity
        # sinusoid's phase registers the drive angle, the flank level the relative angle
        reg = fit.phase_rad + fit.offset_rad
        flights = [(t[i0 + a:i0 + b], th2[i0 + a:i0 + b], th2[i0 + a:i0 + b] + reg) for a, b in segs]
    drive_zero = float(np.mean(th1[base] - TWO_PI * run.rotation_hz * t[base]))
    dt = np.diff(t[forced])
    speed = np.diff(th2[forced]) / np.where(dt > 0, dt, np.nan)
    min_speed = float(np.nanpercentile(dte.moving_average(speed, 25), 0.5)) if speed.size > 50 else float("nan")
    grid = None
    if _on_counts(th1, rig.encoder_resolution_rad) and _on_counts(th2, rig.encoder_resolution_rad):
        grid = EncoderGrid(rig.encoder_resolution_rad, fit.offset_rad, fit.amplitude_rad, fit.phase_rad)
    return RunAnalysis(run, fit, dte.relative_phase(run.phase_rad, fit), periods, mean, se, n, tracking, tooth,
                       flights, drive_zero, x, min_speed, rig.half_backlash_rad, encoder_grid=grid)


def _on_counts(angle_rad: np.ndarray, resolution_rad: float, tolerance_counts: float = 0.05) -> bool:
    """Whether a measured angle moves in whole encoder counts (every 97th sample checked): quantised
    data sit within rounding of them, an interpolated or filtered angle anywhere in between."""
    steps = (np.asarray(angle_rad[::97], dtype=float) - float(angle_rad[0])) / resolution_rad
    return bool(steps.size > 10 and np.max(np.abs(steps - np.round(steps))) < tolerance_counts)


@dataclass
class CandidateResult:
    """One candidate effect: its identified parameters, evidence, significance and held-out score."""

    name: str
    parameters: dict
    significant: bool
    evidence: str
    score: float = float("nan")
    error_rad: float = float("nan")
    predictions: dict = field(default_factory=dict)  # run id -> RunPrediction (cross-validated)
    direct: bool = False  # significance measured directly in the data, not inferred from the amplitudes


@dataclass
class DiscrepancyResult:
    """Everything the report is made from."""

    rig: GearRig
    choices: ModelChoices
    analyses: list[RunAnalysis]
    baseline: dict  # run id -> RunPrediction
    candidates: dict  # name -> CandidateResult
    cause: str
    error_baseline_rad: float
    error_extended_rad: float
    gain: float
    folds: dict  # run id -> fold index
    free_flight: identify.FreeFlightFit | None
    notes: list[str]
    contact: identify.ContactStiffnessFit | None = None
    impact: identify.ImpactStiffnessFit | None = None
    impact_used: bool = False
    gravity: GravityRegistration | None = None
    back_flank: BackFlankTest | None = None

    @property
    def extended(self) -> dict:
        if self.cause == "none":
            return self.baseline
        return self.candidates[self.cause].predictions

    def to_json(self) -> dict:
        """The ``report.json`` structure of issue 5."""
        cand = {}
        for name, c in self.candidates.items():
            cand[name] = {
                "score": _finite(c.score),
                "evidence": c.evidence,
                "significant": bool(c.significant),
                "parameters": c.parameters,
                "error_rad": _finite(c.error_rad),
            }
        cand["none"] = {
            "score": 0.0,
            "evidence": "the baseline model itself; named when no candidate is both significant in the data and "
            f"explains at least {MIN_GAIN:.0%} of the held-out error, and no single candidate is measured directly "
            "(STE spectrum, drive encoder, free flight) beyond its detection limit",
            "significant": self.cause == "none",
            "parameters": {},
            "error_rad": _finite(self.error_baseline_rad),
        }
        runs = []
        for a in self.analyses:
            rid = a.run.id
            runs.append({
                "id": rid,
                "held_out": True,
                "fold": self.folds[rid],
                "epsilon_rad": a.run.eps_rad,
                "phase_rad": a.run.phase_rad,
                "phase_rel_rad": a.phase_rel_rad,
                "n_steady_periods": a.n_steady_periods,
                "measured_amplitude_rad": _finite(a.mean_amplitude_rad),
                "measured_standard_error_rad": _finite(a.standard_error_rad),
                "baseline_amplitude_rad": _finite(self.baseline[rid].mean_amplitude_rad),
                "extended_amplitude_rad": _finite(self.extended[rid].mean_amplitude_rad),
                "eccentricity_amplitude_rad": a.fit.amplitude_rad,
                "eccentricity_time_phase_rad": a.fit.time_phase_rad,
                "drive_tracking_gain": a.tracking.gain,
                "drive_tracking_lag_rad": a.tracking.lag_rad,
                "ste_residual_rms_rad": a.tooth.rms_debiased_rad,
            })
        params = dict(self.candidates[self.cause].parameters) if self.cause != "none" else {}
        noise = [a.standard_error_rad for a in self.analyses if math.isfinite(a.standard_error_rad)]
        return {
            "format": "gear-rattle-report/1",
            "cause": self.cause,
            "candidates": cand,
            "parameters": params,
            "metric": METRIC,
            "error_baseline_rad": _finite(self.error_baseline_rad),
            "error_extended_rad": _finite(self.error_extended_rad),
            "gain": _finite(self.gain),
            "measurement_noise_rms_rad": _finite(float(np.sqrt(np.mean(np.square(noise)))) if noise else float("nan")),
            "validation": "2-fold cross-validation over runs; every run is held out once",
            "notes": self.notes,
            "contact_stiffness": self._contact_json(),
            "gravity": self.gravity.to_json() if self.gravity is not None else None,
            "back_flank": self.back_flank.to_json() if self.back_flank is not None else None,
            "runs": runs,
        }

    def _contact_json(self) -> dict:
        """The model's contact: measured in the forced runs that stayed in contact, or assumed."""
        c, imp = self.contact, self.impact
        if c is not None and self.impact_used:
            source = ("from the peak penetration of re-mesh impacts" + (
                " (a lower bound: the penetration is under 2 encoder counts)" if imp.resolution_limited else "")
                + "; above the lower bound from forced runs in permanent contact (the deflection is below 3 standard errors)")
        elif c is not None:
            source = ("measured in forced runs in permanent contact" if c.stiffness_nm_per_rad is not None else
                      "lower bound from forced runs in permanent contact (the deflection is below 3 standard errors)")
        elif self.impact_used:
            source = ("from the peak penetration of re-mesh impacts" + (
                " (a lower bound: the penetration is under 2 encoder counts)" if imp.resolution_limited else "")
                + f"; no forced run stayed in contact, and it is more than {IMPACT_CONTRADICTS_FACTOR:g}x from the seed's value")
        else:
            source = ("assumed (the seed's value; no forced run stayed in contact"
                      + (", and the impacts' estimate is within a factor "
                         f"{IMPACT_CONTRADICTS_FACTOR:g} of it)" if imp is not None else ")"))
        out = {"used_nm_per_rad": self.choices.contact_stiffness_nm_per_rad,
               "contact_damping_used_nms_per_rad": self.choices.contact_damping_nms_per_rad,
               "source": source}
        if imp is not None:
            out["impact_estimate"] = {"stiffness_nm_per_rad": imp.stiffness_nm_per_rad,
                                      "lower_bound": imp.resolution_limited, "n_impacts": imp.n_impacts,
                                      "mean_peak_counts": imp.mean_peak_counts,
                                      "mean_speed_rad_per_s": imp.mean_speed_rad_per_s,
                                      "drive_share_of_yield": imp.drive_share, "used": self.impact_used}
        if c is not None:
            out.update({"compliance_rad_per_nm": c.compliance_rad_per_nm,
                        "compliance_sigma_rad_per_nm": c.compliance_sigma_rad_per_nm,
                        "measured_nm_per_rad": _finite(c.stiffness_nm_per_rad) if c.stiffness_nm_per_rad else None,
                        "lower_bound_nm_per_rad": c.stiffness_lower_bound_nm_per_rad,
                        "n_runs": c.n_runs})
        return out


MIN_GAIN = 0.2
FREE_FLIGHT_FRICTION_FLOOR = 0.02  # dry deceleration detection floor, share of the viscous drag (see sig_f)
TOOTH_PROFILE_SCALES = (0.5, 0.75, 1.0)  # beta grid of the tooth-error extension (see _analyse_runs)
# the runs' baseline STE profiles are pooled (identify.pooled_tooth_error_profile) when each run's own
# profile correlates with the pooled one at least this well (median over runs; identify.profile_correlation)
PROFILE_POOL_MIN_CORRELATION = 0.7


def _finite(v: float):
    return float(v) if v is not None and math.isfinite(v) else None


FAR_FLANK_FRACTION = 0.95


def _clip(amplitude_rad: float, backlash_rad: float) -> float:
    """Amplitudes are compared up to the far-flank level (95 % of the backlash): beyond it a run
    traverses the backlash and its amplitude measures the backlash, not the dynamics."""
    return min(amplitude_rad, FAR_FLANK_FRACTION * backlash_rad)


def _rms_error(pred: dict, analyses: list[RunAnalysis]) -> float:
    errs = []
    for a in analyses:
        p = pred[a.run.id]
        if math.isfinite(a.mean_amplitude_rad) and math.isfinite(p.mean_amplitude_rad):
            bl = 2.0 * a.run_half_backlash
            errs.append(_clip(p.mean_amplitude_rad, bl) - _clip(a.mean_amplitude_rad, bl))
    return float(np.sqrt(np.mean(np.square(errs)))) if errs else float("nan")


def loo_fit_error(errors: np.ndarray, rows: Sequence[int], per_run: bool = False):
    """Leave-one-out error of a model with one parameter chosen from a grid, and the grid choice.

    ``errors[i, v]`` is the signed error of run ``i`` with grid value ``v`` (NaN: run unusable).
    Over the training ``rows``: each run is predicted with the value that minimises the summed
    squared error of the *other* training runs, and the RMS of those errors is returned with the
    value chosen on all training rows (ties: the first).  A model without a parameter (one column)
    gets its plain RMS error: comparing models by this figure does not favour the one fitted to
    the same runs it is judged on.  ``per_run=True`` also returns the squared leave-one-out error
    of every training row (NaN where the row is unusable), for paired comparisons.
    """
    rows = list(rows)
    e_all = np.asarray(errors, dtype=float)[rows]
    ok = np.all(np.isfinite(e_all), axis=1)
    e = e_all[ok]
    sq_rows = np.full(len(rows), np.nan)
    if e.shape[0] == 0:
        return (float("inf"), 0, sq_rows) if per_run else (float("inf"), 0)
    sq = np.square(e)
    total = sq.sum(axis=0)
    choice = int(np.argmin(total))
    if e.shape[0] == 1 or e.shape[1] == 1:
        loo = sq[:, choice]
    else:
        loo = np.array([sq[i, int(np.argmin(total - sq[i]))] for i in range(e.shape[0])])
    sq_rows[ok] = loo
    err = float(np.sqrt(np.mean(loo)))
    return (err, choice, sq_rows) if per_run else (err, choice)


def clearly_better(sq_a: np.ndarray, sq_b: np.ndarray, n_sigma: float = 2.0) -> bool:
    """True when model b's squared errors are lower than model a's on the same runs by more than
    ``n_sigma`` standard errors of the paired mean difference (runs NaN in either are left out)."""
    d = np.asarray(sq_a, dtype=float) - np.asarray(sq_b, dtype=float)
    d = d[np.isfinite(d)]
    if d.size < 3:
        return False
    return bool(np.mean(d) > n_sigma * np.std(d, ddof=1) / math.sqrt(d.size))


def _inputs(a: RunAnalysis, rig: GearRig, choices: ModelChoices) -> RunModelInputs:
    r = a.run
    return RunModelInputs(rig, choices, r.rotation_hz, r.eps_rad, r.phase_rad, a.fit.amplitude_rad,
                          a.fit.time_phase_rad, drive_zero_rad=a.drive_zero_rad,
                          gravity_angle_offset_rad=gravity_angle_offset(rig, a.fit.time_phase_rad, a.gravity_phase_rad),
                          encoder_grid=a.encoder_grid, backlash_variation=a.backlash_variation)


GRAVITY_MIN_SIGNIFICANCE = 4.0  # measured gravity amplitude over its standard error, to be used at all
GRAVITY_CONTRADICTS_SIGMA = 3.0  # measured phase this many standard errors ...
GRAVITY_CONTRADICTS_MIN_RAD = 0.3  # ... and at least this far from the geometry's replaces it
GRAVITY_MAX_RATIO = 5.0  # a measured gravity amplitude further than this factor from the rig file's is not gravity


@dataclass(frozen=True)
class GravityRegistration:
    """Where the driven gear's eccentric mass points, as the model uses it (Eqs. 25-26).

    ``source``: ``"geometry"`` (the rig file's Psi and the seed's Eq. 3 relation between Psi and the
    STE phase), ``"free flight"`` (measured) or ``"none"`` (Psi unknown and not measured: gravity
    left out, Eq. 43).  Phases are in the registered free-flight angle of :func:`analyse_run`, in
    which gravity is ``g cos(angle - phase)``.
    """

    source: str
    measured_phase_rad: float | None
    measured_phase_sigma_rad: float | None
    measured_amplitude_rad_per_s2: float | None
    measured_amplitude_sigma_rad_per_s2: float | None
    geometry_phase_rad: float | None
    rig_file_amplitude_rad_per_s2: float

    def to_json(self) -> dict:
        return {k: (_finite(v) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


def _gravity_registration(ff: identify.FreeFlightFit | None, rig: GearRig,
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

    Measured (session 7, foreign variant rig, ``none``, 658 flights): with the paper's STE the
    measured phase is 2.137 rad against the geometry's 2.098, amplitude 0.120 against the rig
    file's 0.118 rad/s^2; with the involute STE -0.157 against the true -0.110 and the geometry's
    2.098, and the baseline model's held-out error falls from 0.66 to 0.23 mrad with the true phase.
    """
    g_rig = rig.driven_mass_kg * choices.gravity_m_per_s2 * rig.eccentricity_driven_m / rig.driven_inertia_kgm2
    geometry = gravity_phase_from_geometry(rig)
    fallback = "geometry" if geometry is not None else "none"
    if ff is None or ff.n_segments < 8 or not g_rig > 0.0 or ff.gravity_held:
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


# the runs that may meet the back flank: measured or baseline amplitude at least this share of the backlash
BACK_FLANK_NEAR_FRACTION = 0.75
BACK_FLANK_MIN_RUNS = 3


@dataclass(frozen=True)
class BackFlankTest:
    """Which back flank the models use: the seed's band of constant width, or one whose width follows
    the centre distance (Eq. 6, :func:`gear_rattle_analysis.geometry.backlash_variation`).

    ``error_*_rad`` are the baseline model's RMS errors (the report's metric) on the ``n_runs`` runs that
    come near the back flank, with each band; ``used`` when the varying band's is at most ``1 - MIN_GAIN``
    of the constant band's.
    """

    used: bool
    amplitude_rad: float
    n_runs: int
    error_constant_band_rad: float
    error_varying_band_rad: float
    reason: str

    def to_json(self) -> dict:
        return {k: (_finite(v) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


def backlash_time_phase(rig: GearRig, a: RunAnalysis) -> float | None:
    """The time phase of the backlash's change in a run (``2 pi Omega t + fluctuation + phase``).

    The drive's geometric angle is registered as gravity is (:func:`gravity_angle_offset`: gravity is
    ``cos(theta1 + Psi - beta)`` in it, Eqs. 25-26), and Eq. 2's centre distance is ``R + A sin(theta1 + d)``.
    With gravity from the geometry this is the STE's own time phase ``d_t``; where free flight places
    gravity elsewhere, that shift.  None without the alignment Psi.
    """
    off = gravity_angle_offset(rig, a.fit.time_phase_rad, a.gravity_phase_rad)
    if off is None or rig.alignment_rad is None:
        return None
    _, d = geometry.backlash_variation(rig)
    return float(off - rig.alignment_rad + rig.half_backlash_rad + d)


def _back_flank(analyses: list[RunAnalysis], rig: GearRig, choices: ModelChoices, baseline: dict,
                predict: Callable[[RunModelInputs], object],
                progress: Callable[[int, int], None] | None = None) -> tuple[BackFlankTest, dict]:
    """Step 1 for the back flank: does the data's far flank follow the centre distance?

    The seed's model keeps the backlash band's width (Eqs. 29-30) though its geometry changes the
    backlash with the centre distance (Eqs. 2, 4-6) and its Section 6 says the negative-drive boundary is
    strictly a periodic function of the eccentricity.  Only runs that reach the back flank can tell; they
    are predicted with the band following Eq. 6 (no fitted parameter: the amplitude is the rig file's
    geometry, the phase registered as gravity is) and the constant band is kept unless the varying one
    lowers their error by at least ``MIN_GAIN``.  Returns the test and, when used, those runs' baseline predictions.

    Measured (session 9, independent simulator with involute kinematics, variant rig, ``none`` seed 0):
    on its 11 runs near the back flank 0.317 mrad with the constant band, 0.100 with the varying one;
    over all 24 runs 0.224 -> 0.095 mrad (0.074 when the simulator's back flank is made to follow its
    front one).  On the simulators whose band keeps its width the constant band is kept.
    """
    def fail(reason: str, amp: float = float("nan"), n: int = 0) -> tuple[BackFlankTest, dict]:
        return BackFlankTest(False, amp, n, float("nan"), float("nan"), reason), {}

    if rig.alignment_rad is None:
        return fail("the alignment Psi is not in the run-set: the centre distance's phase is unknown")
    amp, _ = geometry.backlash_variation(rig)
    if not amp > 0.0:
        return fail("the rig file's eccentricities leave the centre distance constant", amp)
    near = [a for a in analyses if math.isfinite(a.mean_amplitude_rad) and max(
        a.mean_amplitude_rad, baseline[a.run.id].mean_amplitude_rad) >= BACK_FLANK_NEAR_FRACTION * 2.0 * a.run_half_backlash]
    if len(near) < BACK_FLANK_MIN_RUNS:
        return fail(f"{len(near)} runs come within {1 - BACK_FLANK_NEAR_FRACTION:.0%} of the back flank (at least "
                    f"{BACK_FLANK_MIN_RUNS} needed to tell)", amp, len(near))
    varied = {}
    for i, a in enumerate(near):
        varied[a.run.id] = predict(replace(_inputs(a, rig, choices), backlash_variation=(amp, backlash_time_phase(rig, a))))
        if progress is not None:
            progress(i + 1, len(near))

    def sq(pred: dict) -> np.ndarray:
        bl = [2.0 * a.run_half_backlash for a in near]
        return np.array([(_clip(pred[a.run.id].mean_amplitude_rad, b) - _clip(a.mean_amplitude_rad, b)) ** 2
                         for a, b in zip(near, bl)])

    sq_c, sq_v = sq(baseline), sq(varied)
    e_c, e_v = float(np.sqrt(np.nanmean(sq_c))), float(np.sqrt(np.nanmean(sq_v)))
    # no parameter is fitted: the two bands are two readings of the geometry, and the data choose the one
    # that explains at least MIN_GAIN of the far-flank runs' error (a paired test on squared errors of a
    # few runs, dominated by one or two of them, misses even a threefold reduction: 0.317 -> 0.100 mrad
    # on 11 runs of the variant rig failed it)
    used = bool(e_c > 0.0 and e_v <= (1.0 - MIN_GAIN) * e_c)
    reason = (f"{len(near)} runs near the back flank: baseline error {e_c * 1e3:.3f} mrad with the seed's constant "
              f"band, {e_v * 1e3:.3f} mrad with the band following the centre distance (Eq. 6, full backlash "
              f"+- {amp * 1e3:.3f} mrad); " + (f"the varying band explains at least {MIN_GAIN:.0%} of it and is used" if used else
                                               f"the varying band does not explain {MIN_GAIN:.0%} of it: the constant band kept"))
    return BackFlankTest(used, amp, len(near), e_c, e_v, reason), (varied if used else {})


def _folds(analyses: list[RunAnalysis]) -> dict:
    order = sorted(analyses, key=lambda a: (round(a.run.eps_rad, 6), a.phase_rel_rad, a.run.id))
    return {a.run.id: i % 2 for i, a in enumerate(order)}


# flights whose angles concentrate more than this (mean resultant length; 0.04 for a phase sweep, 0.95
# for five runs at one phase) hold gravity at the rig file's instead of fitting it (``_gravity_hold``)
FREE_FLIGHT_GRAVITY_MAX_CONCENTRATION = 0.6


def _gravity_hold(segments: Sequence, rig: GearRig, choices: ModelChoices) -> tuple[float, float] | None:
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
    g = rig.driven_mass_kg * choices.gravity_m_per_s2 * rig.eccentricity_driven_m / rig.driven_inertia_kgm2
    return (g * math.cos(phase), g * math.sin(phase))


def _mean_ratio(analyses: Sequence[RunAnalysis]) -> tuple[complex, float]:
    ratios = np.array([a.tracking.ratio for a in analyses if a.run.eps_rad > 0 and np.isfinite(a.tracking.ratio)])
    if ratios.size == 0:
        return complex(1.0), float("nan")
    mean = complex(np.mean(ratios))
    sd = float(np.std(np.abs(ratios - mean), ddof=1) / math.sqrt(ratios.size)) if ratios.size > 1 else float("nan")
    return mean, sd


def analyse_runs(
    runs: Sequence[MeasuredRun],
    rig: GearRig,
    choices: ModelChoices | None = None,
    n_steady_periods: int = 30,
    progress: Callable[[str, int, int], None] | None = None,
    identify_contact: bool = True,
) -> DiscrepancyResult:
    """Steps 1-6 on a set of measured runs.  ``progress(stage, done, total)`` is called as work proceeds.

    ``identify_contact``: measure the contact stiffness in the forced runs that stay in contact
    (:func:`_contact_stiffness`) and use it in place of ``choices``' (with the contact damping scaled
    to the same damping ratio); ``choices`` is used as given when False or when no two runs qualify.

    BLAS runs single-threaded inside (threadpoolctl): the matrices here are small, and a
    multi-threaded BLAS on a loaded 2-core machine was measured 30x slower on them.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _analyse_runs(runs, rig, choices, n_steady_periods, progress, identify_contact)


@dataclass
class _BaselineProfiles:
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


def _baseline_profiles(analyses: list[RunAnalysis], rig: GearRig) -> _BaselineProfiles:
    """Pool the runs' baseline profiles per rotation rate (``identify.pooled_tooth_error_profile``).

    Runs are pooled per rotation rate: the baseline measures the profile through the contact and
    the drive, whose responses depend on the speed.  The registration is each run's eccentricity
    phase.  Pooling is used when the runs' own profiles agree with the pooled one (median
    correlation at least ``PROFILE_POOL_MIN_CORRELATION``).
    """
    from .compliant_drive import identify_drive_compliance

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
        pooled_y = identify.pooled_tooth_error_profile(th, res, reg, rig.teeth, kmax)  # the runs' own harmonics
        pooled_d = identify.pooled_tooth_error_profile(th, dev, reg, rig.teeth, kmax)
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
    return _BaselineProfiles(rel, drv, s_rel, s_drv, sig_arr, corr_arr, pooled, comp_pooled if pooled else comp_single)


def _contact_boundary(relative, drive, rotation_hz: float, rig: GearRig, choices: ModelChoices, compliant: bool):
    """The contact boundary of a baseline's profiles under the model's contact: with the drive's measured
    motion (:func:`compliant_drive.boundary_from_baseline`) or the drive ideal
    (:func:`identify.contact_boundary_profile`)."""
    k, cc = choices.contact_stiffness_nm_per_rad, choices.contact_damping_nms_per_rad
    if compliant:
        from .compliant_drive import boundary_from_baseline

        return boundary_from_baseline(relative, drive, rotation_hz, rig.driven_inertia_kgm2, rig.damping_nms_per_rad,
                                      k, cc)
    return identify.contact_boundary_profile(relative, rotation_hz, rig.driven_inertia_kgm2, rig.damping_nms_per_rad,
                                             k, cc)


BOUNDARY_NOISE_MIN_RUNS = 4  # runs per rotation rate for the boundary's noise from their scatter


def _boundary_noise_power(analyses: list[RunAnalysis], rig: GearRig, choices: ModelChoices, bp: _BaselineProfiles,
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
        own = [_contact_boundary(bp.single_relative[a.run.id], bp.single_drive[a.run.id], a.run.rotation_hz, rig,
                                 choices, compliant) for a in group]
        scatter = identify.pooled_noise_power(own, [boundary[a.run.id] for a in group])
        for a in group:
            n = out[a.run.id].copy()
            m = min(n.size, scatter.size)
            n[:m] = np.maximum(n[:m], scatter[:m])
            out[a.run.id] = n
    return out


FORCED_CONTACT_BOUNDARY = True  # measure the boundary in the forced runs' contact phases where they allow it
BOUNDARY_SOURCE_PERIODS = 12  # steady periods of the one-member predictions that choose a fold's boundary


def baseline_grid_rate_hz(rig: GearRig, rotation_hz: float) -> float:
    """How fast a uniformly turning encoder's reading sweeps its grid phase [Hz]: ``nu f_s``, ``nu`` the
    distance of the counts per sample ``N Omega / f_s`` from the nearest whole number.

    The reading's quantisation error is then a sawtooth at this frequency (0: the same grid phase at
    every sample, the error a constant).  Below the tooth band's top (``K Omega``, K the baseline
    profile's highest harmonic) its harmonics fall among the profile's and repeat every revolution.
    Seed rig at 1 Hz: 40 counts per sample, 0 Hz; 40,960 counts: 40 Hz, still inside 81 Hz."""
    per_sample = rig.encoder_counts_per_rev * rotation_hz / rig.sample_rate_hz
    return abs(per_sample - round(per_sample)) * rig.sample_rate_hz


def _forced_contact_wanted(analyses: list[RunAnalysis], rig: GearRig, use_compliant: bool, kmax: int) -> str | None:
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


def _forced_contact_boundary(analyses: list[RunAnalysis], rig: GearRig, choices: ModelChoices, harmonics: np.ndarray,
                             drive):
    """The contact boundary from the forced runs' contact phases (:func:`compliant_drive.boundary_from_forced_contact`),
    in the registered angle, or None where they do not determine it (too few contact samples, part of
    the revolution never in contact).  All runs are pooled: the boundary is geometry, the same at
    every speed (the mesh's dynamics are in the fit's transfer).  ``drive``: the drive's compliance
    (None: an ideal drive)."""
    from .compliant_drive import ForcedRunSamples, boundary_from_forced_contact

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


CONTACT_RUN_MAX_AMPLITUDE = 0.02  # share of the backlash: a forced run in permanent contact for the stiffness
CONTACT_SEPARATION_MAX_COUNTS = 1.5  # encoder counts: identify.separation_excess_rad of a run in contact


def _steady_forced_residuals(analyses: list[RunAnalysis]) -> dict:
    """Run id -> ``(time_s, drive_angle_rad, x_rad)`` of the steady forced part (from the
    ``DEFAULT_TRANSIENT_PERIODS``-th period after the ramp), ``x`` the DTE with the run's baseline
    STE profile removed; computed once for both contact-stiffness estimates (the profile is a sum
    of some 80 harmonics per sample)."""
    out = {}
    for a in analyses:
        t = a.run.time_s
        sel = (t >= a.run.forcing_start_s + dte.DEFAULT_TRANSIENT_PERIODS / a.run.rotation_hz) & (t <= a.run.end_s)
        th1 = a.run.drive_angle_rad[sel]
        out[a.run.id] = (t[sel], th1, a.dte_rad[sel] - a.tooth(th1))
    return out


def _contact_stiffness(analyses: list[RunAnalysis], rig: GearRig, steady: dict) -> identify.ContactStiffnessFit | None:
    """``identify.contact_stiffness_from_forced_contact`` over the forced runs that stayed in contact.

    A run qualifies when every steady forced period's disconnection amplitude is under
    ``CONTACT_RUN_MAX_AMPLITUDE`` of the backlash (at least 4 periods) and its excursions off the
    flank exceed the baseline's by at most ``CONTACT_SEPARATION_MAX_COUNTS`` encoder counts
    (:func:`identify.separation_excess_rad`: micro-separations too brief for the amplitude); its
    window is the steady forced part, the run's own baseline STE profile removed from the DTE.
    Runs at the median rotation rate only.  Measured (session 5, amplitude threshold alone): the
    simulated rig 259.0 N m/rad (true 259.3) and 244 with tooth errors; the foreign rig 1.18e4
    (true 1e4), 257 (true 259.3), and 1.0-3.0e3 with its tooth errors, from the runs nearest the
    rattle onset (micro-separations: 392-1090 N m/rad each), which the separation test now drops.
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
        th1_b = a.run.drive_angle_rad[base]
        excess = identify.separation_excess_rad(-(a.dte_rad[base] - a.tooth(th1_b)), t_s, -x_s, a.run.rotation_hz)
        if excess > CONTACT_SEPARATION_MAX_COUNTS * rig.encoder_resolution_rad:
            continue
        windows.append((t_s, th1_s, x_s))
    if len(windows) < 2:
        return None
    return identify.contact_stiffness_from_forced_contact(windows, omega, rig.driven_inertia_kgm2,
                                                          rig.damping_nms_per_rad)


# The impacts' stiffness replaces the assumed one only when it is more than this factor away: it is
# an estimate with systematic errors of its own (a drive that yields within the impact shares the
# penetration: 527 against the true 259.3 N m/rad on the project's simulated rig; sampling at 1 kHz
# misses the peak of a 1.6 ms impact; the contact damping ratio is the model's, not measured).
IMPACT_CONTRADICTS_FACTOR = 3.0


def _impact_stiffness(analyses: list[RunAnalysis], rig: GearRig, choices: ModelChoices,
                      steady: dict) -> identify.ImpactStiffnessFit | None:
    """``identify.contact_stiffness_from_impacts`` over the re-mesh impacts of all steady forced parts.

    The DTE with each run's baseline STE profile removed; a flight must reach
    ``max(3 counts, 3 % of the backlash)`` below the flank.  The damping ratio is the model's
    contact's, ``c_c / (2 sqrt(k I))``.  Measured (session 6, ``docs/discrepancy.md``): the foreign
    simulator's ideal drive with 259.3 N m/rad: 268; its 1e4 N m/rad: at least 9.6e3 (seed rig,
    40,000 counts) and 5.6e3 (variant, 20,000 counts), resolution-limited; the project's simulated
    rigs (259.3, a drive that yields): 527 (seed rig) and 388 (third rig), within the factor.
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


def _analyse_runs(runs, rig, choices, n_steady_periods, progress, identify_contact=True) -> DiscrepancyResult:
    choices = choices or ModelChoices()
    notes: list[str] = []
    total = len(runs)

    def tick(stage, i, n):
        if progress is not None:
            progress(stage, i, n)

    analyses = []
    for i, r in enumerate(runs):
        analyses.append(analyse_run(r, rig))
        tick("identify", i + 1, total)
    steady = _steady_forced_residuals(analyses) if identify_contact else {}
    contact = _contact_stiffness(analyses, rig, steady) if identify_contact else None
    impact = _impact_stiffness(analyses, rig, choices, steady) if identify_contact else None
    impact_used = False
    k0 = choices.contact_stiffness_nm_per_rad
    if contact is not None and contact.stiffness_nm_per_rad is None and impact is not None and (
            impact.stiffness_nm_per_rad > contact.stiffness_lower_bound_nm_per_rad):
        # both are lower bounds of a stiff contact (a deflection under 3 standard errors; an impact penetration
        # under 2 counts): the larger is the tighter (foreign simulator, 1e4 N m/rad: forced contact at least
        # 2.5-5.3e3, impacts 7.1-10.0e3 on 7 sets)
        impact_used = True
        choices = choices.with_contact_stiffness(impact.stiffness_nm_per_rad)
        notes.append(f"contact stiffness at least {contact.stiffness_lower_bound_nm_per_rad:.4g} N m/rad in "
                     f"{contact.n_runs} forced runs that stayed in contact (the deflection is under 3 standard errors) "
                     f"and {_impact_text(impact)}; the model and the boundary correction use the larger (the seed's "
                     f"assumption: {k0:.4g})")
    elif contact is not None:
        k_used = contact.stiffness_nm_per_rad or contact.stiffness_lower_bound_nm_per_rad
        choices = choices.with_contact_stiffness(k_used)  # the assumed contact's damping ratio kept
        notes.append(f"contact stiffness {'measured' if contact.stiffness_nm_per_rad else 'at least'} "
                     f"{k_used:.4g} N m/rad in {contact.n_runs} forced runs that stayed in contact (the seed's "
                     f"assumption: {k0:.4g}); the model and the boundary correction use it")
    elif impact is not None and (impact.stiffness_nm_per_rad > IMPACT_CONTRADICTS_FACTOR * k0 or (
            impact.stiffness_nm_per_rad < k0 / IMPACT_CONTRADICTS_FACTOR and not impact.resolution_limited)):
        impact_used = True
        choices = choices.with_contact_stiffness(impact.stiffness_nm_per_rad)
        notes.append(f"contact stiffness {_impact_text(impact)}, more than {IMPACT_CONTRADICTS_FACTOR:g}x from the seed's assumption {k0:.4g} and no forced run "
                     "stayed in contact to measure it; the model and the boundary correction use it")
    folds = _folds(analyses)
    inertia = rig.driven_inertia_kgm2
    omega = float(np.median([a.run.rotation_hz for a in analyses]))
    a_nom = rig.damping_nms_per_rad / inertia

    def predict_all(stage: str, make: Callable[[RunAnalysis, int], RunModelInputs]) -> dict:
        out = {}
        for i, a in enumerate(analyses):
            out[a.run.id] = predict_run(make(a, folds[a.run.id]), n_steady_periods=n_steady_periods)
            tick(stage, i + 1, total)
        return out

    # all runs' flights, and the gravity to hold their fits at (None: fitted), for every free-flight fit below
    flights_all = [fl for a in analyses for fl in a.flights]
    hold_all = _gravity_hold(flights_all, rig, choices)
    ff_all = identify.identify_free_flight(flights_all, gravity_fixed=hold_all)  # gravity's phase here, drags below
    if ff_all is not None and ff_all.gravity_held:
        notes.append(f"the free flights cover a narrow range of drive angles (concentration "
                     f"{identify.flight_angle_concentration(flights_all):.2f}, runs at "
                     "few forcing phases): gravity cannot be told from a constant drag there and is held at the rig "
                     "file's in the free-flight fits")
    gravity = _gravity_registration(ff_all, rig, choices)
    if gravity.source == "free flight":
        for a in analyses:
            a.gravity_phase_rad = gravity.measured_phase_rad
        where = (f"{gravity.geometry_phase_rad:.3f} rad from the rig geometry" if gravity.geometry_phase_rad is not None
                 else "the alignment Psi not given")
        notes.append(f"the driven gear's gravity term is placed where free flight measures it: phase "
                     f"{gravity.measured_phase_rad:.3f} +- {gravity.measured_phase_sigma_rad:.3f} rad ({where}), "
                     f"amplitude {gravity.measured_amplitude_rad_per_s2:.3g} +- "
                     f"{gravity.measured_amplitude_sigma_rad_per_s2:.2g} rad/s^2 (rig file m g E2 / I: "
                     f"{gravity.rig_file_amplitude_rad_per_s2:.3g}); the models use the rig file's amplitude")
    baseline = predict_all("baseline model", lambda a, f: _inputs(a, rig, choices))
    back_flank, varied = _back_flank(analyses, rig, choices, baseline,
                                     lambda inp: predict_run(inp, n_steady_periods=n_steady_periods),
                                     lambda i, n: tick("back flank", i, n))
    if back_flank.used:
        for a in analyses:
            a.backlash_variation = (back_flank.amplitude_rad, backlash_time_phase(rig, a))
        baseline.update(varied)
    err_base = _rms_error(baseline, analyses)

    # ---- cross-run parameters per training fold -------------------------------------------
    by_fold = {f: [a for a in analyses if folds[a.run.id] != f] for f in (0, 1)}  # training set for fold f
    flights_fold = {f: [fl for a in by_fold[f] for fl in a.flights] for f in (0, 1)}
    hold_fold = {f: _gravity_hold(flights_fold[f], rig, choices) for f in (0, 1)}
    ff_fold = {f: identify.identify_free_flight(flights_fold[f], gravity_fixed=hold_fold[f]) for f in (0, 1)}
    ratio_all, ratio_sd = _mean_ratio(analyses)
    ratio_fold = {f: _mean_ratio(by_fold[f])[0] for f in (0, 1)}
    if min((a.min_driven_speed_rad_per_s for a in analyses), default=1.0) <= 0:
        notes.append("the driven shaft reverses in some runs: the Coulomb term is not a constant drag there")

    candidates: dict[str, CandidateResult] = {}

    # damping and dry friction -----------------------------------------------------------------
    # Preferred evidence: the driven gear's free flight during disconnections (a physical
    # measurement that does not look at amplitudes).  When there is too little of it (the effect
    # itself may suppress rattle everywhere), the parameter is fitted to the training fold's
    # amplitudes instead, and the evidence says so.
    drag = a_nom * TWO_PI * omega

    def ff_usable(ff) -> bool:
        # a negative c/I is not a damping: a fit that finds one (few flights of one run, say) is degenerate,
        # whatever its standard error says
        return ff is not None and ff.n_segments >= 8 and ff.a_sigma < 0.02 * a_nom and ff.a_per_s > 0

    def amplitude_fit(make: Callable[[RunAnalysis, float], RunModelInputs], train: list[RunAnalysis],
                      lo: float, hi: float, nominal: float) -> tuple[float, str | None]:
        """1-D coarse-to-fine search of the training error; ties go to the value nearest nominal.

        Returns the value and ``"lower"`` / ``"upper"`` when the amplitudes only bound it, else None."""
        def err(v: float) -> float:
            e = [_clip(predict_mean_fast(make(a, v)), rig.backlash_rad) - _clip(a.mean_amplitude_rad, rig.backlash_rad)
                 for a in train if math.isfinite(a.mean_amplitude_rad)]
            return float(np.sqrt(np.mean(np.square(e)))) if e else float("inf")

        grid = np.linspace(lo, hi, 13)
        bound = None
        for it in range(2):
            errs = np.array([err(v) for v in grid])
            best = errs.min()
            near = grid[errs <= best * 1.02 + 1e-7]
            v0 = float(near[np.argmin(np.abs(near - nominal))])
            if it == 0 and v0 != nominal:
                # the error as flat as at the best all the way to the range's end away from nominal:
                # the data bound the parameter (e.g. every training run suppressed) but do not fix it
                far = float(hi if v0 > nominal else lo)
                if float(errs[np.argmin(np.abs(grid - far))]) <= best * 1.02 + 1e-7 and abs(far - v0) > 0:
                    bound = "lower" if v0 > nominal else "upper"
            step = grid[1] - grid[0]
            grid = np.linspace(max(lo, v0 - step), min(hi, v0 + step), 9)
        return v0, bound

    def damped(a: RunAnalysis, c_nms: float) -> RunModelInputs:
        return replace(_inputs(a, rig, choices), damping_nms_per_rad=c_nms)

    def rubbed(a: RunAnalysis, t_nm: float) -> RunModelInputs:
        return replace(_inputs(a, rig, choices), friction_nm=t_nm)

    c_nom = rig.damping_nms_per_rad
    if ff_usable(ff_all):
        ratio = ff_all.a_per_s / a_nom
        sig_d = abs(ff_all.a_per_s - a_nom) > max(4 * ff_all.a_sigma, 0.05 * a_nom)
        # floor 2 % of the viscous drag at the gross speed: without friction the free-flight dry term
        # stayed within 0.64 % of it (16 sets without friction on four rigs, two simulators; session 5)
        sig_f = ff_all.b_rad_per_s2 > max(4 * ff_all.b_sigma, FREE_FLIGHT_FRICTION_FLOOR * drag)
        c_all, t_all = ff_all.a_per_s * inertia, max(ff_all.b_rad_per_s2, 0.0) * inertia
        ev_d = (f"free flight over {ff_all.n_segments} disconnections ({ff_all.n_samples} samples, driven speed "
                f"{ff_all.speed_range_rad_per_s[0]:.2f}-{ff_all.speed_range_rad_per_s[1]:.2f} rad/s): "
                f"c/I = {ff_all.a_per_s:.4f} +- {ff_all.a_sigma:.4f} 1/s against {a_nom:.4f} from the rig file "
                f"(ratio {ratio:.3f})")
        ev_f = (f"free flight: dry deceleration T_f/I = {ff_all.b_rad_per_s2:.3f} +- {ff_all.b_sigma:.3f} "
                f"rad/s^2 (viscous drag at the gross speed: {drag:.2f} rad/s^2)")
        c_sigma, t_sigma = ff_all.a_sigma * inertia, ff_all.b_sigma * inertia
        c_bound = t_bound = None  # measured in free flight
    else:
        n_seg = 0 if ff_all is None else ff_all.n_segments
        notes.append(f"only {n_seg} free-flight segments: damping and friction are fitted to the amplitudes of the "
                     "training fold instead of measured in free flight, and cannot be told apart well")
        c_all, c_bound = amplitude_fit(damped, analyses, 0.5 * c_nom, 2.0 * c_nom, c_nom)
        t_all, t_bound = amplitude_fit(rubbed, analyses, 0.0, 0.5 * drag * inertia, 0.0)
        sig_d = abs(c_all / c_nom - 1.0) > 0.05
        sig_f = t_all > 0.03 * drag * inertia
        ev_d = (f"no usable free flight ({n_seg} segments); damping fitted to the amplitudes: {c_all:.5f} N m s/rad "
                f"against {c_nom:.5f} in the rig file (ratio {c_all / c_nom:.3f})")
        ev_f = (f"no usable free flight ({n_seg} segments); friction fitted to the amplitudes: {t_all:.2e} N m "
                f"(viscous drag at the gross speed {drag * inertia:.2e} N m)")
        for what, b_, unit_v in (("damping", c_bound, f"{c_all:.5f} N m s/rad"),
                                 ("friction", t_bound, f"{t_all:.2e} N m")):
            if b_ is not None:
                text = (f" - a {b_} bound, not a measurement: the amplitudes fit equally well "
                        f"{'above' if b_ == 'lower' else 'below'} it up to the end of the searched range")
                if what == "damping":
                    ev_d += text
                else:
                    ev_f += text
                notes.append(f"the {what} fitted to the amplitudes ({unit_v}) is a {b_} bound: the amplitudes fit "
                             f"equally well {'above' if b_ == 'lower' else 'below'} it (e.g. when the effect suppresses "
                             "the rattle of every run)")
        c_sigma = t_sigma = float("nan")

    # Too few flights to separate a and b jointly can still say which one drag explains them
    # (identify.compare_drag_hypotheses: damping alone, or dry friction with the rig file's damping).
    # When the amplitudes alone cannot tell the two apart (both significant), that decides, and the
    # favoured parameter is the free-flight one (a direct measurement) instead of the amplitude fit.
    drag_pref: str | None = None
    hyp_fold: dict[int, identify.DragHypotheses | None] = {}
    hyp_memo: list = []

    def drag_hypotheses() -> identify.DragHypotheses | None:
        """identify.compare_drag_hypotheses over all runs' flights (computed once, used twice)."""
        if not hyp_memo:
            hyp_memo.append(identify.compare_drag_hypotheses(flights_all, a_nom, gravity_fixed=hold_all))
        return hyp_memo[0]

    if not ff_usable(ff_all) and sig_d and sig_f:
        hyp = drag_hypotheses()
        drag_pref = hyp.preferred() if hyp is not None else None
        if hyp is not None:
            text = (f"; the {hyp.n_segments} free flights, fitted with one drag at a time: damping alone c/I = "
                    f"{hyp.a_damping_only_per_s:.4f} 1/s, or friction alone T_f = "
                    f"{hyp.b_friction_only_rad_per_s2 * inertia:.2e} N m with the rig file's damping; friction "
                    f"fits them better by chi-square {hyp.delta_chi2:+.1f} (sign kept in {hyp.bootstrap_share:.0%} of "
                    f"bootstrap resamples of the segments)")
            ev_d += text
            ev_f += text
        if drag_pref is not None and (hyp.delta_chi2 ** 2 < 81.0 or hyp.bootstrap_share < 0.95):
            notes.append(f"the free flights' preference between damping and friction is weak (chi-square "
                         f"{hyp.delta_chi2:+.1f}, sign kept in {hyp.bootstrap_share:.0%} of bootstrap resamples)")
        if drag_pref == "coulomb_friction":
            sig_d = False
            t_all = max(hyp.b_friction_only_rad_per_s2, 0.0) * inertia
            ev_f += f" -> friction, {t_all:.2e} N m from the free flights"
            notes.append("damping and friction both explain the amplitudes; the few free flights favour dry friction "
                         "(the deceleration is offset, not scaled with the speed): friction is taken from them")
        elif drag_pref == "damping":
            sig_f = False
            c_all = hyp.a_damping_only_per_s * inertia
            ev_d += f" -> damping, {c_all:.5f} N m s/rad from the free flights"
            notes.append("damping and friction both explain the amplitudes; the few free flights favour viscous damping "
                         "(the deceleration scales with the speed): damping is taken from them")
        if drag_pref is not None:
            hyp_fold = {f: identify.compare_drag_hypotheses(flights_fold[f], a_nom, gravity_fixed=hold_fold[f])
                        for f in (0, 1)}

    def fold_damping(f: int) -> float:
        ff = ff_fold[f]
        if ff_usable(ff_all) and ff_usable(ff):
            return ff.a_per_s * inertia
        if drag_pref == "damping" and hyp_fold.get(f) is not None and hyp_fold[f].a_damping_only_per_s > 0:
            return hyp_fold[f].a_damping_only_per_s * inertia
        return amplitude_fit(damped, by_fold[f], 0.5 * c_nom, 2.0 * c_nom, c_nom)[0]

    # Friction with the rig file's damping where free flight does not contradict that damping
    # (identify.friction_at_fixed_damping): the joint fit's b pairs with the joint a, the model
    # uses the rig file's; the joint one stays where damping is off as well.
    friction_fixed_a = ff_usable(ff_all) and sig_f and not sig_d
    if friction_fixed_a:
        fixed = identify.friction_at_fixed_damping(flights_all, a_nom, gravity_fixed=hold_all)
        if fixed is not None:
            t_all, t_sigma = max(fixed[0], 0.0) * inertia, fixed[1] * inertia
            ev_f += (f"; with c/I held at the rig file's {a_nom:.4f} 1/s (free flight does not contradict it): "
                     f"T_f/I = {fixed[0]:.3f} +- {fixed[1]:.3f} rad/s^2 -> {t_all:.2e} N m")
        else:
            friction_fixed_a = False

    def fold_friction(f: int) -> float:
        ff = ff_fold[f]
        if friction_fixed_a and ff_usable(ff):
            fixed_f = identify.friction_at_fixed_damping(flights_fold[f], a_nom, n_bootstrap=0,
                                                         gravity_fixed=hold_fold[f])
            if fixed_f is not None:
                return max(fixed_f[0], 0.0) * inertia
        if ff_usable(ff_all) and ff_usable(ff):
            return max(ff.b_rad_per_s2, 0.0) * inertia
        if drag_pref == "coulomb_friction" and hyp_fold.get(f) is not None:
            return max(hyp_fold[f].b_friction_only_rad_per_s2, 0.0) * inertia
        return amplitude_fit(rubbed, by_fold[f], 0.0, 0.5 * drag * inertia, 0.0)[0]

    c_fold = {f: fold_damping(f) for f in (0, 1)} if sig_d else {f: c_nom for f in (0, 1)}
    t_fold = {f: fold_friction(f) for f in (0, 1)} if sig_f else {f: 0.0 for f in (0, 1)}
    cand = CandidateResult("damping", {
        "damping_nms_per_rad": c_all,
        "damping_sigma_nms_per_rad": c_sigma,
        "damping_amplitude_fit_bound": c_bound if drag_pref != "damping" else None,
        "rig_file_damping_nms_per_rad": c_nom,
        "delta": c_all / (inertia * omega),
    }, sig_d, ev_d)
    cand.predictions = predict_all("candidate damping", lambda a, f: damped(a, c_fold[f]))
    candidates["damping"] = cand
    cand_f = CandidateResult("coulomb_friction", {"friction_torque_nm": t_all, "friction_sigma_nm": t_sigma,
                                                 "friction_amplitude_fit_bound":
                                                     t_bound if drag_pref != "coulomb_friction" else None},
                             sig_f, ev_f)
    cand_f.predictions = predict_all("candidate friction", lambda a, f: rubbed(a, t_fold[f]))
    candidates["coulomb_friction"] = cand_f

    # servo tracking -----------------------------------------------------------------------
    off = abs(ratio_all - 1.0)
    sig_s = off > max(4 * ratio_sd if math.isfinite(ratio_sd) else 0.0, 0.005)
    cand_s = CandidateResult("servo_tracking", {
        "drive_tracking_gain": abs(ratio_all),
        "drive_tracking_lag_rad": float(-np.angle(ratio_all)),
        "drive_tracking_ratio_sigma": ratio_sd,
    }, sig_s, (f"achieved/commanded drive fluctuation at the rotation frequency: gain {abs(ratio_all):.4f}, "
               f"lag {-np.angle(ratio_all):.4f} rad (standard error {ratio_sd:.1e}) over {len(analyses)} runs"))
    cand_s.predictions = predict_all("candidate servo", lambda a, f: replace(
        _inputs(a, rig, choices), drive=DriveMotion((complex(ratio_fold[f] * a.run.eps_rad * np.exp(1j * a.run.phase_rad)),))))
    candidates["servo_tracking"] = cand_s

    # tooth errors -------------------------------------------------------------------------
    sigmas = np.array([a.tooth.significance_sigma for a in analyses])
    rms = np.array([a.tooth.rms_debiased_rad for a in analyses])
    floor_t = tooth_error_floor_rad(rig)  # the quantisation pattern's floor
    sig_t = bool(np.median(sigmas) > TOOTH_FLANK_MIN_SIGMA and np.median(rms) > floor_t)
    k_peak = []
    for a in analyses:
        spec = a.tooth.amplitude_spectrum()
        k_peak.append(int(a.tooth.harmonics[int(np.argmax(spec))]) if spec.size else 0)
    cand_t = CandidateResult("tooth_errors", {
        "tooth_error_rms_rad": float(np.median(rms)),
        "strongest_harmonic_per_rev": int(np.median(k_peak)) if k_peak else 0,
        "teeth": rig.teeth,
    }, sig_t, (f"baseline STE beyond the eccentricity sinusoid: median RMS {np.median(rms):.2e} rad (noise "
               f"{np.median([a.tooth.noise_rms_rad for a in analyses]):.1e} rad per sample), chi-square "
               f"{np.median(sigmas):.1f} sigma above noise, strongest at harmonic {int(np.median(k_peak)) if k_peak else 0}"
               f" per revolution ({rig.teeth} teeth)"))

    # The extension (docs/discrepancy.md, "tooth errors"): the STE profile measured in the unforced
    # baselines, pooled over runs (registered by each run's eccentricity phase), as the contact
    # boundary, in a model whose drive yields to the mesh (compliant_drive: the drive an inertia on
    # its servo, its dynamic stiffness fitted to the baselines' tooth harmonics).  The boundary is
    # corrected for what the baseline measures through: G = Y - T / Kc, T the mesh torque from the
    # driven gear's measured motion.  Nothing is fitted to the amplitudes, so the held-out score
    # needs no training fold.  When the drive's response cannot be identified (too few harmonics
    # with a measured drive motion: a drive that does not yield) the earlier 1-DOF extension is
    # used: the profile corrected for the contact alone, at its measured scale (beta = 1) unless
    # another beta of the grid is clearly better on the training fold (fit_unless_default_holds).
    # Measured on the foreign simulator's ideal drive (wide sweep, 4 seeds): beta fitted freely
    # chose 0.5 on a fold in 3 of 4 and gave held-out gains 0.67/0.16/0.13/0.46; beta = 1
    # 0.67/0.50/0.53/0.53.  The paper's Eq. 67 (contact-loss
    # velocity V, S = 0, V fitted per fold) is scored alongside as an alternative.
    # Measured on the simulated rig: the 1-DOF model with the *true* profile mispredicts as badly as
    # the baseline (2.6 against 2.6 mrad RMS on seed 101); the held-out gain over 8 seeds went from
    # median 0.36 (min 0.05) with the 1-DOF extension to 0.53 (min 0.14), and to 0.575 (min 0.317)
    # predicting each run as the mean over boundaries within the identified one's uncertainty
    # (compliant_drive.predict_run_compliant_ensemble).
    rms_med = float(np.median(rms))
    v_scale = rms_med * TWO_PI * rig.teeth * omega
    contact_k = choices.contact_stiffness_nm_per_rad  # the baseline model's compliant contact (validated > 0)
    bp = _baseline_profiles(analyses, rig)
    pooled, pool_sigma, pool_corr = bp.pooled, bp.consistency_sigma, bp.correlation
    # the drive yields to the mesh at the tooth frequencies (compliant_drive): identified from the
    # baselines, it replaces the 1-DOF model's displacement-source drive in the extension
    compliance = {a.run.id: bp.compliance.get(round(a.run.rotation_hz, 6)) for a in analyses}
    use_compliant = all(c is not None for c in compliance.values())
    boundary_raw = {a.run.id: _contact_boundary(bp.relative[a.run.id], bp.drive[a.run.id], a.run.rotation_hz, rig,
                                                choices, use_compliant) for a in analyses}
    noise_power = _boundary_noise_power(analyses, rig, choices, bp, boundary_raw, use_compliant)
    # the boundary's two measurements (_forced_contact_boundary): the baselines' and the forced runs'
    # contact phases; which one predicts a held-out fold is decided on its training fold (below)
    boundaries = {"baseline": {a.run.id: identify.denoised_profile(boundary_raw[a.run.id], noise_power[a.run.id])
                               for a in analyses}}
    harmonics = max((boundary_raw[a.run.id].harmonics for a in analyses), key=len)
    forced_contact_skipped = (_forced_contact_wanted(analyses, rig, use_compliant,
                                                     int(harmonics.max()) if harmonics.size else 0) if sig_t else
                              "no tooth errors beyond the detection limit")
    forced_contact = (None if forced_contact_skipped else  # tried with the compliant drive only
                      _forced_contact_boundary(analyses, rig, choices, harmonics, next(iter(compliance.values()))))
    if forced_contact is not None:
        boundaries["forced_contact"] = {
            a.run.id: identify.denoised_profile(identify.rotated_profile(forced_contact.profile, a.fit.phase_rad),
                                                forced_contact.noise_power_rad2) for a in analyses}
    boundary_source = {0: "baseline", 1: "baseline"}
    boundary = boundaries["baseline"]

    def with_profile_of(source: str):
        def make(a: RunAnalysis, beta: float) -> RunModelInputs:
            return replace(_inputs(a, rig, choices),
                           tooth_profile=identify.scaled_profile(boundaries[source][a.run.id], beta))
        return make

    def with_sv(a: RunAnalysis, sv: tuple[float, float]) -> RunModelInputs:
        return replace(_inputs(a, rig, choices), contact_law="impact", loss_perturbation=sv)

    index = {a.run.id: i for i, a in enumerate(analyses)}
    fold_rows = {f: [index[a.run.id] for a in by_fold[f]] for f in (0, 1)}  # training rows for test fold f

    def signed_error(predicted_rad: float, a: RunAnalysis) -> float:
        """Predicted minus measured run amplitude, both clipped as in the scores."""
        return _clip(predicted_rad, rig.backlash_rad) - _clip(a.mean_amplitude_rad, rig.backlash_rad)

    def error_matrix(make, grid, stage) -> np.ndarray:
        """Signed errors (runs x grid) of the fast prediction (NaN: unusable run)."""
        out = np.full((len(analyses), len(grid)), np.nan)
        for k, v in enumerate(grid):
            for i, a in enumerate(analyses):
                if math.isfinite(a.mean_amplitude_rad):
                    out[i, k] = signed_error(predict_mean_fast(make(a, v)), a)
            tick(stage, k + 1, len(grid))
        return out

    def fit_per_fold(errors: np.ndarray, grid):
        """The grid value minimising the training fold's error, per test fold, and on all runs."""
        chosen = {f: grid[loo_fit_error(errors, fold_rows[f])[1]] for f in (0, 1)}
        return chosen, grid[loo_fit_error(errors, range(len(analyses)))[1]]

    def fit_unless_default_holds(errors: np.ndarray, grid, default):
        """Like fit_per_fold, but the physical ``default`` is kept unless the fitted value's
        leave-one-out squared errors on the training rows are lower than the default's by more than
        two standard errors of the paired difference (clearly_better)."""
        j0 = list(grid).index(default)

        def choose(rows) -> tuple[float, bool]:
            _, j, sq_fit = loo_fit_error(errors, rows, per_run=True)
            _, _, sq_default = loo_fit_error(errors[:, [j0]], rows, per_run=True)
            fitted = j != j0 and clearly_better(sq_default, sq_fit)
            return (grid[j] if fitted else default), fitted

        per_fold = {f: choose(fold_rows[f]) for f in (0, 1)}
        return ({f: v for f, (v, _) in per_fold.items()}, {f: fit for f, (_, fit) in per_fold.items()},
                choose(range(len(analyses)))[0])

    source_text = ""
    if sig_t and len(boundaries) > 1:
        # one prediction per run and boundary (one member, BOUNDARY_SOURCE_PERIODS steady periods): the
        # boundary with the lower RMS error on a fold's training runs predicts that fold
        from .compliant_drive import predict_run_compliant

        quick = {}
        for src, bnd in boundaries.items():
            err = np.full(len(analyses), np.nan)
            for i, a in enumerate(analyses):
                if not math.isfinite(a.mean_amplitude_rad):
                    continue
                # (tried only with the compliant drive: _forced_contact_wanted)
                inp = replace(_inputs(a, rig, choices), tooth_profile=bnd[a.run.id])
                amp = predict_run_compliant(inp, compliance[a.run.id],
                                            n_steady_periods=BOUNDARY_SOURCE_PERIODS).mean_amplitude_rad
                err[i] = signed_error(amp, a)
                tick(f"tooth errors: {src.replace('_', ' ')} boundary", i + 1, total)
            quick[src] = err
        texts = []
        for f in (0, 1):
            rows = fold_rows[f]
            rms_src = {src: float(np.sqrt(np.nanmean(e[rows] ** 2))) if np.isfinite(e[rows]).any() else float("inf")
                       for src, e in quick.items()}
            boundary_source[f] = min(rms_src, key=lambda k_: (rms_src[k_], k_ != "baseline"))
            texts.append(f"fold {f}: baseline {1e3 * rms_src['baseline']:.2f}, forced contact "
                         f"{1e3 * rms_src['forced_contact']:.2f} mrad -> {boundary_source[f].replace('_', ' ')}")
        source_text = "; ".join(texts)
    # the boundary the report quotes: the one both folds use, else the baselines'
    quoted_source = boundary_source[0] if boundary_source[0] == boundary_source[1] else "baseline"
    boundary = boundaries[quoted_source]

    beta_fold: dict[int, float] = {}
    beta_fitted: dict[int, bool] = {}
    sv_fold: dict[int, tuple[float, float]] = {}
    compliant_pred: dict | None = None
    if sig_t:
        corr_med = float(np.median(pool_corr)) if pool_corr.size else float("nan")
        source = ("the STE profile pooled over all runs' baselines (registered by each run's eccentricity phase; "
                  f"each run's own profile correlates {corr_med:.2f} with it, median)" if pooled else
                  "each run's own baseline STE profile (the runs' profiles disagree: median correlation "
                  f"{corr_med:.2f} with the pooled one, not pooled)")
        boundary_rms = float(np.median([boundary[a.run.id].rms_rad for a in analyses]))
        # The identified tooth error is the boundary's RMS: the static transmission error with the
        # contact's (and the drive's) deflection under the mesh torque taken out.  The baseline STE
        # itself also holds the dynamic response to it, which grows as the tooth frequency nears the
        # drive's resonance (measured on the simulated rig: baseline RMS +5..+22 % over 8 seeds and
        # +16 / +45 % on a 30-tooth rig at 0.8 Hz, the boundary -12..+1 % and -1 / +16 %).
        cand_t.parameters.update({
            "tooth_error_rms_rad": boundary_rms,
            "baseline_ste_rms_rad": rms_med,
            "boundary_profile_rms_rad": boundary_rms,
            "profile_source": "pooled over runs" if pooled else "each run's own baseline",
            "profile_pool_consistency_sigma": float(np.median(pool_sigma)) if pool_sigma.size else float("nan"),
            "profile_pool_correlation": corr_med,
            "boundary_source_per_fold": [boundary_source[0], boundary_source[1]],
            "boundary_source_selection": source_text or (
                f"the baselines' ({forced_contact_skipped})" if forced_contact_skipped else
                "the baselines' (the forced runs' contact phases do not determine the boundary: too few samples "
                "in contact or part of the revolution never in contact)"),
            "forced_contact_boundary": None if forced_contact is None else {
                "rms_rad": float(np.median([boundaries["forced_contact"][a.run.id].rms_rad for a in analyses])),
                "samples": forced_contact.n_samples, "runs": forced_contact.n_runs,
                "contact_share": forced_contact.contact_share,
                "residual_rms_counts": forced_contact.residual_rms_rad / rig.encoder_resolution_rad,
                "condition": forced_contact.condition},
        })
        cand_t.evidence += (f"; the static transmission error behind it (the contact boundary, the mesh's dynamic "
                            f"deflection removed): RMS {boundary_rms:.2e} rad")
        if source_text:
            cand_t.evidence += ("; the boundary measured both in the baselines and in the forced runs' contact phases "
                                f"(where the encoders dither), the one with the lower error on a fold's training runs "
                                f"predicting it ({source_text})")
        if use_compliant:
            from .compliant_drive import predict_run_compliant_ensemble

            dc = next(iter(compliance.values()))
            cand_t.parameters.update({
                "extension": "measured_ste_profile_boundary_compliant_drive",
                "drive_inertia_kgm2": dc.inertia_kgm2,
                "drive_inertia_sigma_kgm2": dc.inertia_sigma_kgm2,
                "drive_stiffness_nm_per_rad": dc.stiffness_nm_per_rad,
                "drive_damping_nms_per_rad": dc.damping_nms_per_rad,
                "drive_fit_harmonics": dc.n_harmonics,
                "drive_fit_relative_residual": dc.relative_residual,
                "contact_correction": (f"G = Y - T / (k + i w c_c) with the mesh torque T from the driven gear's measured "
                                       f"motion (k {contact_k:g} N m/rad, c_c {choices.contact_damping_nms_per_rad:g} N m s/rad)"),
                "boundary_ensemble_members": 1 + 2 * BOUNDARY_ENSEMBLE_PAIRS,
                "boundary_relative_uncertainty": BOUNDARY_RELATIVE_UNCERTAINTY,
            })
            cand_t.evidence += (f"; extension: {source} as the contact boundary (corrected for the contact's and the "
                                f"drive's deflection), and the drive as an inertia on its servo, identified from the "
                                f"baselines' tooth harmonics ({dc.n_harmonics} harmonics): J1 {dc.inertia_kgm2:.3g} kg m^2, "
                                f"Kp {dc.stiffness_nm_per_rad:.3g} N m/rad, Kd {dc.damping_nms_per_rad:.3g} N m s/rad "
                                f"(fit residual {100 * dc.relative_residual:.0f} %); each run predicted as the mean over the identified "
                                f"boundary and {2 * BOUNDARY_ENSEMBLE_PAIRS} boundaries within its uncertainty "
                                f"({100 * BOUNDARY_RELATIVE_UNCERTAINTY:.0f} % per harmonic); nothing fitted to amplitudes")
            # every run under each boundary some fold uses (the training runs of a fold are predicted with
            # its boundary where they enter the Eq. 67 comparison)
            compliant_by_source: dict[str, dict] = {}
            for src in sorted(set(boundary_source.values())):
                compliant_by_source[src] = {}
                for i, a in enumerate(analyses):
                    compliant_by_source[src][a.run.id] = predict_run_compliant_ensemble(
                        replace(_inputs(a, rig, choices), tooth_profile=boundaries[src][a.run.id]), compliance[a.run.id],
                        n_steady_periods=n_steady_periods)
                    tick("candidate tooth errors", i + 1, total)
            compliant_pred = {a.run.id: compliant_by_source[boundary_source[folds[a.run.id]]][a.run.id] for a in analyses}
        else:
            beta_grid = list(TOOTH_PROFILE_SCALES)
            # the baselines' boundary (the forced runs' contact phases are tried with the compliant drive only)
            beta_errors = error_matrix(with_profile_of("baseline"), beta_grid, "candidate tooth errors (fit)")
            beta_fold, beta_fitted, beta_all = fit_unless_default_holds(beta_errors, beta_grid, 1.0)
            cand_t.parameters.update({
                "extension": "measured_ste_profile_boundary",
                "profile_scale": beta_all,
                "profile_scale_per_fold": [beta_fold[0], beta_fold[1]],
                "profile_scale_fitted_per_fold": [beta_fitted[0], beta_fitted[1]],
                "contact_correction": f"inverse of the model's contact (k {contact_k:g} N m/rad, c_c {choices.contact_damping_nms_per_rad:g} N m s/rad)",
                "boundary_ensemble_members": 1 + 2 * BOUNDARY_ENSEMBLE_PAIRS,
                "boundary_relative_uncertainty": BOUNDARY_RELATIVE_UNCERTAINTY,
            })
            cand_t.evidence += (f"; extension: {source} as the contact boundary, corrected for the "
                                "model's contact deflection, scaled by " + ", ".join(
                                    f"{beta_fold[f]:g} (fold {f}, {'fitted on the other fold' if beta_fitted[f] else 'as measured'})"
                                    for f in (0, 1)) + " (a scale other than 1 only where it is clearly better on the "
                                "training fold; the drive's response to the mesh could not be identified from the baselines); each "
                                f"run predicted as the mean over that boundary and {2 * BOUNDARY_ENSEMBLE_PAIRS} within "
                                f"its uncertainty ({100 * BOUNDARY_RELATIVE_UNCERTAINTY:.0f} % per harmonic)")
        # the paper's Eq. 67 as the alternative (one parameter, S = 0: with a handful of informative runs
        # per fold a two-parameter (S, V) grid over-fitted)
        v_grid = [(0.0, -v_ * v_scale) for v_ in (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0)]
        sv_errors = error_matrix(with_sv, v_grid, "alternative Eq. 67 (fit)")
        sv_fold, sv_all = fit_per_fold(sv_errors, v_grid)
        cand_t.parameters.update({"eq67_alternative_s_rad": sv_all[0], "eq67_alternative_v_rad_per_s": sv_all[1]})

    def tooth_inputs(a: RunAnalysis, f: int) -> RunModelInputs:
        if f in beta_fold:
            return with_profile_of(boundary_source[f])(a, beta_fold[f])
        return _inputs(a, rig, choices)

    if compliant_pred is not None:
        profile_pred = compliant_pred
    else:  # the 1-DOF extension, likewise averaged over the boundary's uncertainty
        profile_pred = {}
        for i, a in enumerate(analyses):
            profile_pred[a.run.id] = mean_over_boundary_uncertainty(
                lambda inp: predict_run(inp, n_steady_periods=n_steady_periods), tooth_inputs(a, folds[a.run.id]))
            tick("candidate tooth errors", i + 1, total)
    cand_t.predictions = profile_pred
    candidates["tooth_errors"] = cand_t
    if sv_fold:
        alt = predict_all("alternative Eq. 67", lambda a, f: with_sv(a, sv_fold[f]))
        alt_err = _rms_error(alt, analyses)
        alt_score = 1.0 - alt_err / err_base if err_base > 0 else 0.0
        cand_t.parameters["eq67_alternative_score"] = alt_score
        cand_t.evidence += ("; the paper's Eq. 67 alternative (contact-loss velocity V per fold: "
                            + ", ".join(f"{sv_fold[f][1]:+.4f} rad/s" for f in (0, 1))
                            + f") scores {alt_score:.2f} on the same held-out runs")
        # Which extension predicts each held-out fold is decided on its training fold alone: the
        # profile extension (the measured physics; it fits nothing to the amplitudes, or one scale)
        # unless Eq. 67 (V fitted, so judged by its leave-one-out errors) is better on those runs
        # by more than two standard errors of the paired difference (clearly_better).
        profile_name = cand_t.parameters["extension"]
        chosen_ext, loo_text = {}, []
        for f in (0, 1):
            if compliant_pred is not None:  # the training runs under the fold's own boundary
                by_src = compliant_by_source[boundary_source[f]]
                fold_prof = np.array([[signed_error(by_src[a.run.id].mean_amplitude_rad, a)
                                       if math.isfinite(a.mean_amplitude_rad) else np.nan] for a in analyses])
            else:  # the scale's own column where it was kept as measured; leave-one-out over the grid where fitted
                fold_prof = beta_errors
                if not beta_fitted[f]:
                    fold_prof = fold_prof[:, [list(TOOTH_PROFILE_SCALES).index(beta_fold[f])]]
            e_prof, _, sq_prof = loo_fit_error(fold_prof, fold_rows[f], per_run=True)
            e_alt, _, sq_alt = loo_fit_error(sv_errors, fold_rows[f], per_run=True)
            chosen_ext[f] = "eq67_contact_loss_velocity" if clearly_better(sq_prof, sq_alt) else profile_name
            loo_text.append(f"fold {f}: profile {1e3 * e_prof:.2f}, Eq. 67 {1e3 * e_alt:.2f} mrad -> "
                            + ("Eq. 67" if chosen_ext[f] != profile_name else "profile"))
        cand_t.parameters["extension_per_fold"] = [chosen_ext[0], chosen_ext[1]]
        cand_t.parameters["extension_selection"] = ("leave-one-out RMS error on the training fold of each held-out fold; "
                                                    "Eq. 67 only where clearly better (paired, > 2 standard errors) "
                                                    "(" + "; ".join(loo_text) + ")")
        if any(chosen_ext[f] != profile_name for f in (0, 1)):
            cand_t.predictions = {a.run.id: (alt if chosen_ext[folds[a.run.id]] != profile_name else profile_pred)[a.run.id]
                                  for a in analyses}
            cand_t.parameters["profile_extension_score"] = (
                1.0 - _rms_error(profile_pred, analyses) / err_base if err_base > 0 else 0.0)
            cand_t.evidence += ("; Eq. 67 predicts a held-out fold where its leave-one-out errors on the training fold "
                                "are lower than the profile's by more than two standard errors (" + "; ".join(loo_text) + ")")

    # ---- scores and the decision ----------------------------------------------------------
    for c in candidates.values():
        c.error_rad = _rms_error(c.predictions, analyses)
        c.score = 1.0 - c.error_rad / err_base if err_base > 0 else 0.0
    candidates["tooth_errors"].direct = True  # the STE spectrum of the baseline, not the amplitudes
    candidates["servo_tracking"].direct = True  # the drive encoder against the command
    for name in ("damping", "coulomb_friction"):
        # free flight; otherwise fitted to the amplitudes (or, when the few flights decide, from them)
        candidates[name].direct = ff_usable(ff_all) or drag_pref == name
    eligible = [c for c in candidates.values() if c.significant and c.score >= MIN_GAIN]
    direct = [c for c in candidates.values() if c.significant and c.direct]
    if eligible:
        best = max(eligible, key=lambda c: c.score)
        drag_pair = {"damping", "coulomb_friction"}
        if best.name in drag_pair:
            other = candidates[(drag_pair - {best.name}).pop()]
            if other in eligible and best.score - other.score < 0.05:
                # both drags explain the held-out amplitudes about equally (e.g. a joint free-flight fit
                # that split a damping change into a viscous and a spurious dry part): the free flights
                # fitted with one drag at a time decide, when they prefer one (identify.compare_drag_hypotheses)
                hyp_all = drag_hypotheses()
                pref = hyp_all.preferred() if hyp_all is not None else None
                if pref is not None:
                    notes.append(f"damping and friction score within 0.05 ({candidates['damping'].score:.3f}, "
                                 f"{candidates['coulomb_friction'].score:.3f}); the free flights fitted with one drag "
                                 f"at a time prefer {pref} (chi-square {hyp_all.delta_chi2:+.1f} for friction, sign kept "
                                 f"in {hyp_all.bootstrap_share:.0%} of bootstrap resamples of the "
                                 f"{hyp_all.n_segments} segments)")
                    best = candidates[pref]
        cause, err_ext, gain = best.name, best.error_rad, best.score
        close = [c.name for c in eligible if c is not best and best.score - c.score < 0.05]
        if close:
            notes.append(f"{', '.join(close)} explain(s) the held-out data almost as well as {best.name} "
                         f"(scores within 0.05): the choice between them is weak")
    elif len(direct) == 1 and direct[0].score > -MIN_GAIN:
        # one effect measured directly in the data (not inferred from the amplitudes) and nothing else:
        # it is the cause even though its extension explains little of the error; say so
        best = direct[0]
        cause, err_ext, gain = best.name, best.error_rad, best.score
        notes.append(f"{best.name} is named on its direct evidence alone (the only effect measured beyond its "
                     f"detection limit); its extension explains only {best.score:.0%} of the held-out error, "
                     f"under the {MIN_GAIN:.0%} that would confirm it")
    else:
        cause, err_ext, gain = "none", err_base, 0.0
    return DiscrepancyResult(rig, choices, analyses, baseline, candidates, cause, err_base, err_ext, gain, folds,
                             ff_all, notes, contact, impact, impact_used, gravity, back_flank)
