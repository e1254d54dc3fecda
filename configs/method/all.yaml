# Every velocity model: the paper's three (normal, total, curvature) and, beyond the paper, the global
# as-isometric-as-possible solve (isometric).  `method=paper` runs the paper's three alone.
names: [normal, total, curvature, isometric]
# Weight of the Total-Velocity rows inside method "curvature" (eq 10).  1e-4 is the library default
# (DEFAULT_TOTAL_WEIGHT, chosen by benchmarks/total_weight.py): the TV rows only fill directions the
# curvature rows leave free; the paper's plain sum (1.0) lets the rotation-inconsistent TV rows pull the
# solution everywhere (README, "The default total_weight").
total_weight: 1.0e-4
isometry_weight: 10.0  # used by "isometric" only: weight of the edge rows e·(v_i − v_j) = 0
preconditioner: multigrid  # of the isometric CG: multigrid, two_level or block_jacobi
