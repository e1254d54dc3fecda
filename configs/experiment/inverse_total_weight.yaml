# @package _global_
# Fit log(total_weight) of method="curvature" on one random rigid scene of torchsurf.testing.blob_cluster
# (normalised velocity MSE against RigidMotion.material_velocity), evaluate on held-out seeds.
experiment:
  name: inverse_total_weight
  module: inverse
  problem: total_weight
  num_points: 400
  train_seed: 0
  heldout_seeds: [1, 2, 3]
  init_total_weight: 1.0   # the paper's plain sum
  max_iter: 30
