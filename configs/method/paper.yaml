# The paper's three velocity models only (normal, total, curvature); `method=all` adds isometric.
names: [normal, total, curvature]
total_weight: null  # "curvature": null = prioritised least squares (the default); a number = the weighted sum of eq 10
isometry_weight: 10.0  # used by "isometric" only
