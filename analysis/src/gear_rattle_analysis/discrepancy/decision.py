"""Naming the cause: a pure function of the candidates' result records.

A candidate is *eligible* when it is significant (its evidence beyond its detection limit) and
its held-out score is at least ``MIN_GAIN``; the eligible one with the highest score is named.
Where damping and Coulomb friction are both eligible and the better scores less than
``CLOSE_SCORE`` above the other, the free flights fitted with one drag at a time decide when they
prefer one (``DragPreference``).  Failing any eligible one, a candidate measured *directly* in the
data (the STE spectrum, the drive encoder against the command, or the free flight; not a fit to
the amplitudes) beyond its detection limit is named if it is the only one and its extension does
not make the held-out error worse by more than ``MIN_GAIN``, with a note that its extension does
not confirm it; otherwise ``none``.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

from .candidate import CandidateResult
from .drag import DRAG_PAIR, DragPreference
from .thresholds import CLOSE_SCORE, MIN_GAIN

__all__ = ["Decision", "name_cause"]


@dataclass(frozen=True)
class Decision:
    """The named cause (``"none"``: the baseline model), its held-out gain and error, and the notes."""

    cause: str
    gain: float
    error_rad: float
    notes: tuple[str, ...]


def name_cause(candidates: Mapping[str, CandidateResult], error_baseline_rad: float,
               drag_preference: DragPreference | None = None, min_gain: float = MIN_GAIN,
               close_score: float = CLOSE_SCORE) -> Decision:
    """Name the cause from the candidates' results (see the module docstring).

    ``candidates``: name -> result, in the order ties are broken (the first of equal scores);
    ``drag_preference``: the free flights' one-drag preference over all runs, for the drag-pair tie.
    """
    eligible = [c for c in candidates.values() if c.significant and c.score >= min_gain]
    direct = [c for c in candidates.values() if c.significant and c.direct]
    if eligible:
        return _best_eligible(candidates, eligible, drag_preference, close_score)
    if len(direct) == 1 and direct[0].score > -min_gain:
        # one effect measured directly in the data (not inferred from the amplitudes) and nothing else:
        # it is the cause even though its extension explains little of the error; say so
        best = direct[0]
        return Decision(best.name, best.score, best.error_rad, (
            f"{best.name} is named on its direct evidence alone (the only effect measured beyond its "
            f"detection limit); its extension explains only {best.score:.0%} of the held-out error, "
            f"under the {min_gain:.0%} that would confirm it",))
    return Decision("none", 0.0, error_baseline_rad, ())


def _best_eligible(candidates: Mapping[str, CandidateResult], eligible: list[CandidateResult],
                   drag_preference: DragPreference | None, close_score: float) -> Decision:
    notes = []
    best = max(eligible, key=lambda c: c.score)
    if best.name in DRAG_PAIR:
        other = candidates.get(next(n for n in DRAG_PAIR if n != best.name))
        if other in eligible and best.score - other.score < close_score:
            # both drags explain the held-out amplitudes about equally (e.g. a joint free-flight fit
            # that split a damping change into a viscous and a spurious dry part): the free flights
            # fitted with one drag at a time decide, when they prefer one (identify.compare_drag_hypotheses)
            pref = drag_preference.preferred if drag_preference is not None else None
            if pref is not None:
                d = drag_preference
                notes.append(f"damping and friction score within {close_score:g} ({candidates['damping'].score:.3f}, "
                             f"{candidates['coulomb_friction'].score:.3f}); the free flights fitted with one drag "
                             f"at a time prefer {pref} (chi-square {d.delta_chi2:+.1f} for friction, sign kept "
                             f"in {d.bootstrap_share:.0%} of bootstrap resamples of the "
                             f"{d.n_segments} segments)")
                best = candidates[pref]
    close = [c.name for c in eligible if c is not best and best.score - c.score < close_score]
    if close:
        notes.append(f"{', '.join(close)} explain(s) the held-out data almost as well as {best.name} "
                     f"(scores within {close_score:g}): the choice between them is weak")
    return Decision(best.name, best.score, best.error_rad, tuple(notes))
