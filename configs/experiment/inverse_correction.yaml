# @package _global_
# Learned tangential correction (torchsurf.learning.correction) on top of method="curvature": trained on
# random rigid motions of torchsurf.testing.blob_cluster (seeds 0..num_train_seeds-1, exact velocities),
# evaluated on held-out seeds and on the rotation3 start mesh against the untrained estimator.
mesh:
  resolution: 16
experiment:
  name: inverse_correction
  module: inverse
  problem: correction
  particles: {count: 3, ring_radius: 0.5, radius: 1.0, weight: 1.0}   # rotation3 evaluation scene
  threshold: 0.5
  angular_velocity: 6.283185307179586
  num_train_seeds: 16
  heldout_seeds: [100, 101, 102, 103, 104, 105, 106, 107]
  num_points: 200
  steps: 400
  lr: 3.0e-3
  hidden: 32
