# Validation of the calibrated detection thresholds on rigs the calibration never saw
# (gear-rattle-campaign/1, schema in docs/campaigns.md): `none` sets only, so every candidate marked
# significant and every cause named is a false alarm.  The two built-in rigs other than the seed's
# (`other`: 24 teeth of module 4 mm, 0.02 rad backlash, twice the inertia, three times the damping,
# 16,384 counts, at 1.5 Hz; `third`: 30 teeth of module 5 mm, 0.04 rad backlash, 0.7 x the inertia,
# 0.6 x the damping, at 0.8 Hz), x two simulators x 12 sets = 48 run-sets of 16 runs (4 eps x 4
# phases, 20 s per run), seeds apart from the calibration's.
# `./rattle campaign campaigns/validation_none.yaml --out DIR --workers 2`, then
# `./rattle exec python benchmarks/calibration_table.py DIR`.
format: gear-rattle-campaign/1
name: validation_none
seed: 40000                   # set i gets seed 40000 + i (order: rigs, simulators, effects, count)
retries: 1
rigs:
  - name: other
    builtin: other            # rotation 1.5 Hz (its own)
  - name: third
    builtin: third            # rotation 0.8 Hz (its own)
simulators:
  - simulated_rig
  - name: foreign_rig
    ste_model: paper
effects:
  - cause: none
    count: 12
grid:
  eps_factor: [1.04, 1.12, 1.2, 1.28]
  phase_rad: [0.3, 1.9, 3.5, 5.1]
  baseline_s: 3.0
  ramp_s: 1.0
  forcing_s: 16.0
analysis:
  model_periods: 30
