# @package _global_
# Inverse problem: recover the keyframe centres of particle 0 of a two-particle BlobField.from_keyframes
# (particle 1 known) from one marching-cubes target mesh per frame.  Loss: squared implicit residual of the
# target vertices against the learnable field at each frame (no tracker, no correspondence).
experiment:
  name: inverse_particles
  module: inverse
  problem: particles
  radius: 1.0
  weight: 1.0
  threshold: 0.5
  t1: 1.0
  keyframes: 3
  true_centers: [[-0.45, 0.0, 0.0], [-0.3, 0.25, 0.1], [-0.1, 0.35, -0.05]]   # particle 0 (unknown)
  other_centers: [[0.45, 0.0, 0.0], [0.45, 0.0, 0.0], [0.4, -0.1, 0.0]]     # particle 1 (known)
  frames: 5
  target_resolution: 20
  init_offset: 0.08      # Gaussian perturbation of the keyframe centres (seeded by `seed`)
  max_iter: 40
