# Compare the three velocity models of the paper.  `method=all_isometric` adds the global edge-length
# solve (beyond the paper).
names: [normal, total, curvature]
# Weight of the Total-Velocity rows inside method "curvature" (eq 10).  1e-4 is the library default
# (DEFAULT_TOTAL_WEIGHT, chosen by benchmarks/total_weight.py): the TV rows only fill directions the
# curvature rows leave free; the paper's plain sum (1.0) lets the rotation-inconsistent TV rows pull the
# solution everywhere (README, "The default total_weight").
total_weight: 1.0e-4
isometry_weight: 10.0  # used by "isometric" only (weight of its edge rows)
