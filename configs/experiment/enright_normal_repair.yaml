# @package _global_
# The Enright test with the settings under which Normal Velocity met the volume and angle targets together at
# the anchor's size (docs/deforming.md, "Repair rounds", measured 2026-12-24, session 36): +0.021 % / +0.0061 %
# volume change at T/2 / T and a min angle >= 16.04 deg at every one of the 161 steps, in 940 s with one other
# job on the 2 cores. The settings of experiment=enright_total_damped (the estimators' poor corners relaxed,
# chord-error targets with the curvature fitted to the field's normals, poor_collapse_angle=15), plus up to 3
# more remesh rounds in a step whose mesh still has an angle below 15 deg (without them: 13.90 deg at t = 1.71).
#   OMP_NUM_THREADS=1 python -m experiments.run experiment=enright_normal_repair threads=1
defaults:
  - enright
  - _self_

method:
  names: [normal]

experiment:
  name: enright_normal_repair
  steps: 160                    # dt 0.01875
  remesh:
    adaptive: true
    chord_error: 0.015          # the chord of sagitta 0.015 L at every curvature
    gradation: 0.5
    curvature: normals          # |κ| fitted to the field's unit normals (order 1) instead of its Hessian
    poor_collapse_angle: 15.0   # a needle's collapse may make edges up to poor_collapse_hi · L
    repair_angle: 15.0          # while a triangle has a smaller angle, up to 3 more rounds in that step
    repair_iterations: 3
    estimators:                 # the estimators relax the corners of triangles below 30 deg, fully, 3 rounds
      relax_weight: 1.0
      relax: poor
      iterations: 3
      project_iterations: 2
