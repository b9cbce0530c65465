"""The identification stages, computed once into one context that every candidate reads.

In order: each run's own analysis (:func:`~.run_analysis.analyse_run`); the contact stiffness
(:mod:`.contact`); the folds (:mod:`.scoring`); the driven flights' spectrum and its strongest order
from 2 up (:mod:`.flight_spectrum`); the free-flight fits on all runs and per training fold, with
gravity held where the flights cannot tell it from a constant drag (:mod:`.gravity`);
the gravity registration; the baseline model's predictions (the paper's Eq. 43, stiff contact,
rig-file damping, the commanded Eq. 1 forcing and each run's own eccentricity sinusoid) and the
back flank (:mod:`.back_flank`), which may replace some of them.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from .. import identify
from ..params import GearRig, ModelChoices
from ..predict import RunModelInputs, predict_run
from ..threads import map_in_threads
from .back_flank import BackFlankTest, back_flank_test, backlash_time_phase
from .contact import ContactChoice, choose_contact
from .flight_spectrum import ResidualStructure, free_flight_spectrum, residual_structure, structure_floor_rad_per_s2
from .gravity import GravityRegistration, gravity_hold, gravity_registration
from .run_analysis import MeasuredRun, RunAnalysis, analyse_run, model_inputs
from .scoring import FOLDS, Folds, Predictions, make_folds, rms_error
from .thresholds import FREE_FLIGHT_MAX_RELATIVE_SIGMA, FREE_FLIGHT_MIN_SEGMENTS

__all__ = ["FreeFlights", "AnalysisContext", "build_context"]

Progress = Callable[[str, int, int], None]


@dataclass(frozen=True)
class FreeFlights:
    """The driven gear's free flights and their joint fits (:func:`identify.identify_free_flight`):
    on all runs and on each fold's training runs, with the gravity each fit is held at (None: fitted)."""

    flights_all: tuple
    hold_all: tuple[float, float] | None
    fit_all: identify.FreeFlightFit | None
    flights_fold: Mapping[int, tuple]
    hold_fold: Mapping[int, tuple[float, float] | None]
    fit_fold: Mapping[int, identify.FreeFlightFit | None]
    damping_per_inertia_nominal: float

    def usable(self, ff: identify.FreeFlightFit | None) -> bool:
        """Whether a joint fit measures the drags: enough segments, c/I to 2 % of the rig file's, and
        positive (a fit that finds a negative c/I, few flights of one run say, is degenerate, whatever
        its standard error says)."""
        return (ff is not None and ff.n_segments >= FREE_FLIGHT_MIN_SEGMENTS
                and ff.a_sigma < FREE_FLIGHT_MAX_RELATIVE_SIGMA * self.damping_per_inertia_nominal and ff.a_per_s > 0)

    @property
    def usable_all(self) -> bool:
        return self.usable(self.fit_all)


@dataclass(frozen=True)
class AnalysisContext:
    """Everything the candidates share: the runs, the folds and the identification stages."""

    rig: GearRig
    choices: ModelChoices  # the model choices in force (the contact stiffness as chosen)
    analyses: tuple[RunAnalysis, ...]
    folds: Folds
    contact: ContactChoice
    free_flights: FreeFlights
    gravity: GravityRegistration
    baseline: Predictions
    back_flank: BackFlankTest
    error_baseline_rad: float
    notes: tuple[str, ...]
    n_steady_periods: int
    driven_spectrum: Mapping  # the driven flights' spectrum (flight_spectrum.free_flight_spectrum)
    structure: ResidualStructure | None  # its strongest order from 2 up
    progress: Progress | None = None

    @property
    def inertia_kgm2(self) -> float:
        return self.rig.driven_inertia_kgm2

    @property
    def rotation_hz(self) -> float:
        """The runs' median rotation rate."""
        return _median_rotation_hz(self.analyses)

    def tick(self, stage: str, done: int, total: int) -> None:
        if self.progress is not None:
            self.progress(stage, done, total)

    def inputs(self, a: RunAnalysis) -> RunModelInputs:
        """The baseline model's inputs for one run."""
        return model_inputs(a, self.rig, self.choices)

    def predict_all(self, stage: str, make: Callable[[RunAnalysis, int], RunModelInputs]) -> Predictions:
        """Every run predicted with ``make(run analysis, its fold)``."""
        return _predict_all(self.analyses, self.folds, self.n_steady_periods, self.tick, stage, make)


def _median_rotation_hz(analyses: Sequence[RunAnalysis]) -> float:
    return float(np.median([a.run.rotation_hz for a in analyses]))


def _predict_all(analyses, folds: Folds, n_steady_periods: int, tick, stage: str, make) -> Predictions:
    """Every run predicted (independent: side by side in threads), in the runs' order."""
    inputs = [make(a, folds.fold_of[a.run.id]) for a in analyses]
    preds = map_in_threads(lambda inp: predict_run(inp, n_steady_periods=n_steady_periods), inputs,
                           lambda done: tick(stage, done, len(analyses)))
    return {a.run.id: p for a, p in zip(analyses, preds, strict=True)}


def _free_flights(analyses: Sequence[RunAnalysis], folds: Folds, rig: GearRig, choices: ModelChoices) -> FreeFlights:
    flights_all = tuple(fl for a in analyses for fl in a.flights)
    hold_all = gravity_hold(flights_all, rig, choices)
    ff_all = identify.identify_free_flight(list(flights_all), gravity_fixed=hold_all)
    flights_fold = {f: tuple(fl for a in folds.training[f] for fl in a.flights) for f in FOLDS}
    hold_fold = {f: gravity_hold(flights_fold[f], rig, choices) for f in FOLDS}
    ff_fold = {f: identify.identify_free_flight(list(flights_fold[f]), gravity_fixed=hold_fold[f]) for f in FOLDS}
    return FreeFlights(flights_all, hold_all, ff_all, flights_fold, hold_fold, ff_fold,
                       rig.damping_nms_per_rad / rig.driven_inertia_kgm2)


def _gravity_notes(ff: FreeFlights, gravity: GravityRegistration) -> list[str]:
    notes = []
    if ff.fit_all is not None and ff.fit_all.gravity_held:
        notes.append(f"the free flights cover a narrow range of drive angles (concentration "
                     f"{identify.flight_angle_concentration(list(ff.flights_all)):.2f}, runs at "
                     "few forcing phases): gravity cannot be told from a constant drag there and is held at the rig "
                     "file's in the free-flight fits")
    if gravity.source == "free flight":
        where = (f"{gravity.geometry_phase_rad:.3f} rad from the rig geometry" if gravity.geometry_phase_rad is not None
                 else "the alignment Psi not given")
        notes.append(f"the driven gear's gravity term is placed where free flight measures it: phase "
                     f"{gravity.measured_phase_rad:.3f} +- {gravity.measured_phase_sigma_rad:.3f} rad ({where}), "
                     f"amplitude {gravity.measured_amplitude_rad_per_s2:.3g} +- "
                     f"{gravity.measured_amplitude_sigma_rad_per_s2:.2g} rad/s^2 (rig file m g E2 / I: "
                     f"{gravity.rig_file_amplitude_rad_per_s2:.3g}); the models use the rig file's amplitude")
    return notes


def build_context(runs: Sequence[MeasuredRun], rig: GearRig, choices: ModelChoices | None, n_steady_periods: int,
                  progress: Progress | None, identify_contact: bool) -> AnalysisContext:
    """Run the identification stages once, in order, and return their context."""
    def tick(stage: str, done: int, total: int) -> None:
        if progress is not None:
            progress(stage, done, total)

    # the runs' own analyses are independent: side by side in threads
    analyses = map_in_threads(lambda r: analyse_run(r, rig), runs, lambda done: tick("identify", done, len(runs)))
    contact = choose_contact(analyses, rig, choices or ModelChoices(), identify_contact)
    choices = contact.choices
    folds = make_folds(analyses)
    spectrum = free_flight_spectrum(analyses, "driven")
    structure = residual_structure(spectrum, structure_floor_rad_per_s2(rig, _median_rotation_hz(analyses)))
    ff = _free_flights(analyses, folds, rig, choices)
    gravity = gravity_registration(ff.fit_all, rig, choices)
    if gravity.source == "free flight":
        for a in analyses:
            a.gravity_phase_rad = gravity.measured_phase_rad
    baseline = _predict_all(analyses, folds, n_steady_periods, tick, "baseline model",
                            lambda a, f: model_inputs(a, rig, choices))
    back_flank, varied = back_flank_test(analyses, rig, choices, baseline,
                                         lambda inp: predict_run(inp, n_steady_periods=n_steady_periods),
                                         lambda i, n: tick("back flank", i, n))
    if back_flank.used:
        for a in analyses:
            a.backlash_variation = (back_flank.amplitude_rad, backlash_time_phase(rig, a))
        baseline.update(varied)
    notes = (*contact.notes, *_gravity_notes(ff, gravity))
    return AnalysisContext(rig, choices, tuple(analyses), folds, contact, ff, gravity, baseline, back_flank,
                           rms_error(baseline, analyses), notes, n_steady_periods, spectrum, structure, progress)


