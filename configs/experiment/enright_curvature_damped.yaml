# @package _global_
# The Enright test with the settings under which the curvature method, damped (method.damping=10: damped least
# squares, torchsurf/velocity/damping.py), met the volume and angle targets together at the anchor's size
# (docs/deforming.md, session 36, measured 2026-12-24): +0.0198 % / +0.0062 % volume change at T/2 / T and a
# min angle >= 16.01 deg at every one of the 161 steps, in 6348 s with one to three other jobs on the 2 cores.
# At this damping the method adds about 1 % of the curvature rows' tangential answer to the normal velocity
# (benchmarks/damped_tangential.py): their eigenvalues are small on this deformation. With damping 1 it folds
# by t = 0.3. The settings of experiment=enright_total_damped otherwise.
#   OMP_NUM_THREADS=1 python -m experiments.run experiment=enright_curvature_damped threads=1
defaults:
  - enright
  - _self_

method:
  names: [curvature]
  damping: 10.0                 # μ: the tangential velocity pulled toward 0 where the curvature rows are weak

experiment:
  name: enright_curvature_damped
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
