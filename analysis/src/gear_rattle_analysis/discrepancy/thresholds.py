"""Every threshold and constant of the science loop, with what sets it and which test pins it.

"Physics": follows from the model or the measurement principle; "measurement": the rig's encoders
or sampling; "measured": a figure measured on the simulated rigs (``docs/discrepancy.md`` gives it).
Tests named pin the behaviour the value produces (``tests/analysis/...``); the golden reports
(``test_golden_report.py``) pin all of them together.
"""

from __future__ import annotations

__all__ = [
    "MIN_GAIN", "CLOSE_SCORE", "FAR_FLANK_FRACTION", "CLEARLY_BETTER_SIGMA",
    "FREE_FLIGHT_MIN_SEGMENTS", "FREE_FLIGHT_MAX_RELATIVE_SIGMA",
    "AMPLITUDE_FIT_DAMPING_MIN_CHANGE", "AMPLITUDE_FIT_FRICTION_FLOOR",
    "AMPLITUDE_FIT_TOLERANCE", "AMPLITUDE_FIT_POINTS", "AMPLITUDE_FIT_REFINE_POINTS",
    "DRAG_PREFERENCE_STRONG_CHI2", "DRAG_PREFERENCE_STRONG_SHARE",
    "BACKLASH_MIN_RUNS", "BACKLASH_SPEED_WINDOW_S",
    "TOOTH_FLANK_MIN_SIGMA", "TOOTH_FLOOR_COUNTS", "TOOTH_FLOOR_MIN_RAD", "TOOTH_PROFILE_SCALES",
    "PROFILE_POOL_MIN_CORRELATION", "BOUNDARY_NOISE_MIN_RUNS", "FORCED_CONTACT_BOUNDARY",
    "BOUNDARY_SOURCE_PERIODS", "EQ67_V_GRID_SCALES",
    "GRAVITY_MIN_SIGNIFICANCE", "GRAVITY_CONTRADICTS_SIGMA", "GRAVITY_CONTRADICTS_MIN_RAD", "GRAVITY_MAX_RATIO",
    "FREE_FLIGHT_GRAVITY_MAX_CONCENTRATION", "GRAVITY_MIN_SEGMENTS",
    "BACK_FLANK_NEAR_FRACTION", "BACK_FLANK_MIN_RUNS",
    "CONTACT_RUN_MAX_AMPLITUDE", "CONTACT_SEPARATION_MAX_COUNTS", "IMPACT_CONTRADICTS_FACTOR", "MIN_RUNS",
    "COMBINED_MIN_DROP", "COMBINED_TOLERANCE", "COMBINED_MAX_CAUSES", "DISCREPANCY_MIN_NOISE_RATIO",
    "DISCREPANCY_MIN_BACKLASH_SHARE",
    "RESIDUAL_MAX_ORDER", "RESIDUAL_STRUCTURE_SIGMA",
    "RESIDUAL_STRUCTURE_MIN_SHARE", "UNEXPLAINED_MAX_GAIN",
    "DETECTION_Z", "SIGMA_FACTOR_DAMPING", "SIGMA_FACTOR_FRICTION", "SIGMA_FACTOR_SERVO", "SIGMA_FACTOR_BACKLASH",
    "SIGMA_FACTOR_TOOTH", "SYSTEMATIC_DAMPING_SHARE", "SYSTEMATIC_FRICTION_SHARE", "SYSTEMATIC_SERVO_SHARE",
    "SYSTEMATIC_BACKLASH_COUNTS", "SYSTEMATIC_TOOTH_COUNTS", "SYSTEMATIC_TOOTH_MIN_RAD", "CALIBRATED_DETECTION",
    "CALIBRATED_FALSE_ALARMS",
    "CALIBRATION_CAMPAIGNS", "DIRECT_NAMING_FACTOR",
]

# ---- naming the cause --------------------------------------------------------------------------------
#: held-out share of the baseline error a candidate must explain to be named; measured (none-scenarios
#: score 0, real effects 0.3-0.99); pinned by test_hidden_effects.py (none |gain| < 0.15, effects >= 0.3)
MIN_GAIN = 0.2
#: scores closer than this are "almost as well" (a note; the drag-pair tie rule); measured (a joint fit
#: splitting a damping change into two drags scored within 0.01); pinned by test_decision.py
CLOSE_SCORE = 0.05
#: amplitudes are compared up to this share of the backlash (beyond it a run measures the backlash);
#: physics (the far flank); pinned by test_golden_report.py
FAR_FLANK_FRACTION = 0.95
#: a fitted alternative replaces the physical default only when its paired leave-one-out squared errors
#: are lower by this many standard errors; statistics; pinned by test_model_selection.py
CLEARLY_BETTER_SIGMA = 2.0

# ---- detection of each candidate's departure (discrepancy/detection.py) -------------------------------
#: a candidate's departure is significant when its z (departure over its standard error and the
#: candidate's calibrated systematic error, added in quadrature) exceeds this; statistics (4 sigma: one
#: false alarm in ~16,000 per candidate for Gaussian errors); the systematic errors below are calibrated for
#: it; pinned by test_detection.py
DETECTION_Z = 4.0
#: each candidate's factor on its standard error and its systematic error, calibrated together on the ``none``
#: sets of campaigns/calibration_none.yaml (420 sets: 7 rigs with one key changed x 2 simulators x 30, 8 runs
#: of 12 s) and campaigns/calibration_long.yaml (56 sets: 7 rigs with two or three keys changed x 2 simulators
#: x 4, 40 runs of 30 s) by benchmarks/calibration_table.py --systematic (docs/campaigns.md): for each factor
#: of 1, 1.5, 2, 3 the smallest systematic error with which at most 5 % of the sets of every rig and simulator
#: exceed DETECTION_Z (none in a cell of under 20 sets), and of these the pair with the smallest median
#: detection limit over the sets; the systematic errors rounded up; measured; pinned by test_detection.py and
#: test_hidden_detection_limits.py
#: damping: share of the rig file's damping (free flight's c/I against the rig file's); the fit's standard
#: error twice (median limit 0.58 %; with the standard error as it is the systematic error would be 0.71 %,
#: set by the foreign rig's 10,000-count encoder, and the median limit 2.9 %)
SIGMA_FACTOR_DAMPING = 2.0
SYSTEMATIC_DAMPING_SHARE = 0.0008
#: Coulomb friction: share of the rig file's viscous drag at the gross speed (free flight's dry deceleration);
#: the fit's standard error twice (median limit 0.33 %; 1.6 % with the standard error as it is)
SIGMA_FACTOR_FRICTION = 2.0
SYSTEMATIC_FRICTION_SHARE = 0.0002
#: servo tracking: share of the commanded forcing (RMS departure of one harmonic of the drive motion); the
#: systematic error is the drive's recoil from the impacts, set by the simulated rig at 1.5 Hz with 4e-3 kg m^2
#: (the seed rig's cells need under 0.06 %); the noise three times (median limit 0.52 %)
SIGMA_FACTOR_SERVO = 3.0
SYSTEMATIC_SERVO_SHARE = 0.0026
#: backlash: encoder counts (the full backlash from the back-flank impacts against the rig file's; its standard
#: error is the runs' scatter); set by the simulated rig sampled at 500 Hz (median limit 1.3 counts)
SIGMA_FACTOR_BACKLASH = 1.0
SYSTEMATIC_BACKLASH_COUNTS = 0.28
#: tooth errors: encoder counts (the baseline STE's debiased RMS: the quantisation pattern; set by the foreign
#: rig with 24 teeth and 10,000 counts), and its least value in rad (encoders fine enough that their pattern
#: is under it); median limit 0.29 counts
SIGMA_FACTOR_TOOTH = 1.0
SYSTEMATIC_TOOTH_COUNTS = 0.072
SYSTEMATIC_TOOTH_MIN_RAD = 3.75e-6  # a quarter of TOOTH_FLOOR_MIN_RAD: its limit at DETECTION_Z
#: per candidate: (systematic error, factor on the standard error) of its detection, as above
CALIBRATED_DETECTION: dict[str, tuple[float, float]] = {
    "damping": (SYSTEMATIC_DAMPING_SHARE, SIGMA_FACTOR_DAMPING),
    "coulomb_friction": (SYSTEMATIC_FRICTION_SHARE, SIGMA_FACTOR_FRICTION),
    "servo_tracking": (SYSTEMATIC_SERVO_SHARE, SIGMA_FACTOR_SERVO),
    "backlash": (SYSTEMATIC_BACKLASH_COUNTS, SIGMA_FACTOR_BACKLASH),
    "tooth_errors": (SYSTEMATIC_TOOTH_COUNTS, SIGMA_FACTOR_TOOTH)}
#: the calibration campaigns the systematic errors come from (docs/campaigns.md)
CALIBRATION_CAMPAIGNS = ("calibration_none", "calibration_long")
#: per candidate: (none sets marked significant, none sets measured) with the systematic errors above, over
#: the calibration campaigns (z recomputed per set); the report's calibrated false-alarm rate (with its Wilson
#: 95 % interval).  The detection alone (tooth errors: without its chi-square condition)
CALIBRATED_FALSE_ALARMS: dict[str, tuple[int, int]] = {
    "damping": (2, 476), "coulomb_friction": (4, 476), "servo_tracking": (0, 476), "backlash": (1, 360),
    "tooth_errors": (0, 476)}

#: a candidate is named on its direct evidence alone (its extension not confirming it) only where its departure
#: is at least this many times its detection limit (``Detection.limit``): the detection's false alarms,
#: calibrated at up to 5 % per candidate and set, must not become named causes; statistics; pinned by
#: test_decision.py
DIRECT_NAMING_FACTOR = 2.0

# ---- damping and Coulomb friction --------------------------------------------------------------------
#: disconnections needed for a joint free-flight fit; measured (4 segments gave 86-160 % standard errors
#: on the third rig); pinned by test_golden_report.py (few_flights: 3 segments)
FREE_FLIGHT_MIN_SEGMENTS = 8
#: free flight is usable when c/I is known to this share of the rig file's; measured; pinned by
#: test_hidden_effects.py (damping and friction from free flight)
FREE_FLIGHT_MAX_RELATIVE_SIGMA = 0.02
#: the same limits where damping is fitted to the amplitudes; measured; pinned by test_golden_report.py
AMPLITUDE_FIT_DAMPING_MIN_CHANGE = 0.05
#: friction fitted to the amplitudes (share of the viscous drag at the gross speed); measured; pinned by
#: test_golden_report.py (few_flights)
AMPLITUDE_FIT_FRICTION_FLOOR = 0.03
#: errors within this factor of the best are ties of the amplitude fit (ties go to the nominal value);
#: measurement (the amplitudes' noise); pinned by test_golden_report.py (few_flights: a bound)
AMPLITUDE_FIT_TOLERANCE = 1.02
#: points of the amplitude fit's coarse grid and of its refinement; numerics; pinned by test_golden_report.py
AMPLITUDE_FIT_POINTS = 13
AMPLITUDE_FIT_REFINE_POINTS = 9
#: the free flights' preference between one-drag hypotheses is called weak where the chi-square
#: difference squared is under this (|delta chi2| under 9) or its sign is kept in fewer bootstrap
#: resamples than this share; statistics; pinned by test_golden_report.py (few_flights: not weak)
DRAG_PREFERENCE_STRONG_CHI2 = 81.0
DRAG_PREFERENCE_STRONG_SHARE = 0.95

# ---- servo tracking ----------------------------------------------------------------------------------

# ---- backlash ----------------------------------------------------------------------------------------
#: runs that strike the back flank needed to measure the backlash (its standard error is their scatter);
#: statistics; pinned by test_hidden_drive_backlash.py (not measurable without them)
BACKLASH_MIN_RUNS = 3
#: the span over which the speeds before and after a back-flank impact's peak are read (ending and starting
#: the contact's rise time from it); measurement (8 samples at 1 kHz: two counts read as 0.04 rad/s at
#: 40,000 counts); pinned by test_hidden_drive_backlash.py
BACKLASH_SPEED_WINDOW_S = 0.008

# ---- tooth errors ------------------------------------------------------------------------------------
#: a baseline STE profile is significant (and a run's flank) this many standard errors above noise;
#: statistics (white noise does not reach it; the repeatable quantisation pattern does, 29-37 sigma, and
#: the RMS floor below excludes it); pinned by test_hidden_effects.py
TOOTH_FLANK_MIN_SIGMA = 8.0
#: RMS floor of a profile in encoder counts (integer counts per sample leave a repeatable ~0.15-count
#: pattern), and its absolute minimum [rad]; measured (simulated rig, no tooth errors); pinned by
#: test_hidden_effects.py (none)
TOOTH_FLOOR_COUNTS = 0.3
TOOTH_FLOOR_MIN_RAD = 1.5e-5
#: scale grid of the 1-DOF extension's boundary (1: as measured); measured (a free scale chose 0.5 on
#: 3 folds of 4 and lost held-out gain); pinned by test_foreign_rig.py
TOOTH_PROFILE_SCALES = (0.5, 0.75, 1.0)
#: the runs' baseline profiles are pooled when each correlates with the pooled one at least this well
#: (median over runs); measured (0.99 on the simulated rigs); pinned by test_golden_report.py (pooled)
PROFILE_POOL_MIN_CORRELATION = 0.7
#: runs per rotation rate for the boundary's noise from their scatter; statistics; pinned by
#: test_golden_report.py (tooth_errors: 8 runs at one rate)
BOUNDARY_NOISE_MIN_RUNS = 4
#: measure the boundary in the forced runs' contact phases where they allow it; measured (seed case:
#: correlation with the true profile 0.9812 -> 0.9988); pinned by test_golden_report.py (tooth_errors)
FORCED_CONTACT_BOUNDARY = True
#: steady periods of the one-member predictions that choose a fold's boundary; numerics (cost); pinned
#: by test_golden_report.py (tooth_errors)
BOUNDARY_SOURCE_PERIODS = 12
#: the Eq. 67 alternative's contact-loss velocity grid, in units of the profile's RMS slip speed;
#: numerics (one parameter, S = 0: a two-parameter grid over-fitted); pinned by test_golden_report.py
EQ67_V_GRID_SCALES = (0.0, 0.25, 0.5, 0.75, 1.0, 1.25, 1.5, 2.0, 2.5, 3.0, 4.0, 6.0)

# ---- gravity -----------------------------------------------------------------------------------------
#: measured gravity amplitude over its standard error, to be used at all; statistics; pinned by
#: test_gravity_registration.py
GRAVITY_MIN_SIGNIFICANCE = 4.0
#: the measured phase replaces the geometry's this many standard errors and at least this far away;
#: statistics and measured (0.04 rad between them on the paper's STE); pinned by test_gravity_registration.py
GRAVITY_CONTRADICTS_SIGMA = 3.0
GRAVITY_CONTRADICTS_MIN_RAD = 0.3
#: a measured gravity amplitude further than this factor from the rig file's m g E2 / J is not gravity;
#: measured (54 against 0.11 rad/s^2 from one run's flights); pinned by test_gravity_registration.py
GRAVITY_MAX_RATIO = 5.0
#: free-flight segments needed to measure gravity; statistics; pinned by test_gravity_registration.py
#: (5 segments: the geometry kept)
GRAVITY_MIN_SEGMENTS = 8
#: flights whose angles concentrate more than this (mean resultant length; 0.04 for a phase sweep, 0.95
#: for five runs at one phase) hold gravity at the rig file's; measured; pinned by test_golden_report.py
FREE_FLIGHT_GRAVITY_MAX_CONCENTRATION = 0.6

# ---- back flank --------------------------------------------------------------------------------------
#: runs that may meet the back flank: measured or baseline amplitude at least this share of the backlash;
#: physics; pinned by test_model_selection.py
BACK_FLANK_NEAR_FRACTION = 0.75
#: runs near the back flank needed to tell the two bands apart; statistics; pinned by test_model_selection.py
BACK_FLANK_MIN_RUNS = 3

# ---- contact stiffness -------------------------------------------------------------------------------
#: share of the backlash under which every steady period of a forced run counts as permanent contact;
#: physics; pinned by test_golden_report.py (friction: 4 runs in contact)
CONTACT_RUN_MAX_AMPLITUDE = 0.02
#: encoder counts by which a run in contact may exceed the baseline's excursions off the flank
#: (micro-separations); measured (392-1090 N m/rad from runs near the onset without it); pinned by
#: test_foreign_rig.py
CONTACT_SEPARATION_MAX_COUNTS = 1.5
#: the impacts' stiffness replaces the assumed one only when more than this factor away; measured (527
#: against the true 259.3 N m/rad where the drive yields within the impact); pinned by test_foreign_rig.py
IMPACT_CONTRADICTS_FACTOR = 3.0

#: fewest runs ``./rattle analyse`` accepts: two folds of two, each predicted from a model identified on the other
#: (set by the cross-validation; pinned by tests/analysis/test_cli.py, the too-few-runs case)
MIN_RUNS = 4

# ---- several causes at once, and unexplained -------------------------------------------------------
#: a significant candidate stays in a combined extension only when leaving it out lowers the held-out
#: gain by at least this; the held-out score's resolution, as CLOSE_SCORE (scores closer are "almost as
#: well"); pinned by test_decision_multi.py and test_hidden_compound.py
COMBINED_MIN_DROP = 0.05
#: a combination is reported only if its gain is at least the best single candidate's minus this (a
#: combination that scores lower adds a cause the held-out data do not support); pinned by
#: test_decision_multi.py
COMBINED_TOLERANCE = 0.02
#: at most this many significant candidates are combined (every subset of them is predicted: 4 for 3);
#: numerics (cost); pinned by test_decision_multi.py
COMBINED_MAX_CAUSES = 3
#: the baseline's held-out error must exceed the measurement-noise floor by this factor to be a
#: discrepancy (``unexplained`` when no candidate explains it); statistics (for 12 runs of pure noise the
#: ratio exceeds 1.7 in about 1 set in 1000); pinned by test_decision_multi.py
DISCREPANCY_MIN_NOISE_RATIO = 3.0
#: ... and this share of the backlash, the practical floor: the baseline model's own error on sets without
#: any effect; measured (1.1 % of the backlash on the seed rig, 2.0 % on the other rig, where it was 3.2x
#: the noise floor); pinned by test_hidden_compound.py (none sets stay none)
DISCREPANCY_MIN_BACKLASH_SHARE = 0.04
#: the orders (per revolution) of the unexplained residual's spectra; numerics; pinned by
#: test_hidden_compound.py (the ripple's order found)
RESIDUAL_MAX_ORDER = 12
#: a free-flight residual order (2 and up) is a torque no candidate models when its amplitude exceeds
#: this many standard errors; measured (without it the largest of orders 2-12 read 2.1-3.5 on none,
#: friction + servo and damping + tooth-error sets of the seed and the other rig; a ripple of 0.012 N m
#: at order 5 read 3100 on the seed rig, 0.016 N m at order 4 read 30 on the other rig); pinned by
#: test_hidden_compound.py
RESIDUAL_STRUCTURE_SIGMA = 6.0
#: ... and its amplitude must be this share of the rig file's viscous deceleration at the rotation rate
#: (as a dry drag's share): the standard errors assume uncorrelated residuals, and
#: over 650-780 flights of 20 s runs of the independent simulator orders 3-12 read up to 11 with
#: amplitudes of 0.01-0.04 rad/s^2 (0.1-0.2 % of that deceleration); the ripples read 27 % (seed rig)
#: and 9 % (other rig); pinned by test_hidden_compound.py and test_foreign_rig.py
RESIDUAL_STRUCTURE_MIN_SHARE = 0.02
#: where the free flights hold a torque no candidate models (a significant order from 2 up of the driven
#: angle in their residual), an extension must explain at least this share of the error to name a cause
#: (the drags measured in those flights are distorted by that torque); measured (a driven-shaft torque
#: ripple read as damping with gains 0.39 on the seed rig and 0.61 on the other rig); pinned by
#: test_decision_multi.py and test_hidden_compound.py
UNEXPLAINED_MAX_GAIN = 0.8
