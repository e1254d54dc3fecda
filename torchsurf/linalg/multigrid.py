"""Aggregation multigrid and two-level preconditioners for SPD block operators.

The operator ``K`` acts on ``(k, n)`` component-major tensors (``n`` nodes with ``k`` unknowns each, see
:mod:`torchsurf.linalg.sparse`) and its ``(n, k, k)`` diagonal blocks are given. Nodes are aggregated by
voxel cells of their ``points`` (geometric aggregation). The coarse spaces are spanned, per aggregate, by
the near-null-space modes the caller passes in, as pyamg passes ``B``:

- a tensor ``B`` ``(n, k, m)``: m modes at every node, the same on every level (pyamg's case, e.g. the
  rigid-body modes of elasticity); or
- a callable ``modes(aggregate, A, cell) -> (n, k, m)``: the modes at the fine nodes for a partition of
  them into ``A`` aggregates (``aggregate`` ``(n,)`` in ``0..A−1``) of voxel size ``cell``, for modes that
  depend on the aggregate (e.g. the rigid motions of each aggregate's mean tangent plane, which is what
  :mod:`torchsurf.velocity.isometric` passes).

On each level the modes are expressed in the previous level's basis (a projection, exact for a fixed
``B``) and orthonormalised per aggregate (:func:`orthonormalise_groups`, dependent modes dropped), which
gives the tentative prolongation ``P``; operators are Galerkin, ``K_{l+1} = Pᵀ K_l P``.
"""
from __future__ import annotations

from typing import Callable, List, Optional, Tuple, Union

import torch
from torch import Tensor

from .sparse import block_csr, csr_diagonal_blocks, csr_int32, csr_tensor, vstack_csr

__all__ = ["AggregationMultigrid", "TwoLevel", "BlockJacobi", "CoarseSolveError", "voxel_aggregates",
           "orthonormalise_groups", "DEFAULT_MAX_COARSE", "DEFAULT_MULTIGRID_RATIO"]

#: Growth of the aggregation cell from one multigrid level to the next.
DEFAULT_MULTIGRID_RATIO = 8.0 / 3.0
#: Most coarse unknowns: cells grow until the dense coarse matrix is at most this size (its Cholesky
#: factorisation costs n³/3).
DEFAULT_MAX_COARSE = 600

Modes = Union[Tensor, Callable[[Tensor, int, float], Tensor]]


class CoarseSolveError(RuntimeError):
    """A coarse matrix (or one of its diagonal blocks) was numerically singular."""


def _block_inverse(B: Tensor) -> Tensor:
    """Inverse of SPD ``(n, k, k)`` blocks: closed form for k ∈ {1, 2}, ``torch.linalg.inv`` above."""
    k = B.shape[-1]
    if k == 1:
        return 1.0 / B
    if k != 2:
        return torch.linalg.inv(B)
    a, b, c, d = B[:, 0, 0], B[:, 0, 1], B[:, 1, 0], B[:, 1, 1]
    det = a * d - b * c
    inv = torch.stack([torch.stack([d, -b], -1), torch.stack([-c, a], -1)], -2)
    return inv / det[:, None, None]


def voxel_aggregates(points: Tensor, cell: float) -> Tensor:
    """Index of the voxel (edge ``cell``) holding each point, numbered ``0..A−1`` in voxel order.

    Args:
        points: ``(n, D)`` positions.
        cell: voxel edge, > 0.

    Returns:
        ``(n,)`` long tensor; ``A = int(out.max()) + 1`` aggregates, none empty.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import voxel_aggregates
        >>> voxel_aggregates(torch.tensor([[0.0, 0.0], [0.4, 0.1], [1.2, 0.0]]), 0.5)
        tensor([0, 0, 1])
    """
    if not cell > 0:
        raise ValueError(f"cell must be > 0, got {cell!r}")
    key = torch.floor((points - points.min(0).values) / cell).long()
    size = key.max(0).values + 1
    lin = key[:, 0]
    for d in range(1, points.shape[-1]):  # over the D ≤ 3 axes, not over points
        lin = lin * size[d] + key[:, d]
    return torch.unique(lin, return_inverse=True)[1]


def orthonormalise_groups(C: Tensor, group: Tensor, num_groups: int, drop_tol: Optional[float] = None
                          ) -> Tuple[Tensor, Tensor]:
    """Orthonormalise each group's modes over its members.

    With the Gram matrix ``G = Σ Cᵀ C`` of a group, returns ``C W`` with ``Wᵀ G W = I`` on the kept modes.
    In groups whose ``G`` is close to singular (``G = Q Λ Qᵀ``, ``W = Q Λ^-1/2``) the modes with
    ``λ ≤ drop_tol·λ_max`` (dependent modes of tiny or straight groups) are dropped as zero columns.

    Args:
        C: ``(n, p, m)`` the modes' coefficients at n members (p values each).
        group: ``(n,)`` each member's group, ``0..num_groups−1``.
        num_groups: number of groups.
        drop_tol: relative eigenvalue of G below which a mode is dropped (default ``max(1e-8, 100·eps)``:
            1e-8 in float64, 1.2e-5 in float32).

    Returns:
        ``(C W, keep)``: ``(n, p, m)`` and ``(num_groups, m)`` bool.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import orthonormalise_groups
        >>> C = torch.tensor([[[1.0, 1.0]], [[0.0, 1.0]]], dtype=torch.float64)  # (2 members, p=1, m=2)
        >>> Q, keep = orthonormalise_groups(C, torch.tensor([0, 0]), 1)
        >>> torch.allclose(Q.squeeze(1).T @ Q.squeeze(1), torch.eye(2, dtype=torch.float64)), keep.tolist()
        (True, [[True, True]])
    """
    m = C.shape[-1]
    tiny = torch.finfo(C.dtype).tiny
    if drop_tol is None:
        drop_tol = max(1e-8, 100.0 * torch.finfo(C.dtype).eps)
    G = torch.zeros(num_groups, m, m, dtype=C.dtype, device=C.device).index_add_(0, group, C.transpose(-1, -2) @ C)
    # Well-conditioned groups: C L⁻ᵀ with G = L Lᵀ (~10x cheaper than eigh on CPU). Pivots above 1e-2 of
    # G's largest diagonal entry bound λ_min ≥ 1e-6/27 λ_max for m ≤ 3 (det = Π pivots ≤ λ_min λ_max²), so
    # none of those groups has a mode to drop; the others (tiny or straight groups) go through eigh.
    L, info = torch.linalg.cholesky_ex(G)
    piv = L.diagonal(dim1=-2, dim2=-1).square().amin(-1)
    ok = (info == 0) & (piv > 1e-2 * G.diagonal(dim1=-2, dim2=-1).amax(-1).clamp_min(tiny))
    W = torch.linalg.inv_ex(torch.where(ok[:, None, None], L, torch.eye(m, dtype=C.dtype, device=C.device)))[0]
    W = W.transpose(-1, -2)
    keep = torch.ones(num_groups, m, dtype=torch.bool, device=C.device)
    if not bool(ok.all()):
        bad = (~ok).nonzero().squeeze(-1)
        lam, Q = torch.linalg.eigh(G[bad])
        kb = lam > drop_tol * lam[:, -1:].clamp_min(tiny)
        W[bad] = Q * torch.where(kb, lam.clamp_min(tiny).rsqrt(), torch.zeros_like(lam))[:, None, :]
        keep[bad] = kb
    return C @ W[group], keep


def _modes_at(modes: Modes, agg: Tensor, A: int, cell: float) -> Tensor:
    return modes(agg, A, cell) if callable(modes) else modes


def _check_operator(diag: Tensor, K: Optional[Tensor]) -> None:
    if not isinstance(diag, Tensor) or diag.dim() != 3 or diag.shape[-1] != diag.shape[-2]:
        raise ValueError(f"diag must be (n, k, k) diagonal blocks, got {getattr(diag, 'shape', type(diag))}")
    n, k, _ = diag.shape
    if K is not None and tuple(K.shape) != (k * n, k * n):
        raise ValueError(f"K must be ({k * n}, {k * n}) for diag {tuple(diag.shape)}, got {tuple(K.shape)}")


def _check_modes(modes: Modes, points: Tensor, diag: Tensor) -> None:
    n, k, _ = diag.shape
    if points.dim() != 2 or points.shape[0] != n:
        raise ValueError(f"points must be ({n}, D), got {tuple(points.shape)}")
    if isinstance(modes, Tensor):
        if modes.dim() != 3 or modes.shape[:2] != (n, k):
            raise ValueError(f"modes must be ({n}, {k}, m) or a callable, got {tuple(modes.shape)}")
    elif not callable(modes):
        raise TypeError(f"modes must be a (n, k, m) tensor or a callable, got {type(modes).__name__}")


class BlockJacobi:
    """Preconditioner ``M⁻¹ r = D⁻¹ r`` with D the ``(n, k, k)`` diagonal blocks of the operator.

    Args:
        diag: ``(n, k, k)`` SPD diagonal blocks.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import BlockJacobi
        >>> M = BlockJacobi(torch.tensor([[[2.0]], [[4.0]]]))
        >>> M(torch.tensor([[1.0, 1.0]]))  # residuals (k, n)
        tensor([[0.5000, 0.2500]])
    """

    def __init__(self, diag: Tensor):
        _check_operator(diag, None)
        n = diag.shape[0]
        ar = torch.arange(n, device=diag.device)
        self.inverse_blocks = _block_inverse(diag)
        # A CSR product beats a bmm of n tiny blocks.
        self.inv = block_csr(ar, ar, self.inverse_blocks, n, n, rows_sorted=True)

    def __call__(self, r: Tensor) -> Tensor:
        """``M⁻¹ r`` for ``r`` ``(k, n)`` (component-major, contiguous)."""
        return torch.mv(self.inv, r.reshape(-1)).reshape(r.shape)


class TwoLevel:
    """Preconditioner: block Jacobi plus an additive coarse correction on voxel aggregates of the nodes.

    ``M⁻¹ r = D⁻¹ r + P (PᵀKP)⁻¹ Pᵀ r`` with D the diagonal blocks, ``P`` the near-null-space modes
    orthonormalised per aggregate (``PᵀKP`` dense and inverted once; ``P``, ``Pᵀ`` sparse). Without
    ``points`` (or with ``cell = 0``), or when the coarse matrix is numerically singular, it is block Jacobi
    alone (``self.coarse is None``).

    Args:
        diag: ``(n, k, k)`` K's diagonal blocks.
        K: sparse CSR ``(k n, k n)``, component-major.
        points: ``(n, D)`` node positions, for the aggregation.
        modes: near-null-space modes, ``(n, k, m)`` or a callable (see the module docstring).
        cell: aggregation cell (a length), enlarged until there are at most ``max_coarse`` coarse unknowns.
        max_coarse: most coarse unknowns.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import TwoLevel, block_csr
        >>> n = 6  # a 1D Laplacian-like chain of nodes with one unknown each
        >>> K = (2.0 * torch.eye(n) - torch.diag(torch.ones(n - 1), 1) - torch.diag(torch.ones(n - 1), -1)).double()
        >>> K[0, 0] = K[-1, -1] = 1.5
        >>> diag = K.diagonal().reshape(n, 1, 1)
        >>> pts = torch.arange(n, dtype=torch.float64)[:, None]
        >>> M = TwoLevel(diag, K.to_sparse_csr(), pts, torch.ones(n, 1, 1, dtype=torch.float64), cell=2.0)
        >>> M.coarse is not None, tuple(M(torch.ones(1, n, dtype=torch.float64)).shape)
        (True, (1, 6))
    """

    def __init__(self, diag: Tensor, K: Tensor, points: Optional[Tensor] = None, modes: Optional[Modes] = None,
                 cell: float = 0.0, max_coarse: int = DEFAULT_MAX_COARSE):
        _check_operator(diag, K)
        V, k, _ = diag.shape
        ar = torch.arange(V, device=diag.device)
        self._jacobi = BlockJacobi(diag)
        inv = self._jacobi.inverse_blocks
        self.inv = self._jacobi.inv
        self.coarse = None
        self.prolongation = None
        if points is None or modes is None or not cell > 0 or V < 2:
            return
        _check_modes(modes, points, diag)
        agg = voxel_aggregates(points, cell)
        A = int(agg.max()) + 1
        U = None if callable(modes) else modes
        m = _modes_at(modes, agg, A, cell).shape[-1] if U is None else U.shape[-1]
        if callable(modes):
            U = _modes_at(modes, agg, A, cell)
        # A surface's cell count goes as 1/cell²: a few rounds at most.
        while A * m > max_coarse:
            cell *= max(1.1, (A * m / max_coarse) ** 0.5)
            agg = voxel_aggregates(points, cell)
            A = int(agg.max()) + 1
            U = None
        if A < 2:  # one aggregate: its modes are as global as they get; not worth a dense solve either way
            return
        if U is None:
            U = _modes_at(modes, agg, A, cell)
        Pm, keep = orthonormalise_groups(U, agg, A)
        P = block_csr(ar, agg, Pm, V, A, rows_sorted=True)  # (k V, m A)
        PT = block_csr(agg, ar, Pm.transpose(-1, -2), A, V)  # (m A, k V)
        # Coarse matrix PᵀKP by two sparse products (n = m A is a few hundred: dense from here on).
        Ac = (PT @ (K @ P)).to_dense()
        Ac.diagonal().add_((~keep).t().reshape(-1).to(diag.dtype))  # coarse unknown (q, a) is q·A + a
        L, info = torch.linalg.cholesky_ex(Ac)
        if int(info) != 0:  # numerically singular coarse matrix: fall back to block Jacobi alone
            return
        # [D⁻¹ | P] as one CSR matrix applied to [r; y]: one sparse product instead of two (each costs
        # per row). Row (r, v) holds D⁻¹'s k entries (columns c·V + v) and P's m (k V + q·A + agg(v)).
        itype = self.inv.col_indices().dtype
        dev = diag.device
        cols = torch.cat([ar[:, None] + torch.arange(k, device=dev) * V,
                          k * V + agg[:, None] + torch.arange(m, device=dev) * A], -1).to(itype)  # (V, k + m)
        vals = torch.cat([inv, Pm], -1).transpose(0, 1)  # (k, V, k + m)
        crow = torch.arange(k * V + 1, device=dev, dtype=itype) * cols.shape[-1]
        DP = csr_tensor(crow, cols.expand(k, -1, -1).reshape(-1), vals.reshape(-1), (k * V, k * V + A * m))
        self.coarse = (DP, PT, torch.cholesky_inverse(L))
        self.prolongation = P  # (k V, m A), for inspection

    def __call__(self, r: Tensor) -> Tensor:
        """``M⁻¹ r`` for ``r`` ``(k, n)`` (component-major, contiguous)."""
        rf = r.reshape(-1)
        if self.coarse is None:
            return torch.mv(self.inv, rf).reshape(r.shape)
        DP, PT, Ainv = self.coarse
        return torch.mv(DP, torch.cat([rf, torch.mv(Ainv, torch.mv(PT, rf))])).reshape(r.shape)


def _power_rho(K: Tensor, Dinv: Tensor, n: int, m: int, iterations: int) -> float:
    """ρ(D⁻¹K) by power iterations from a fixed pseudo-random start (deterministic); ``Dinv`` ``(n, m, m)``
    blocks of a component-major ``(m n, m n)`` K."""
    g = torch.Generator(device=K.device).manual_seed(0)
    v = torch.randn(m, n, generator=g, dtype=K.dtype, device=K.device)
    tiny = torch.finfo(K.dtype).tiny
    lam = 0.0
    for _ in range(iterations):  # a fixed handful of products on a coarse level, not a loop over points
        u = torch.mv(K, v.reshape(-1)).view(m, n)
        u = (Dinv @ u.t().unsqueeze(-1)).squeeze(-1).t()
        lam = float(torch.linalg.vector_norm(u)) / max(float(torch.linalg.vector_norm(v)), tiny)
        v = u / max(float(torch.linalg.vector_norm(u)), tiny)
    return max(lam, tiny)


class AggregationMultigrid:
    """Preconditioner: one symmetric V-cycle of aggregation multigrid, smoothed by damped block Jacobi.

    Levels are nested aggregates of the nodes (voxel cells of ``cell`` at the first coarse level, ``ratio``
    times larger at each next one, aggregating the previous level's aggregates by their centres) until a
    level has at most ``max_coarse`` unknowns; that one is solved exactly (dense Cholesky factor, two
    triangular solves per cycle). The prolongations come from the near-null-space ``modes`` (see the
    module docstring); operators are Galerkin, ``K_{l+1} = Pᵀ K_l P``.

    On level l, for a residual r: ``z = S r``, ``z += P M_{l+1}⁻¹ Pᵀ (r − K z)``, ``z += S (r − K z)``
    with ``S = ω D⁻¹`` (D: K_l's diagonal blocks), which is symmetric, and positive definite when
    ``ω ρ(D⁻¹K) < 2``. Coarse levels take ``ω = 4/(3ρ)`` with ρ from power iterations; the finest takes
    ``omega`` if given (e.g. 2/3 where ``K ≤ 2D`` is known), else the same estimate. ``K P`` is kept, so
    the second residual costs ``K P y`` (stacked with ``P y`` in one product) instead of a product with K.

    Args:
        diag: ``(n, k, k)`` K's diagonal blocks.
        K: sparse CSR ``(k n, k n)``, component-major.
        points: ``(n, D)`` node positions, for the aggregation.
        modes: near-null-space modes, ``(n, k, m)`` or a callable (see the module docstring).
        cell: first aggregation cell (a length), > 0.
        ratio: growth of the cell per level, > 1.
        max_coarse: most unknowns of the dense coarsest level.
        power_iterations: power iterations for ρ(D⁻¹K) on a level.
        omega: finest level's damping (default: ``4/(3ρ)`` from power iterations).

    Raises:
        CoarseSolveError: a coarse matrix or diagonal block is numerically singular.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import AggregationMultigrid, pcg
        >>> n = 200  # 1D Laplacian chain (Neumann ends + a small shift), one unknown per node
        >>> K = (2.0 * torch.eye(n) - torch.diag(torch.ones(n - 1), 1) - torch.diag(torch.ones(n - 1), -1)).double()
        >>> K[0, 0] = K[-1, -1] = 1.0
        >>> K += 1e-4 * torch.eye(n, dtype=torch.float64)
        >>> Ks, pts = K.to_sparse_csr(), torch.arange(n, dtype=torch.float64)[:, None]
        >>> mg = AggregationMultigrid(K.diagonal().reshape(n, 1, 1), Ks, pts, torch.ones(n, 1, 1, dtype=torch.float64),
        ...                           cell=3.0, max_coarse=10)
        >>> b = torch.randn(1, n, dtype=torch.float64, generator=torch.Generator().manual_seed(0))
        >>> mv = lambda x: (K @ x.reshape(-1)).reshape(x.shape)
        >>> pcg(mv, b, mg).iterations < pcg(mv, b).iterations
        True
    """

    def __init__(self, diag: Tensor, K: Tensor, points: Tensor, modes: Modes, cell: float,
                 ratio: float = DEFAULT_MULTIGRID_RATIO, max_coarse: int = DEFAULT_MAX_COARSE,
                 power_iterations: int = 8, omega: Optional[float] = None):
        _check_operator(diag, K)
        _check_modes(modes, points, diag)
        if not cell > 0:
            raise ValueError(f"cell must be > 0, got {cell!r}")
        if not ratio > 1:
            raise ValueError(f"ratio must be > 1, got {ratio!r}")
        V, k, _ = diag.shape
        dev, dt = diag.device, diag.dtype
        D = points.shape[-1]
        ar = torch.arange(V, device=dev)
        #: per level: (K, ω D⁻¹, Pᵀ, [P; K P], n unknowns)
        self.levels: List[Tuple[Tensor, Tensor, Tensor, Tensor, int]] = []
        self.coarse_factor = None  # Cholesky factor of the coarsest level's matrix
        Kl, n_nodes, p = K, V, k
        Dl, Dinv = diag, None  # the current level's diagonal blocks (and their inverses below the finest)
        if omega is None:
            Dinv = _block_inverse(diag)
            w = 4.0 / (3.0 * _power_rho(K, Dinv, V, k, power_iterations))
        else:
            w = float(omega)
        node = ar  # each fine node's node on the current level
        F = None  # (V, k, p): each fine node's values of its node's basis (None: the identity, finest level)
        pts = points  # the current level's node positions
        while True:
            agg = voxel_aggregates(pts, cell)
            A = int(agg.max()) + 1
            if A == n_nodes and n_nodes > 1:  # the cell is below the node spacing: nothing merged
                cell *= ratio
                continue
            aggv = agg[node]
            U = _modes_at(modes, aggv, A, cell)  # (V, k, m)
            m = U.shape[-1]
            last = A * m <= max_coarse or A < 2
            # The modes in the current level's basis: its basis is orthonormal per node, so Σ Fᵀ U projects.
            C = U if F is None else torch.zeros(n_nodes, p, m, dtype=dt, device=dev).index_add_(
                0, node, F.transpose(-1, -2) @ U)
            C, keep = orthonormalise_groups(C, agg, A)
            nodes = torch.arange(n_nodes, device=dev)
            P = block_csr(nodes, agg, C, n_nodes, A, rows_sorted=True)  # (p n, m A)
            PT = block_csr(agg, nodes, C.transpose(-1, -2), A, n_nodes)
            KP = Kl @ P
            Knext = PT @ KP
            ninv = _block_inverse(Dl) if Dinv is None else Dinv
            S = block_csr(nodes, nodes, w * ninv, n_nodes, n_nodes, rows_sorted=True)
            self.levels.append((Kl, S, csr_int32(PT), vstack_csr(csr_int32(P), csr_int32(KP)), P.shape[0]))
            dropped = (~keep).t().reshape(-1).to(dt)  # coarse unknown (q, a) is q·A + a
            if last:
                Kc = Knext.to_dense()
                Kc.diagonal().add_(dropped)
                L, info = torch.linalg.cholesky_ex(Kc)
                if int(info) != 0:
                    raise CoarseSolveError("the coarsest multigrid matrix is numerically singular")
                self.coarse_factor = L  # two triangular solves per cycle: cheaper than forming the inverse
                return
            # Next level: its diagonal blocks (dropped modes get 1, so they solve to 0 and stay 0), its ω.
            Kl = csr_int32(Knext)
            Dl = csr_diagonal_blocks(Kl, A, m) + torch.diag_embed(dropped.view(m, A).t())
            Dinv, info = torch.linalg.inv_ex(Dl)
            if bool((info != 0).any()):
                raise CoarseSolveError("a coarse diagonal block of the multigrid is numerically singular")
            w = 4.0 / (3.0 * _power_rho(Kl, Dinv, A, m, power_iterations))
            F = (torch.eye(k, dtype=dt, device=dev).expand(V, k, k) if F is None else F) @ C[node]
            node, n_nodes, p = aggv, A, m
            cnt = torch.bincount(aggv, minlength=A).to(dt)
            pts = torch.zeros(A, D, dtype=dt, device=dev).index_add_(0, aggv, points) / cnt[:, None]
            cell *= ratio

    def __call__(self, r: Tensor) -> Tensor:
        """``M⁻¹ r`` for ``r`` ``(k, n)`` (component-major, contiguous)."""
        return self._cycle(0, r.reshape(-1)).reshape(r.shape)

    def _cycle(self, level: int, r: Tensor) -> Tensor:
        if level == len(self.levels):
            L = self.coarse_factor
            y = torch.linalg.solve_triangular(L, r.unsqueeze(-1), upper=False)
            return torch.linalg.solve_triangular(L.mT, y, upper=True).squeeze(-1)
        K, S, PT, PKP, n = self.levels[level]
        z = torch.mv(S, r)
        t = torch.addmv(r, K, z, alpha=-1.0)
        y = torch.mv(PKP, self._cycle(level + 1, torch.mv(PT, t)))  # [P e; K P e] for the coarse correction e
        z = z + y[:n]
        return torch.addmv(z, S, t - y[n:])
