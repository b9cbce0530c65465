"""Backlash: the true backlash differs from the rig file's (a centre distance set or measured imprecisely).

Measured directly where runs traverse the gap: at a back-flank impact the driven gear's excursion
``-x`` peaks at the full backlash plus the contact's static deflection on the positive flank (``x = 0``
there under the drag's load ``c 2 pi Omega / k``) plus the impact's penetration
(:func:`identify.far_flank_impacts`).  The penetration per arrival speed is the one the re-mesh impacts
on the positive flank measure (:func:`identify.contact_stiffness_from_impacts`: the same contact, and
the drive's yield within an impact included), else the chosen contact's ``e^{-zeta / sqrt(1 - zeta^2)
atan(sqrt(1 - zeta^2) / zeta)} / w``, ``w = sqrt(k / I)``.  Each run's impacts give one value (their
median); the standard error is the scatter of the values over the runs.

Significant when the measured backlash's departure from the rig file's has a z (:mod:`.detection`: over
its standard error and the calibrated systematic error ``SYSTEMATIC_BACKLASH_COUNTS`` encoder counts, in
quadrature) beyond ``DETECTION_Z``: the systematic error holds what the impacts' reading leaves on a rig
whose backlash is the rig file's (a contact law other than the model's penetration, the encoders' counts
at the peak).  Without runs that strike the back flank the backlash is not measurable and the candidate
is not significant.

The extension replaces the rig's ``backlash_rad`` in the model's inputs (the back flank's variation with
the centre distance, when used, is kept).  The report's metric keeps clipping amplitudes at 95 % of the
rig file's backlash: it is the one ruler for the baseline and every candidate, and a measured backlash
in it would move the ruler with the candidate (a smaller clip hides the very runs that show a smaller
backlash).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from .. import dte, identify
from ..predict import RunModelInputs
from .candidate import Evidence, FoldFittedCandidate
from .context import AnalysisContext
from .detection import Detection
from .run_analysis import RunAnalysis
from .thresholds import (
    BACK_FLANK_NEAR_FRACTION,
    BACKLASH_MIN_RUNS,
    BACKLASH_SPEED_WINDOW_S,
    DETECTION_Z,
    SIGMA_FACTOR_BACKLASH,
    SYSTEMATIC_BACKLASH_COUNTS,
)

__all__ = ["BacklashMeasurement", "measure_backlash", "BacklashCandidate"]


@dataclass(frozen=True)
class BacklashMeasurement:
    """The full backlash measured from the back-flank impacts (NaN when not measurable)."""

    backlash_rad: float
    sigma_rad: float
    rig_file_rad: float
    systematic_rad: float
    n_runs: int
    n_impacts: int
    penetration_s: float  # penetration per arrival speed taken out [rad per rad/s]
    reason: str

    @property
    def measured(self) -> bool:
        return math.isfinite(self.backlash_rad) and math.isfinite(self.sigma_rad) and self.sigma_rad > 0.0

    @property
    def detection(self) -> Detection:
        """The departure from the rig file's backlash, rad, against its errors."""
        effect = abs(self.backlash_rad - self.rig_file_rad) if self.measured else float("nan")
        return Detection(effect, self.sigma_rad if self.measured else float("nan"), self.systematic_rad, "rad",
                         DETECTION_Z, sigma_factor=SIGMA_FACTOR_BACKLASH)

    @property
    def significant(self) -> bool:
        return bool(self.measured and self.detection.significant)


@dataclass(frozen=True)
class _ImpactModel:
    """What the impacts are read with: the contact's rise time, penetration per arrival speed, the
    smallest asymmetry of the speeds about the peak that a free flight cannot show."""

    quarter_samples: int
    window_samples: int
    penetration_s: float
    min_asymmetry_rad_per_s: float
    near_rad: float
    sample_rate_hz: float
    static_deflection_rad: float


def _impact_model(ctx: AnalysisContext, analyses: Sequence[RunAnalysis]) -> _ImpactModel:
    rig, ch = ctx.rig, ctx.choices
    inertia = rig.driven_inertia_kgm2
    w = math.sqrt(ch.contact_stiffness_nm_per_rad / inertia)
    zeta = min(ch.contact_damping_nms_per_rad / (2.0 * math.sqrt(ch.contact_stiffness_nm_per_rad * inertia)), 0.99)
    root = math.sqrt(1.0 - zeta * zeta)
    rise_s = math.atan(root / zeta) / (w * root) if zeta > 0 else 0.5 * math.pi / w
    penetration_s = math.exp(-zeta / root * math.atan(root / zeta)) / w if zeta > 0 else 1.0 / w
    impact = ctx.contact.impact
    if impact is not None and not impact.resolution_limited and math.isfinite(impact.seconds_per_rad_per_s):
        penetration_s = float(impact.seconds_per_rad_per_s)
    fs = rig.sample_rate_hz
    quarter = max(int(round(rise_s * fs)), 1)
    window = max(int(round(BACKLASH_SPEED_WINDOW_S * fs)), 2)
    # a free flight's turning point is symmetric but for the drive's jerk eps (2 pi Omega)^3 over the span the
    # speeds are read on, and each speed is read to two encoder counts over the window; twice both
    jerk = max((a.run.eps_rad * (2 * math.pi * a.run.rotation_hz) ** 3 for a in analyses), default=0.0)
    asymmetry = 2.0 * (jerk * ((quarter + window) / fs) ** 2 + 2.0 * rig.encoder_resolution_rad * fs / window)
    static = rig.damping_nms_per_rad * 2 * math.pi * ctx.rotation_hz / ch.contact_stiffness_nm_per_rad
    return _ImpactModel(quarter, window, penetration_s, asymmetry, BACK_FLANK_NEAR_FRACTION * rig.backlash_rad, fs,
                        static)


def _period_slices(time_s: np.ndarray, periods, rotation_hz: float) -> list[slice]:
    out = []
    for p in periods:
        if p.period_index < dte.DEFAULT_TRANSIENT_PERIODS:
            continue
        i0, i1 = np.searchsorted(time_s, [p.start_time_s, p.start_time_s + 1.0 / rotation_hz])
        out.append(slice(int(i0), int(i1)))
    return out


def _run_value(excursion: np.ndarray, slices: list[slice], im: _ImpactModel) -> tuple[float, int]:
    """One trajectory's backlash from its impacts (median of peak less penetration) and their count."""
    peaks, speeds = identify.far_flank_impacts(excursion, slices, im.sample_rate_hz, im.near_rad, im.quarter_samples,
                                               im.window_samples, im.min_asymmetry_rad_per_s)
    if peaks.size == 0:
        return float("nan"), 0
    return float(np.median(peaks - im.penetration_s * speeds)) - im.static_deflection_rad, int(peaks.size)


def measure_backlash(ctx: AnalysisContext, analyses: Sequence[RunAnalysis]) -> BacklashMeasurement:
    """The backlash from the back-flank impacts of ``analyses`` (see the module docstring)."""
    rig = ctx.rig
    im = _impact_model(ctx, analyses)
    data, n_imp = [], 0
    for a in analyses:
        value, n = _run_value(-a.dte_rad, _period_slices(a.run.time_s, a.periods, a.run.rotation_hz), im)
        if n:
            data.append(value)
            n_imp += n
    systematic = SYSTEMATIC_BACKLASH_COUNTS * rig.encoder_resolution_rad
    if len(data) < BACKLASH_MIN_RUNS:
        return BacklashMeasurement(float("nan"), float("nan"), rig.backlash_rad, systematic, len(data), n_imp,
                                   im.penetration_s, f"{len(data)} runs strike the back flank (at least "
                                   f"{BACKLASH_MIN_RUNS} needed): the backlash is not measurable")
    se = float(np.std(data, ddof=1) / math.sqrt(len(data)))
    reason = (f"{n_imp} back-flank impacts in {len(data)} runs, penetration {im.penetration_s * 1e3:.2f} mrad per "
              f"rad/s of arrival speed")
    return BacklashMeasurement(float(np.mean(data)), se, rig.backlash_rad, systematic, len(data), n_imp, im.penetration_s,
                               reason)


class BacklashCandidate(FoldFittedCandidate):
    """The true backlash differs from the rig file's."""

    name = "backlash"
    stage = "candidate backlash"

    def measure(self, ctx: AnalysisContext) -> Evidence:
        m = measure_backlash(ctx, ctx.analyses)
        if not m.measured:
            return Evidence(f"backlash: {m.reason}", float("nan"), float("nan"), False, True)
        det = m.detection
        text = (f"full backlash from the back-flank impacts {m.backlash_rad * 1e3:.3f} +- {m.sigma_rad * 1e3:.3f} mrad "
                f"against the rig file's {m.rig_file_rad * 1e3:.3f} mrad ({m.reason}; z {det.z:.1f} with a systematic "
                f"{m.systematic_rad * 1e3:.4f} mrad, threshold {DETECTION_Z:g}: limit {det.limit * 1e3:.4f} mrad)")
        return Evidence.of(text, det, True)  # the encoders at the far flank

    def parameters(self, ctx: AnalysisContext) -> dict:
        m = measure_backlash(ctx, ctx.analyses)
        return {"backlash_rad": m.backlash_rad, "backlash_sigma_rad": m.sigma_rad,
                "backlash_rig_file_rad": m.rig_file_rad, "backlash_impact_runs": m.n_runs}

    def fit(self, ctx: AnalysisContext, fold: int) -> float | None:
        m = measure_backlash(ctx, ctx.folds.training[fold])
        return m.backlash_rad if m.measured else None

    def extend(self, ctx: AnalysisContext, a: RunAnalysis, inputs: RunModelInputs, fitted: float | None) -> RunModelInputs:
        """The model with the fold's measured backlash in place of the rig file's (its band variation kept)."""
        if fitted is None:
            return inputs
        return replace(inputs, backlash_rad=float(fitted))
