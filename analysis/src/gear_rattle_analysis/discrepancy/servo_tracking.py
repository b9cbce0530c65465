"""Servo tracking: the drive achieves another motion than the commanded Eq. 1.

Measured directly on the drive encoder (:func:`gear_rattle_analysis.identify.drive_tracking`):
each forced run's drive fluctuation as harmonics 1..5 of the rotation, each with a standard error
from the fit residual.  The departure from the command (harmonic 1 less ``eps e^{i phi}``,
harmonics 2..5 as they are) is measured as a share of the commanded forcing: the driven gear is
forced by the drive's acceleration (Eq. 43: ``f = theta1'' + delta theta1'``), so harmonic ``k``
of amplitude ``|D_k|`` forces it by ``k^2 |D_k| / eps`` of the commanded forcing.  Over the runs,
the departure's mean square less the noise's is the estimate, and a harmonic is significant when
its z (:mod:`.detection`, ``power`` 2: the mean square over the noise's chi-square standard error
times ``SIGMA_FACTOR_SERVO`` and the calibrated systematic ``SYSTEMATIC_SERVO_SHARE``, each squared, in
quadrature) exceeds ``DETECTION_Z``.  The systematic error holds what the drive encoder reads without a drive effect:
the drive's own recoil from the impacts.

The extension drives the model with each run's own measured drive motion: its measured phasor of
every harmonic found significant on the training fold (the commanded one, or none, elsewhere).  No
amplitude is fitted, and the predicted run's drive encoder is an input of the model, like its own
eccentricity sinusoid: the model (Eq. 43) predicts the driven gear's excursion *given* the drive's
motion, and the drive motion is measured on the other shaft.  The drive's own recoil from the
impacts, which the drive encoder also sees, stays under the practical floor where the drive does
what it is told (sets without a drive effect: no harmonic significant, the extension is the
baseline).  Not a held-out leak: nothing measured on the driven shaft, and nothing fitted to any
run's amplitudes, enters the prediction.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, replace

import numpy as np

from ..predict import DriveMotion, RunModelInputs
from .candidate import Evidence, FoldFittedCandidate
from .context import AnalysisContext
from .detection import Detection
from .run_analysis import RunAnalysis
from .thresholds import DETECTION_Z, SIGMA_FACTOR_SERVO, SYSTEMATIC_SERVO_SHARE

SERVO_UNIT = "1 (share of the commanded forcing)"

__all__ = ["HarmonicDeparture", "drive_departures", "mean_tracking_ratio", "significant_harmonics",
           "ServoTrackingCandidate"]


@dataclass(frozen=True)
class HarmonicDeparture:
    """How far harmonic ``harmonic`` of the achieved drive motion departs from the command, over the runs.

    ``departure``: the RMS over the ``n`` forced runs of ``d = k^2 |D_k| / eps`` (share of the commanded
    forcing), debiased by the noise: ``sqrt(mean(d^2 - 2 s^2))`` with ``s`` a run's standard error of one
    component; ``detection``: that departure against its noise, ``sqrt(2 sqrt(mean(s^4) / n))`` (the
    square root of the chi-square standard error of the mean square: ``|D|^2 / s^2`` is chi-square with 2
    degrees of freedom without a departure, variance 4), and the systematic error (``power`` 2).  Without
    a systematic error the z is ``(chi2 - 2 n) / sqrt(4 n)`` for runs of equal noise (~N(0, 1) without a
    departure)."""

    harmonic: int
    detection: Detection
    n_runs: int

    @property
    def departure(self) -> float:
        return self.detection.effect

    @property
    def statistic(self) -> float:
        return self.detection.z

    @property
    def significant(self) -> bool:
        return bool(self.n_runs > 0 and self.detection.significant)


def _forced(analyses: Sequence[RunAnalysis]) -> list[RunAnalysis]:
    return [a for a in analyses if a.run.eps_rad > 0 and a.tracking.phasor_sigma_rad is not None
            and np.all(np.isfinite(a.tracking.phasors)) and np.all(np.isfinite(a.tracking.phasor_sigma_rad))]


def drive_departures(analyses: Sequence[RunAnalysis]) -> list[HarmonicDeparture]:
    """Each fitted harmonic's departure from the command over the forced runs (see the module docstring)."""
    runs = _forced(analyses)
    n_harm = min((a.tracking.phasors.size for a in runs), default=0)
    out = []
    for k in range(1, n_harm + 1):
        d, s = [], []
        for a in runs:
            y = complex(a.tracking.phasors[k - 1])
            if k == 1:
                y -= a.run.eps_rad * np.exp(1j * a.run.phase_rad)
            scale = k * k / a.run.eps_rad
            d.append(abs(y) * scale)
            s.append(max(float(a.tracking.phasor_sigma_rad[k - 1]) * scale, 1e-300))
        d_arr, s_arr = np.array(d), np.array(s)
        n = d_arr.size
        mean_square = float(np.mean(d_arr ** 2 - 2.0 * s_arr ** 2))
        noise = math.sqrt(2.0 * math.sqrt(float(np.mean(s_arr ** 4)) / n))
        departure = math.copysign(math.sqrt(abs(mean_square)), mean_square)
        out.append(HarmonicDeparture(k, Detection(departure, noise, SYSTEMATIC_SERVO_SHARE, SERVO_UNIT, DETECTION_Z, 2,
                                                  SIGMA_FACTOR_SERVO), n))
    return out


def significant_harmonics(analyses: Sequence[RunAnalysis]) -> tuple[int, ...]:
    """The harmonics of the drive motion that depart from the command significantly over these runs."""
    return tuple(h.harmonic for h in drive_departures(analyses) if h.significant)


def mean_tracking_ratio(analyses: Sequence[RunAnalysis]) -> tuple[complex, float]:
    """The forced runs' mean achieved/commanded ratio and its standard error (1, NaN without runs)."""
    ratios = np.array([a.tracking.ratio for a in analyses if a.run.eps_rad > 0 and np.isfinite(a.tracking.ratio)])
    if ratios.size == 0:
        return complex(1.0), float("nan")
    mean = complex(np.mean(ratios))
    sd = float(np.std(np.abs(ratios - mean), ddof=1) / math.sqrt(ratios.size)) if ratios.size > 1 else float("nan")
    return mean, sd


def achieved_drive(a: RunAnalysis, harmonics: Sequence[int]) -> DriveMotion | None:
    """The run's own measured drive motion at ``harmonics`` (the commanded fundamental, no other
    harmonic, elsewhere); None (the commanded Eq. 1) without any."""
    if not harmonics:
        return None
    measured = a.tracking.phasors
    command = complex(a.run.eps_rad * np.exp(1j * a.run.phase_rad))
    phasors = [complex(measured[k - 1]) if k in harmonics else (command if k == 1 else 0j)
               for k in range(1, max(harmonics) + 1)]
    return DriveMotion(tuple(phasors))


class ServoTrackingCandidate(FoldFittedCandidate):
    """The drive's achieved forcing differs from the commanded one."""

    name = "servo_tracking"
    stage = "candidate servo"

    def measure(self, ctx: AnalysisContext) -> Evidence:
        ratio, sd = mean_tracking_ratio(ctx.analyses)
        harmonics = drive_departures(ctx.analyses)
        if not harmonics:
            return Evidence("no forced run's drive motion could be measured", float("nan"), float("nan"), False, True)
        strongest = max(harmonics, key=lambda h: h.statistic)
        used = [h.harmonic for h in harmonics if h.significant]
        text = (f"achieved/commanded drive fluctuation at the rotation frequency: gain {abs(ratio):.4f}, "
                f"lag {-np.angle(ratio):.4f} rad (standard error {sd:.1e}) over {len(ctx.analyses)} runs; "
                "departure of the drive's forcing from the command, harmonics " + ", ".join(
                    f"{h.harmonic}: {max(h.departure, 0.0):.2%} (z {h.statistic:.3g})" for h in harmonics)
                + f"; threshold z {DETECTION_Z:g} with the noise x {SIGMA_FACTOR_SERVO:g} and a systematic "
                f"{SYSTEMATIC_SERVO_SHARE:.2%} of the forcing"
                + (f"; significant: {', '.join(str(k) for k in used)}" if used else "; none significant"))
        # the drive encoder against the command: a direct measurement
        return Evidence.of(text, strongest.detection, True, significant=bool(used))

    def parameters(self, ctx: AnalysisContext) -> dict:
        ratio, sd = mean_tracking_ratio(ctx.analyses)
        harmonics = drive_departures(ctx.analyses)
        return {"drive_tracking_gain": abs(ratio), "drive_tracking_lag_rad": float(-np.angle(ratio)),
                "drive_tracking_ratio_sigma": sd,
                "drive_harmonic_departures": [max(h.departure, 0.0) for h in harmonics],
                "drive_harmonic_detections": [h.detection.to_json() for h in harmonics],
                "drive_harmonics_used": [h.harmonic for h in harmonics if h.significant]}

    def fit(self, ctx: AnalysisContext, fold: int) -> tuple[int, ...]:
        return significant_harmonics(ctx.folds.training[fold])

    def extend(self, ctx: AnalysisContext, a: RunAnalysis, inputs: RunModelInputs,
               fitted: tuple[int, ...]) -> RunModelInputs:
        """The run's own measured drive motion at the harmonics found significant on the training fold."""
        drive = achieved_drive(a, fitted)
        return inputs if drive is None else replace(inputs, drive=drive)
