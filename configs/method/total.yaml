# Only the "total" velocity model.
names: [total]
total_weight: 1.0e-3  # used by "curvature" only (weight of its Total-Velocity rows, see all.yaml)
