"""General numerics: closed-form k ≤ 2 systems (:mod:`.small`), sparse block (CSR) helpers
(:mod:`.sparse`), preconditioned conjugate gradients with deflation and Galerkin warm starts
(:mod:`.krylov`), and aggregation multigrid / two-level / block-Jacobi preconditioners (:mod:`.multigrid`).

Nothing here knows about surfaces: the block operators act on ``(k, n)`` component-major tensors (``n``
nodes with ``k`` unknowns each, :mod:`torchsurf.linalg.sparse`), and the multigrid's near-null-space modes
are passed in (:mod:`torchsurf.linalg.multigrid`). :mod:`torchsurf.velocity` is the user.
"""
from .krylov import (Deflation, LazyPreconditioner, PCGResult, default_rtol, deflation, galerkin_start,
                     identity_preconditioner, pcg)
from .multigrid import (DEFAULT_MAX_COARSE, DEFAULT_MULTIGRID_RATIO, AggregationMultigrid, BlockJacobi,
                        CoarseSolveError, TwoLevel, orthonormalise_groups, voxel_aggregates)
from .small import (RANK_FACTOR, ROUNDOFF_FACTOR, roundoff_floor, fixed_directions_cf, prioritised_solve_cf, rank_aware_solve_cf, rank_threshold,
                    solve2_cf, sym_eigvalsh, sym_eigvalsh_cf)
from .sparse import block_csr, csr_diagonal_blocks, csr_int32, csr_tensor, vstack_csr

__all__ = ["RANK_FACTOR", "ROUNDOFF_FACTOR", "roundoff_floor", "fixed_directions_cf", "prioritised_solve_cf", "rank_aware_solve_cf", "rank_threshold",
           "solve2_cf", "sym_eigvalsh", "sym_eigvalsh_cf",
           "pcg", "PCGResult", "Deflation", "deflation", "galerkin_start", "LazyPreconditioner", "default_rtol",
           "identity_preconditioner", "AggregationMultigrid", "TwoLevel", "BlockJacobi", "CoarseSolveError",
           "voxel_aggregates", "orthonormalise_groups", "DEFAULT_MAX_COARSE", "DEFAULT_MULTIGRID_RATIO",
           "csr_tensor", "block_csr", "csr_int32", "vstack_csr", "csr_diagonal_blocks"]
