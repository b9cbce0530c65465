"""Cross-validation scoring: the folds, the clipped RMS error, the score, and grid fits per fold.

The runs are split into two folds alternating over the (eps, phase) ordering; every parameter
fitted across runs is identified on one fold and used to predict the other.  A model's error is
the RMS over runs of predicted minus measured run amplitude, both clipped at the far flank
(``FAR_FLANK_FRACTION`` of the backlash); ``score = 1 - error(extended) / error(baseline)``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from ..predict import RunModelInputs, RunPrediction, predict_mean_fast
from ..threads import map_in_threads
from .run_analysis import RunAnalysis
from .thresholds import CLEARLY_BETTER_SIGMA, FAR_FLANK_FRACTION

__all__ = ["Predictions", "Folds", "make_folds", "clip_amplitude", "rms_error", "score", "signed_error",
           "loo_fit_error", "clearly_better", "GridFits", "finite"]

#: run id -> the model's prediction of that run
Predictions = dict[str, RunPrediction]
FOLDS = (0, 1)


def finite(v: float | None) -> float | None:
    """The value, or None where it is not a finite number (the report's null)."""
    return float(v) if v is not None and math.isfinite(v) else None


@dataclass(frozen=True)
class Folds:
    """The two folds: ``fold_of[run id]`` is the fold a run is predicted in; ``training[f]`` the runs
    (``training_rows[f]`` their indices in the analyses) that fit the parameters predicting fold f."""

    fold_of: Mapping[str, int]
    training: Mapping[int, tuple[RunAnalysis, ...]]
    training_rows: Mapping[int, tuple[int, ...]]


def make_folds(analyses: Sequence[RunAnalysis]) -> Folds:
    """Alternate the runs over their (eps, phase relative to the sinusoid, id) ordering."""
    order = sorted(analyses, key=lambda a: (round(a.run.eps_rad, 6), a.phase_rel_rad, a.run.id))
    fold_of = {a.run.id: i % 2 for i, a in enumerate(order)}
    index = {a.run.id: i for i, a in enumerate(analyses)}
    training = {f: tuple(a for a in analyses if fold_of[a.run.id] != f) for f in FOLDS}
    rows = {f: tuple(index[a.run.id] for a in training[f]) for f in FOLDS}
    return Folds(fold_of, training, rows)


def clip_amplitude(amplitude_rad: float, backlash_rad: float) -> float:
    """Amplitudes are compared up to the far-flank level (95 % of the backlash): beyond it a run
    traverses the backlash and its amplitude measures the backlash, not the dynamics."""
    return min(amplitude_rad, FAR_FLANK_FRACTION * backlash_rad)


def rms_error(pred: Mapping[str, RunPrediction], analyses: Sequence[RunAnalysis]) -> float:
    """The report's metric: RMS over runs of the clipped predicted minus measured amplitude [rad]."""
    errs = []
    for a in analyses:
        p = pred[a.run.id]
        if math.isfinite(a.mean_amplitude_rad) and math.isfinite(p.mean_amplitude_rad):
            bl = 2.0 * a.run_half_backlash
            errs.append(clip_amplitude(p.mean_amplitude_rad, bl) - clip_amplitude(a.mean_amplitude_rad, bl))
    return float(np.sqrt(np.mean(np.square(errs)))) if errs else float("nan")


def score(error_rad: float, error_baseline_rad: float) -> float:
    """``1 - error / baseline error`` (0 when the baseline is exact)."""
    return 1.0 - error_rad / error_baseline_rad if error_baseline_rad > 0 else 0.0


def signed_error(predicted_rad: float, a: RunAnalysis, backlash_rad: float) -> float:
    """Predicted minus measured run amplitude, both clipped as in the scores."""
    return clip_amplitude(predicted_rad, backlash_rad) - clip_amplitude(a.mean_amplitude_rad, backlash_rad)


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


def clearly_better(sq_a: np.ndarray, sq_b: np.ndarray, n_sigma: float = CLEARLY_BETTER_SIGMA) -> bool:
    """True when model b's squared errors are lower than model a's on the same runs by more than
    ``n_sigma`` standard errors of the paired mean difference (runs NaN in either are left out)."""
    d = np.asarray(sq_a, dtype=float) - np.asarray(sq_b, dtype=float)
    d = d[np.isfinite(d)]
    if d.size < 3:
        return False
    return bool(np.mean(d) > n_sigma * np.std(d, ddof=1) / math.sqrt(d.size))


@dataclass(frozen=True)
class GridFits:
    """One-parameter grid fits on the training folds, judged by the fast prediction's errors."""

    analyses: Sequence[RunAnalysis]
    folds: Folds
    backlash_rad: float
    tick: Callable[[str, int, int], None]

    def error_matrix(self, make: Callable[[RunAnalysis, object], RunModelInputs], grid: Sequence,
                     stage: str) -> np.ndarray:
        """Signed errors (runs x grid) of the fast prediction (NaN: unusable run); a grid value's runs
        are predicted side by side in threads (independent)."""
        out = np.full((len(self.analyses), len(grid)), np.nan)
        usable = [i for i, a in enumerate(self.analyses) if math.isfinite(a.mean_amplitude_rad)]
        for k, v in enumerate(grid):
            amps = map_in_threads(lambda i, v=v: predict_mean_fast(make(self.analyses[i], v)), usable)
            for i, amp in zip(usable, amps, strict=True):
                out[i, k] = signed_error(amp, self.analyses[i], self.backlash_rad)
            self.tick(stage, k + 1, len(grid))
        return out

    def fit_per_fold(self, errors: np.ndarray, grid: Sequence):
        """The grid value minimising the training fold's error, per test fold, and on all runs."""
        chosen = {f: grid[loo_fit_error(errors, self.folds.training_rows[f])[1]] for f in FOLDS}
        return chosen, grid[loo_fit_error(errors, range(len(self.analyses)))[1]]

    def fit_unless_default_holds(self, errors: np.ndarray, grid: Sequence, default):
        """Like fit_per_fold, but the physical ``default`` is kept unless the fitted value's
        leave-one-out squared errors on the training rows are lower than the default's by more than
        two standard errors of the paired difference (clearly_better).  Returns the value per fold,
        whether it was fitted per fold, and the value on all runs."""
        j0 = list(grid).index(default)

        def choose(rows) -> tuple[float, bool]:
            _, j, sq_fit = loo_fit_error(errors, rows, per_run=True)
            _, _, sq_default = loo_fit_error(errors[:, [j0]], rows, per_run=True)
            fitted = j != j0 and clearly_better(sq_default, sq_fit)
            return (grid[j] if fitted else default), fitted

        per_fold = {f: choose(self.folds.training_rows[f]) for f in FOLDS}
        return ({f: v for f, (v, _) in per_fold.items()}, {f: fit for f, (_, fit) in per_fold.items()},
                choose(range(len(self.analyses)))[0])
