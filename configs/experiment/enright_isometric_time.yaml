# @package _global_
# The Enright test with the settings under which `isometric` kept 15 deg at every step within El Topo's time
# at the anchor's size (docs/deforming.md, "Fewer field evaluations in the remesher", measured 2026-12-24 at
# d8b93d6's code: min angle >= 15.70 deg at every one of the 161 steps, 231.8 s against El Topo's 259.0 s run
# just before it, one after the other on the idle 2-core machine; volume -0.92 % / +0.008 % at T/2 / T, so
# not the volume target). Edge rows only, the cheap integration, the estimators' poor corners relaxed, a
# remesh every other step.
#   OMP_NUM_THREADS=1 python -m experiments.run experiment=enright_isometric_time threads=1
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
  name: enright_isometric_time
  steps: 160                    # dt 0.01875
  max_step: 0.04                # the flow map's RK4 step (in G)
  remesh:
    every: 2                    # a remesh every other step
    estimators:                 # the estimators relax the corners of triangles below 30 deg, fully, 3 rounds
      relax_weight: 1.0
      relax: poor
      iterations: 3
