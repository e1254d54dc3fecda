# Compare the three velocity models of the paper.  `method=all_isometric` adds the global edge-length
# solve (beyond the paper).
names: [normal, total, curvature]
# Weight of the Total-Velocity rows inside method "curvature": null (the library default) is prioritised
# least squares, the TV rows only decide the directions the curvature rows leave free; a number gives the
# weighted sum of eq 10 (1.0: the paper's plain sum, which lets the rotation-inconsistent TV rows pull the
# solution everywhere).
total_weight: null  # "curvature": null = prioritised least squares (the default); a number = the weighted sum of eq 10
isometry_weight: 10.0  # used by "isometric" only (weight of its edge rows)
