# The same as `method=all` (kept for older commands): the paper's three velocity models plus the global
# as-isometric-as-possible solve (beyond the paper).
names: [normal, total, curvature, isometric]
total_weight: null  # "curvature": null = prioritised least squares (the default); a number = the weighted sum of eq 10
isometry_weight: 10.0  # used by "isometric" only: weight of the edge rows e·(v_i − v_j) = 0
preconditioner: multigrid  # of the isometric CG: multigrid, two_level or block_jacobi
damping: null  # "total", "curvature": null = none (the paper); μ > 0 = damped least squares, the tangential velocity pulled toward 0 where the rows are weak (torchsurf.velocity.damping)
tol: null  # "total", "curvature": the solver's eigenvalue threshold; null = the rank rule from the dtype
