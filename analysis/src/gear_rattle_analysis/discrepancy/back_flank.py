"""Which back flank the models use: the seed's band of constant width (Eqs. 29-30), or one whose
width follows the centre distance (Eqs. 2, 4-6, :func:`gear_rattle_analysis.geometry.backlash_variation`)."""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from .. import geometry
from ..params import GearRig, ModelChoices
from ..predict import RunModelInputs, RunPrediction, gravity_angle_offset
from .run_analysis import RunAnalysis, model_inputs
from .scoring import Predictions, clip_amplitude, finite
from .thresholds import BACK_FLANK_MIN_RUNS, BACK_FLANK_NEAR_FRACTION, MIN_GAIN

__all__ = ["BackFlankTest", "backlash_time_phase", "back_flank_test"]


@dataclass(frozen=True)
class BackFlankTest:
    """Which back flank the models use.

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
        return {k: (finite(v) if isinstance(v, float) else v) for k, v in self.__dict__.items()}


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


def back_flank_test(analyses: Sequence[RunAnalysis], rig: GearRig, choices: ModelChoices,
                    baseline: Mapping[str, RunPrediction], predict: Callable[[RunModelInputs], RunPrediction],
                    progress: Callable[[int, int], None] | None = None) -> tuple[BackFlankTest, Predictions]:
    """Does the data's far flank follow the centre distance?

    The seed's model keeps the backlash band's width (Eqs. 29-30) though its geometry changes the
    backlash with the centre distance (Eqs. 2, 4-6) and its Section 6 says the negative-drive boundary is
    strictly a periodic function of the eccentricity.  Only runs that reach the back flank can tell; they
    are predicted with the band following Eq. 6 (no fitted parameter: the amplitude is the rig file's
    geometry, the phase registered as gravity is) and the constant band is kept unless the varying one
    lowers their error by at least ``MIN_GAIN``.  Returns the test and, when used, those runs' baseline
    predictions.

    Measured (independent simulator with involute kinematics, variant rig, ``none`` seed 0): on its 11
    runs near the back flank 0.317 mrad with the constant band, 0.100 with the varying one; over all 24
    runs 0.224 -> 0.095 mrad (0.074 when the simulator's back flank is made to follow its front one).
    On the simulators whose band keeps its width the constant band is kept.
    """
    def fail(reason: str, amp: float = float("nan"), n: int = 0) -> tuple[BackFlankTest, Predictions]:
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
        varied[a.run.id] = predict(replace(model_inputs(a, rig, choices),
                                           backlash_variation=(amp, backlash_time_phase(rig, a))))
        if progress is not None:
            progress(i + 1, len(near))

    def sq(pred: Mapping[str, RunPrediction]) -> np.ndarray:
        bl = [2.0 * a.run_half_backlash for a in near]
        return np.array([(clip_amplitude(pred[a.run.id].mean_amplitude_rad, b) - clip_amplitude(a.mean_amplitude_rad, b)) ** 2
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
