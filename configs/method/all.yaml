# Compare all three velocity models of the paper.
names: [normal, total, curvature]
# Weight of the Total-Velocity rows inside method "curvature" (eq 10).  1e-3 is the library default
# (DEFAULT_TOTAL_WEIGHT): the TV rows only fill directions the curvature rows leave free; the paper's
# plain sum (1.0) lets the rotation-inconsistent TV rows pull the solution (see DESIGN.md).
total_weight: 1.0e-3
