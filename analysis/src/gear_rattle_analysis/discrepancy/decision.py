"""Naming the cause: a pure function of the candidates' result records.

A candidate is *eligible* when it is significant (its evidence beyond its detection limit) and
its held-out score is at least ``MIN_GAIN``; the eligible one with the highest score is named.
Where damping and Coulomb friction are both eligible and the better scores less than
``CLOSE_SCORE`` above the other, the free flights fitted with one drag at a time decide when they
prefer one (``DragPreference``).  Failing any eligible one, a candidate measured *directly* in the
data (the STE spectrum, the drive encoder against the command, or the free flight; not a fit to
the amplitudes) beyond its detection limit is named if it is the only one, its departure is at
least ``DIRECT_NAMING_FACTOR`` times its detection limit (a detection's false alarm, calibrated at up
to 5 % per candidate, is not named on evidence alone) and its extension does not make the held-out error
worse by more than ``MIN_GAIN``, with a note that its extension does not confirm it; otherwise
``none``.  That is :func:`name_cause`, the single-cause rule.

:func:`decide` adds several causes at once and ``unexplained`` on top of it:

* the *pool* (:func:`combination_pool`): the significant candidates with a finite score; where both
  drags are in it within ``CLOSE_SCORE`` and the free flights prefer one, the other leaves (the
  single-cause rule's drag-pair tie: a joint fit can split one drag into two);
* from the combined extension of the whole pool (every subset's record in ``combinations``), the
  member whose leaving out lowers the held-out gain least leaves while that drop is under
  ``COMBINED_MIN_DROP``; two or more members left whose combination scores at least ``MIN_GAIN``
  and at least the best significant single candidate's score minus ``COMBINED_TOLERANCE`` are the
  causes, strongest (largest drop) first, each with its contribution: its drop over the sum of the
  members' drops (shares summing to 1);
* otherwise the single-cause rule, except that where it names no cause confirmed by its extension
  (``none``, or a cause on its direct evidence alone) while the baseline's held-out error is beyond
  the measurement noise (``DiscrepancySignificance``), the outcome is ``unexplained``: the data hold
  a discrepancy that no candidate, alone or combined, explains;
* and where the free flights' residual holds a torque no candidate models (``structure``: a
  significant order from 2 up of the driven angle), a significant discrepancy whose best extension
  (single or combined) explains less than ``UNEXPLAINED_MAX_GAIN``, or whose cause (or one of whose
  causes) rests on the amplitudes alone (not measured directly: the torque moves the amplitudes as
  well), is ``unexplained`` too: the cause named would be the nearest candidate, not the effect;
  where a directly measured cause explains more, it is named with a note that it may stand in for
  that torque.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass, field, replace

from .candidate import CandidateResult
from .drag import DRAG_PAIR, DragPreference
from .thresholds import (
    CLOSE_SCORE,
    COMBINED_MAX_CAUSES,
    COMBINED_MIN_DROP,
    COMBINED_TOLERANCE,
    DIRECT_NAMING_FACTOR,
    DISCREPANCY_MIN_BACKLASH_SHARE,
    DISCREPANCY_MIN_NOISE_RATIO,
    MIN_GAIN,
    UNEXPLAINED_MAX_GAIN,
)

__all__ = ["Decision", "name_cause", "strong_direct_evidence", "CombinationRecord", "DiscrepancySignificance", "combination_pool", "decide"]


@dataclass(frozen=True)
class Decision:
    """The named cause (``"none"``: the baseline model), its held-out gain and error, and the notes."""

    cause: str
    gain: float
    error_rad: float
    notes: tuple[str, ...]
    #: the causes, strongest first (``()`` for none and unexplained)
    causes: tuple[str, ...] = ()
    #: cause -> share of the gain (its leave-one-out drop over the sum of the causes' drops)
    contributions: Mapping[str, float] = field(default_factory=dict)
    #: cause -> held-out gain lost when it is left out of the combination (single cause: its gain)
    drops: Mapping[str, float] = field(default_factory=dict)
    #: the combination whose predictions are the extension (None: one candidate's, or the baseline)
    combination: tuple[str, ...] | None = None


@dataclass(frozen=True)
class CombinationRecord:
    """The combined extension of several candidates: its members (in the loop's order) and its
    held-out score and error."""

    members: tuple[str, ...]
    score: float
    error_rad: float


@dataclass(frozen=True)
class DiscrepancySignificance:
    """Is the baseline's held-out error beyond the measurement noise?  ``noise_floor_rad``: the RMS
    error the measurement noise alone would leave (the runs' amplitude standard errors, from the
    scatter of their periods, and the predictions'); significant when the baseline's error exceeds
    it by ``DISCREPANCY_MIN_NOISE_RATIO`` and exceeds the baseline model's own error on data without
    any effect, ``DISCREPANCY_MIN_BACKLASH_SHARE`` of the backlash (the practical floor)."""

    error_baseline_rad: float
    noise_floor_rad: float
    backlash_rad: float = 0.0
    min_ratio: float = DISCREPANCY_MIN_NOISE_RATIO
    min_backlash_share: float = DISCREPANCY_MIN_BACKLASH_SHARE

    @property
    def ratio(self) -> float:
        return self.error_baseline_rad / self.noise_floor_rad if self.noise_floor_rad > 0 else float("inf")

    @property
    def practical_floor_rad(self) -> float:
        """The baseline model's own error on data without any effect (a share of the backlash)."""
        return self.min_backlash_share * self.backlash_rad

    @property
    def significant(self) -> bool:
        return (math.isfinite(self.error_baseline_rad) and self.ratio > self.min_ratio
                and self.error_baseline_rad > self.practical_floor_rad)


def strong_direct_evidence(result: CandidateResult) -> bool:
    """A measured departure at least ``DIRECT_NAMING_FACTOR`` times its detection limit (the smallest
    significant one with its standard error): enough to name a cause on direct evidence alone."""
    det = result.detection
    return bool(det is not None and det.measured and det.effect >= DIRECT_NAMING_FACTOR * det.limit)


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
    if len(direct) == 1 and direct[0].score > -min_gain and strong_direct_evidence(direct[0]):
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


def combination_pool(candidates: Mapping[str, CandidateResult], drag_preference: DragPreference | None = None,
                     close_score: float = CLOSE_SCORE, max_causes: int = COMBINED_MAX_CAUSES) -> tuple[str, ...]:
    """The candidates a combination may be built from (see the module docstring), in the loop's
    order; at most ``max_causes``, the best scores kept."""
    pool = [c for c in candidates.values() if c.significant and math.isfinite(c.score)]
    names = [c.name for c in pool]
    if all(n in names for n in DRAG_PAIR) and drag_preference is not None and drag_preference.preferred is not None:
        d, f = candidates[DRAG_PAIR[0]], candidates[DRAG_PAIR[1]]
        if abs(d.score - f.score) < close_score:
            drop = next(n for n in DRAG_PAIR if n != drag_preference.preferred)
            pool = [c for c in pool if c.name != drop]
    keep = {c.name for c in sorted(pool, key=lambda c: -c.score)[:max_causes]}
    return tuple(c.name for c in pool if c.name in keep)


def _gain_of(members, candidates: Mapping[str, CandidateResult],
             combinations: Mapping[frozenset, CombinationRecord]) -> float:
    if len(members) == 1:
        return candidates[next(iter(members))].score
    rec = combinations.get(frozenset(members))
    return rec.score if rec is not None else float("nan")


def _combined(candidates: Mapping[str, CandidateResult], combinations: Mapping[frozenset, CombinationRecord],
              pool: tuple[str, ...], min_gain: float, min_drop: float, tolerance: float) -> tuple[Decision | None, list[str]]:
    """Backward elimination over the pool's combinations; a Decision when two or more causes stay."""
    current, notes = list(pool), []
    drops: dict[str, float] = {}
    while len(current) >= 2:
        g = _gain_of(current, candidates, combinations)
        if not math.isfinite(g):
            return None, notes
        drops = {m: g - _gain_of([n for n in current if n != m], candidates, combinations) for m in current}
        weakest = min(current, key=lambda m: drops[m] if math.isfinite(drops[m]) else -math.inf)
        if math.isfinite(drops[weakest]) and drops[weakest] >= min_drop:
            break
        notes.append(f"{weakest} is significant but left out of the combined extension: leaving it out of "
                     f"{' + '.join(current)} changes the held-out gain by {-drops[weakest]:+.3f}, under the "
                     f"{min_drop:g} that would show it contributes")
        current.remove(weakest)
    if len(current) < 2:
        return None, notes
    g = _gain_of(current, candidates, combinations)
    best_single = max(candidates[m].score for m in pool)
    if g < min_gain or g < best_single - tolerance:
        notes.append(f"the combined extension {' + '.join(current)} scores {g:.3f}, under "
                     + (f"{min_gain:.0%}" if g < min_gain else f"the best single candidate's {best_single:.3f} "
                        f"minus {tolerance:g}") + ": not reported")
        return None, notes
    rec = combinations[frozenset(current)]
    total = sum(drops[m] for m in current)
    causes = tuple(sorted(current, key=lambda m: -drops[m]))
    shares = {m: drops[m] / total for m in causes}
    notes.append(f"several causes at once: {' + '.join(causes)} together explain {g:.0%} of the held-out error; "
                 "leaving each out lowers the gain by " + ", ".join(f"{drops[m]:.3f} ({m})" for m in causes)
                 + "; contributions are these drops as shares of their sum")
    return Decision(causes[0], g, rec.error_rad, tuple(notes), causes, shares, {m: drops[m] for m in causes},
                    rec.members), notes


def _torque_text(structure) -> str:
    """The unmodelled torque of the free flights, for the unexplained notes."""
    return (f"the free flights hold a torque no candidate models (order {structure.order} of the driven shaft's "
            f"rotation, {structure.amplitude_rad_per_s2:.3g} rad/s^2, {structure.statistic:.1f} standard errors)")


def _stand_in_note(structure, unmodelled: bool) -> tuple[str, ...]:
    """Where a cause is named although the free flights hold a torque no candidate models."""
    if not unmodelled:
        return ()
    return (f"the free flights hold a torque no candidate models (order {structure.order} of the driven shaft's "
            f"rotation, {structure.statistic:.1f} standard errors): the named cause may stand in for it",)


def decide(candidates: Mapping[str, CandidateResult], error_baseline_rad: float,
           combinations: Mapping[frozenset, CombinationRecord] | None = None,
           discrepancy: DiscrepancySignificance | None = None, drag_preference: DragPreference | None = None,
           structure=None, min_gain: float = MIN_GAIN, close_score: float = CLOSE_SCORE,
           min_drop: float = COMBINED_MIN_DROP, tolerance: float = COMBINED_TOLERANCE,
           max_gain_unexplained: float = UNEXPLAINED_MAX_GAIN) -> Decision:
    """The causes (several at once, one, ``none`` or ``unexplained``; see the module docstring).

    ``combinations``: frozenset of member names -> record, for the subsets of :func:`combination_pool`
    with two or more members; ``discrepancy``: None treats the discrepancy as within the noise (the
    single-cause rule alone); ``structure``: the free-flight residual's strongest order
    (:class:`.flight_spectrum.ResidualStructure`, anything with ``order``, ``statistic``,
    ``amplitude_rad_per_s2`` and ``significant``)."""
    pool = combination_pool(candidates, drag_preference, close_score)
    multi, notes = _combined(candidates, combinations or {}, pool, min_gain, min_drop, tolerance)
    significant = discrepancy is not None and discrepancy.significant
    unmodelled = significant and structure is not None and structure.significant
    # under a torque no candidate models, a cause inferred from the amplitudes alone may be the torque's
    amplitude_only = {m for m, c in candidates.items() if not c.direct} if unmodelled else set()
    if multi is not None and not (unmodelled and (multi.gain < max_gain_unexplained
                                                  or amplitude_only.intersection(multi.causes))):
        return replace(multi, notes=(*multi.notes, *_stand_in_note(structure, unmodelled)))
    single = name_cause(candidates, error_baseline_rad, drag_preference, min_gain, close_score)
    single = replace(single, notes=(*single.notes, *notes))
    confirmed = single.cause != "none" and single.gain >= min_gain
    best_gain = max(single.gain, multi.gain if multi else -math.inf)
    if confirmed and unmodelled and (best_gain < max_gain_unexplained or single.cause in amplitude_only):
        best = multi if multi is not None and multi.gain > single.gain else single
        best_names = " + ".join(best.causes or (best.cause,))
        why = (f"explains only {best.gain:.0%} of the error, under the {max_gain_unexplained:.0%} that would let it "
               "stand for the discrepancy" if best_gain < max_gain_unexplained else
               f"explains {best.gain:.0%} of the error but rests on the amplitudes alone (its parameter is not "
               "measured directly in the data), which the torque moves as well: it may stand in for the torque")
        return Decision("unexplained", 0.0, error_baseline_rad, (*notes, (
            f"unexplained: the baseline's held-out error {1e3 * error_baseline_rad:.3f} mrad is "
            f"{discrepancy.ratio:.1f}x what the measurement noise explains; {_torque_text(structure)}, and the "
            f"best extension ({best_names}) {why}"),))
    if confirmed:
        return replace(single, causes=(single.cause,), contributions={single.cause: 1.0},
                       drops={single.cause: single.gain}, notes=(*single.notes, *_stand_in_note(structure, unmodelled)))
    if significant:
        best = max((candidates[m] for m in pool), key=lambda c: c.score, default=None)
        what = (f"the best extension ({best.name}) explains {best.score:.0%} of it" if best is not None
                else "no candidate is significant in the data")
        direct = (f"; {single.cause} is measured directly in the data beyond its detection limit but is not named: "
                  "its extension does not explain the discrepancy" if single.cause != "none" else "")
        torque = f"; {_torque_text(structure)}" if unmodelled else ""
        return Decision("unexplained", 0.0, error_baseline_rad, (*notes, (
            f"unexplained: the baseline's held-out error {1e3 * error_baseline_rad:.3f} mrad is "
            f"{discrepancy.ratio:.1f}x what the measurement noise explains ({1e3 * discrepancy.noise_floor_rad:.3f} mrad), "
            f"and {what}, under the {min_gain:.0%} that would name a cause{direct}{torque}"),))
    if single.cause == "none":
        return single
    return replace(single, causes=(single.cause,), contributions={single.cause: 1.0},
                   drops={single.cause: single.gain})
