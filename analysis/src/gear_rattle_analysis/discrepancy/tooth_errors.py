"""Tooth errors: the static transmission error beyond the eccentricity sinusoid.

Measured directly in the unforced baselines: the chi-square of the STE residual's Fourier profile
over noise (:func:`gear_rattle_analysis.identify.tooth_error_profile`).  The extension takes the
measured profile as the contact boundary (:mod:`.tooth_boundaries`): pooled over the runs'
baselines (registered by each run's eccentricity phase) or measured in the forced runs' contact
phases, the source chosen per fold on its training runs; in a model whose drive yields to the mesh
(:mod:`gear_rattle_analysis.compliant_drive`: the drive an inertia on its servo, its dynamic
stiffness fitted to the baselines' tooth harmonics; each run predicted as the mean over the
boundary's uncertainty), or, when the drive's response cannot be identified, the 1-DOF model with
the boundary corrected for the contact alone, at its measured scale unless another scale is clearly
better on the training fold.  The paper's Eq. 67 (contact-loss velocity V, S = 0) is the
alternative, chosen for a fold only where clearly better on its training runs.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field, replace

import numpy as np

from .. import identify
from ..predict import (
    BOUNDARY_ENSEMBLE_PAIRS,
    BOUNDARY_RELATIVE_UNCERTAINTY,
    RunModelInputs,
    RunPrediction,
    mean_over_boundary_uncertainty,
    predict_run,
)
from .candidate import Candidate, CandidateResult, Evidence, finish_score
from .context import AnalysisContext
from .detection import Detection
from .run_analysis import RunAnalysis
from .scoring import FOLDS, GridFits, Predictions, loo_fit_error, rms_error, score, signed_error
from .thresholds import (
    BOUNDARY_SOURCE_PERIODS,
    DETECTION_Z,
    EQ67_V_GRID_SCALES,
    SIGMA_FACTOR_TOOTH,
    SYSTEMATIC_TOOTH_COUNTS,
    SYSTEMATIC_TOOTH_MIN_RAD,
    TOOTH_FLANK_MIN_SIGMA,
    TOOTH_PROFILE_SCALES,
)
from .tooth_boundaries import (
    BaselineProfiles,
    baseline_profiles,
    boundary_noise_power,
    contact_boundary,
    forced_contact_boundary,
    forced_contact_wanted,
)

__all__ = ["ToothBoundaries", "ToothFoldExtension", "ToothErrorsCandidate", "tooth_error_detection"]

TWO_PI = 2.0 * math.pi
STAGE = "candidate tooth errors"
EQ67 = "eq67_contact_loss_velocity"


@dataclass
class ToothBoundaries:
    """The boundaries the extension may use, per source (``"baseline"``, ``"forced_contact"``) and run,
    and which source predicts each fold (``source_per_fold``, chosen on its training runs)."""

    profiles: BaselineProfiles
    compliance: dict
    use_compliant: bool
    by_source: dict
    harmonics: np.ndarray
    forced_contact: object | None
    forced_contact_skipped: str | None
    source_per_fold: dict = field(default_factory=lambda: {0: "baseline", 1: "baseline"})
    source_text: str = ""

    @property
    def quoted(self) -> dict:
        """The boundary the report quotes: the one both folds use, else the baselines'."""
        s = self.source_per_fold
        return self.by_source[s[0] if s[0] == s[1] else "baseline"]


def _boundaries(ctx: AnalysisContext, significant: bool) -> ToothBoundaries:
    """The boundary measured in the baselines, and in the forced runs' contact phases where wanted."""
    analyses, rig, choices = ctx.analyses, ctx.rig, ctx.choices
    bp = baseline_profiles(analyses, rig)
    # the drive yields to the mesh at the tooth frequencies (compliant_drive): identified from the
    # baselines, it replaces the 1-DOF model's displacement-source drive in the extension
    compliance = {a.run.id: bp.compliance.get(round(a.run.rotation_hz, 6)) for a in analyses}
    use_compliant = all(c is not None for c in compliance.values())
    raw = {a.run.id: contact_boundary(bp.relative[a.run.id], bp.drive[a.run.id], a.run.rotation_hz, rig, choices,
                                      use_compliant) for a in analyses}
    noise_power = boundary_noise_power(analyses, rig, choices, bp, raw, use_compliant)
    by_source = {"baseline": {a.run.id: identify.denoised_profile(raw[a.run.id], noise_power[a.run.id])
                              for a in analyses}}
    harmonics = max((raw[a.run.id].harmonics for a in analyses), key=len)
    skipped = (forced_contact_wanted(analyses, rig, use_compliant, int(harmonics.max()) if harmonics.size else 0)
               if significant else "no tooth errors beyond the detection limit")
    forced = (None if skipped else  # tried with the compliant drive only
              forced_contact_boundary(analyses, rig, choices, harmonics, next(iter(compliance.values()))))
    if forced is not None:
        by_source["forced_contact"] = {
            a.run.id: identify.denoised_profile(identify.rotated_profile(forced.profile, a.fit.phase_rad),
                                                forced.noise_power_rad2) for a in analyses}
    return ToothBoundaries(bp, compliance, use_compliant, by_source, harmonics, forced, skipped)


def _choose_sources(ctx: AnalysisContext, tb: ToothBoundaries) -> None:
    """One prediction per run and boundary (one member, BOUNDARY_SOURCE_PERIODS steady periods): the
    boundary with the lower RMS error on a fold's training runs predicts that fold."""
    from ..compliant_drive import predict_run_compliant

    analyses = ctx.analyses
    quick = {}
    for src, bnd in tb.by_source.items():
        err = np.full(len(analyses), np.nan)
        for i, a in enumerate(analyses):
            if not math.isfinite(a.mean_amplitude_rad):
                continue
            # (tried only with the compliant drive: forced_contact_wanted)
            inp = replace(ctx.inputs(a), tooth_profile=bnd[a.run.id])
            amp = predict_run_compliant(inp, tb.compliance[a.run.id],
                                        n_steady_periods=BOUNDARY_SOURCE_PERIODS).mean_amplitude_rad
            err[i] = signed_error(amp, a, ctx.rig.backlash_rad)
            ctx.tick(f"tooth errors: {src.replace('_', ' ')} boundary", i + 1, len(analyses))
        quick[src] = err
    texts = []
    for f in FOLDS:
        rows = list(ctx.folds.training_rows[f])
        rms_src = {src: float(np.sqrt(np.nanmean(e[rows] ** 2))) if np.isfinite(e[rows]).any() else float("inf")
                   for src, e in quick.items()}
        tb.source_per_fold[f] = min(rms_src, key=lambda k_: (rms_src[k_], k_ != "baseline"))
        texts.append(f"fold {f}: baseline {1e3 * rms_src['baseline']:.2f}, forced contact "
                     f"{1e3 * rms_src['forced_contact']:.2f} mrad -> {tb.source_per_fold[f].replace('_', ' ')}")
    tb.source_text = "; ".join(texts)


def _boundary_parameters(ctx: AnalysisContext, tb: ToothBoundaries, rms_med: float) -> tuple[dict, str, str]:
    """The identified boundary's parameters, the evidence it adds, and the profile's source sentence."""
    analyses, rig = ctx.analyses, ctx.rig
    bp, boundary = tb.profiles, tb.quoted
    corr_med = float(np.median(bp.correlation)) if bp.correlation.size else float("nan")
    source = ("the STE profile pooled over all runs' baselines (registered by each run's eccentricity phase; "
              f"each run's own profile correlates {corr_med:.2f} with it, median)" if bp.pooled else
              "each run's own baseline STE profile (the runs' profiles disagree: median correlation "
              f"{corr_med:.2f} with the pooled one, not pooled)")
    boundary_rms = float(np.median([boundary[a.run.id].rms_rad for a in analyses]))
    fc, skipped = tb.forced_contact, tb.forced_contact_skipped
    # The identified tooth error is the boundary's RMS: the static transmission error with the
    # contact's (and the drive's) deflection under the mesh torque taken out.  The baseline STE
    # itself also holds the dynamic response to it, which grows as the tooth frequency nears the
    # drive's resonance (measured on the simulated rig: baseline RMS +5..+22 % over 8 seeds and
    # +16 / +45 % on a 30-tooth rig at 0.8 Hz, the boundary -12..+1 % and -1 / +16 %).
    params = {
        "tooth_error_rms_rad": boundary_rms,
        "baseline_ste_rms_rad": rms_med,
        "boundary_profile_rms_rad": boundary_rms,
        "profile_source": "pooled over runs" if bp.pooled else "each run's own baseline",
        "profile_pool_consistency_sigma": float(np.median(bp.consistency_sigma)) if bp.consistency_sigma.size else float("nan"),
        "profile_pool_correlation": corr_med,
        "boundary_source_per_fold": [tb.source_per_fold[0], tb.source_per_fold[1]],
        "boundary_source_selection": tb.source_text or (
            f"the baselines' ({skipped})" if skipped else
            "the baselines' (the forced runs' contact phases do not determine the boundary: too few samples "
            "in contact or part of the revolution never in contact)"),
        "forced_contact_boundary": None if fc is None else {
            "rms_rad": float(np.median([tb.by_source["forced_contact"][a.run.id].rms_rad for a in analyses])),
            "samples": fc.n_samples, "runs": fc.n_runs,
            "contact_share": fc.contact_share,
            "residual_rms_counts": fc.residual_rms_rad / rig.encoder_resolution_rad,
            "condition": fc.condition},
    }
    text = (f"; the static transmission error behind it (the contact boundary, the mesh's dynamic "
            f"deflection removed): RMS {boundary_rms:.2e} rad")
    if tb.source_text:
        text += ("; the boundary measured both in the baselines and in the forced runs' contact phases "
                 f"(where the encoders dither), the one with the lower error on a fold's training runs "
                 f"predicting it ({tb.source_text})")
    return params, text, source


def _compliant_extension(ctx: AnalysisContext, tb: ToothBoundaries, source: str) -> tuple[dict, str, dict]:
    """The compliant-drive extension: its parameters, evidence, and every run's ensemble prediction under
    each boundary some fold uses (source -> run id -> prediction)."""
    from ..compliant_drive import predict_run_compliant_ensemble

    choices = ctx.choices
    dc = next(iter(tb.compliance.values()))
    params = {
        "extension": "measured_ste_profile_boundary_compliant_drive",
        "drive_inertia_kgm2": dc.inertia_kgm2,
        "drive_inertia_sigma_kgm2": dc.inertia_sigma_kgm2,
        "drive_stiffness_nm_per_rad": dc.stiffness_nm_per_rad,
        "drive_damping_nms_per_rad": dc.damping_nms_per_rad,
        "drive_fit_harmonics": dc.n_harmonics,
        "drive_fit_relative_residual": dc.relative_residual,
        "contact_correction": (f"G = Y - T / (k + i w c_c) with the mesh torque T from the driven gear's measured "
                               f"motion (k {choices.contact_stiffness_nm_per_rad:g} N m/rad, c_c "
                               f"{choices.contact_damping_nms_per_rad:g} N m s/rad)"),
        "boundary_ensemble_members": 1 + 2 * BOUNDARY_ENSEMBLE_PAIRS,
        "boundary_relative_uncertainty": BOUNDARY_RELATIVE_UNCERTAINTY,
    }
    text = (f"; extension: {source} as the contact boundary (corrected for the contact's and the "
            f"drive's deflection), and the drive as an inertia on its servo, identified from the "
            f"baselines' tooth harmonics ({dc.n_harmonics} harmonics): J1 {dc.inertia_kgm2:.3g} kg m^2, "
            f"Kp {dc.stiffness_nm_per_rad:.3g} N m/rad, Kd {dc.damping_nms_per_rad:.3g} N m s/rad "
            f"(fit residual {100 * dc.relative_residual:.0f} %); each run predicted as the mean over the identified "
            f"boundary and {2 * BOUNDARY_ENSEMBLE_PAIRS} boundaries within its uncertainty "
            f"({100 * BOUNDARY_RELATIVE_UNCERTAINTY:.0f} % per harmonic); nothing fitted to amplitudes")
    # every run under each boundary some fold uses (the training runs of a fold are predicted with
    # its boundary where they enter the Eq. 67 comparison)
    by_source: dict[str, Predictions] = {}
    for src in sorted(set(tb.source_per_fold.values())):
        by_source[src] = {}
        for i, a in enumerate(ctx.analyses):
            by_source[src][a.run.id] = predict_run_compliant_ensemble(
                replace(ctx.inputs(a), tooth_profile=tb.by_source[src][a.run.id]), tb.compliance[a.run.id],
                n_steady_periods=ctx.n_steady_periods)
            ctx.tick(STAGE, i + 1, len(ctx.analyses))
    return params, text, by_source


@dataclass(frozen=True)
class ScaleFit:
    """The 1-DOF extension's boundary scale per fold (fitted or as measured) and on all runs, with
    the fast prediction's signed errors over the scale grid."""

    per_fold: dict
    fitted: dict
    all_runs: float
    errors: np.ndarray


def _one_dof_extension(ctx: AnalysisContext, tb: ToothBoundaries, grid: GridFits, source: str) -> tuple[dict, str, ScaleFit]:
    """The 1-DOF extension (the drive's response to the mesh not identified): the baselines' boundary
    corrected for the model's contact, its scale kept at 1 unless another is clearly better."""
    choices = ctx.choices
    beta_grid = list(TOOTH_PROFILE_SCALES)
    # the baselines' boundary (the forced runs' contact phases are tried with the compliant drive only)
    errors = grid.error_matrix(_with_profile(ctx, tb, "baseline"), beta_grid, "candidate tooth errors (fit)")
    per_fold, fitted, all_runs = grid.fit_unless_default_holds(errors, beta_grid, 1.0)
    params = {
        "extension": "measured_ste_profile_boundary",
        "profile_scale": all_runs,
        "profile_scale_per_fold": [per_fold[0], per_fold[1]],
        "profile_scale_fitted_per_fold": [fitted[0], fitted[1]],
        "contact_correction": (f"inverse of the model's contact (k {choices.contact_stiffness_nm_per_rad:g} N m/rad, "
                               f"c_c {choices.contact_damping_nms_per_rad:g} N m s/rad)"),
        "boundary_ensemble_members": 1 + 2 * BOUNDARY_ENSEMBLE_PAIRS,
        "boundary_relative_uncertainty": BOUNDARY_RELATIVE_UNCERTAINTY,
    }
    text = (f"; extension: {source} as the contact boundary, corrected for the "
            "model's contact deflection, scaled by " + ", ".join(
                f"{per_fold[f]:g} (fold {f}, {'fitted on the other fold' if fitted[f] else 'as measured'})"
                for f in FOLDS) + " (a scale other than 1 only where it is clearly better on the "
            "training fold; the drive's response to the mesh could not be identified from the baselines); each "
            f"run predicted as the mean over that boundary and {2 * BOUNDARY_ENSEMBLE_PAIRS} within "
            f"its uncertainty ({100 * BOUNDARY_RELATIVE_UNCERTAINTY:.0f} % per harmonic)")
    return params, text, ScaleFit(per_fold, fitted, all_runs, errors)


def _with_profile(ctx: AnalysisContext, tb: ToothBoundaries, source: str):
    def make(a: RunAnalysis, beta: float) -> RunModelInputs:
        return replace(ctx.inputs(a), tooth_profile=identify.scaled_profile(tb.by_source[source][a.run.id], beta))
    return make


def _with_sv(ctx: AnalysisContext, a: RunAnalysis, sv: tuple[float, float]) -> RunModelInputs:
    """The paper's Eq. 67 perturbation (S, V) of the contact-loss condition."""
    return replace(ctx.inputs(a), contact_law="impact", loss_perturbation=sv)


@dataclass(frozen=True)
class Eq67Alternative:
    """The Eq. 67 alternative: V per fold, (S, V) on all runs, and the signed errors over its grid."""

    per_fold: dict
    all_runs: tuple[float, float]
    errors: np.ndarray


def _eq67_grid(ctx: AnalysisContext, grid: GridFits, rms_med: float) -> Eq67Alternative:
    """The paper's Eq. 67 as the alternative (one parameter, S = 0: with a handful of informative runs per
    fold a two-parameter (S, V) grid over-fitted), V in units of the profile's RMS slip speed."""
    v_scale = rms_med * TWO_PI * ctx.rig.teeth * ctx.rotation_hz
    v_grid = [(0.0, -v_ * v_scale) for v_ in EQ67_V_GRID_SCALES]
    errors = grid.error_matrix(lambda a, sv: _with_sv(ctx, a, sv), v_grid, "alternative Eq. 67 (fit)")
    per_fold, all_runs = grid.fit_per_fold(errors, v_grid)
    return Eq67Alternative(per_fold, all_runs, errors)


def _profile_predictions(ctx: AnalysisContext, tb: ToothBoundaries, scale: ScaleFit | None) -> Predictions:
    """The 1-DOF extension's predictions, averaged over the boundary's uncertainty (the baseline
    model's where no scale was identified)."""
    out = {}
    for i, a in enumerate(ctx.analyses):
        f = ctx.folds.fold_of[a.run.id]
        if scale is not None and f in scale.per_fold:
            inp = _with_profile(ctx, tb, tb.source_per_fold[f])(a, scale.per_fold[f])
        else:
            inp = ctx.inputs(a)
        out[a.run.id] = mean_over_boundary_uncertainty(
            lambda inp_: predict_run(inp_, n_steady_periods=ctx.n_steady_periods), inp)
        ctx.tick(STAGE, i + 1, len(ctx.analyses))
    return out


def _choose_extension(ctx: AnalysisContext, result: CandidateResult, tb: ToothBoundaries, alt: Eq67Alternative,
                      scale: ScaleFit | None, compliant_by_source: dict | None, profile_pred: Predictions) -> None:
    """Which extension predicts each held-out fold, decided on its training fold alone: the profile
    extension (the measured physics; it fits nothing to the amplitudes, or one scale) unless Eq. 67
    (V fitted, so judged by its leave-one-out errors) is better on those runs by more than two
    standard errors of the paired difference (clearly_better)."""
    from .scoring import clearly_better

    analyses, params = ctx.analyses, result.parameters
    alt_pred = ctx.predict_all("alternative Eq. 67", lambda a, f: _with_sv(ctx, a, alt.per_fold[f]))
    alt_score = score(rms_error(alt_pred, analyses), ctx.error_baseline_rad)
    params["eq67_alternative_score"] = alt_score
    result.evidence += ("; the paper's Eq. 67 alternative (contact-loss velocity V per fold: "
                        + ", ".join(f"{alt.per_fold[f][1]:+.4f} rad/s" for f in FOLDS)
                        + f") scores {alt_score:.2f} on the same held-out runs")
    profile_name = params["extension"]
    chosen, loo_text = {}, []
    for f in FOLDS:
        rows = ctx.folds.training_rows[f]
        if compliant_by_source is not None:  # the training runs under the fold's own boundary
            by_src = compliant_by_source[tb.source_per_fold[f]]
            fold_prof = np.array([[signed_error(by_src[a.run.id].mean_amplitude_rad, a, ctx.rig.backlash_rad)
                                   if math.isfinite(a.mean_amplitude_rad) else np.nan] for a in analyses])
        else:  # the scale's own column where it was kept as measured; leave-one-out over the grid where fitted
            fold_prof = scale.errors
            if not scale.fitted[f]:
                fold_prof = fold_prof[:, [list(TOOTH_PROFILE_SCALES).index(scale.per_fold[f])]]
        e_prof, _, sq_prof = loo_fit_error(fold_prof, rows, per_run=True)
        e_alt, _, sq_alt = loo_fit_error(alt.errors, rows, per_run=True)
        chosen[f] = EQ67 if clearly_better(sq_prof, sq_alt) else profile_name
        loo_text.append(f"fold {f}: profile {1e3 * e_prof:.2f}, Eq. 67 {1e3 * e_alt:.2f} mrad -> "
                        + ("Eq. 67" if chosen[f] != profile_name else "profile"))
    params["extension_per_fold"] = [chosen[0], chosen[1]]
    params["extension_selection"] = ("leave-one-out RMS error on the training fold of each held-out fold; "
                                     "Eq. 67 only where clearly better (paired, > 2 standard errors) "
                                     "(" + "; ".join(loo_text) + ")")
    if any(chosen[f] != profile_name for f in FOLDS):
        result.predictions = {a.run.id: (alt_pred if chosen[ctx.folds.fold_of[a.run.id]] != profile_name
                                         else profile_pred)[a.run.id] for a in analyses}
        params["profile_extension_score"] = score(rms_error(profile_pred, analyses), ctx.error_baseline_rad)
        result.evidence += ("; Eq. 67 predicts a held-out fold where its leave-one-out errors on the training fold "
                            "are lower than the profile's by more than two standard errors (" + "; ".join(loo_text) + ")")


@dataclass(frozen=True)
class ToothFoldExtension:
    """What predicts one fold: ``kind`` ``"compliant"`` (the boundary from ``source`` in the
    compliant-drive ensemble), ``"profile"`` (the 1-DOF model with the boundary at ``scale``, averaged
    over its uncertainty), ``EQ67`` (the contact-loss perturbation ``sv``) or ``"none"`` (no
    extension: the effect is not significant)."""

    kind: str
    source: str = "baseline"
    scale: float = 1.0
    sv: tuple[float, float] | None = None


def _fold_extensions(ctx: AnalysisContext, tb: ToothBoundaries, params: dict, scale: ScaleFit | None,
                     alt: Eq67Alternative | None) -> dict[int, ToothFoldExtension]:
    """Each fold's extension as the candidate's own predictions used it."""
    chosen = params.get("extension_per_fold")
    out = {}
    for f in FOLDS:
        if alt is None:
            out[f] = ToothFoldExtension("none")
        elif chosen is not None and chosen[f] == EQ67:
            out[f] = ToothFoldExtension(EQ67, sv=alt.per_fold[f])
        elif tb.use_compliant:
            out[f] = ToothFoldExtension("compliant", tb.source_per_fold[f])
        else:
            out[f] = ToothFoldExtension("profile", tb.source_per_fold[f],
                                        scale.per_fold[f] if scale is not None and f in scale.per_fold else 1.0)
    return out


def tooth_error_detection(rig, rms_rad: np.ndarray) -> Detection:
    """The runs' median debiased STE RMS [rad] as a detection: the median's standard error (1.2533 times
    the mean's, from the runs' scatter; NaN for one run) and the quantisation pattern's systematic error."""
    rms_rad = np.asarray(rms_rad, dtype=float)
    sigma = (1.2533 * float(np.std(rms_rad, ddof=1)) / math.sqrt(rms_rad.size) if rms_rad.size > 1
             else float("nan"))
    systematic = max(SYSTEMATIC_TOOTH_COUNTS * rig.encoder_resolution_rad, SYSTEMATIC_TOOTH_MIN_RAD)
    return Detection(float(np.median(rms_rad)) if rms_rad.size else float("nan"), sigma, systematic, "rad",
                     DETECTION_Z, sigma_factor=SIGMA_FACTOR_TOOTH)


class ToothErrorsCandidate(Candidate):
    """The gears' static transmission error holds tooth errors beyond the eccentricity sinusoid."""

    name = "tooth_errors"
    stage = STAGE

    def _medians(self, ctx: AnalysisContext) -> tuple[np.ndarray, np.ndarray, list[int]]:
        sigmas = np.array([a.tooth.significance_sigma for a in ctx.analyses])
        rms = np.array([a.tooth.rms_debiased_rad for a in ctx.analyses])
        k_peak = []
        for a in ctx.analyses:
            spec = a.tooth.amplitude_spectrum()
            k_peak.append(int(a.tooth.harmonics[int(np.argmax(spec))]) if spec.size else 0)
        return sigmas, rms, k_peak

    def measure(self, ctx: AnalysisContext) -> Evidence:
        """The runs' median debiased STE RMS beyond the eccentricity sinusoid as a detection (its standard
        error that of a median over the runs, its systematic error the encoders' quantisation pattern,
        ``SYSTEMATIC_TOOTH_COUNTS`` counts), significant where its z is beyond ``DETECTION_Z`` and the median
        profile is beyond white noise (chi-square ``TOOTH_FLANK_MIN_SIGMA`` sigma)."""
        sigmas, rms, k_peak = self._medians(ctx)
        det = tooth_error_detection(ctx.rig, rms)
        significant = bool(np.median(sigmas) > TOOTH_FLANK_MIN_SIGMA and det.significant)
        text = (f"baseline STE beyond the eccentricity sinusoid: median RMS {np.median(rms):.2e} +- {det.sigma:.1e} rad "
                f"(noise {np.median([a.tooth.noise_rms_rad for a in ctx.analyses]):.1e} rad per sample; z "
                f"{det.z:.1f} with a systematic {det.systematic:.1e} rad, threshold {DETECTION_Z:g}: limit "
                f"{det.limit:.1e} rad), chi-square {np.median(sigmas):.1f} sigma above noise, strongest at harmonic "
                f"{int(np.median(k_peak)) if k_peak else 0} per revolution ({ctx.rig.teeth} teeth)")
        return Evidence.of(text, det, True, significant=significant)  # the STE spectrum

    def parameters(self, ctx: AnalysisContext) -> dict:
        _, rms, k_peak = self._medians(ctx)
        return {"tooth_error_rms_rad": float(np.median(rms)),
                "strongest_harmonic_per_rev": int(np.median(k_peak)) if k_peak else 0, "teeth": ctx.rig.teeth}

    own_predictor = True

    def predict(self, ctx: AnalysisContext) -> Predictions:
        return self.evaluate(ctx).predictions

    def fold_parameters(self, ctx: AnalysisContext) -> dict[int, ToothFoldExtension]:
        """Each fold's extension as :meth:`evaluate` chose it (call that first)."""
        return self._fold_extensions

    def extend(self, ctx: AnalysisContext, a: RunAnalysis, inputs: RunModelInputs,
               fitted: ToothFoldExtension) -> RunModelInputs:
        """The measured boundary (at its scale) as the contact's, or the Eq. 67 perturbation."""
        if fitted.kind == EQ67:
            return replace(inputs, contact_law="impact", loss_perturbation=fitted.sv)
        if fitted.kind == "none":
            return inputs
        profile = self._boundaries.by_source[fitted.source][a.run.id]
        if fitted.kind == "profile":
            profile = identify.scaled_profile(profile, fitted.scale)
        return replace(inputs, tooth_profile=profile)

    def predict_extended(self, ctx: AnalysisContext, a: RunAnalysis, inputs: RunModelInputs,
                         fitted: ToothFoldExtension) -> RunPrediction:
        """The compliant-drive ensemble or the 1-DOF model averaged over the boundary's uncertainty,
        on ``inputs`` (a combination's: the other causes' changes included), or the 1-DOF model (Eq. 67)."""
        if fitted.kind == "compliant":
            from ..compliant_drive import predict_run_compliant_ensemble

            return predict_run_compliant_ensemble(inputs, self._boundaries.compliance[a.run.id],
                                                  n_steady_periods=ctx.n_steady_periods)
        if fitted.kind == "profile":
            return mean_over_boundary_uncertainty(
                lambda inp_: predict_run(inp_, n_steady_periods=ctx.n_steady_periods), inputs)
        return predict_run(inputs, n_steady_periods=ctx.n_steady_periods)

    def evaluate(self, ctx: AnalysisContext) -> CandidateResult:
        """The boundaries, their source per fold, the extension (compliant drive or 1-DOF), the Eq. 67
        alternative and the extension per fold; then the score."""
        ev = self.measure(ctx)
        result = CandidateResult(self.name, self.parameters(ctx), ev.significant, ev.text, direct=ev.direct,
                                 statistic=ev.statistic, threshold=ev.threshold, detection=ev.detection)
        tb = _boundaries(ctx, ev.significant)
        if ev.significant and len(tb.by_source) > 1:
            _choose_sources(ctx, tb)
        scale = alt = compliant_by_source = None
        if ev.significant:
            rms_med = float(np.median([a.tooth.rms_debiased_rad for a in ctx.analyses]))
            grid = GridFits(ctx.analyses, ctx.folds, ctx.rig.backlash_rad, ctx.tick)
            params, text, source = _boundary_parameters(ctx, tb, rms_med)
            result.parameters.update(params)
            result.evidence += text
            if tb.use_compliant:
                params, text, compliant_by_source = _compliant_extension(ctx, tb, source)
            else:
                params, text, scale = _one_dof_extension(ctx, tb, grid, source)
            result.parameters.update(params)
            result.evidence += text
            alt = _eq67_grid(ctx, grid, rms_med)
            result.parameters.update({"eq67_alternative_s_rad": alt.all_runs[0],
                                      "eq67_alternative_v_rad_per_s": alt.all_runs[1]})
        if compliant_by_source is not None:
            profile_pred = {a.run.id: compliant_by_source[tb.source_per_fold[ctx.folds.fold_of[a.run.id]]][a.run.id]
                            for a in ctx.analyses}
        else:  # the 1-DOF extension, likewise averaged over the boundary's uncertainty
            profile_pred = _profile_predictions(ctx, tb, scale)
        result.predictions = profile_pred
        if alt is not None and alt.per_fold:
            _choose_extension(ctx, result, tb, alt, scale, compliant_by_source, profile_pred)
        self._boundaries = tb
        self._fold_extensions = _fold_extensions(ctx, tb, result.parameters, scale, alt)
        finish_score(result, ctx)
        return result
