# Only the "curvature" velocity model.
names: [curvature]
total_weight: 1.0e-3  # used by "curvature" only (weight of its Total-Velocity rows, see all.yaml)
