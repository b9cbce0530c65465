"""What is known about a discrepancy no candidate explains: its noise floor and its residual.

* the noise floor (:func:`noise_floor_rad`): the RMS error the measurement noise alone leaves
  between a run's measured and predicted amplitude, from each run's amplitude standard error (the
  scatter of its steady periods over the square root of their number) and the prediction's own
  (the model's periods scatter too, near the onset);
* the residual's place on the map (eps levels, forcing phase quadrants, the worst run), its place in
  the forcing period (:func:`period_residual`), and the structure left in the driven gear's free
  flights (:func:`free_flight_spectrum`): the flights refitted per run with harmonics of the driven
  angle (and, separately, of the drive angle) up to ``RESIDUAL_MAX_ORDER`` orders of the shaft's
  rotation, one order at a time added to the drags and gravity (the flights of a set sit at few
  forcing phases, hence few angles: all orders at once are not separable on a small backlash), all
  runs' flights in one fit on the angle registered to their common zero; each order's amplitude
  over its standard error.
  Order 1 is the driven gear's gravity, which the models carry; a significant order from 2 up is a
  torque on the driven shaft that no candidate models (``ResidualStructure``).  On a 1:1 pair both
  shafts turn together, so the two spectra agree within the drive's fluctuation.
"""

from __future__ import annotations

import math

import numpy as np

from .. import identify
from . import flight_spectrum
from .context import AnalysisContext
from .drag import drag_scales
from .flight_spectrum import ResidualStructure, residual_structure
from .scoring import Predictions, signed_error
from .thresholds import RESIDUAL_MAX_ORDER

__all__ = ["noise_floor_rad", "ResidualStructure", "free_flight_spectrum", "residual_structure",
           "structure_floor_rad_per_s2", "period_residual", "map_residual", "describe_residual"]

PERIOD_BINS = 8


def noise_floor_rad(ctx: AnalysisContext, predictions: Predictions) -> float:
    """sqrt(mean over runs of (measured standard error^2 + predicted standard error^2)) [rad]."""
    v = []
    for a in ctx.analyses:
        p = predictions[a.run.id]
        se = [x for x in (a.standard_error_rad, p.standard_error_rad) if math.isfinite(x)]
        if math.isfinite(a.mean_amplitude_rad) and se:
            v.append(sum(x * x for x in se))
    return float(math.sqrt(np.mean(v))) if v else float("nan")


def free_flight_spectrum(ctx: AnalysisContext, shaft: str = "driven", max_order: int = RESIDUAL_MAX_ORDER) -> dict:
    """:func:`.flight_spectrum.free_flight_spectrum` of the context's runs (the driven shaft's is the
    context's own, computed once)."""
    if shaft == "driven" and max_order == RESIDUAL_MAX_ORDER:
        return ctx.driven_spectrum
    return flight_spectrum.free_flight_spectrum(ctx.analyses, shaft, max_order)


def structure_floor_rad_per_s2(ctx: AnalysisContext) -> float:
    """:func:`.flight_spectrum.structure_floor_rad_per_s2` of the context's rig and rotation rate."""
    return flight_spectrum.structure_floor_rad_per_s2(ctx.rig, ctx.rotation_hz)


def drags_with_torque(ctx: AnalysisContext) -> dict | None:
    """Where the free flights hold a significant torque no candidate models: the drags fitted with that
    order alongside (all runs' flights, :func:`gear_rattle_analysis.identify.identify_free_flight`
    ``torque_order``), as shares of the rig file's damping and of its viscous deceleration at the
    gross speed, and the torque's amplitude; None otherwise (or where the fit fails).  Evidence for
    the report only: a spurious order (coarse encoders read some at 7-8 standard errors on ``none``
    sets) fitted into the drag measurement itself moved their z across the thresholds."""
    st = ctx.structure
    ff = ctx.free_flights
    if st is None or not st.significant:
        return None
    fit = identify.identify_free_flight(list(ff.flights_all), gravity_fixed=ff.hold_all, torque_order=st.order)
    if fit is None:
        return None
    _, _, a_nom, drag = drag_scales(ctx)
    return {"order": st.order, "torque_amplitude_rad_per_s2": fit.torque_amplitude_rad_per_s2,
            "damping_ratio": fit.a_per_s / a_nom, "damping_ratio_sigma": fit.a_sigma / a_nom,
            "dry_deceleration_share": fit.b_rad_per_s2 / drag, "dry_deceleration_share_sigma": fit.b_sigma / drag,
            "n_segments": fit.n_segments}


def _folded(time_s: np.ndarray, dte_rad: np.ndarray, periods, rotation_hz: float) -> np.ndarray | None:
    """Mean DTE over the steady periods in PERIOD_BINS bins of the period, its mean removed."""
    if not periods:
        return None
    period_s = 1.0 / rotation_hz
    t0 = periods[0].start_time_s
    t1 = periods[-1].start_time_s + period_s
    m = (time_s >= t0) & (time_s < t1)
    if not np.any(m):
        return None
    frac = ((time_s[m] - t0) % period_s) / period_s
    b = np.minimum((frac * PERIOD_BINS).astype(int), PERIOD_BINS - 1)
    prof = np.array([np.mean(dte_rad[m][b == i]) if np.any(b == i) else np.nan for i in range(PERIOD_BINS)])
    return prof - np.nanmean(prof)


def period_residual(ctx: AnalysisContext, predictions: Predictions) -> dict:
    """Where in the forcing period the measured and predicted DTE differ: per eighth of the period
    (from the period boundary, forcing phase -2.0 rad) the RMS over forced runs of the difference of
    their period-averaged DTE (each profile's mean removed)."""
    diffs = []
    for a in ctx.analyses:
        if a.run.eps_rad <= 0:
            continue
        p = predictions[a.run.id]
        fm = _folded(a.run.time_s, a.dte_rad, a.periods, a.run.rotation_hz)
        fp = _folded(p.time_s, p.dte_rad, p.periods, a.run.rotation_hz)
        if fm is not None and fp is not None:
            diffs.append(fm - fp)
    if not diffs:
        return {"bins": PERIOD_BINS, "rms_rad": [], "worst_bin": None, "worst_share": None}
    rms = np.sqrt(np.nanmean(np.square(diffs), axis=0))
    k = int(np.nanargmax(rms))
    return {"bins": PERIOD_BINS, "rms_rad": [float(x) for x in rms], "worst_bin": k,
            "worst_share": float(rms[k] ** 2 / np.nansum(rms ** 2))}


def map_residual(ctx: AnalysisContext, predictions: Predictions) -> dict:
    """Measured minus predicted amplitude (clipped as in the scores) by eps level and forcing phase
    quadrant (relative to the eccentricity sinusoid), and the worst run."""
    rows = []
    for a in ctx.analyses:
        if math.isfinite(a.mean_amplitude_rad) and math.isfinite(predictions[a.run.id].mean_amplitude_rad):
            r = -signed_error(predictions[a.run.id].mean_amplitude_rad, a, 2.0 * a.run_half_backlash)
            rows.append((a.run.id, a.run.eps_rad, a.phase_rel_rad % (2 * math.pi), r))
    if not rows:
        return {"by_eps": {}, "by_phase_quadrant": {}, "worst_run": None}
    by_eps = {f"{e:.4f}": float(np.mean([r for _, e_, _, r in rows if round(e_, 4) == round(e, 4)]))
              for e in sorted({round(e, 4) for _, e, _, _ in rows})}
    quad = {}
    for q in range(4):
        sel = [r for _, _, ph, r in rows if int(ph // (math.pi / 2)) % 4 == q]
        if sel:
            quad[f"{q * 90}-{q * 90 + 90} deg"] = float(np.mean(sel))
    worst = max(rows, key=lambda x: abs(x[3]))
    return {"by_eps": by_eps, "by_phase_quadrant": quad,
            "worst_run": {"id": worst[0], "epsilon_rad": worst[1], "phase_rel_rad": worst[2], "residual_rad": worst[3]}}


def describe_residual(ctx: AnalysisContext, predictions: Predictions) -> dict:
    """Everything above for the report's ``unexplained`` section (``predictions``: the baseline's)."""
    driven = free_flight_spectrum(ctx, "driven")
    drive = free_flight_spectrum(ctx, "drive")
    st = ctx.structure
    return {
        "free_flight_drags_with_torque": drags_with_torque(ctx),
        "map": map_residual(ctx, predictions),
        "forcing_period": period_residual(ctx, predictions),
        "free_flight_spectrum_driven_angle": driven,
        "free_flight_spectrum_drive_angle": drive,
        "free_flight_peak": None if st is None else {
            "order": st.order, "amplitude_over_sigma": st.statistic, "threshold_sigma": st.threshold,
            "amplitude_rad_per_s2": st.amplitude_rad_per_s2, "min_amplitude_rad_per_s2": st.min_amplitude_rad_per_s2,
            "significant": st.significant},
    }
