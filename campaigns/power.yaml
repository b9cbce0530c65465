# Detection power against effect size (gear-rattle-campaign/1, schema in docs/campaigns.md): every effect
# the attribution should name, at sizes from under to over its detection limit, plus the out-of-model
# torque ripple (expected `unexplained`), two compound draws and a few `none` sets.  Two rigs (the
# seed rig at 1 Hz and at 1.5 Hz) x two simulators (the simulated rig and the independent foreign
# rig) x 46 sets = 184 run-sets of 8 runs (4 eps x 2 phases, 12 s per run, as calibration_none.yaml).
# The drive's distortion is `drive_cogging` (a cogging torque, N m) on the simulated rig and
# `drive_harmonic` (second harmonic of the drive motion, share of eps) on the foreign rig: they are not
# the same magnitude (docs/campaigns.md), so each entry names its simulator.
# `./rattle campaign campaigns/power.yaml --out DIR --workers 2`; detection power per effect and size
# bin in DIR/detection_power.csv, false alarms in DIR/false_alarm_rate.csv.
format: gear-rattle-campaign/1
name: power
seed: 50000                   # set i gets seed 50000 + i (order: rigs, simulators, effects, count)
retries: 1
rigs:
  - name: seed
    builtin: seed             # the seed rig (rigs/seed_rig.yaml)
    rotation_hz: 1.0
  - name: fast
    builtin: seed
    rotation_hz: 1.5          # the seed rig at 1.5 Hz gross rotation
simulators:
  - simulated_rig
  - name: foreign_rig
    ste_model: paper
effects:
  - cause: none
    count: 3
  - cause: damping
    magnitude: {bands: [[0.9, 0.99], [1.01, 1.1]]}     # true damping / the rig's
    count: 6
  - cause: coulomb_friction
    magnitude: {loguniform: [5.0e-4, 8.0e-3]}          # N m
    count: 6
  - cause: servo_delay
    magnitude: {loguniform: [1.0e-3, 0.05]}            # s
    count: 6
  - cause: drive_cogging                               # simulated rig only
    magnitude: {loguniform: [0.03, 1.0]}               # N m, twice per drive revolution
    simulators: [simulated_rig]
    count: 6
  - cause: drive_harmonic                              # foreign rig only
    magnitude: {loguniform: [2.0e-3, 0.05]}            # share of eps
    simulators: [foreign_rig]
    count: 6
  - cause: tooth_errors
    magnitude: {loguniform: [1.0e-5, 1.5e-4]}          # rad RMS
    count: 6
  - cause: backlash
    magnitude: {bands: [[0.9, 0.98], [1.02, 1.1]]}     # true backlash / the rig's
    count: 6
  - cause: driven_torque_ripple
    magnitude: {loguniform: [2.0e-3, 0.018]}           # N m, 3 per driven revolution
    count: 3
  - cause: [damping, coulomb_friction]
    magnitude: {damping: {bands: [[0.8, 0.9], [1.1, 1.2]]}, coulomb_friction: {uniform: [3.0e-3, 8.0e-3]}}
    count: 2
  - cause: [servo_delay, backlash]
    magnitude: {servo_delay: {uniform: [0.02, 0.05]}, backlash: {bands: [[0.85, 0.95], [1.05, 1.15]]}}
    count: 2
grid:
  eps_factor: [1.04, 1.14, 1.22, 1.29]   # x eps_crit
  phase_rad: [0.3, 3.5]
  baseline_s: 3.0
  ramp_s: 1.0
  forcing_s: 8.0
analysis:
  model_periods: 30
