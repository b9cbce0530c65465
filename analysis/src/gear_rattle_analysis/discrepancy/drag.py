"""Damping and Coulomb friction on the driven gear: two candidates sharing one measurement.

Detection (:mod:`.detection`): damping as the share by which free flight's ``c/I`` departs from the
rig file's, Coulomb friction as the dry deceleration's share of the rig file's viscous drag at the
gross speed (one-sided), each with its fit's standard error and its calibrated systematic error.

Preferred evidence: the driven gear's free flight during disconnections (a physical measurement
that does not look at the amplitudes; Eq. 43's viscous term ``c`` and a dry deceleration
``T_f / I``, :func:`gear_rattle_analysis.identify.identify_free_flight`).  When there is too
little of it (the effect itself may suppress rattle everywhere), the parameters are fitted to the
training fold's amplitudes instead, and the evidence says so; the few flights there are can still
say which one drag explains them (:func:`identify.compare_drag_hypotheses`), which then decides.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace

import numpy as np

from .. import identify
from ..predict import RunModelInputs, predict_mean_fast
from .candidate import Evidence, FoldFittedCandidate
from .context import AnalysisContext
from .detection import Detection
from .run_analysis import RunAnalysis
from .scoring import FOLDS, clip_amplitude
from .thresholds import (
    AMPLITUDE_FIT_DAMPING_MIN_CHANGE,
    AMPLITUDE_FIT_FRICTION_FLOOR,
    AMPLITUDE_FIT_POINTS,
    AMPLITUDE_FIT_REFINE_POINTS,
    AMPLITUDE_FIT_TOLERANCE,
    DETECTION_Z,
    DRAG_PREFERENCE_STRONG_CHI2,
    DRAG_PREFERENCE_STRONG_SHARE,
    SIGMA_FACTOR_DAMPING,
    SIGMA_FACTOR_FRICTION,
    SYSTEMATIC_DAMPING_SHARE,
    SYSTEMATIC_FRICTION_SHARE,
)

__all__ = ["DragMeasurement", "DragPreference", "measure_drags", "DampingCandidate", "CoulombFrictionCandidate"]

TWO_PI = 2.0 * math.pi
DAMPING_UNIT = "1 (share of the rig file's damping)"
FRICTION_UNIT = "1 (share of the rig file's viscous drag at the gross speed)"
DRAG_PAIR = ("damping", "coulomb_friction")


@dataclass(frozen=True)
class DragPreference:
    """The free flights fitted with one drag at a time (all runs): the preferred drag, or None."""

    preferred: str | None
    delta_chi2: float
    bootstrap_share: float
    n_segments: int

    @classmethod
    def of(cls, hyp: identify.DragHypotheses | None) -> DragPreference | None:
        if hyp is None:
            return None
        return cls(hyp.preferred(), hyp.delta_chi2, hyp.bootstrap_share, hyp.n_segments)


@dataclass
class _DragState:
    """The two drags' figures while they are measured (``measure_drags`` freezes them)."""

    c_all: float
    t_all: float
    c_sigma: float
    t_sigma: float
    c_bound: str | None
    t_bound: str | None
    sig_d: bool
    sig_f: bool
    det_d: Detection
    det_f: Detection
    ev_d: str
    ev_f: str
    notes: list


@dataclass(frozen=True)
class DragMeasurement:
    """Both drags as measured on all runs, the evidence sentences and the per-fold rules.

    ``preference``: the free flights' one-drag-at-a-time preference where the amplitudes cannot
    tell the drags apart (both fitted to them), else None; ``tie_preference``: the same over all
    flights whenever both drags are significant, for the decision's drag-pair tie rule."""

    state: _DragState
    preference: str | None
    hypotheses_fold: dict
    friction_at_rig_damping: bool
    tie_preference: DragPreference | None

    def direct(self, ctx: AnalysisContext, name: str) -> bool:
        """Free flight; otherwise fitted to the amplitudes (or, when the few flights decide, from them)."""
        return ctx.free_flights.usable_all or self.preference == name


def amplitude_fit(ctx: AnalysisContext, make: Callable[[RunAnalysis, float], RunModelInputs],
                  train: Sequence[RunAnalysis], lo: float, hi: float, nominal: float) -> tuple[float, str | None]:
    """1-D coarse-to-fine search of the training error; ties go to the value nearest nominal.

    Returns the value and ``"lower"`` / ``"upper"`` when the amplitudes only bound it, else None."""
    backlash = ctx.rig.backlash_rad

    def err(v: float) -> float:
        e = [clip_amplitude(predict_mean_fast(make(a, v)), backlash) - clip_amplitude(a.mean_amplitude_rad, backlash)
             for a in train if math.isfinite(a.mean_amplitude_rad)]
        return float(np.sqrt(np.mean(np.square(e)))) if e else float("inf")

    grid = np.linspace(lo, hi, AMPLITUDE_FIT_POINTS)
    bound = None
    for it in range(2):
        errs = np.array([err(v) for v in grid])
        best = errs.min()
        near = grid[errs <= best * AMPLITUDE_FIT_TOLERANCE + 1e-7]
        v0 = float(near[np.argmin(np.abs(near - nominal))])
        if it == 0 and v0 != nominal:
            # the error as flat as at the best all the way to the range's end away from nominal:
            # the data bound the parameter (e.g. every training run suppressed) but do not fix it
            far = float(hi if v0 > nominal else lo)
            if float(errs[np.argmin(np.abs(grid - far))]) <= best * AMPLITUDE_FIT_TOLERANCE + 1e-7 and abs(far - v0) > 0:
                bound = "lower" if v0 > nominal else "upper"
        step = grid[1] - grid[0]
        grid = np.linspace(max(lo, v0 - step), min(hi, v0 + step), AMPLITUDE_FIT_REFINE_POINTS)
    return v0, bound


def damped(ctx: AnalysisContext, a: RunAnalysis, c_nms: float) -> RunModelInputs:
    return replace(ctx.inputs(a), damping_nms_per_rad=c_nms)


def rubbed(ctx: AnalysisContext, a: RunAnalysis, t_nm: float) -> RunModelInputs:
    return replace(ctx.inputs(a), friction_nm=t_nm)


def drag_scales(ctx: AnalysisContext) -> tuple[float, float, float, float]:
    """(inertia, rig-file damping, its c/I, the viscous deceleration at the gross speed [rad/s^2])."""
    inertia = ctx.inertia_kgm2
    a_nom = ctx.rig.damping_nms_per_rad / inertia
    return inertia, ctx.rig.damping_nms_per_rad, a_nom, a_nom * TWO_PI * ctx.rotation_hz


def _from_free_flight(ctx: AnalysisContext) -> _DragState:
    """Both drags measured in the joint free-flight fit of all runs."""
    inertia, _, a_nom, drag = drag_scales(ctx)
    ff = ctx.free_flights.fit_all
    ratio = ff.a_per_s / a_nom
    det_d = Detection(abs(ratio - 1.0), ff.a_sigma / a_nom, SYSTEMATIC_DAMPING_SHARE, DAMPING_UNIT, DETECTION_Z,
                      sigma_factor=SIGMA_FACTOR_DAMPING)
    det_f = Detection(ff.b_rad_per_s2 / drag, ff.b_sigma / drag, SYSTEMATIC_FRICTION_SHARE, FRICTION_UNIT, DETECTION_Z,
                      sigma_factor=SIGMA_FACTOR_FRICTION)
    ev_d = (f"free flight over {ff.n_segments} disconnections ({ff.n_samples} samples, driven speed "
            f"{ff.speed_range_rad_per_s[0]:.2f}-{ff.speed_range_rad_per_s[1]:.2f} rad/s): "
            f"c/I = {ff.a_per_s:.4f} +- {ff.a_sigma:.4f} 1/s against {a_nom:.4f} from the rig file "
            f"(ratio {ratio:.4f}; z {det_d.z:.1f} with the standard error x {SIGMA_FACTOR_DAMPING:g} and a systematic "
            f"{SYSTEMATIC_DAMPING_SHARE:.2%}, threshold "
            f"{DETECTION_Z:g}: limit {det_d.limit:.2%})")
    ev_f = (f"free flight: dry deceleration T_f/I = {ff.b_rad_per_s2:.3f} +- {ff.b_sigma:.3f} "
            f"rad/s^2 (viscous drag at the gross speed: {drag:.2f} rad/s^2; z {det_f.z:.1f} with the standard error x "
            f"{SIGMA_FACTOR_FRICTION:g} and a systematic "
            f"{SYSTEMATIC_FRICTION_SHARE:.2%} of it, threshold {DETECTION_Z:g}: limit {det_f.limit:.2%})")
    return _DragState(ff.a_per_s * inertia, max(ff.b_rad_per_s2, 0.0) * inertia, ff.a_sigma * inertia,
                      ff.b_sigma * inertia, None, None, det_d.significant, det_f.significant, det_d, det_f, ev_d, ev_f, [])


def _from_amplitudes(ctx: AnalysisContext) -> _DragState:
    """Both drags fitted to the amplitudes of all runs (too few free flights)."""
    inertia, c_nom, _, drag = drag_scales(ctx)
    ff = ctx.free_flights.fit_all
    n_seg = 0 if ff is None else ff.n_segments
    notes = [f"only {n_seg} free-flight segments: damping and friction are fitted to the amplitudes of the "
             "training fold instead of measured in free flight, and cannot be told apart well"]
    c_all, c_bound = amplitude_fit(ctx, lambda a, v: damped(ctx, a, v), ctx.analyses, 0.5 * c_nom, 2.0 * c_nom, c_nom)
    t_all, t_bound = amplitude_fit(ctx, lambda a, v: rubbed(ctx, a, v), ctx.analyses, 0.0, 0.5 * drag * inertia, 0.0)
    ev_d = (f"no usable free flight ({n_seg} segments); damping fitted to the amplitudes: {c_all:.5f} N m s/rad "
            f"against {c_nom:.5f} in the rig file (ratio {c_all / c_nom:.3f})")
    ev_f = (f"no usable free flight ({n_seg} segments); friction fitted to the amplitudes: {t_all:.2e} N m "
            f"(viscous drag at the gross speed {drag * inertia:.2e} N m)")
    for what, b_, unit_v in (("damping", c_bound, f"{c_all:.5f} N m s/rad"), ("friction", t_bound, f"{t_all:.2e} N m")):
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
    # no standard error from an amplitude fit: its floor is the systematic error (z > threshold: beyond the floor)
    det_d = Detection(abs(c_all / c_nom - 1.0), 0.0, AMPLITUDE_FIT_DAMPING_MIN_CHANGE / DETECTION_Z, DAMPING_UNIT,
                      DETECTION_Z)
    det_f = Detection(t_all / (drag * inertia), 0.0, AMPLITUDE_FIT_FRICTION_FLOOR / DETECTION_Z, FRICTION_UNIT,
                      DETECTION_Z)
    return _DragState(c_all, t_all, float("nan"), float("nan"), c_bound, t_bound, det_d.significant, det_f.significant,
                      det_d, det_f, ev_d, ev_f, notes)


def _apply_preference(ctx: AnalysisContext, s: _DragState, hyp: identify.DragHypotheses | None) -> str | None:
    """Where both drags explain the amplitudes, the free flights fitted with one drag at a time
    decide, and the favoured parameter is theirs (a direct measurement) instead of the amplitude fit."""
    inertia = ctx.inertia_kgm2
    pref = hyp.preferred() if hyp is not None else None
    if hyp is not None:
        text = (f"; the {hyp.n_segments} free flights, fitted with one drag at a time: damping alone c/I = "
                f"{hyp.a_damping_only_per_s:.4f} 1/s, or friction alone T_f = "
                f"{hyp.b_friction_only_rad_per_s2 * inertia:.2e} N m with the rig file's damping; friction "
                f"fits them better by chi-square {hyp.delta_chi2:+.1f} (sign kept in {hyp.bootstrap_share:.0%} of "
                f"bootstrap resamples of the segments)")
        s.ev_d += text
        s.ev_f += text
    if pref is not None and (hyp.delta_chi2 ** 2 < DRAG_PREFERENCE_STRONG_CHI2
                             or hyp.bootstrap_share < DRAG_PREFERENCE_STRONG_SHARE):
        s.notes.append(f"the free flights' preference between damping and friction is weak (chi-square "
                       f"{hyp.delta_chi2:+.1f}, sign kept in {hyp.bootstrap_share:.0%} of bootstrap resamples)")
    if pref == "coulomb_friction":
        s.sig_d = False
        s.t_all = max(hyp.b_friction_only_rad_per_s2, 0.0) * inertia
        s.ev_f += f" -> friction, {s.t_all:.2e} N m from the free flights"
        s.notes.append("damping and friction both explain the amplitudes; the few free flights favour dry friction "
                       "(the deceleration is offset, not scaled with the speed): friction is taken from them")
    elif pref == "damping":
        s.sig_f = False
        s.c_all = hyp.a_damping_only_per_s * inertia
        s.ev_d += f" -> damping, {s.c_all:.5f} N m s/rad from the free flights"
        s.notes.append("damping and friction both explain the amplitudes; the few free flights favour viscous damping "
                       "(the deceleration scales with the speed): damping is taken from them")
    return pref


def _strong_friction_preference(hyp: identify.DragHypotheses | None) -> bool:
    """The one-drag fits prefer friction beyond doubt (chi-square and bootstrap share both strong)."""
    return (hyp is not None and hyp.preferred() == "coulomb_friction"
            and hyp.delta_chi2 ** 2 >= DRAG_PREFERENCE_STRONG_CHI2 and hyp.bootstrap_share >= DRAG_PREFERENCE_STRONG_SHARE)


def _friction_at_rig_damping(ctx: AnalysisContext, s: _DragState,
                             hypotheses: Callable[[], identify.DragHypotheses | None]) -> bool:
    """Friction with the rig file's damping where free flight does not contradict that damping
    (identify.friction_at_fixed_damping): the joint fit's b pairs with the joint a, the model uses
    the rig file's; the joint one stays where damping is off as well.

    Where neither drag is significant in the joint fit but the one-drag fits prefer friction
    strongly (:func:`_strong_friction_preference`), the joint fit has traded the dry drag for a
    little more damping (its two regressors nearly collinear over the flights' narrow speed range:
    the other rig's friction of 6.9e-3 N m read T_f/I 0.92 +- 0.15 rad/s^2 at 1.017x the damping,
    z 3.2): friction is then detected in the fit at the rig file's damping (1.326 +- 0.005 there,
    true 1.332), with the same systematic and threshold."""
    ff = ctx.free_flights
    if not ff.usable_all or s.sig_d:
        return False
    if not s.sig_f and not _strong_friction_preference(hypotheses()):
        return False
    inertia, _, a_nom, drag = drag_scales(ctx)
    fixed = identify.friction_at_fixed_damping(list(ff.flights_all), a_nom, gravity_fixed=ff.hold_all)
    if fixed is None:
        return False
    if not s.sig_f:
        det = Detection(fixed[0] / drag, fixed[1] / drag, SYSTEMATIC_FRICTION_SHARE, FRICTION_UNIT, DETECTION_Z,
                        sigma_factor=SIGMA_FACTOR_FRICTION)
        hyp = hypotheses()
        s.ev_f += (f"; the joint fit trades the two drags (their regressors nearly collinear over these speeds), "
                   f"the flights fitted with one drag at a time prefer friction (chi-square {hyp.delta_chi2:+.1f}, "
                   f"sign kept in {hyp.bootstrap_share:.0%} of bootstrap resamples) and the damping is within its "
                   f"limit: with c/I held at the rig file's, the dry deceleration's share is {det.effect:.2%} "
                   f"(z {det.z:.1f}, limit {det.limit:.2%})")
        if not det.significant:
            return False
        s.sig_f, s.det_f = True, det
    s.t_all, s.t_sigma = max(fixed[0], 0.0) * inertia, fixed[1] * inertia
    s.ev_f += (f"; with c/I held at the rig file's {a_nom:.4f} 1/s (free flight does not contradict it): "
               f"T_f/I = {fixed[0]:.3f} +- {fixed[1]:.3f} rad/s^2 -> {s.t_all:.2e} N m")
    return True


def measure_drags(ctx: AnalysisContext) -> DragMeasurement:
    """Both drags on all runs: from free flight when usable, else from the amplitudes (and the few
    flights' one-drag preference where both are significant)."""
    ff = ctx.free_flights
    _, _, a_nom, _ = drag_scales(ctx)
    s = _from_free_flight(ctx) if ff.usable_all else _from_amplitudes(ctx)
    if min((a.min_driven_speed_rad_per_s for a in ctx.analyses), default=1.0) <= 0:
        s.notes.insert(0, "the driven shaft reverses in some runs: the Coulomb term is not a constant drag there")
    hyp_all: list = []

    def hypotheses() -> identify.DragHypotheses | None:
        """identify.compare_drag_hypotheses over all runs' flights (computed once)."""
        if not hyp_all:
            hyp_all.append(identify.compare_drag_hypotheses(list(ff.flights_all), a_nom, gravity_fixed=ff.hold_all))
        return hyp_all[0]

    pref, hyp_fold = None, {}
    if not ff.usable_all and s.sig_d and s.sig_f:
        pref = _apply_preference(ctx, s, hypotheses())
        if pref is not None:
            hyp_fold = {f: identify.compare_drag_hypotheses(list(ff.flights_fold[f]), a_nom,
                                                            gravity_fixed=ff.hold_fold[f]) for f in FOLDS}
    fixed_a = _friction_at_rig_damping(ctx, s, hypotheses)
    tie = DragPreference.of(hypotheses()) if s.sig_d and s.sig_f else None
    return DragMeasurement(s, pref, hyp_fold, fixed_a, tie)


class _DragCandidate(FoldFittedCandidate):
    """A candidate reading the shared :class:`DragMeasurement`."""

    def __init__(self, drags: DragMeasurement) -> None:
        self.drags = drags


class DampingCandidate(_DragCandidate):
    """The driven gear's viscous damping differs from the rig file's."""

    name = "damping"
    stage = "candidate damping"

    def measure(self, ctx: AnalysisContext) -> Evidence:
        s = self.drags.state
        return Evidence.of(s.ev_d, s.det_d, self.drags.direct(ctx, self.name), tuple(s.notes), significant=s.sig_d)

    def parameters(self, ctx: AnalysisContext) -> dict:
        s, inertia = self.drags.state, ctx.inertia_kgm2
        return {
            "damping_nms_per_rad": s.c_all,
            "damping_sigma_nms_per_rad": s.c_sigma,
            "damping_amplitude_fit_bound": s.c_bound if self.drags.preference != "damping" else None,
            "rig_file_damping_nms_per_rad": ctx.rig.damping_nms_per_rad,
            "delta": s.c_all / (inertia * ctx.rotation_hz),
        }

    def fit(self, ctx: AnalysisContext, fold: int) -> float:
        c_nom = ctx.rig.damping_nms_per_rad
        if not self.drags.state.sig_d:
            return c_nom
        ff, inertia = ctx.free_flights, ctx.inertia_kgm2
        if ff.usable_all and ff.usable(ff.fit_fold[fold]):
            return ff.fit_fold[fold].a_per_s * inertia
        hyp = self.drags.hypotheses_fold.get(fold)
        if self.drags.preference == "damping" and hyp is not None and hyp.a_damping_only_per_s > 0:
            return hyp.a_damping_only_per_s * inertia
        return amplitude_fit(ctx, lambda a, v: damped(ctx, a, v), ctx.folds.training[fold],
                             0.5 * c_nom, 2.0 * c_nom, c_nom)[0]

    def extend(self, ctx: AnalysisContext, a: RunAnalysis, inputs: RunModelInputs, fitted: float) -> RunModelInputs:
        return replace(inputs, damping_nms_per_rad=fitted)


class CoulombFrictionCandidate(_DragCandidate):
    """A dry (Coulomb) friction torque on the driven gear, absent from the seed's model."""

    name = "coulomb_friction"
    stage = "candidate friction"

    def measure(self, ctx: AnalysisContext) -> Evidence:
        s = self.drags.state
        return Evidence.of(s.ev_f, s.det_f, self.drags.direct(ctx, self.name), significant=s.sig_f)

    def parameters(self, ctx: AnalysisContext) -> dict:
        s = self.drags.state
        return {"friction_torque_nm": s.t_all, "friction_sigma_nm": s.t_sigma,
                "friction_amplitude_fit_bound": s.t_bound if self.drags.preference != "coulomb_friction" else None}

    def fit(self, ctx: AnalysisContext, fold: int) -> float:
        if not self.drags.state.sig_f:
            return 0.0
        ff, inertia = ctx.free_flights, ctx.inertia_kgm2
        a_nom = ctx.rig.damping_nms_per_rad / inertia
        if self.drags.friction_at_rig_damping and ff.usable(ff.fit_fold[fold]):
            fixed_f = identify.friction_at_fixed_damping(list(ff.flights_fold[fold]), a_nom, n_bootstrap=0,
                                                         gravity_fixed=ff.hold_fold[fold])
            if fixed_f is not None:
                return max(fixed_f[0], 0.0) * inertia
        if ff.usable_all and ff.usable(ff.fit_fold[fold]):
            return max(ff.fit_fold[fold].b_rad_per_s2, 0.0) * inertia
        hyp = self.drags.hypotheses_fold.get(fold)
        if self.drags.preference == "coulomb_friction" and hyp is not None:
            return max(hyp.b_friction_only_rad_per_s2, 0.0) * inertia
        drag = drag_scales(ctx)[3]
        return amplitude_fit(ctx, lambda a, v: rubbed(ctx, a, v), ctx.folds.training[fold],
                             0.0, 0.5 * drag * inertia, 0.0)[0]

    def extend(self, ctx: AnalysisContext, a: RunAnalysis, inputs: RunModelInputs, fitted: float) -> RunModelInputs:
        return replace(inputs, friction_nm=fitted)
