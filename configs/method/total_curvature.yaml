# The two methods that estimate a tangential velocity (Fig 5 / Fig 8 compare exactly these).
names: [total, curvature]
total_weight: 1.0e-4  # used by "curvature" only (weight of its Total-Velocity rows, see all.yaml)
isometry_weight: 10.0  # used by "isometric" only
