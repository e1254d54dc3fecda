# @package _global_
# The Enright test with the settings under which Total Velocity, damped (method.damping=1: damped least
# squares, torchsurf/velocity/damping.py), met the volume and angle targets together at the anchor's size
# (docs/deforming.md, "Damped least squares", measured 2026-12-24, session 35): +0.019 % / +0.0087 % volume
# change at T/2 / T and a min angle >= 16.55 deg at every one of the 161 steps, in 1656 s with one other job on
# the 2 cores. Without damping, total folds the mesh within its first steps. The estimators' poor corners
# relaxed, chord-error targets with the curvature fitted to the field's normals, a needle's collapse may make
# edges up to 1.5 L, the config's RK4 integration, a remesh every step.
#   OMP_NUM_THREADS=1 python -m experiments.run experiment=enright_total_damped threads=1
defaults:
  - enright
  - _self_

method:
  names: [total]
  damping: 1.0                  # μ: the tangential velocity pulled toward 0 where the TV rows are weak

experiment:
  name: enright_total_damped
  steps: 160                    # dt 0.01875
  remesh:
    adaptive: true
    chord_error: 0.015          # the chord of sagitta 0.015 L at every curvature
    gradation: 0.5
    curvature: normals          # |κ| fitted to the field's unit normals (order 1) instead of its Hessian
    poor_collapse_angle: 15.0   # a needle's collapse may make edges up to poor_collapse_hi · L
    estimators:                 # the estimators relax the corners of triangles below 30 deg, fully, 3 rounds
      relax_weight: 1.0
      relax: poor
      iterations: 3
      project_iterations: 2
