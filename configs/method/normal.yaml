# Only the "normal" velocity model.
names: [normal]
total_weight: 1.0e-4  # used by "curvature" only (weight of its Total-Velocity rows, see all.yaml)
isometry_weight: 10.0  # used by "isometric" only
