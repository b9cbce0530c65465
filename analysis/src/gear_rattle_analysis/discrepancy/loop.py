"""The science loop, top-down: identify, predict, score every candidate, combine the significant
ones, name the causes (or none, or unexplained)."""

from __future__ import annotations

from collections.abc import Callable, Sequence

from ..params import GearRig, ModelChoices
from .backlash import BacklashCandidate
from .candidate import Candidate, CandidateResult
from .combined import evaluate_combinations
from .context import AnalysisContext, build_context
from .decision import DiscrepancySignificance, combination_pool, decide
from .drag import CoulombFrictionCandidate, DampingCandidate, DragMeasurement, measure_drags
from .result import DiscrepancyResult
from .run_analysis import MeasuredRun
from .servo_tracking import ServoTrackingCandidate
from .tooth_errors import ToothErrorsCandidate
from .unexplained import describe_residual, noise_floor_rad

__all__ = ["CANDIDATES", "analyse_runs", "candidate_set"]

#: the causes the loop can name (besides ``"none"``)
CANDIDATES = ("tooth_errors", "servo_tracking", "coulomb_friction", "damping", "backlash")


def candidate_set(drags: DragMeasurement) -> list[Candidate]:
    """The candidates, in the order they are evaluated, reported and their ties broken."""
    return [DampingCandidate(drags), CoulombFrictionCandidate(drags), ServoTrackingCandidate(), ToothErrorsCandidate(),
            BacklashCandidate()]


def analyse_runs(
    runs: Sequence[MeasuredRun],
    rig: GearRig,
    choices: ModelChoices | None = None,
    n_steady_periods: int = 30,
    progress: Callable[[str, int, int], None] | None = None,
    identify_contact: bool = True,
) -> DiscrepancyResult:
    """What the model gets wrong on a set of measured runs.  ``progress(stage, done, total)`` is called
    as work proceeds.

    ``identify_contact``: measure the contact stiffness in the forced runs that stay in contact
    (:func:`.contact.choose_contact`) and use it in place of ``choices``' (with the contact damping
    scaled to the same damping ratio); ``choices`` is used as given when False or when no two runs
    qualify.

    BLAS runs single-threaded inside (threadpoolctl): the matrices here are small, and a
    multi-threaded BLAS on a loaded 2-core machine was measured 30x slower on them.
    """
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        ctx = build_context(runs, rig, choices, n_steady_periods, progress, identify_contact)
        drags = measure_drags(ctx)
        candidates = {c.name: c for c in candidate_set(drags)}
        results = {name: c.evaluate(ctx) for name, c in candidates.items()}
        pool = combination_pool(results, drags.tie_preference)
        combos = evaluate_combinations(ctx, candidates, pool)
        return _result(ctx, results, drags, combos)


def _result(ctx: AnalysisContext, results: dict[str, CandidateResult], drags: DragMeasurement,
            combos: dict) -> DiscrepancyResult:
    discrepancy = DiscrepancySignificance(ctx.error_baseline_rad, noise_floor_rad(ctx, ctx.baseline),
                                          ctx.rig.backlash_rad)
    structure = ctx.structure
    decision = decide(results, ctx.error_baseline_rad, {k: v.record for k, v in combos.items()}, discrepancy,
                      drags.tie_preference, structure)
    notes = [*ctx.notes, *(n for r in results.values() for n in r.notes), *decision.notes]
    contact = ctx.contact
    extended = (combos[frozenset(decision.combination)].predictions if decision.combination is not None else None)
    residual = describe_residual(ctx, ctx.baseline) if decision.cause == "unexplained" else None
    return DiscrepancyResult(ctx.rig, ctx.choices, list(ctx.analyses), ctx.baseline, results, decision.cause,
                             ctx.error_baseline_rad, decision.error_rad, decision.gain, dict(ctx.folds.fold_of),
                             ctx.free_flights.fit_all, notes, contact.contact, contact.impact, contact.impact_used,
                             ctx.gravity, ctx.back_flank, causes=list(decision.causes),
                             contributions=dict(decision.contributions), drops=dict(decision.drops),
                             combined_predictions=extended, discrepancy=discrepancy, structure=structure,
                             residual=residual,
                             combinations={" + ".join(k.record.members): (k.record.score, k.record.error_rad)
                                           for k in combos.values()})
