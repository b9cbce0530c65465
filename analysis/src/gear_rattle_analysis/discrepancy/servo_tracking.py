"""Servo tracking: the drive achieves another fluctuation than the commanded Eq. 1.

Measured directly: the achieved over commanded drive fluctuation at the rotation frequency
(:func:`gear_rattle_analysis.identify.drive_tracking`), averaged over the forced runs.  The
extension drives the model with the commanded fluctuation times the training fold's mean ratio.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace

import numpy as np

from ..predict import DriveMotion, RunModelInputs
from .candidate import Evidence, FoldFittedCandidate
from .context import AnalysisContext
from .run_analysis import RunAnalysis
from .thresholds import SERVO_MIN_RATIO_CHANGE, SIGNIFICANCE_SIGMA

__all__ = ["mean_tracking_ratio", "ServoTrackingCandidate"]


def mean_tracking_ratio(analyses: Sequence[RunAnalysis]) -> tuple[complex, float]:
    """The forced runs' mean achieved/commanded ratio and its standard error (1, NaN without runs)."""
    ratios = np.array([a.tracking.ratio for a in analyses if a.run.eps_rad > 0 and np.isfinite(a.tracking.ratio)])
    if ratios.size == 0:
        return complex(1.0), float("nan")
    mean = complex(np.mean(ratios))
    sd = float(np.std(np.abs(ratios - mean), ddof=1) / math.sqrt(ratios.size)) if ratios.size > 1 else float("nan")
    return mean, sd


class ServoTrackingCandidate(FoldFittedCandidate):
    """The drive's achieved forcing differs from the commanded one."""

    name = "servo_tracking"
    stage = "candidate servo"

    def measure(self, ctx: AnalysisContext) -> Evidence:
        ratio, sd = mean_tracking_ratio(ctx.analyses)
        off = abs(ratio - 1.0)
        threshold = max(SIGNIFICANCE_SIGMA * sd if math.isfinite(sd) else 0.0, SERVO_MIN_RATIO_CHANGE)
        text = (f"achieved/commanded drive fluctuation at the rotation frequency: gain {abs(ratio):.4f}, "
                f"lag {-np.angle(ratio):.4f} rad (standard error {sd:.1e}) over {len(ctx.analyses)} runs")
        return Evidence(text, off, threshold, off > threshold, True)  # the drive encoder against the command

    def parameters(self, ctx: AnalysisContext) -> dict:
        ratio, sd = mean_tracking_ratio(ctx.analyses)
        return {"drive_tracking_gain": abs(ratio), "drive_tracking_lag_rad": float(-np.angle(ratio)),
                "drive_tracking_ratio_sigma": sd}

    def fit(self, ctx: AnalysisContext, fold: int) -> complex:
        return mean_tracking_ratio(ctx.folds.training[fold])[0]

    def extend(self, ctx: AnalysisContext, a: RunAnalysis, inputs: RunModelInputs, fitted: complex) -> RunModelInputs:
        return replace(inputs, drive=DriveMotion((complex(fitted * a.run.eps_rad * np.exp(1j * a.run.phase_rad)),)))
