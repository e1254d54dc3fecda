"""General numerics: sparse block (CSR) helpers, preconditioned conjugate gradients with deflation and
Galerkin warm starts, and aggregation multigrid / two-level / block-Jacobi preconditioners.

Nothing here knows about surfaces: the operators act on ``(k, n)`` component-major tensors (``n`` nodes
with ``k`` unknowns each, :mod:`torchsurf.linalg.sparse`), and the multigrid's near-null-space modes are
passed in (:mod:`torchsurf.linalg.multigrid`). :mod:`torchsurf.velocity.isometric` is the user.
"""
from .krylov import (Deflation, LazyPreconditioner, PCGResult, default_rtol, deflation, galerkin_start,
                     identity_preconditioner, pcg)
from .multigrid import (DEFAULT_MAX_COARSE, DEFAULT_MULTIGRID_RATIO, AggregationMultigrid, BlockJacobi,
                        CoarseSolveError, TwoLevel, orthonormalise_groups, voxel_aggregates)
from .sparse import block_csr, csr_diagonal_blocks, csr_int32, csr_tensor, vstack_csr

__all__ = ["pcg", "PCGResult", "Deflation", "deflation", "galerkin_start", "LazyPreconditioner", "default_rtol",
           "identity_preconditioner", "AggregationMultigrid", "TwoLevel", "BlockJacobi", "CoarseSolveError",
           "voxel_aggregates", "orthonormalise_groups", "DEFAULT_MAX_COARSE", "DEFAULT_MULTIGRID_RATIO",
           "csr_tensor", "block_csr", "csr_int32", "vstack_csr", "csr_diagonal_blocks"]
