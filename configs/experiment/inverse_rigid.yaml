# @package _global_
# Inverse problem: recover ω and the pivot of a RigidMotion of the rotation3 blobs from one target mesh
# at t1 (marching cubes of the true field: its own sampling, no correspondence), by L-BFGS on the Chamfer
# distance through the differentiable SurfaceTracker.  Settings follow
# tests/test_tracker.py::test_inverse_problem_recovers_angular_velocity (ω* = [1, −0.75, 1.5],
# resolution-40 target, 5 Euler steps, 5 fairing passes with one projection each).
defaults:
  - override /fairing: spring
  - override /method: curvature

fairing:
  iterations: 5

mesh:
  resolution: 16         # start mesh (t = 0 does not depend on ω or the pivot)

experiment:
  name: inverse_rigid
  module: inverse
  problem: rigid
  particles: {count: 3, ring_radius: 0.5, radius: 1.0, weight: 1.0}   # the rotation3 blobs
  threshold: 0.5
  angular_velocity: 0.0  # unused (rotation3's own ω); the motion below is the unknown
  true_angular_velocity: [1.0, -0.75, 1.5]
  true_pivot: [0.2, -0.1, 0.05]
  learn_pivot: true
  init_offset_angular_velocity: [0.15, 0.1, -0.12]   # ~11 % off
  init_offset_pivot: [-0.1, 0.08, 0.0]
  t1: 1.0
  steps: 5
  integrator: euler
  method: curvature
  fairing_projection_iterations: 1
  target_resolution: 40
  max_iter: 12           # L-BFGS iterations (one optimiser step)
  source_subdivision: 3  # Chamfer points on the tracked mesh: vertices + fixed barycentric points per face
  target_samples: 5000   # extra area-weighted samples on the target's faces (fixed, seeded by `seed`)
  loss: chamfer          # chamfer (point sets: source_subdivision, target_samples) | point_to_mesh (exact both
                         # ways: more accurate, 0.87 % ω error at the test size, but ~6x slower)
