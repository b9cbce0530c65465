"""The interface every candidate cause implements, and the record of its result.

A candidate is one effect the baseline model may be missing.  Its module measures the evidence
for it in the data without looking at the amplitudes where it can (``measure``), identifies its
parameters on all runs for the report (``parameters``) and predicts every run held out
(``predict``); a :class:`FoldFittedCandidate` does the latter by fitting its parameters on each
training fold (``fit``) and extending the model for one run with them (``inputs_for``).

Every candidate's change to the model is also available on its own (``extend``: applied on top of
given inputs, the baseline's or another candidate's extension, with a fold's parameters from
``fold_parameters``), and so is the model it is predicted with (``predict_extended``: the 1-DOF
model by default); a combined extension (:mod:`.combined`) composes several candidates' ``extend``
and predicts with the one candidate's ``predict_extended`` that is not the default (the tooth
errors' compliant-drive ensemble, run on the combined inputs).
:meth:`Candidate.evaluate` runs these in order and scores the predictions (:mod:`.scoring`); the
decision (:mod:`.decision`) reads only the resulting :class:`CandidateResult` records.

A new cause is a new module with a :class:`Candidate` subclass, listed in the loop's
``candidate_set``; its significance is an ``Evidence.detection`` (:mod:`.detection`), whose standard-error
factor and systematic error are calibrated in ``thresholds.py``.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field

from ..predict import RunModelInputs, RunPrediction, predict_run
from .context import AnalysisContext
from .detection import Detection
from .run_analysis import RunAnalysis
from .scoring import FOLDS, Predictions, rms_error, score

__all__ = ["Evidence", "CandidateResult", "Candidate", "FoldFittedCandidate"]


@dataclass(frozen=True)
class Evidence:
    """What the data say about one candidate before any extended prediction.

    ``statistic`` is compared with ``threshold`` (significant when it exceeds it): the z of
    ``detection`` (:mod:`.detection`) where the candidate measures one departure from the rig file;
    ``direct``: measured directly in the data (STE spectrum, drive encoder, free flight), not
    inferred from a fit to the amplitudes; ``text``: the report's evidence sentence; ``notes``:
    what the report's notes say about it."""

    text: str
    statistic: float
    threshold: float
    significant: bool
    direct: bool
    notes: tuple[str, ...] = ()
    detection: Detection | None = None

    @classmethod
    def of(cls, text: str, detection: Detection, direct: bool, notes: tuple[str, ...] = (),
           significant: bool | None = None) -> Evidence:
        """The evidence of a measured departure: its z against the threshold (``significant`` where further
        conditions hold besides the z's)."""
        return cls(text, detection.z, detection.threshold,
                   detection.significant if significant is None else bool(significant), direct, notes, detection)


@dataclass
class CandidateResult:
    """One candidate effect: its identified parameters, evidence, significance and held-out score.

    ``parameters`` is the report's dict (its keys and values are the report's); ``predictions``:
    run id -> RunPrediction, every run predicted with parameters fitted on the other fold."""

    name: str
    parameters: dict
    significant: bool
    evidence: str
    score: float = float("nan")
    error_rad: float = float("nan")
    predictions: Predictions = field(default_factory=dict)
    direct: bool = False  # significance measured directly in the data, not inferred from the amplitudes
    statistic: float = float("nan")
    threshold: float = float("nan")
    notes: tuple[str, ...] = ()  # what the report's notes say about it (in the loop's order)
    detection: Detection | None = None  # the measured departure the statistic is the z of


class Candidate(ABC):
    """One candidate cause (see the module docstring)."""

    #: the report's name of the cause
    name: str
    #: the progress stage of the held-out predictions
    stage: str = "candidate"

    @abstractmethod
    def measure(self, ctx: AnalysisContext) -> Evidence:
        """The evidence and its significance."""

    @abstractmethod
    def parameters(self, ctx: AnalysisContext) -> dict:
        """The parameters identified on all runs, as the report gives them."""

    @abstractmethod
    def predict(self, ctx: AnalysisContext) -> Predictions:
        """Every run predicted by the extended model, with parameters fitted on the other fold."""

    @abstractmethod
    def extend(self, ctx: AnalysisContext, a: RunAnalysis, inputs: RunModelInputs,
               fitted: object) -> RunModelInputs:
        """This candidate's change to the model (its fold's fitted parameters ``fitted``) applied
        on top of ``inputs`` (the baseline's, or another candidate's extension)."""

    @abstractmethod
    def fold_parameters(self, ctx: AnalysisContext) -> dict[int, object]:
        """fold -> the parameters ``extend`` takes for the runs of that fold (those :meth:`predict`
        used; available after :meth:`evaluate`)."""

    #: True where :meth:`predict_extended` is not the plain 1-DOF model (a combination predicts with it)
    own_predictor: bool = False

    def predict_extended(self, ctx: AnalysisContext, a: RunAnalysis, inputs: RunModelInputs,
                         fitted: object) -> RunPrediction:
        """The run predicted from (extended) ``inputs``: the 1-DOF model."""
        return predict_run(inputs, n_steady_periods=ctx.n_steady_periods)

    def evaluate(self, ctx: AnalysisContext) -> CandidateResult:
        """measure, identify, predict held out, score."""
        ev = self.measure(ctx)
        result = CandidateResult(self.name, self.parameters(ctx), ev.significant, ev.text, direct=ev.direct,
                                 statistic=ev.statistic, threshold=ev.threshold, notes=ev.notes,
                                 detection=ev.detection)
        result.predictions = self.predict(ctx)
        finish_score(result, ctx)
        return result


class FoldFittedCandidate(Candidate):
    """A candidate whose extension is the baseline model with parameters fitted per training fold."""

    @abstractmethod
    def fit(self, ctx: AnalysisContext, fold: int) -> object:
        """The parameters identified on the training runs of ``fold`` (those predicting it)."""

    def inputs_for(self, ctx: AnalysisContext, a: RunAnalysis, fitted: object) -> RunModelInputs:
        """The extended model's inputs for one run with a fold's fitted parameters: :meth:`extend`
        on the baseline's inputs."""
        return self.extend(ctx, a, ctx.inputs(a), fitted)

    def fold_parameters(self, ctx: AnalysisContext) -> dict[int, object]:
        """The fits per fold, computed once (shared by :meth:`predict` and a combination)."""
        cached = getattr(self, "_fitted_per_fold", None)
        if cached is None or cached[0] is not ctx:
            cached = (ctx, {f: self.fit(ctx, f) for f in FOLDS})
            self._fitted_per_fold = cached
        return cached[1]

    def predict(self, ctx: AnalysisContext) -> Predictions:
        fitted = self.fold_parameters(ctx)
        return ctx.predict_all(self.stage, lambda a, f: self.inputs_for(ctx, a, fitted[f]))


def finish_score(result: CandidateResult, ctx: AnalysisContext) -> None:
    """The held-out error and score of a result's predictions."""
    result.error_rad = rms_error(result.predictions, ctx.analyses)
    result.score = score(result.error_rad, ctx.error_baseline_rad)
