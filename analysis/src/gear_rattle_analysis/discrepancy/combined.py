"""Several causes at once: the combined extension of several candidates, predicted held out.

A combination applies each member's change (:meth:`.candidate.Candidate.extend`, with that member's
parameters fitted on the training fold, as the member alone uses them) on top of the baseline's
inputs, in the loop's order, and predicts each run with the one member whose model is not the plain
1-DOF one (:attr:`.candidate.Candidate.own_predictor`: the tooth errors' compliant-drive ensemble,
run on the combined inputs), else the 1-DOF model.  Every subset of two or more members of the pool
(:func:`.decision.combination_pool`) is predicted, so that the decision can measure what each member
adds (the drop of the held-out gain when it is left out).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from itertools import combinations as subsets

from .candidate import Candidate
from .context import AnalysisContext
from .decision import CombinationRecord
from .scoring import Predictions, rms_error, score

__all__ = ["CombinationResult", "predict_combination", "evaluate_combinations"]


@dataclass(frozen=True)
class CombinationResult:
    """A combined extension's record for the decision and its predictions for the report."""

    record: CombinationRecord
    predictions: Predictions = field(default_factory=dict, repr=False)


def predict_combination(ctx: AnalysisContext, members: Sequence[Candidate]) -> Predictions:
    """Every run predicted with all ``members``' changes together (see the module docstring)."""
    fitted = {c.name: c.fold_parameters(ctx) for c in members}
    own = [c for c in members if c.own_predictor]
    predictor = own[-1] if own else members[0]
    stage = "combined " + " + ".join(c.name for c in members)
    out: Predictions = {}
    for i, a in enumerate(ctx.analyses):
        f = ctx.folds.fold_of[a.run.id]
        inputs = ctx.inputs(a)
        for c in members:
            inputs = c.extend(ctx, a, inputs, fitted[c.name][f])
        out[a.run.id] = predictor.predict_extended(ctx, a, inputs, fitted[predictor.name][f])
        ctx.tick(stage, i + 1, len(ctx.analyses))
    return out


def evaluate_combinations(ctx: AnalysisContext, candidates: Mapping[str, Candidate],
                          pool: Sequence[str]) -> dict[frozenset, CombinationResult]:
    """Every subset of two or more of ``pool`` (names, in the loop's order): predicted and scored."""
    out: dict[frozenset, CombinationResult] = {}
    for k in range(2, len(pool) + 1):
        for names in subsets(pool, k):
            pred = predict_combination(ctx, [candidates[n] for n in names])
            err = rms_error(pred, ctx.analyses)
            out[frozenset(names)] = CombinationResult(CombinationRecord(tuple(names), score(err, ctx.error_baseline_rad),
                                                                        err), pred)
    return out
