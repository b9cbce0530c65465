# Calibration of the attribution's detection thresholds, first campaign (gear-rattle-campaign/1,
# schema in docs/campaigns.md): `none` sets only (no hidden effect), so every candidate marked
# significant is a false alarm.  Seven rigs (the seed rig and six variations, one rig key each:
# teeth, rotation rate, driven inertia, damping, encoder resolution, sample rate) x two simulators
# (the simulated rig and the independent foreign rig) x 30 sets = 420 run-sets of 8 runs (4 eps x
# 2 phases, 12 s per run), the amplitudes as multiples of each rig's critical amplitude.
# `./rattle campaign campaigns/calibration_none.yaml --out DIR --workers 2`; the per-candidate
# table: `./rattle exec python benchmarks/calibration_table.py DIR`.  Figures in docs/campaigns.md.
format: gear-rattle-campaign/1
name: calibration_none
seed: 20000                   # set i gets seed 20000 + i (order: rigs, simulators, effects, count)
retries: 1
rigs:
  - name: seed
    builtin: seed             # the seed rig (rigs/seed_rig.yaml)
    rotation_hz: 1.0
  - name: var
    builtin: seed
    rotation_hz: 1.0
    vary:                     # one rig each: var.v00 .. var.v05
      - {teeth: 24, module_m: 0.005, centre_distance_m: 0.1225}   # 24 teeth, module 5 mm
      - {rotation_hz: 1.5}                                       # 1.5 Hz gross rotation
      - {driven_inertia_kgm2: 4.0e-3}                            # kg m^2 (seed 2.593e-3)
      - {damping_nms_per_rad: 0.0105}                            # N m s/rad (seed 0.007)
      - {encoder_counts_per_rev: 10000}                          # counts/rev (seed 40000)
      - {sample_rate_hz: 500.0}                                  # Hz (seed 1000)
simulators:
  - simulated_rig
  - name: foreign_rig
    ste_model: paper
effects:
  - cause: none
    count: 30
grid:
  eps_factor: [1.04, 1.14, 1.22, 1.29]   # x eps_crit (seed rig: 0.41 .. 0.51 rad, as quick.yaml)
  phase_rad: [0.3, 3.5]
  baseline_s: 3.0
  ramp_s: 1.0
  forcing_s: 8.0
analysis:
  model_periods: 30
