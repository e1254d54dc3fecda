# Only the "normal" velocity model.
names: [normal]
total_weight: null  # "curvature": null = prioritised least squares (the default); a number = the weighted sum of eq 10
isometry_weight: 10.0  # used by "isometric" only
