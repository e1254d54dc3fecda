# The two methods that estimate a tangential velocity (Fig 5 / Fig 8 compare exactly these).
names: [total, curvature]
total_weight: 1.0e-3  # used by "curvature" only (see all.yaml)
