"""General numerics used by the velocity solvers: closed-form k ≤ 2 systems (:mod:`.small`)."""
from .small import (RANK_FACTOR, fixed_directions_cf, prioritised_solve_cf, rank_aware_solve_cf, rank_threshold, solve2_cf, sym_eigvalsh,
                    sym_eigvalsh_cf)

__all__ = ["RANK_FACTOR", "fixed_directions_cf", "prioritised_solve_cf", "rank_aware_solve_cf", "rank_threshold", "solve2_cf", "sym_eigvalsh",
           "sym_eigvalsh_cf"]
