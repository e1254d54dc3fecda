"""As-isometric-as-possible velocities: one least-squares problem over all vertices (beyond the paper).

The per-vertex methods solve each vertex alone; where curvature says nothing (a blob's own spherical
region) the tangential velocity is left to the Total-Velocity rows, which are wrong under rotation. A
rigid motion also keeps every edge length, and infinitesimal edge-length preservation is linear in the
velocities: for an edge ``(i, j)`` with ``e = x_i − x_j``,

    ``ê · (v_i − v_j) = 0``.

With ``v_i = v_n,i n_i + T_i a_i`` (eq 4's normal part, so eq 2 holds exactly) every row is linear in the
tangential unknowns ``a`` ``(V, D−1)``. The solver minimises

    ``Σ_i e_i(a_i) + w_iso Σ_e (ê·(v_i − v_j))² + ε Σ_i |a_i|²``

(``e_i`` the per-vertex objective of the chosen row groups, eq 10; ``ε`` a tiny Tikhonov term that keeps
the system positive definite for open meshes) by preconditioned conjugate gradients on the normal
equations, warm started from ``a0`` when given. The operator is one sparse CSR matrix. The preconditioner
(:data:`PRECONDITIONERS`) is by default one V-cycle of aggregation multigrid (:class:`_Multigrid`), which
keeps the iteration count from growing much with the resolution (rotation3: 29, 41, 41 and 62 iterations
on 1.9k, 3.4k, 10.5k and 21k vertices; on 10.5k, 123 with the additive two-level ``"two_level"``,
:class:`_TwoLevel`, and 471 with ``"block_jacobi"``). Where the data leave
modes undetermined (the tangential rotations of a sphere about its centre keep every edge length), ε
alone holds them and round-off decides the solution along them. CG deflates the global rotations (solves
along them exactly and keeps every search direction K-orthogonal to them), so no preconditioner leaves an
uncontrolled component there: on a translating sphere all three return the same spin, 3.1e-7 relative on
582 vertices and 9.5e-8 on 3558. For deforming surfaces the edge
rows are a preference, not a truth: they pick the least-distorting tangential motion that satisfies eq 2.

Differentiable by implicit differentiation: the backward pass solves the same system once more for the
adjoint (the operator is symmetric) instead of unrolling the iterations.
"""
from __future__ import annotations

import warnings
from typing import Callable, Dict, Optional, Tuple

import torch
from torch import Tensor

from .frame import tangent_basis
from ..linalg.small import fixed_directions_cf, rank_threshold, sym_eigvalsh_cf
from .solvers import SolveContext, register_solver, sym_eigvalsh
from .system import LinearSystem

__all__ = ["isometric_solve", "pcg", "edge_rows", "register_preconditioner", "PRECONDITIONERS",
           "DEFAULT_ISOMETRY_WEIGHT", "DEFAULT_PRECONDITIONER", "DEFAULT_MAX_COARSE", "DEFAULT_MULTIGRID_RATIO"]

#: Weight of the edge rows (speeds, like every other row). The issue's prototype used 10.
DEFAULT_ISOMETRY_WEIGHT = 10.0
#: Preconditioner of the conjugate gradients (a name in :data:`PRECONDITIONERS`). ``"multigrid"``: 41 CG
#: iterations on a 10k-vertex mesh, against 123 with ``"two_level"`` and 471 with ``"block_jacobi"``
#: (``benchmarks/isometric.py``).
DEFAULT_PRECONDITIONER = "multigrid"
#: Growth of the aggregation cell from one multigrid level to the next.
DEFAULT_MULTIGRID_RATIO = 8.0 / 3.0
#: Most coarse unknowns: cells grow until the dense coarse matrix is at most this size (its Cholesky
#: factorisation costs n³/3).
DEFAULT_MAX_COARSE = 600


def _block_inverse(B: Tensor) -> Tensor:
    """Inverse of SPD ``(V, k, k)`` blocks, k ∈ {1, 2}, in closed form."""
    if B.shape[-1] == 1:
        return 1.0 / B
    a, b, c, d = B[:, 0, 0], B[:, 0, 1], B[:, 1, 0], B[:, 1, 1]
    det = a * d - b * c
    inv = torch.stack([torch.stack([d, -b], -1), torch.stack([-c, a], -1)], -2)
    return inv / det[:, None, None]


def _outer(u: Tensor, v: Tensor) -> Tensor:
    return u.unsqueeze(-1) * v.unsqueeze(-2)


def pcg(matvec: Callable[[Tensor], Tensor], rhs: Tensor, precond: Callable[[Tensor], Tensor], x0: Optional[Tensor] = None,
        rtol: float = 1e-10, max_iter: int = 2000, deflation: Optional[Tuple[Tensor, Tensor, Tensor]] = None
        ) -> Tuple[Tensor, int, float]:
    """Preconditioned conjugate gradients for an SPD operator on ``(V, k)`` tensors.

    Stops when ``‖rhs − K x‖ ≤ rtol ‖rhs‖``. Returns ``(x, iterations, relative residual)``. Runs without
    autograd (see :class:`_ImplicitSolve`). ``deflation``: ``(W, KW, E⁻¹)`` with ``W`` ``(g, …)`` g vectors
    shaped like ``rhs``, ``KW`` their products with K and ``E = Wᵀ K W``: deflated PCG (Saad, Yeung, Erhel &
    Guyomarc'h 2000). The solution's part in span(W) is solved exactly and every search direction is made
    K-orthogonal to W, so a preconditioner cannot leave an uncontrolled component there (see
    :func:`_deflation`).
    """
    with torch.no_grad():
        dot = lambda u, v: float(torch.dot(u.reshape(-1), v.reshape(-1)))  # noqa: E731
        if deflation is not None:
            W, KW, Einv = deflation
            Wf, KWf = W.reshape(W.shape[0], -1), KW.reshape(KW.shape[0], -1)  # (g, n)

            def deflate(z):  # z − W E⁻¹ (KW)ᵀ z: z made K-orthogonal to W
                return z - (Wf.t() @ (Einv @ (KWf @ z.reshape(-1)))).reshape(z.shape)
        x = torch.zeros_like(rhs) if x0 is None else x0.clone()
        r = rhs - matvec(x)
        bnorm = float(torch.linalg.vector_norm(rhs))
        if bnorm == 0.0:
            return torch.zeros_like(rhs), 0, 0.0
        it = 0
        res = float(torch.linalg.vector_norm(r)) / bnorm
        if res <= rtol or max_iter <= 0:  # before the preconditioner: a good warm start needs none built
            return x, it, res
        if deflation is not None:  # x += W E⁻¹ Wᵀ r: then Wᵀ r = 0, and it stays 0
            c = Einv @ (Wf @ r.reshape(-1))
            x.add_((Wf.t() @ c).reshape(x.shape))
            r.sub_((KWf.t() @ c).reshape(r.shape))
            res = float(torch.linalg.vector_norm(r)) / bnorm
            if res <= rtol:
                return x, it, res
        z = precond(r)
        p = z if deflation is None else deflate(z)
        # (r, z) with the deflated z: the same in exact arithmetic (Wᵀ r = 0), and it keeps round-off in Wᵀ r
        # (which no deflated direction can reduce) out of the recurrences.
        rz = dot(r, p)
        while it < max_iter and res > rtol:
            Ap = matvec(p)
            alpha = rz / dot(p, Ap)
            x.add_(p, alpha=alpha)  # x and r are this function's own tensors: update in place
            r.sub_(Ap, alpha=alpha)
            it += 1
            res = float(torch.linalg.vector_norm(r)) / bnorm
            if res <= rtol:
                break
            z = precond(r)
            if deflation is not None:
                z = deflate(z)
            rz_new = dot(r, z)
            p = torch.add(z, p, alpha=rz_new / rz)  # not in place: precond may return its argument
            rz = rz_new
        return x, it, res


def _matvec(blocks: Tensor, gi: Tensor, gj: Tensor, edges: Tensor, w_edge: float, a: Tensor) -> Tensor:
    """``K a`` with ``K = blocks ⊕ w Σ_e [g_i; −g_j][g_i; −g_j]ᵀ``: blocks ``(V, k, k)``, g ``(E, k)``."""
    out = (blocks @ a.unsqueeze(-1)).squeeze(-1)
    i, j = edges[:, 0], edges[:, 1]
    r = (gi * a[i]).sum(-1) - (gj * a[j]).sum(-1)  # (E,) edge-row residuals (homogeneous part)
    out = out.index_add(0, i, w_edge * r.unsqueeze(-1) * gi)
    return out.index_add(0, j, -w_edge * r.unsqueeze(-1) * gj)


def _diagonal_blocks(blocks: Tensor, gi: Tensor, gj: Tensor, edges: Tensor, w_edge: float) -> Tensor:
    """The ``(V, k, k)`` diagonal blocks of K: the per-vertex rows plus ``w Σ g gᵀ`` of each vertex's edges."""
    V, k, _ = blocks.shape
    ends = torch.cat([edges[:, 0], edges[:, 1]])
    g = torch.cat([gi, gj])  # (2E, k): both ends in one scatter
    return blocks + torch.zeros(V, k * k, dtype=g.dtype, device=g.device).index_add_(
        0, ends, (w_edge * _outer(g, g)).reshape(-1, k * k)).view(V, k, k)


def _csr(crow: Tensor, col: Tensor, val: Tensor, shape) -> Tensor:
    """``torch.sparse_csr_tensor`` without invariant checks (the callers build valid arrays) and without
    the beta-status warnings."""
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Sparse CSR tensor support is in beta.*")
        warnings.filterwarnings("ignore", message=".*Sparse invariant checks are implicitly disabled.*")
        return torch.sparse_csr_tensor(crow, col, val, shape, check_invariants=False)


def _block_csr(brow: Tensor, bcol: Tensor, bval: Tensor, nrows: int, ncols: int, rows_sorted: bool = False) -> Tensor:
    """Scalar CSR matrix ``(p·nrows, q·ncols)`` from ``B`` blocks ``bval`` ``(B, p, q)`` at block positions
    ``(brow, bcol)`` ``(B,)``, in component-major order: block row ``v``, component ``r`` is scalar row
    ``r·nrows + v`` (columns alike), so that ``(V, k)`` vectors enter as ``a.T.reshape(-1)``.

    That order makes the CSR arrays plain reshapes of the blocks once they are grouped by block row (one
    stable sort of ``B`` integers): row ``(r, v)`` is the ``r``-th rows of block row ``v``'s blocks. Columns
    within a row stay unsorted and repeated positions stay repeated entries; ``torch.mv`` sums both. (A COO
    ``coalesce`` of the scalar entries took ~50 ms for a 26k-edge mesh.) int32 indices: ~1.7× faster products
    than int64 on CPU. ``rows_sorted``: ``brow`` is already non-decreasing (no sort).
    """
    dev = bval.device
    _, p, q = bval.shape
    if not rows_sorted:
        # int32 keys sort ~2.5x faster than int64 on CPU; stable, so equal rows keep their (deterministic) order.
        order = torch.sort(brow.to(torch.int32) if nrows < 2 ** 31 - 1 else brow, stable=True).indices
        bval, bcol = bval[order], bcol[order]
    nnz = bval.numel()
    itype = torch.int32 if max(nnz, nrows * p, ncols * q) < 2 ** 31 - 1 else torch.int64
    cols = bcol.to(itype)[:, None] + torch.arange(q, device=dev, dtype=itype) * ncols  # (B, q)
    counts = (torch.bincount(brow, minlength=nrows) * q).to(itype).repeat(p)  # entries per scalar row
    crow = torch.zeros(p * nrows + 1, dtype=itype, device=dev)
    crow[1:] = torch.cumsum(counts, 0)
    return _csr(crow, cols.expand(p, -1, -1).reshape(-1), bval.transpose(0, 1).reshape(-1), (p * nrows, q * ncols))


def _assemble_sparse(blocks: Tensor, gi: Tensor, gj: Tensor, edges: Tensor, w_edge: float,
                     diag: Optional[Tensor] = None) -> Tensor:
    """The same operator as :func:`_matvec` as one scalar CSR matrix ``(k V, k V)``, component-major (see
    :func:`_block_csr`: ``K @ a.T.reshape(-1)``): V diagonal and 2E off-diagonal ``k×k`` blocks, one sparse
    kernel per product instead of a dozen small ones. ``diag``: the diagonal blocks if already computed
    (:func:`_diagonal_blocks`)."""
    V = blocks.shape[0]
    i, j = edges[:, 0], edges[:, 1]
    ar = torch.arange(V, device=blocks.device)
    if diag is None:
        diag = _diagonal_blocks(blocks, gi, gj, edges, w_edge)
    off = -w_edge * _outer(gi, gj)
    return _block_csr(torch.cat([ar, i, j]), torch.cat([ar, j, i]), torch.cat([diag, off, off.transpose(-1, -2)]), V, V)


class _TwoLevel:
    """Preconditioner: block Jacobi plus an additive coarse correction on vertex aggregates.

    Block Jacobi alone needs a number of CG iterations that grows with the mesh resolution: the edge
    rows are differences, so smooth near-isometric tangential fields are barely penalised (471
    iterations on 10.5k vertices, 123 with this). The coarse space holds, per aggregate (the vertices in one cell of a
    voxel grid), the rigid motions of its mean tangent plane: the D−1 tangential translations and, in 3D,
    the rotation about its mean normal, projected into each vertex's tangent coordinates and
    orthonormalised per aggregate (dependent modes of tiny or straight aggregates are dropped). With
    ``P`` that basis, ``M⁻¹ r = D⁻¹ r + P (PᵀKP)⁻¹ Pᵀ r`` (``PᵀKP`` dense and inverted once; ``P``, ``Pᵀ``
    sparse). ``preconditioner="two_level"``; without ``x`` (or with ``cell=0``) it is block Jacobi alone
    (``"block_jacobi"``). The global rotations, which no aggregate basis holds exactly, are deflated by
    :func:`pcg` for every preconditioner.
    """

    def __init__(self, diag: Tensor, K: Tensor, x: Optional[Tensor] = None, normal: Optional[Tensor] = None,
                 cell: float = 0.0, max_coarse: int = DEFAULT_MAX_COARSE, tangents: Optional[Tensor] = None):
        """``diag`` ``(V, k, k)``: K's diagonal blocks; ``K``: the operator (:func:`_assemble_sparse`); ``x``,
        ``normal`` ``(V, D)``: vertices and unit normals; ``cell``: aggregation cell (0: block Jacobi only),
        enlarged until there are at most ``max_coarse`` coarse unknowns; ``tangents`` ``(V, D, D−1)``: the
        unknowns' tangent bases (default ``tangent_basis(normal)``, which is what the solver uses)."""
        V, k, _ = diag.shape
        ar = torch.arange(V, device=diag.device)
        inv = _block_inverse(diag)
        self.inv = _block_csr(ar, ar, inv, V, V, rows_sorted=True)  # a CSR product beats a bmm of V tiny blocks
        self.coarse = None
        if x is None or not cell > 0 or V < 2:
            return
        D = x.shape[-1]
        m = 3 if D == 3 else 1  # modes per aggregate: the rigid motions of a tangent plane (line), below
        agg = _aggregates(x, cell)
        A = int(agg.max()) + 1
        # A surface's cell count goes as 1/cell²: a few rounds at most.
        while A * m > max_coarse:
            cell *= max(1.1, (A * m / max_coarse) ** 0.5)
            agg = _aggregates(x, cell)
            A = int(agg.max()) + 1
        if A < 2:  # one aggregate: its modes are as global as they get; not worth a dense solve either way
            return
        T = tangent_basis(normal) if tangents is None else tangents
        Pm, keep = _orthonormalise(_aggregate_modes(x, normal, T, agg, A, cell), agg, A)
        P = _block_csr(ar, agg, Pm, V, A, rows_sorted=True)  # (k V, m A)
        PT = _block_csr(agg, ar, Pm.transpose(-1, -2), A, V)  # (m A, k V)
        # Coarse matrix PᵀKP by two sparse products (n = m A is a few hundred: dense from here on).
        Ac = (PT @ (K @ P)).to_dense()
        Ac.diagonal().add_((~keep).t().reshape(-1).to(x.dtype))  # coarse unknown (q, a) is q·A + a
        L, info = torch.linalg.cholesky_ex(Ac)
        if int(info) != 0:  # numerically singular coarse matrix: fall back to block Jacobi alone
            return
        # [D⁻¹ | P] as one CSR matrix applied to [r; y]: one sparse product instead of two (each costs
        # per row). Row (r, v) holds D⁻¹'s k entries (columns c·V + v) and P's m (k V + q·A + agg(v)).
        itype = self.inv.col_indices().dtype
        cols = torch.cat([ar[:, None] + torch.arange(k, device=x.device) * V,
                          k * V + agg[:, None] + torch.arange(m, device=x.device) * A], -1).to(itype)  # (V, k + m)
        vals = torch.cat([inv, Pm], -1).transpose(0, 1)  # (k, V, k + m)
        crow = torch.arange(k * V + 1, device=x.device, dtype=itype) * cols.shape[-1]
        DP = _csr(crow, cols.expand(k, -1, -1).reshape(-1), vals.reshape(-1), (k * V, k * V + A * m))
        self.coarse = (DP, PT, torch.cholesky_inverse(L))
        self.prolongation = P  # (k V, m A), for inspection

    def __call__(self, r: Tensor) -> Tensor:
        """``M⁻¹ r`` for ``r`` ``(k, V)`` (component-major, contiguous)."""
        rf = r.reshape(-1)
        if self.coarse is None:
            return torch.mv(self.inv, rf).reshape(r.shape)
        DP, PT, Ainv = self.coarse
        return torch.mv(DP, torch.cat([rf, torch.mv(Ainv, torch.mv(PT, rf))])).reshape(r.shape)


def _csr32(M: Tensor) -> Tensor:
    """A CSR tensor (e.g. a sparse product's, int64) with int32 indices where they fit: ~1.7× faster
    products on CPU."""
    crow, col = M.crow_indices(), M.col_indices()
    if M._nnz() < 2 ** 31 - 1 and max(M.shape) < 2 ** 31 - 1:
        crow, col = crow.to(torch.int32), col.to(torch.int32)
    return _csr(crow, col, M.values(), M.shape)


def _vstack_csr(A: Tensor, B: Tensor) -> Tensor:
    """``[A; B]`` of two CSR matrices with as many columns: one sparse product gives both ``A y`` and ``B y``."""
    ca, cb = A.crow_indices(), B.crow_indices().to(A.crow_indices().dtype)
    crow = torch.cat([ca, cb[1:] + ca[-1]])
    col = torch.cat([A.col_indices(), B.col_indices().to(A.col_indices().dtype)])
    return _csr32(_csr(crow, col, torch.cat([A.values(), B.values()]), (A.shape[0] + B.shape[0], A.shape[1])))


def _csr_diagonal_blocks(M: Tensor, n: int, m: int) -> Tensor:
    """The ``(n, m, m)`` diagonal blocks of a component-major CSR matrix ``(m n, m n)`` (entry ``(q·n + a,
    q'·n + a)`` is block a's ``(q, q')``)."""
    crow, col, val = M.crow_indices(), M.col_indices().long(), M.values()
    row = torch.repeat_interleave(torch.arange(M.shape[0], device=val.device), crow[1:] - crow[:-1])
    on = (row % n) == (col % n)
    out = torch.zeros(n, m, m, dtype=val.dtype, device=val.device)
    return out.index_put_((row[on] % n, row[on] // n, col[on] // n), val[on], accumulate=True)


class _Multigrid:
    """Preconditioner: one symmetric V-cycle of aggregation multigrid (smoothed by damped block Jacobi).

    Levels are nested aggregates of vertices (voxel cells of ``cell`` mean edge lengths at the first
    coarse level, ``ratio`` times larger at each next one, aggregating the previous level's aggregates by
    their centres) until a level has at most ``max_coarse`` unknowns; that one is solved exactly (dense
    Cholesky factor, two triangular solves per cycle). A level's basis is that of :class:`_TwoLevel`: the
    rigid motions of each aggregate's mean tangent plane, expressed in the previous level's basis and
    orthonormalised per aggregate.
    Operators are Galerkin, ``K_{l+1} = Pᵀ K_l P``. (The global rotations are deflated by :func:`pcg`.)

    On level l, for a residual r: ``z = S r``, ``z += P M_{l+1}⁻¹ Pᵀ (r − K z)``, ``z += S (r − K z)``
    with ``S = ω D⁻¹`` (D: K_l's diagonal blocks), which is symmetric, and positive definite when
    ``ω ρ(D⁻¹K) < 2``. On the finest level ``K ≤ 2D`` (each edge term ``w (gᵢaᵢ − gⱼaⱼ)²`` is at most twice
    its two diagonal parts), so ``ω = 2/3`` there; coarser levels take ``ω = 4/(3ρ)`` with ρ from power
    iterations. ``K P`` is kept, so the second residual costs ``K P y`` (stacked with ``P y`` in one
    product) instead of a second product with K.

    rotation3 with 10.5k vertices: 41 CG iterations, against 471 with block Jacobi and 123 with the
    two-level preconditioner (``benchmarks/isometric.py``).
    """

    def __init__(self, diag: Tensor, K: Tensor, x: Tensor, normal: Tensor, cell: float,
                 ratio: float = DEFAULT_MULTIGRID_RATIO, max_coarse: int = DEFAULT_MAX_COARSE,
                 power_iterations: int = 8, tangents: Optional[Tensor] = None):
        """``diag`` ``(V, k, k)``: K's diagonal blocks; ``K``: the operator (:func:`_assemble_sparse`); ``x``,
        ``normal`` ``(V, D)``: vertices and unit normals; ``cell``: first aggregation cell (a length);
        ``tangents``: as for :class:`_TwoLevel`."""
        V, k, _ = diag.shape
        dev, dt = diag.device, diag.dtype
        D = x.shape[-1]
        m = 3 if D == 3 else 1
        ar = torch.arange(V, device=dev)
        T = tangent_basis(normal) if tangents is None else tangents
        self.levels = []  # per level: (K, ω D⁻¹, Pᵀ, [P; K P], n unknowns)
        self.coarse_factor = None  # Cholesky factor of the coarsest level's matrix
        Kl, n_nodes, p = K, V, k
        Dl, Dinv = diag, None  # the current level's diagonal blocks (and their inverses below the finest)
        w = 2.0 / 3.0  # finest level: K ≤ 2D (see the class docstring)
        node = ar  # each vertex's node on the current level
        F = None  # (V, k, p): each vertex's values of its node's basis (None: the identity, finest level)
        pts = x  # the nodes' positions
        while True:
            agg = _aggregates(pts, cell)
            A = int(agg.max()) + 1
            if A == n_nodes and n_nodes > 1:  # the cell is below the node spacing: nothing merged
                cell *= ratio
                continue
            aggv = agg[node]
            last = A * m <= max_coarse or A < 2
            U = _aggregate_modes(x, normal, T, aggv, A, cell)  # (V, k, m)
            # The modes in the current level's basis: its basis is orthonormal per node, so Σ Fᵀ U projects.
            C = U if F is None else torch.zeros(n_nodes, p, m, dtype=dt, device=dev).index_add_(
                0, node, F.transpose(-1, -2) @ U)
            C, keep = _orthonormalise(C, agg, A)
            nodes = torch.arange(n_nodes, device=dev)
            P = _block_csr(nodes, agg, C, n_nodes, A, rows_sorted=True)  # (p n, m A)
            PT = _block_csr(agg, nodes, C.transpose(-1, -2), A, n_nodes)
            KP = Kl @ P
            Knext = PT @ KP
            ninv = _block_inverse(Dl) if Dinv is None else Dinv
            S = _block_csr(nodes, nodes, w * ninv, n_nodes, n_nodes, rows_sorted=True)
            self.levels.append((Kl, S, _csr32(PT), _vstack_csr(_csr32(P), _csr32(KP)), P.shape[0]))
            dropped = (~keep).t().reshape(-1).to(dt)  # coarse unknown (q, a) is q·A + a
            if last:
                Kc = Knext.to_dense()
                Kc.diagonal().add_(dropped)
                L, info = torch.linalg.cholesky_ex(Kc)
                if int(info) != 0:
                    raise _CoarseFailure
                self.coarse_factor = L  # two triangular solves per cycle: cheaper than forming the inverse
                return
            # Next level: its diagonal blocks (dropped modes get 1, so they solve to 0 and stay 0), its ω.
            Kl = _csr32(Knext)
            Dl = _csr_diagonal_blocks(Kl, A, m) + torch.diag_embed(dropped.view(m, A).t())
            Dinv, info = torch.linalg.inv_ex(Dl)
            if bool((info != 0).any()):
                raise _CoarseFailure
            w = 4.0 / (3.0 * _power_rho(Kl, Dinv, A, m, power_iterations))
            F = (torch.eye(k, dtype=dt, device=dev).expand(V, k, k) if F is None else F) @ C[node]
            node, n_nodes, p = aggv, A, m
            cnt = torch.bincount(aggv, minlength=A).to(dt)
            pts = torch.zeros(A, D, dtype=dt, device=dev).index_add_(0, aggv, x) / cnt[:, None]
            cell *= ratio

    def __call__(self, r: Tensor) -> Tensor:
        """``M⁻¹ r`` for ``r`` ``(k, V)`` (component-major, contiguous)."""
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


class _CoarseFailure(RuntimeError):
    """A coarse matrix (or one of its diagonal blocks) was numerically singular."""


def _power_rho(K: Tensor, Dinv: Tensor, n: int, m: int, iterations: int) -> float:
    """ρ(D⁻¹K) by power iterations from a fixed pseudo-random start (deterministic); ``Dinv`` ``(n, m, m)``
    blocks of a component-major ``(m n, m n)`` K."""
    g = torch.Generator(device=K.device).manual_seed(0)
    v = torch.randn(m, n, generator=g, dtype=K.dtype, device=K.device)
    lam = 0.0
    for _ in range(iterations):  # a fixed handful of products on a coarse level, not a loop over points
        u = torch.mv(K, v.reshape(-1)).view(m, n)
        u = (Dinv @ u.t().unsqueeze(-1)).squeeze(-1).t()
        lam = float(torch.linalg.vector_norm(u)) / max(float(torch.linalg.vector_norm(v)), torch.finfo(K.dtype).tiny)
        v = u / max(float(torch.linalg.vector_norm(u)), torch.finfo(K.dtype).tiny)
    return max(lam, torch.finfo(K.dtype).tiny)


def _aggregate_modes(x: Tensor, normal: Tensor, T: Tensor, agg: Tensor, A: int, cell: float) -> Tensor:
    """The rigid motions of each aggregate's mean tangent plane (line) at its vertices, in each vertex's
    tangent coordinates ``T`` ``(V, D, k)``: ``(V, k, m)``, m = 3 in 3D (two tangential translations and the
    rotation about the mean normal, lever arm in units of ``cell``), 1 in 2D (the tangential translation).
    ``agg`` ``(V,)``: each vertex's aggregate, 0..A−1."""
    D = x.shape[-1]
    like = dict(dtype=x.dtype, device=x.device)
    cnt = torch.bincount(agg, minlength=A).to(x.dtype)
    centre = torch.zeros(A, D, **like).index_add_(0, agg, x) / cnt[:, None]
    nbar = torch.zeros(A, D, **like).index_add_(0, agg, normal)
    nbar = nbar / torch.linalg.vector_norm(nbar, dim=-1, keepdim=True).clamp_min(torch.finfo(x.dtype).tiny)
    tb = tangent_basis(nbar)  # (A, D, D−1)
    modes = [tb[agg, :, q] for q in range(D - 1)]
    if D == 3:
        modes.append(torch.linalg.cross(nbar[agg], (x - centre[agg]) / cell, dim=-1))
    return T.transpose(-1, -2) @ torch.stack(modes, -1)


def _global_rotations(x: Tensor, T: Tensor) -> Tensor:
    """The rigid rotations about the centroid (3 in 3D, 1 in 2D) at each vertex, in its tangent coordinates
    ``T`` ``(V, D, k)``: ``(V, k, m)``, lever arm in units of the largest distance from the centroid."""
    like = dict(dtype=x.dtype, device=x.device)
    c0 = x.mean(0)
    rel = (x - c0) / torch.linalg.vector_norm(x - c0, dim=-1).max().clamp_min(torch.finfo(x.dtype).tiny)
    if x.shape[-1] == 3:
        U = torch.stack([torch.linalg.cross(e.expand_as(rel), rel, dim=-1) for e in torch.eye(3, **like)], -1)
    else:
        U = torch.stack([-rel[:, 1], rel[:, 0]], -1).unsqueeze(-1)
    return T.transpose(-1, -2) @ U


def _orthonormalise(C: Tensor, agg: Tensor, A: int) -> Tuple[Tensor, Tensor]:
    """Orthonormalise each group's modes over its members: ``C`` ``(n, p, m)`` the modes' coefficients at n
    members, ``agg`` ``(n,)`` each member's group 0..A−1. With the Gram matrix ``G = Σ Cᵀ C`` of a group,
    returns ``C W`` ``(n, p, m)`` with ``Wᵀ G W = I`` on the kept modes, and ``keep`` ``(A, m)``: in groups
    whose ``G`` is close to singular (``G = Q Λ Qᵀ``, ``W = Q Λ^-1/2``) modes with ``λ ≤ 1e-8 λ_max``
    (dependent modes of tiny or straight groups) are dropped as zero columns."""
    m = C.shape[-1]
    tiny = torch.finfo(C.dtype).tiny
    G = torch.zeros(A, m, m, dtype=C.dtype, device=C.device).index_add_(0, agg, C.transpose(-1, -2) @ C)
    # Well-conditioned groups: C L⁻ᵀ with G = L Lᵀ (~10× cheaper than eigh on this CPU). Pivots above
    # 1e-2 of G's largest diagonal entry bound λ_min ≥ 1e-6/27 λ_max (det = Π pivots ≤ λ_min λ_max²), so
    # none of those groups has a mode to drop; the others (tiny or straight groups) go through eigh.
    L, info = torch.linalg.cholesky_ex(G)
    piv = L.diagonal(dim1=-2, dim2=-1).square().amin(-1)
    ok = (info == 0) & (piv > 1e-2 * G.diagonal(dim1=-2, dim2=-1).amax(-1).clamp_min(tiny))
    W = torch.linalg.inv_ex(torch.where(ok[:, None, None], L, torch.eye(m, dtype=C.dtype, device=C.device)))[0]
    W = W.transpose(-1, -2)
    keep = torch.ones(A, m, dtype=torch.bool, device=C.device)
    if not bool(ok.all()):
        bad = (~ok).nonzero().squeeze(-1)
        lam, Q = torch.linalg.eigh(G[bad])
        kb = lam > 1e-8 * lam[:, -1:].clamp_min(tiny)
        W[bad] = Q * torch.where(kb, lam.clamp_min(tiny).rsqrt(), torch.zeros_like(lam))[:, None, :]
        keep[bad] = kb
    return C @ W[agg], keep


def _aggregates(x: Tensor, cell: float) -> Tensor:
    """Index ``(V,)`` of the voxel (edge ``cell``) holding each vertex, numbered 0..A−1."""
    key = torch.floor((x - x.min(0).values) / cell).long()
    size = key.max(0).values + 1
    lin = key[:, 0]
    for d in range(1, x.shape[-1]):  # over the D ≤ 3 axes, not over vertices
        lin = lin * size[d] + key[:, d]
    return torch.unique(lin, return_inverse=True)[1]


class _Lazy:
    """A preconditioner built on its first use: a warm start that already meets the tolerance (the tracker's
    usual case after its first step) costs no setup."""

    def __init__(self, build: Callable[[], Callable[[Tensor], Tensor]]):
        self._build, self._pre = build, None

    def __call__(self, r: Tensor) -> Tensor:
        if self._pre is None:
            self._pre = self._build()
        return self._pre(r)


def _projected_start(K: Tensor, rhs: Tensor, starts: Tensor) -> Tensor:
    """The warm start ``(V, k)`` closest to the solution in K's energy norm among the combinations of
    ``starts`` ``(V, k)`` or ``(c, V, k)`` (a Galerkin projection, as for sequences of systems in Fischer
    1998): ``Q β`` with Q an orthonormal basis of the candidates (QR; dependent ones dropped where R's
    diagonal is ≤ 1e-10 of its largest) and ``(Qᵀ K Q) β = Qᵀ rhs``. Never worse, in that norm (the one CG
    minimises), than any one candidate or its multiples. The QR keeps nearly parallel candidates (the
    tracker's successive velocities) from costing digits: solved through the normal equations of the
    candidates themselves (eigh), a stack holding the exact answer still left 10 CG iterations to do
    (``tests/test_warm_start.py``, the tracker's second solve), against 0."""
    S = starts.unsqueeze(0) if starts.dim() == 2 else starts
    c, V, k = S.shape
    Q, R = torch.linalg.qr(S.transpose(1, 2).reshape(c, -1).t())  # (n, c): component-major (see _block_csr)
    d = R.diagonal().abs()
    Q = Q[:, d > 1e-10 * d.max().clamp_min(torch.finfo(d.dtype).tiny)]
    if Q.shape[1] == 0:  # every candidate is zero: start from zero
        return torch.zeros_like(S[0])
    KQ = torch.stack([torch.mv(K, q) for q in Q.t()], 1)  # c ≤ a handful of products
    L, info = torch.linalg.cholesky_ex(0.5 * (Q.t() @ KQ + KQ.t() @ Q))
    if int(info) != 0:  # no energy along the candidates in floating point: keep the first as given
        return S[0]
    beta = torch.cholesky_solve((Q.t() @ rhs.t().reshape(-1)).unsqueeze(-1), L).squeeze(-1)
    return (Q @ beta).reshape(k, V).t()


def _deflation(x: Tensor, tangents: Tensor, K: Tensor):
    """``(W, KW, E⁻¹)`` for :func:`pcg`: W the global rotations about the centroid in each vertex's tangent
    coordinates (``tangents`` ``(V, D, k)``), ``(g, k, V)`` (orthonormal, dependent ones dropped), and
    ``E = Wᵀ K W``. None if E is not positive definite in floating point."""
    V = x.shape[0]
    zero = torch.zeros(V, dtype=torch.long, device=x.device)
    G, kg = _orthonormalise(_global_rotations(x, tangents), zero, 1)
    W = G[:, :, kg[0]].permute(2, 1, 0).contiguous()  # (g, k, V)
    g = W.shape[0]
    if g == 0:
        return None
    KW = torch.stack([torch.mv(K, w.reshape(-1)) for w in W]).reshape(W.shape)  # g ≤ 3 products
    E = W.reshape(g, -1) @ KW.reshape(g, -1).t()
    L, info = torch.linalg.cholesky_ex(0.5 * (E + E.t()))
    if int(info) != 0:
        return None
    return W, KW, torch.cholesky_inverse(L)


class _ImplicitSolve(torch.autograd.Function):
    """``a = K(blocks, gi, gj)⁻¹ rhs`` by PCG; backward: one adjoint PCG solve (K is symmetric).

    ``K`` (sparse, see :func:`_assemble_sparse`) and the preconditioner are built from detached inputs by
    the caller and reused by the adjoint solve.
    """

    @staticmethod
    def forward(ctx, rhs, blocks, gi, gj, edges, w_edge, K, pre, a0, rtol, max_iter, stats, defl):
        mv = lambda a: torch.mv(K, a.reshape(-1)).reshape(a.shape)  # noqa: E731
        # CG on (k, V) tensors: the component-major order of K (see _block_csr).
        a, it, res = pcg(mv, rhs.t().contiguous(), pre, None if a0 is None else a0.t().contiguous(), rtol, max_iter,
                         defl)
        a = a.t().contiguous()
        stats.update(iterations=it, relative_residual=res)
        ctx.save_for_backward(a, blocks, gi, gj, edges)
        ctx.w_edge, ctx.rtol, ctx.max_iter, ctx.stats, ctx.K, ctx.pre = w_edge, rtol, max_iter, stats, K, pre
        ctx.defl = defl
        return a

    @staticmethod
    def backward(ctx, grad_a):
        a, blocks, gi, gj, edges = ctx.saved_tensors
        w, K = ctx.w_edge, ctx.K
        mv = lambda z: torch.mv(K, z.reshape(-1)).reshape(z.shape)  # noqa: E731
        lam, it, res = pcg(mv, grad_a.t().contiguous(), ctx.pre, None, ctx.rtol, ctx.max_iter, ctx.defl)
        lam = lam.t()
        ctx.stats.update(adjoint_iterations=it, adjoint_relative_residual=res)
        # dL/dθ = −λᵀ (∂K/∂θ) a: differentiate the bilinear form at fixed λ and a.
        with torch.enable_grad():
            B, Gi, Gj = (t.detach().requires_grad_(t.requires_grad or ctx.needs_input_grad[k])
                         for k, t in zip((1, 2, 3), (blocks, gi, gj)))
            needed = [t for t in (B, Gi, Gj) if t.requires_grad]
            grads = {}
            if needed:
                form = -(lam.detach() * _matvec(B, Gi, Gj, edges, w, a.detach())).sum()
                gs = torch.autograd.grad(form, needed, allow_unused=True)
                grads = {id(t): g for t, g in zip(needed, gs)}
        return (lam, grads.get(id(B)), grads.get(id(Gi)), grads.get(id(Gj))) + (None,) * 9


def edge_rows(x: Tensor, edges: Tensor, normal: Tensor, tangents: Tensor, normal_velocity: Tensor):
    """Edge rows ``ê·(v_i − v_j) = 0`` in the tangential unknowns: ``gi = T_iᵀê``, ``gj = T_jᵀê`` ``(E, k)``
    and the known part ``c = ê·(v_n,i n_i − v_n,j n_j)`` ``(E,)``, so the row is ``gi·a_i − gj·a_j + c``."""
    return _edge_rows(x, edges, tangents, normal_velocity)[:3]


def _edge_rows(x: Tensor, edges: Tensor, tangents: Tensor, normal_velocity: Tensor):
    """:func:`edge_rows` plus the edge lengths ``(E,)``."""
    i, j = edges[:, 0], edges[:, 1]
    e = x[i] - x[j]
    length = torch.linalg.vector_norm(e, dim=-1, keepdim=True)
    ehat = (e / length).unsqueeze(1)  # (E, 1, D)
    # Project ê on [T | v_n n] of both ends: one gather and one bmm per end (~2× faster than sums over D).
    W = torch.cat([tangents, normal_velocity.unsqueeze(-1)], -1)  # (V, D, k + 1)
    ri = torch.bmm(ehat, W[i]).squeeze(1)
    rj = torch.bmm(ehat, W[j]).squeeze(1)
    return ri[:, :-1], rj[:, :-1], ri[:, -1] - rj[:, -1], length.squeeze(-1)


def _check_edges(edges, V: int, device) -> Tensor:
    if edges is None:
        raise ValueError("method 'isometric' needs the mesh's edges: pass edges=(E, 2) long tensor "
                         "(e.g. MeshTopology(faces).edges)")
    if not isinstance(edges, Tensor) or edges.dim() != 2 or edges.shape[-1] != 2:
        raise ValueError(f"edges must be a (E, 2) integer tensor, got {getattr(edges, 'shape', type(edges))}")
    if edges.dtype not in (torch.int32, torch.int64):
        raise TypeError(f"edges must be an integer tensor, got {edges.dtype}")
    edges = edges.to(device=device, dtype=torch.long)
    if edges.numel() and (int(edges.min()) < 0 or int(edges.max()) >= V):
        raise ValueError(f"edges index vertices out of range [0, {V})")
    if edges.numel() and bool((edges[:, 0] == edges[:, 1]).any()):
        raise ValueError("edges must not join a vertex to itself")
    return edges


#: Preconditioners by name: ``fn(diag, K, x, normal, tangents, cell, max_coarse) -> M`` (``M(r)`` for ``(k, V)``
#: residuals), with ``cell`` the first aggregation cell as a length, and the default cell in mean edge lengths.
PRECONDITIONERS: Dict[str, Tuple[Callable, float]] = {}


def register_preconditioner(name: str, cell: float = 0.0):
    """Register a preconditioner factory under ``name``; ``cell``: its default ``coarse_cell``."""

    def deco(fn):
        PRECONDITIONERS[name] = (fn, float(cell))
        return fn

    return deco


@register_preconditioner("block_jacobi")
def _block_jacobi(diag, K, x, normal, tangents, cell, max_coarse):
    return _TwoLevel(diag, K)


@register_preconditioner("two_level", cell=8.0)
def _two_level(diag, K, x, normal, tangents, cell, max_coarse):
    return _TwoLevel(diag, K, x, normal, cell, max_coarse, tangents=tangents)


@register_preconditioner("multigrid", cell=3.0)
def _multigrid(diag, K, x, normal, tangents, cell, max_coarse):
    try:
        return _Multigrid(diag, K, x, normal, cell, max_coarse=max_coarse, tangents=tangents)
    except _CoarseFailure:  # numerically singular coarse matrix: block Jacobi alone (slower, same system)
        return _TwoLevel(diag, K)


def _make_preconditioner(name: str, coarse_cell: Optional[float], diag: Tensor, K: Tensor, x: Tensor,
                         normal: Tensor, tangents: Tensor, h: float, max_coarse: int):
    fn, default_cell = PRECONDITIONERS[name]  # name and cell checked by isometric_solve
    cell = default_cell if coarse_cell is None else float(coarse_cell)
    if h <= 0 or cell == 0 or diag.shape[0] < 2:  # no edges to measure a cell by, or nothing to coarsen
        return _TwoLevel(diag, K)
    return fn(diag, K, x, normal, tangents, cell * h, int(max_coarse))


def _per_vertex_blocks(system: LinearSystem, tol: Optional[float]):
    """The per-vertex part of the global problem: ``(a_fix, P, N, r)``.

    A prioritised system (two levels, :mod:`torchsurf.velocity.system`) fixes, at each vertex, the directions
    its first level (the curvature rows) determines (:func:`torchsurf.linalg.fixed_directions_cf`, rank rule
    or an absolute ``tol``): the unknowns become ``z`` with ``a = a_fix + P z``, ``P`` ``(V, k, k)`` the
    projector on the free directions, and the blocks ``N = P N₂ P + (I − P) s`` (``N₂``, ``r``: the second
    level's rows on the free directions; ``s`` the mean diagonal, so that the fixed directions solve to
    ``z = 0`` without spoiling the conditioning). A one-level system gives ``a_fix = P = None`` and its normal
    equations: every row competes with the edge rows.
    """
    levels = system.level_normal_equations_cf()
    k, V = system.A.shape[-1], system.A.shape[0]
    if system.levels is None or len(system.levels) < 2 or not levels:
        Nm, r = system.normal_equations()
        return None, None, Nm, r
    (N1, r1) = levels[0]
    tau = rank_threshold(sym_eigvalsh_cf(N1)[-1].detach()) if tol is None else torch.full_like(r1[0], float(tol))
    a_fix, P, _ = fixed_directions_cf(N1, r1, tau)
    if len(levels) > 1:
        N2, r2 = levels[1]
        r2 = r2 - (N2 * a_fix[None]).sum(1)
    else:
        N2, r2 = torch.zeros_like(N1), torch.zeros_like(r1)
    mm = lambda A, B: (A[:, :, None] * B[None]).sum(1)  # noqa: E731  (k, k, N) products
    Nf = mm(P, mm(N2, P))
    with torch.no_grad():
        s = float(N1.diagonal(dim1=0, dim2=1).mean()) if N1.numel() else 1.0
    eye = torch.eye(k, dtype=N1.dtype, device=N1.device)[:, :, None]
    Nm = Nf + (eye - P) * (s if s > 0 else 1.0)
    r = (P * r2[None]).sum(1)
    return a_fix.t(), P.movedim(-1, 0), Nm.movedim(-1, 0), r.t()


@register_solver("isometric")
def isometric_solve(system: LinearSystem, ctx: SolveContext, edges: Optional[Tensor] = None,
                    isometry_weight: float = DEFAULT_ISOMETRY_WEIGHT, a0: Optional[Tensor] = None,
                    v0: Optional[Tensor] = None,
                    rtol: float = 1e-10, max_iter: int = 2000, tikhonov: float = 1e-10, tol: Optional[float] = None,
                    preconditioner: str = DEFAULT_PRECONDITIONER, coarse_cell: Optional[float] = None,
                    max_coarse: int = DEFAULT_MAX_COARSE) -> Tuple[Tensor, Dict]:
    """Global solve of the per-vertex rows plus the edge rows (see the module docstring).

    Options: ``edges`` ``(E, 2)`` (required), ``isometry_weight`` (default 10), ``a0`` ``(V, D−1)`` warm start
    (tangential coordinates in this call's tangent basis; use ``info["tangential"]`` of a previous call),
    ``v0`` ``(V, D)`` warm start from a full velocity (its tangential part is used); either may also be a
    stack ``(c, V, ·)`` of candidates: CG starts from their combination closest to the solution in the
    energy norm (:func:`_projected_start`, also applied to a single warm start: its best multiple),
    ``rtol`` and ``max_iter`` of the conjugate gradients, ``tikhonov`` ``ε`` relative to the mean diagonal,
    ``preconditioner`` of the conjugate gradients, a name in :data:`PRECONDITIONERS` (default
    :data:`DEFAULT_PRECONDITIONER` = ``"multigrid"``; ``"two_level"``, ``"block_jacobi"``), ``coarse_cell``:
    edge of its first aggregation cell in mean edge lengths (default: the preconditioner's own, 3 for
    ``"multigrid"``, 8 for ``"two_level"``), ``max_coarse``: most unknowns of its dense coarsest level
    (default :data:`DEFAULT_MAX_COARSE`).

    Raises:
        ValueError: no or malformed ``edges``, negative ``isometry_weight``, an unknown ``preconditioner``,
            ``coarse_cell`` not > 0, wrongly shaped ``a0`` or ``v0``.
    """
    x, fr = ctx.x, ctx.frame
    V = x.shape[0]
    edges = _check_edges(edges, V, x.device)
    if preconditioner not in PRECONDITIONERS:
        raise ValueError(f"unknown preconditioner {preconditioner!r}; available: {sorted(PRECONDITIONERS)}")
    if coarse_cell is not None and not float(coarse_cell) > 0:
        raise ValueError(f"coarse_cell must be a number > 0 (mean edge lengths), got {coarse_cell!r}")
    w_edge = float(isometry_weight)
    if not w_edge >= 0:
        raise ValueError(f"isometry_weight must be >= 0, got {isometry_weight!r}")
    a_fix, P, Nm, r = _per_vertex_blocks(system, tol)  # (V, k) | None, (V, k, k) | None, (V, k, k), (V, k)
    k = Nm.shape[-1]
    # Edges touching an invalid vertex carry no information.
    if not bool(fr.valid.all()):
        edges = edges[fr.valid[edges[:, 0]] & fr.valid[edges[:, 1]]]
    gi, gj, c, length = _edge_rows(x, edges, fr.tangents, fr.normal_velocity)
    i, j = edges[:, 0], edges[:, 1]
    if a_fix is not None:  # unknowns z with a = a_fix + P z: the edge rows see only the free directions
        c = c + (gi * a_fix[i]).sum(-1) - (gj * a_fix[j]).sum(-1)
        gi = (P[i] @ gi.unsqueeze(-1)).squeeze(-1)
        gj = (P[j] @ gj.unsqueeze(-1)).squeeze(-1)
    rhs = r.index_add(0, torch.cat([i, j]), (-w_edge * c).repeat(2).unsqueeze(-1) * torch.cat([gi, -gj]))  # one scatter
    with torch.no_grad():
        diag = Nm.diagonal(dim1=-2, dim2=-1).sum(-1).mean() / max(k, 1) + w_edge * (gi * gi).sum(-1).mean()
        eps = float(tikhonov) * float(diag) if float(diag) > 0 else float(tikhonov)
    eye = torch.eye(k, dtype=Nm.dtype, device=Nm.device)
    # Invalid vertices: identity blocks and zero right-hand side, so they solve to a = 0.
    blocks = torch.where(fr.valid[:, None, None], Nm + eps * eye, eye.expand_as(Nm))
    rhs = torch.where(fr.valid[:, None], rhs, torch.zeros_like(rhs))
    if a0 is None and v0 is not None:  # warm start from full velocities (e.g. the previous step's)
        if v0.shape != x.shape and (v0.dim() != 3 or v0.shape[1:] != x.shape or v0.shape[0] < 1):
            raise ValueError(f"v0 must have shape {tuple(x.shape)} or (c, *{tuple(x.shape)}), got {tuple(v0.shape)}")
        a0 = (fr.tangents.transpose(-1, -2) @ v0.detach().to(x).unsqueeze(-1)).squeeze(-1)
    if a0 is not None:
        if a0.shape != rhs.shape and (a0.dim() != 3 or a0.shape[1:] != rhs.shape or a0.shape[0] < 1):
            raise ValueError(f"a0 must have shape {tuple(rhs.shape)} or (c, *{tuple(rhs.shape)}), got {tuple(a0.shape)}")
        a0 = a0.detach().to(rhs)
        if a_fix is not None:  # in the unknowns z: the free part of a0 − a_fix
            a0 = (P.detach() @ (a0 - a_fix.detach()).unsqueeze(-1)).squeeze(-1)
    stats: Dict[str, float] = {}
    with torch.no_grad():
        Bd, gid, gjd = blocks.detach(), gi.detach(), gj.detach()
        diag = _diagonal_blocks(Bd, gid, gjd, edges, w_edge)
        K = _assemble_sparse(Bd, gid, gjd, edges, w_edge, diag)
        h = float(length.mean()) if edges.shape[0] else 0.0  # mean edge length: the unit of coarse_cell
        xd, nd, Td = x.detach(), fr.normal.detach(), fr.tangents.detach()  # Td: the unknowns' own bases
        pre = _Lazy(lambda: _make_preconditioner(preconditioner, coarse_cell, diag, K, xd, nd, Td, h, int(max_coarse)))
        defl = _deflation(xd, Td, K)  # the global rotations, exactly (see pcg)
        if a0 is not None:
            a0 = _projected_start(K, rhs.detach(), torch.where(fr.valid[:, None], a0, torch.zeros_like(a0)))
    a = _ImplicitSolve.apply(rhs, blocks, gi, gj, edges, w_edge, K, pre, a0, float(rtol), int(max_iter), stats, defl)
    if a_fix is not None:
        a = a_fix + (P @ a.unsqueeze(-1)).squeeze(-1)
    info = {"determined": fr.valid.clone(), "tangential": a.detach(),
            "cg_iterations": torch.tensor(stats.get("iterations", 0)),
            "cg_relative_residual": torch.tensor(stats.get("relative_residual", 0.0))}
    if ctx.want_info:  # diagnostics only the caller's info dict reports
        with torch.no_grad():
            info["eigenvalues"] = sym_eigvalsh(Nm)
            info["edge_residual"] = (gi * a[i]).sum(-1) - (gj * a[j]).sum(-1) + c
    return a, info
