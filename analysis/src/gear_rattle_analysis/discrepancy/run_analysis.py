"""Step 1 per run: what the data alone say about one measured run.

The eccentricity sinusoid and flank level from the baseline (the STE sinusoid of Eq. 7,
:func:`gear_rattle_analysis.dte.fit_eccentricity`), the dynamic transmission error and its
per-period disconnection amplitudes, the STE left beyond the sinusoid
(:func:`~gear_rattle_analysis.identify.tooth_error_profile`), the drive motion achieved against
the commanded Eq. 1 (:func:`~gear_rattle_analysis.identify.drive_tracking`) and the driven gear's
free flights during disconnections (:func:`~gear_rattle_analysis.identify.free_flight_segments`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import dte, identify
from ..params import GearRig, ModelChoices
from ..predict import EncoderGrid, RunModelInputs, gravity_angle_offset
from .thresholds import TOOTH_FLANK_MIN_SIGMA, TOOTH_FLOOR_COUNTS, TOOTH_FLOOR_MIN_RAD

__all__ = ["MeasuredRun", "RunAnalysis", "analyse_run", "model_inputs", "tooth_error_floor_rad",
           "tooth_errors_on_flank"]

TWO_PI = 2.0 * math.pi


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
    """What the data alone say about one run.

    ``gravity_phase_rad`` and ``backlash_variation`` are set by the loop's stages when the data
    measure them (gravity registration from free flight; the back flank following Eq. 6).
    """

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
    # and used in place of the rig geometry's (gravity.gravity_registration); None: from the geometry
    gravity_phase_rad: float | None = None
    # the run's encoders, when its angles sit on whole counts: predictions are read through them
    encoder_grid: EncoderGrid | None = None
    # the centre distance's change of the backlash, (amplitude, time phase), when the far-flank runs
    # show it (back_flank.back_flank_test); None: the seed's band of constant width
    backlash_variation: tuple[float, float] | None = None
    # the baseline STE profile at every sample, where analyse_run evaluated it (tooth_rad_at)
    tooth_run_rad: np.ndarray | None = field(default=None, repr=False)
    # the drive's deviation from uniform rotation over the baseline (its mean removed) in the tooth
    # harmonics of ``tooth``, fitted with it in one design (the drive's yield to the mesh)
    drive_tooth: identify.ToothErrorProfile | None = None

    @property
    def amplitudes_rad(self) -> np.ndarray:
        return np.array([p.amplitude_rad for p in self.periods if p.period_index >= dte.DEFAULT_TRANSIENT_PERIODS])

    def tooth_rad_at(self, samples: np.ndarray) -> np.ndarray:
        """``tooth(drive angle)`` at the run's ``samples`` (a mask or indices) [rad]: a slice of the whole
        run's values where they were evaluated (``tooth_run_rad``; the same values as evaluated on the
        part alone), else evaluated there (some 80 harmonics per sample)."""
        if self.tooth_run_rad is not None:
            return self.tooth_run_rad[samples]
        return self.tooth(self.run.drive_angle_rad[samples])


def tooth_error_floor_rad(rig: GearRig) -> float:
    """RMS under which a baseline profile is not told from quantisation: integer counts per sample are
    not white, they leave a repeatable pattern of ~0.15 counts RMS (simulated rig, no tooth errors)."""
    return max(TOOTH_FLOOR_MIN_RAD, TOOTH_FLOOR_COUNTS * rig.encoder_resolution_rad)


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
    drive_deviation = th1[base] - TWO_PI * run.rotation_hz * t[base]  # theta1's deviation from uniform rotation
    tooth, drive_tooth = identify.tooth_error_profiles(
        th1[base], [residual - residual.mean(), drive_deviation - drive_deviation.mean()], rig.teeth)
    # the amplitude is the excursion from the positive flank (0 in permanent contact): where the baseline
    # shows tooth errors that flank is the baseline's own relative angle, not the eccentricity sinusoid
    # (models with the profile are measured from their own flank likewise, predict.model_flank_rad)
    flank_profile = tooth_errors_on_flank(tooth, rig)
    tooth_rad = tooth(th1) if flank_profile else None
    exc_flank = (dte.moving_average(-(x - tooth_rad), dte.smoothing_samples(rig.sample_rate_hz))
                 if tooth_rad is not None else exc)
    periods = dte.per_period_amplitudes(t, exc_flank, run.forcing_start_s, run.rotation_hz, run.phase_rad,
                                        rig.backlash_rad, end_s=run.end_s)
    mean, se, n = dte.steady_state_mean(periods)
    steady_start = run.forcing_start_s + dte.DEFAULT_TRANSIENT_PERIODS / run.rotation_hz
    forced = (t >= steady_start) & (t <= run.end_s)
    if forced.sum() < 16:
        forced = t >= run.forcing_start_s
    tracking = identify.drive_tracking(t[forced], th1[forced], run.rotation_hz, run.eps_rad, run.phase_rad)
    flights = _free_flights(run, rig, fit, x, exc)
    drive_zero = float(np.mean(th1[base] - TWO_PI * run.rotation_hz * t[base]))
    dt = np.diff(t[forced])
    speed = np.diff(th2[forced]) / np.where(dt > 0, dt, np.nan)
    min_speed = float(np.nanpercentile(dte.moving_average(speed, 25), 0.5)) if speed.size > 50 else float("nan")
    grid = None
    if _on_counts(th1, rig.encoder_resolution_rad) and _on_counts(th2, rig.encoder_resolution_rad):
        grid = EncoderGrid(rig.encoder_resolution_rad, fit.offset_rad, fit.amplitude_rad, fit.phase_rad)
    return RunAnalysis(run, fit, dte.relative_phase(run.phase_rad, fit), periods, mean, se, n, tracking, tooth,
                       flights, drive_zero, x, min_speed, rig.half_backlash_rad, encoder_grid=grid,
                       tooth_run_rad=tooth_rad, drive_tooth=drive_tooth)


def _free_flights(run: MeasuredRun, rig: GearRig, fit: dte.EccentricityFit, x: np.ndarray,
                  exc: np.ndarray) -> list:
    """The forced part's free-flight segments as ``(time_s, driven_angle_rad, registered angle)``."""
    t, th2 = run.time_s, run.driven_angle_rad
    margin = max(8.0 * rig.encoder_resolution_rad, 5.0 * fit.residual_rms_rad, 0.02 * rig.backlash_rad)
    idx = np.nonzero(t >= run.forcing_start_s)[0]
    if not idx.size:
        return []
    i0 = idx[0]
    segs = identify.free_flight_segments(t[i0:], exc[i0:], rig.backlash_rad, margin, raw_excursion_rad=-x[i0:])
    # gravity regressors need the driven angle on a zero common to all runs: the eccentricity
    # sinusoid's phase registers the drive angle, the flank level the relative angle
    reg = fit.phase_rad + fit.offset_rad
    return [(t[i0 + a:i0 + b], th2[i0 + a:i0 + b], th2[i0 + a:i0 + b] + reg) for a, b in segs]


def _on_counts(angle_rad: np.ndarray, resolution_rad: float, tolerance_counts: float = 0.05) -> bool:
    """Whether a measured angle moves in whole encoder counts (every 97th sample checked): quantised
    data sit within rounding of them, an interpolated or filtered angle anywhere in between."""
    steps = (np.asarray(angle_rad[::97], dtype=float) - float(angle_rad[0])) / resolution_rad
    return bool(steps.size > 10 and np.max(np.abs(steps - np.round(steps))) < tolerance_counts)


def model_inputs(a: RunAnalysis, rig: GearRig, choices: ModelChoices) -> RunModelInputs:
    """The baseline model's inputs for one run: the paper's Eq. 43 with the run's own measured
    eccentricity sinusoid, drive zero, gravity registration, encoders and back flank."""
    r = a.run
    return RunModelInputs(rig, choices, r.rotation_hz, r.eps_rad, r.phase_rad, a.fit.amplitude_rad,
                          a.fit.time_phase_rad, drive_zero_rad=a.drive_zero_rad,
                          gravity_angle_offset_rad=gravity_angle_offset(rig, a.fit.time_phase_rad, a.gravity_phase_rad),
                          encoder_grid=a.encoder_grid, backlash_variation=a.backlash_variation)
