"""Everything the report is made from, and its ``report.json`` structure."""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from .. import identify
from ..params import GearRig, ModelChoices
from .back_flank import BackFlankTest
from .candidate import CandidateResult
from .decision import DiscrepancySignificance
from .detection import wilson_interval
from .gravity import GravityRegistration
from .run_analysis import RunAnalysis
from .scoring import Predictions, finite
from .thresholds import CALIBRATED_FALSE_ALARMS, CALIBRATION_CAMPAIGNS, IMPACT_CONTRADICTS_FACTOR, MIN_GAIN
from .unexplained import ResidualStructure

__all__ = ["METRIC", "DiscrepancyResult", "calibrated_false_alarm"]


def calibrated_false_alarm(name: str) -> dict:
    """A candidate's false-alarm rate as calibrated (``none`` sets marked significant over those measured,
    with its Wilson 95 % interval), or None where no calibration campaign measured it."""
    if name not in CALIBRATED_FALSE_ALARMS:
        return {"false_alarm_rate": None, "false_alarm_ci95": None, "false_alarm_sets": 0,
                "false_alarm_campaigns": []}
    k, n = CALIBRATED_FALSE_ALARMS[name]
    return {"false_alarm_rate": k / n, "false_alarm_ci95": list(wilson_interval(k, n)), "false_alarm_sets": n,
            "false_alarm_campaigns": list(CALIBRATION_CAMPAIGNS)}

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



@dataclass
class DiscrepancyResult:
    """Everything the report is made from."""

    rig: GearRig
    choices: ModelChoices
    analyses: list[RunAnalysis]
    baseline: Predictions
    candidates: dict[str, CandidateResult]
    cause: str
    error_baseline_rad: float
    error_extended_rad: float
    gain: float
    folds: dict[str, int]  # run id -> fold index
    free_flight: identify.FreeFlightFit | None
    notes: list[str]
    contact: identify.ContactStiffnessFit | None = None
    impact: identify.ImpactStiffnessFit | None = None
    impact_used: bool = False
    gravity: GravityRegistration | None = None
    back_flank: BackFlankTest | None = None
    causes: list[str] = field(default_factory=list)  # strongest first; [] for none and unexplained
    contributions: dict[str, float] = field(default_factory=dict)  # cause -> share of the gain
    drops: dict[str, float] = field(default_factory=dict)  # cause -> gain lost when left out
    combined_predictions: Predictions | None = None  # the combined extension's, when several causes
    discrepancy: DiscrepancySignificance | None = None
    structure: ResidualStructure | None = None
    residual: dict | None = None  # what is known about an unexplained discrepancy
    combinations: dict[str, tuple[float, float]] = field(default_factory=dict)  # members -> (score, error)

    @property
    def extended(self) -> Predictions:
        if self.combined_predictions is not None:
            return self.combined_predictions
        if self.cause in ("none", "unexplained"):
            return self.baseline
        return self.candidates[self.cause].predictions

    def to_json(self) -> dict:
        """The ``report.json`` structure (``gear-rattle-report/1``)."""
        cand = {}
        for name, c in self.candidates.items():
            cand[name] = {
                "score": finite(c.score),
                "evidence": c.evidence,
                "significant": bool(c.significant),
                "parameters": c.parameters,
                "error_rad": finite(c.error_rad),
                "statistic": finite(c.statistic),
                "threshold": finite(c.threshold),
                **calibrated_false_alarm(name),
                "detection": c.detection.to_json() if c.detection is not None else None,
            }
        cand["none"] = {
            "score": 0.0,
            "evidence": "the baseline model itself; named when no candidate is both significant in the data (its "
            f"z beyond its threshold) and explains at least {MIN_GAIN:.0%} of the held-out error, no significant "
            "discrepancy is left unexplained, and no single candidate is measured directly (STE spectrum, drive "
            "encoder, free flight) beyond its detection limit",
            "significant": self.cause == "none",
            "parameters": {},
            "error_rad": finite(self.error_baseline_rad),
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
                "measured_amplitude_rad": finite(a.mean_amplitude_rad),
                "measured_standard_error_rad": finite(a.standard_error_rad),
                "baseline_amplitude_rad": finite(self.baseline[rid].mean_amplitude_rad),
                "extended_amplitude_rad": finite(self.extended[rid].mean_amplitude_rad),
                "eccentricity_amplitude_rad": a.fit.amplitude_rad,
                "eccentricity_time_phase_rad": a.fit.time_phase_rad,
                "drive_tracking_gain": a.tracking.gain,
                "drive_tracking_lag_rad": a.tracking.lag_rad,
                "ste_residual_rms_rad": a.tooth.rms_debiased_rad,
            })
        params = {}
        for name in self.causes:
            params.update(self.candidates[name].parameters)
        noise = [a.standard_error_rad for a in self.analyses if math.isfinite(a.standard_error_rad)]
        return {
            "format": "gear-rattle-report/1",
            "cause": self.cause,
            "causes": list(self.causes),
            "contributions": {k: finite(v) for k, v in self.contributions.items()},
            "candidates": cand,
            "parameters": params,
            "metric": METRIC,
            "error_baseline_rad": finite(self.error_baseline_rad),
            "error_extended_rad": finite(self.error_extended_rad),
            "gain": finite(self.gain),
            "measurement_noise_rms_rad": finite(float(np.sqrt(np.mean(np.square(noise)))) if noise else float("nan")),
            "validation": "2-fold cross-validation over runs; every run is held out once",
            "notes": self.notes,
            "contact_stiffness": self._contact_json(),
            "gravity": self.gravity.to_json() if self.gravity is not None else None,
            "back_flank": self.back_flank.to_json() if self.back_flank is not None else None,
            "discrepancy": self._discrepancy_json(),
            "unexplained": self.residual,
            "runs": runs,
        }

    def _discrepancy_json(self) -> dict | None:
        """The discrepancy against the noise, the free-flight residual's strongest order, the combinations."""
        d, st = self.discrepancy, self.structure
        if d is None:
            return None
        return {
            "noise_floor_rad": finite(d.noise_floor_rad),
            "noise_floor_source": "sqrt(mean over runs of the measured and the predicted amplitude's squared standard "
                                  "errors), each from the scatter of the run's steady periods",
            "error_over_noise": finite(d.ratio), "min_error_over_noise": d.min_ratio,
            "practical_floor_rad": d.practical_floor_rad,
            "practical_floor_source": f"{d.min_backlash_share:.0%} of the backlash: the baseline model's own error on "
                                      "simulated sets without any effect",
            "significant": bool(d.significant),
            "free_flight_residual_peak": None if st is None else {
                "order": st.order, "amplitude_over_sigma": finite(st.statistic), "threshold_sigma": st.threshold,
                "amplitude_rad_per_s2": finite(st.amplitude_rad_per_s2),
                "min_amplitude_rad_per_s2": finite(st.min_amplitude_rad_per_s2), "significant": bool(st.significant)},
            "combinations": {k: {"score": finite(v[0]), "error_rad": finite(v[1])} for k, v in self.combinations.items()},
            "contribution_drops": {k: finite(v) for k, v in self.drops.items()},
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
                        "measured_nm_per_rad": finite(c.stiffness_nm_per_rad) if c.stiffness_nm_per_rad else None,
                        "lower_bound_nm_per_rad": c.stiffness_lower_bound_nm_per_rad,
                        "n_runs": c.n_runs})
        return out
