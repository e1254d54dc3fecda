# Every velocity model: the paper's three (normal, total, curvature) and, beyond the paper, the global
# as-isometric-as-possible solve (isometric).  `method=paper` runs the paper's three alone.
names: [normal, total, curvature, isometric]
# Weight of the Total-Velocity rows inside method "curvature": null (the library default) is prioritised
# least squares, the TV rows only decide the directions the curvature rows leave free; a number gives the
# weighted sum of eq 10 (1.0: the paper's plain sum, which lets the rotation-inconsistent TV rows pull the
# solution everywhere).
total_weight: null
isometry_weight: 10.0  # used by "isometric" only: weight of the edge rows e·(v_i − v_j) = 0
preconditioner: multigrid  # of the isometric CG: multigrid, two_level or block_jacobi
damping: null  # "total", "curvature": null = none (the paper); μ > 0 = damped least squares, the tangential velocity pulled toward 0 where the rows are weak (torchsurf.velocity.damping)
tol: null  # "total", "curvature": the solver's eigenvalue threshold; null = the rank rule from the dtype
