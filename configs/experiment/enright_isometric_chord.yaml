# @package _global_
# The Enright test with the settings under which `isometric` met the volume and angle targets together
# (docs/deforming.md, "Curvature from the field's normals", measured 2026-12-24, session 33): +0.027 % /
# +0.0068 % volume change at T/2 / T and a min angle >= 16.71 deg at every one of the 81 steps. Its time,
# measured side by side with El Topo on the same machine, is in that section and in the session-34 one
# (0.80x and 0.83x El Topo's with the field memo, experiment.memo, and the session's remesher changes). Edge rows only, the cheap
# integration, the estimators' poor corners relaxed, chord-error targets with the curvature fitted to the
# field's normals, two eq-11 steps per new or moved vertex, a remesh every step.
#   OMP_NUM_THREADS=1 python -m experiments.run experiment=enright_isometric_chord threads=1
defaults:
  - enright
  - override /integrator: euler
  - _self_

method:
  names: [isometric]
  curvature_weight: 0.0         # edge rows alone: this flow does not carry curvature with the material

integrator:
  projection_iterations: 2

experiment:
  name: enright_isometric_chord
  steps: 80                     # dt 0.0375
  max_step: 0.04                # the flow map's RK4 step (in G)
  remesh:
    adaptive: true
    chord_error: 0.015          # the chord of sagitta 0.015 L at every curvature
    gradation: 0.5
    curvature: normals          # |κ| fitted to the field's unit normals (order 1) instead of its Hessian
    estimators:                 # the estimators relax the corners of triangles below 30 deg, fully, 3 rounds
      relax_weight: 1.0
      relax: poor
      iterations: 3
      project_iterations: 2
