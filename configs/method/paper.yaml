# The paper's three velocity models only (normal, total, curvature); `method=all` adds isometric.
names: [normal, total, curvature]
total_weight: 1.0e-4  # used by "curvature" only (see all.yaml)
isometry_weight: 10.0  # used by "isometric" only
