# The two methods that estimate a tangential velocity (Fig 5 / Fig 8 compare exactly these).
names: [total, curvature]
total_weight: null  # "curvature": null = prioritised least squares (the default); a number = the weighted sum of eq 10
isometry_weight: 10.0  # used by "isometric" only
