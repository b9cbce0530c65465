"""What the model gets wrong: the science loop.

Given measured runs and the rig file only:

1. **identify** per run (:mod:`.run_analysis`): the eccentricity sinusoid and flank level from the
   baseline, the STE left beyond it, the drive motion achieved, and the driven gear's free flight
   during disconnections; across runs (:mod:`.context`): the contact stiffness (:mod:`.contact`),
   the free-flight fits and the gravity registration (:mod:`.gravity`);
2. **predict** every run with the paper's model (Eq. 43, stiff contact, rig-file damping, the
   commanded Eq. 1 forcing and the run's own eccentricity sinusoid): the *baseline model*, with
   the back flank following the centre distance (Eq. 6) where the data show it (:mod:`.back_flank`);
3. **compare** per run (measured mean amplitude over the steady periods);
4. **score** each candidate effect (:mod:`.candidate`; :mod:`.drag`, :mod:`.servo_tracking`,
   :mod:`.tooth_errors`) by 2-fold cross-validation (:mod:`.scoring`): every parameter fitted
   across runs is identified on one fold and used to predict the other; per-run measured inputs
   (the run's own eccentricity sinusoid; the tooth-error profile and the drive's response to the
   mesh, from the runs' unforced baselines or the forced runs' contact phases) are boundary data.
   ``score = 1 - RMS error(extended) / RMS error(baseline)`` over all runs;
5. **combine** the significant candidates (:mod:`.combined`): every subset of two or more, each
   member's change to the model together, predicted held out;
6. **name** the causes (:mod:`.decision`, a pure function of the result records): several at once
   when each adds to the held-out gain of their combination, with their contributions; else the
   significant candidate with the best score of at least ``MIN_GAIN``; else the only one measured
   directly in the data, with a note; else ``none``, or ``unexplained`` where the baseline's error is
   a discrepancy beyond the measurement noise that no candidate, alone or combined, explains
   (:mod:`.unexplained`: what is known about it);
7. **extend** the model with them and give the gain on held-out predictions.

Detection limits and every other threshold: :mod:`.thresholds`.  Runs whose measured and
predicted amplitudes are both at the full backlash carry no information on the cause: amplitudes
are compared up to 95 % of the backlash (the far-flank level).
"""

from __future__ import annotations

from .candidate import Candidate, CandidateResult, Evidence
from .decision import Decision, decide, name_cause
from .loop import CANDIDATES, analyse_runs
from .result import METRIC, DiscrepancyResult
from .run_analysis import MeasuredRun, RunAnalysis, analyse_run
from .scoring import clearly_better, loo_fit_error
from .thresholds import MIN_GAIN

__all__ = [
    "CANDIDATES",
    "MeasuredRun",
    "RunAnalysis",
    "CandidateResult",
    "DiscrepancyResult",
    "analyse_run",
    "analyse_runs",
    "Candidate",
    "Evidence",
    "Decision",
    "name_cause",
    "decide",
    "METRIC",
    "MIN_GAIN",
    "clearly_better",
    "loo_fit_error",
]
