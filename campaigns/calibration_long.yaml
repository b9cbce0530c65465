# Calibration of the attribution's detection thresholds, long sets (gear-rattle-campaign/1, schema in
# docs/campaigns.md): `none` sets only (no hidden effect, so every candidate marked significant is a
# false alarm) of 40 runs (5 eps x 8 phases, 30 s per run: the size of a measured run-set, where a
# candidate's own standard error is small and its systematic error shows).  Seven rigs: the seed
# rig and six with two or three rig keys changed at once, x two simulators (the simulated rig and the
# independent foreign rig) x 4 sets = 56 run-sets.  With campaigns/calibration_none.yaml (short sets,
# one key changed) it sets each candidate's systematic error:
# `./rattle campaign campaigns/calibration_long.yaml --out DIR --workers 2`, then
# `./rattle exec python benchmarks/calibration_table.py DIR_NONE DIR_LONG --systematic`.
format: gear-rattle-campaign/1
name: calibration_long
seed: 30000                   # set i gets seed 30000 + i (order: rigs, simulators, effects, count)
retries: 1
rigs:
  - name: seed
    builtin: seed             # the seed rig (rigs/seed_rig.yaml)
    rotation_hz: 1.0
  - name: multi
    builtin: seed
    rotation_hz: 1.0
    vary:                     # one rig each: multi.v00 .. multi.v05
      - {teeth: 24, module_m: 0.005, centre_distance_m: 0.1225, encoder_counts_per_rev: 10000}
      - {rotation_hz: 1.5, driven_inertia_kgm2: 4.0e-3}
      - {damping_nms_per_rad: 0.0105, sample_rate_hz: 500.0}
      - {rotation_hz: 0.75, encoder_counts_per_rev: 16384}
      - {driven_inertia_kgm2: 1.8e-3, damping_nms_per_rad: 0.005, encoder_counts_per_rev: 65536}
      - {teeth: 40, module_m: 0.003, centre_distance_m: 0.1215, rotation_hz: 1.25, encoder_counts_per_rev: 20000}
simulators:
  - simulated_rig
  - name: foreign_rig
    ste_model: paper
effects:
  - cause: none
    count: 4
grid:
  eps_factor: [1.04, 1.1, 1.16, 1.22, 1.29]
  phase_rad: [0.3, 1.1, 1.9, 2.7, 3.5, 4.3, 5.1, 5.9]
  baseline_s: 3.0
  ramp_s: 1.0
  forcing_s: 26.0
analysis:
  model_periods: 30
