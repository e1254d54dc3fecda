# Total Velocity against the global edge-length solve (orbit30's check of issue 6).
names: [total, isometric]
total_weight: null  # "curvature": null = prioritised least squares (the default); a number = the weighted sum of eq 10
isometry_weight: 10.0  # used by "isometric" only
preconditioner: multigrid  # of the isometric CG: multigrid, two_level or block_jacobi
damping: null  # "total", "curvature": null = none (the paper); μ > 0 = damped least squares, the tangential velocity pulled toward 0 where the rows are weak (torchsurf.velocity.damping)
tol: null  # "total", "curvature": the solver's eigenvalue threshold; null = the rank rule from the dtype
