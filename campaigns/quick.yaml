# A quick example campaign (gear-rattle-campaign/1, schema in docs/campaigns.md): eight small run-sets
# (4 eps x 2 phases, 12 s per run) on the seed rig, from both simulators, with no effect, a damping
# error and a Coulomb friction hidden.  `./rattle campaign campaigns/quick.yaml --out DIR --workers 2`.
format: gear-rattle-campaign/1
name: quick
seed: 1000                    # set i gets seed 1000 + i (order: rigs, simulators, effects, count)
retries: 1                    # a set whose task raises is run once more, then recorded as failed
rigs:
  - name: seed
    builtin: seed             # the seed rig (rigs/seed_rig.yaml); `file: ../rigs/seed_rig.yaml` is the same
    rotation_hz: 1.0
simulators:
  - simulated_rig             # the project's simulated rig (gear_rattle_analysis.hidden / rig_sim)
  - name: foreign_rig         # the independent simulator (gear_rattle_analysis.simulators.foreign_rig)
    ste_model: paper
effects:
  - cause: none
    count: 2
  - cause: damping
    magnitude: {bands: [[0.75, 0.85], [1.15, 1.3]]}   # true damping / the rig's damping
    count: 1
  - cause: coulomb_friction
    magnitude: {uniform: [5.0e-3, 8.0e-3]}           # N m
    count: 1
grid:
  eps_rad: [0.41, 0.45, 0.48, 0.51]
  phase_rad: [0.3, 3.5]
  baseline_s: 3.0
  ramp_s: 1.0
  forcing_s: 8.0
analysis:
  model_periods: 30
