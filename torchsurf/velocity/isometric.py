"""As-isometric-as-possible velocities: one least-squares problem over all vertices (beyond the paper).

The per-vertex methods solve each vertex alone; where curvature says nothing (a blob's own spherical
region) the tangential velocity is left to the Total-Velocity rows, which are wrong under rotation. A
rigid motion also keeps every edge length, and infinitesimal edge-length preservation is linear in the
velocities: for an edge ``(i, j)`` with ``e = x_i − x_j``,

    ``ê · (v_i − v_j) = 0``.

With ``v_i = v_n,i n_i + T_i a_i`` (eq 4's normal part, so eq 2 holds exactly) every row is linear in the
tangential unknowns ``a`` ``(V, D−1)``. The solver minimises

    ``Σ_i e_i(a_i) + w_iso Σ_e (ê·(v_i − v_j))² + ε Σ_i |a_i|²``

(``e_i`` the per-vertex objective of the chosen row groups, eq 10; ``ε`` a small Tikhonov term that keeps
the system positive definite for open meshes, :func:`default_tikhonov`) by preconditioned conjugate
gradients on the normal equations (:func:`torchsurf.linalg.pcg`), warm started from ``a0`` when given.
The operator is one sparse CSR matrix (:func:`isometric_operator`). The preconditioner
(:data:`PRECONDITIONERS`) is by default one V-cycle of aggregation multigrid
(:class:`torchsurf.linalg.AggregationMultigrid`, with the rigid motions of each aggregate's mean tangent
plane as its near-null-space modes, :func:`tangent_plane_modes`), which keeps the iteration count from
growing much with the resolution (``benchmarks/isometric.py`` measures it against the additive
``"two_level"`` and ``"block_jacobi"``). Where the data leave modes undetermined (the tangential rotations
of a sphere about its centre keep every edge length), ε alone holds them and round-off decides the
solution along them. CG deflates the global rotations (:func:`global_rotations`: solves along them exactly
and keeps every search direction K-orthogonal to them), so no preconditioner leaves an uncontrolled
component there (``tests/test_isometric.py::test_translating_sphere_has_no_spurious_spin``). Where ε is
below the dtype's resolution (float32: a sphere's rotations, energy 1e-9 of the diagonal, against round-off
of 1e-7), the computed ``WᵀKW`` is round-off and can be negative; those modes are projected out instead
(:func:`torchsurf.linalg.deflation`'s null modes, ``info["null_modes"]``): the solution has no part along
them, which is what ε selects in exact arithmetic for data that do not excite them. For deforming
surfaces the edge rows are a preference, not a truth: they pick the least-distorting tangential motion that
satisfies eq 2.

Precision: the CG tolerance and ε follow the dtype (:func:`torchsurf.linalg.default_rtol`,
:func:`default_tikhonov`); float64 keeps 1e-10 for both, float32 gets values it can resolve.

Differentiable by implicit differentiation: the backward pass solves the same system once more for the
adjoint (the operator is symmetric) instead of unrolling the iterations.
"""
from __future__ import annotations

from typing import Callable, Dict, NamedTuple, Optional, Tuple

import torch
from torch import Tensor

from .._registry import Registry
from ..linalg import (DEFAULT_MAX_COARSE, DEFAULT_MULTIGRID_RATIO, AggregationMultigrid, BlockJacobi,
                      CoarseSolveError, LazyPreconditioner, TwoLevel, block_csr, default_rtol, deflation,
                      galerkin_start, orthonormalise_groups, pcg)
from ..linalg.small import fixed_directions_cf, rank_threshold, sym_eigvalsh_cf
from .frame import tangent_basis
from .solvers import SolveContext, register_solver, sym_eigvalsh
from .system import LinearSystem

__all__ = ["isometric_solve", "edge_rows", "isometric_operator", "isometric_matvec", "tangent_plane_modes",
           "global_rotations", "default_tikhonov", "register_preconditioner", "PreconditionerEntry",
           "PRECONDITIONERS", "pcg", "DEFAULT_ISOMETRY_WEIGHT", "DEFAULT_PRECONDITIONER", "DEFAULT_MAX_COARSE",
           "DEFAULT_MULTIGRID_RATIO"]

#: Weight of the edge rows (speeds, like every other row). The issue's prototype used 10.
DEFAULT_ISOMETRY_WEIGHT = 10.0
#: Preconditioner of the conjugate gradients (a name in :data:`PRECONDITIONERS`); ``benchmarks/isometric.py``
#: measures its CG iterations against ``"two_level"`` and ``"block_jacobi"``.
DEFAULT_PRECONDITIONER = "multigrid"


def default_tikhonov(dtype: torch.dtype) -> float:
    """Default Tikhonov term ε of :func:`isometric_solve`, relative to the operator's mean diagonal:
    ``max(1e-10, eps / 100)`` with ``eps = torch.finfo(dtype).eps``, i.e. 1e-10 in float64 (unchanged) and
    1.2e-9 in float32.

    On rotation3 the bias ε causes grows linearly with ε, about ``100 ε`` in the median relative velocity
    error (``python benchmarks/isometric.py --tikhonov EPS [--dtype float32]``), so ε is kept well below
    the accuracy float32 attains there (its median error is the same with ε = 1e-10 as with ``eps / 100``).
    ε need not resolve the near-null modes on its own: the global rotations are deflated, and PCG stops
    instead of dividing by a non-positive curvature (:func:`torchsurf.linalg.pcg`).

    Example:
        >>> import torch
        >>> from torchsurf.velocity.isometric import default_tikhonov
        >>> default_tikhonov(torch.float64), default_tikhonov(torch.float32) == torch.finfo(torch.float32).eps / 100
        (1e-10, True)
    """
    return max(1e-10, torch.finfo(dtype).eps / 100.0)


def _outer(u: Tensor, v: Tensor) -> Tensor:
    return u.unsqueeze(-1) * v.unsqueeze(-2)


# --- The surface operator --------------------------------------------------------------------------------

def isometric_matvec(blocks: Tensor, gi: Tensor, gj: Tensor, edges: Tensor, w_edge: float, a: Tensor) -> Tensor:
    """``K a`` with ``K = blocks ⊕ w Σ_e [g_i; −g_j][g_i; −g_j]ᵀ``, matrix-free (the form the backward
    differentiates).

    Args:
        blocks: ``(V, k, k)`` the per-vertex normal matrices (plus ε).
        gi: ``(E, k)`` edge rows at the first end (:func:`edge_rows`).
        gj: ``(E, k)`` edge rows at the second end.
        edges: ``(E, 2)`` long.
        w_edge: weight of the edge rows.
        a: ``(V, k)`` tangential unknowns.

    Returns:
        ``(V, k)``.
    """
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


def isometric_operator(blocks: Tensor, gi: Tensor, gj: Tensor, edges: Tensor, w_edge: float
                       ) -> Tuple[Tensor, Tensor]:
    """The operator of :func:`isometric_matvec` as one scalar CSR matrix, and its diagonal blocks.

    Component-major (see :func:`torchsurf.linalg.block_csr`: ``K @ a.T.reshape(-1)``): V diagonal and 2E
    off-diagonal ``k×k`` blocks, one sparse kernel per product instead of a dozen small ones.

    Args:
        blocks, gi, gj, edges, w_edge: as for :func:`isometric_matvec`.

    Returns:
        ``(diag, K)``: ``(V, k, k)`` diagonal blocks and the sparse CSR ``(k V, k V)``.
    """
    V = blocks.shape[0]
    i, j = edges[:, 0], edges[:, 1]
    ar = torch.arange(V, device=blocks.device)
    diag = _diagonal_blocks(blocks, gi, gj, edges, w_edge)
    off = -w_edge * _outer(gi, gj)
    K = block_csr(torch.cat([ar, i, j]), torch.cat([ar, j, i]), torch.cat([diag, off, off.transpose(-1, -2)]), V, V)
    return diag, K


# --- Near-null spaces of the surface operator ----------------------------------------------------------

def tangent_plane_modes(x: Tensor, normal: Tensor, tangents: Optional[Tensor] = None
                        ) -> Callable[[Tensor, int, float], Tensor]:
    """Near-null-space modes for :class:`torchsurf.linalg.AggregationMultigrid` and
    :class:`~torchsurf.linalg.TwoLevel` on this operator: the rigid motions of each aggregate's mean tangent
    plane (line), in each vertex's tangent coordinates.

    Smooth near-isometric tangential fields are what the edge rows (differences) barely penalise; per
    aggregate they are the D−1 tangential translations and, in 3D, the rotation about the mean normal
    (lever arm in units of the cell).

    Args:
        x: ``(V, D)`` vertices.
        normal: ``(V, D)`` unit normals.
        tangents: ``(V, D, D−1)`` the unknowns' tangent bases (default ``tangent_basis(normal)``).

    Returns:
        ``modes(aggregate (V,), A, cell) -> (V, D−1, m)``, m = 3 in 3D, 1 in 2D.
    """
    T = tangent_basis(normal) if tangents is None else tangents

    def modes(agg: Tensor, A: int, cell: float) -> Tensor:
        D = x.shape[-1]
        like = dict(dtype=x.dtype, device=x.device)
        cnt = torch.bincount(agg, minlength=A).to(x.dtype)
        centre = torch.zeros(A, D, **like).index_add_(0, agg, x) / cnt[:, None]
        nbar = torch.zeros(A, D, **like).index_add_(0, agg, normal)
        nbar = nbar / torch.linalg.vector_norm(nbar, dim=-1, keepdim=True).clamp_min(torch.finfo(x.dtype).tiny)
        tb = tangent_basis(nbar)  # (A, D, D−1)
        m = [tb[agg, :, q] for q in range(D - 1)]
        if D == 3:
            m.append(torch.linalg.cross(nbar[agg], (x - centre[agg]) / cell, dim=-1))
        return T.transpose(-1, -2) @ torch.stack(m, -1)

    return modes


def global_rotations(x: Tensor, tangents: Tensor) -> Tensor:
    """The rigid rotations about the centroid (3 in 3D, 1 in 2D) at each vertex, in its tangent coordinates.

    Args:
        x: ``(V, D)`` vertices.
        tangents: ``(V, D, k)`` tangent bases.

    Returns:
        ``(V, k, m)``, lever arm in units of the largest distance from the centroid.
    """
    like = dict(dtype=x.dtype, device=x.device)
    c0 = x.mean(0)
    dist = torch.linalg.vector_norm(x - c0, dim=-1)
    # No vertices: no lever arm to scale (max() of an empty tensor raises), the result is (0, k, m) anyway.
    scale = dist.max() if dist.numel() else torch.ones((), **like)
    rel = (x - c0) / scale.clamp_min(torch.finfo(x.dtype).tiny)
    if x.shape[-1] == 3:
        U = torch.stack([torch.linalg.cross(e.expand_as(rel), rel, dim=-1) for e in torch.eye(3, **like)], -1)
    else:
        U = torch.stack([-rel[:, 1], rel[:, 0]], -1).unsqueeze(-1)
    return tangents.transpose(-1, -2) @ U


def _deflation(x: Tensor, tangents: Tensor, K: Tensor):
    """:class:`torchsurf.linalg.Deflation` of the global rotations (orthonormal, dependent ones dropped),
    ``W`` ``(g, k, V)``; None if ``WᵀKW`` is not positive definite in floating point."""
    V = x.shape[0]
    zero = torch.zeros(V, dtype=torch.long, device=x.device)
    G, kg = orthonormalise_groups(global_rotations(x, tangents), zero, 1)
    W = G[:, :, kg[0]].permute(2, 1, 0).contiguous()  # (g, k, V)
    return deflation(W, lambda w: torch.mv(K, w.reshape(-1)).reshape(w.shape))


# --- Preconditioners by name ---------------------------------------------------------------------------

class PreconditionerEntry(NamedTuple):
    """An entry of :data:`PRECONDITIONERS`: ``build(diag, K, x, normal, tangents, cell, max_coarse) -> M``
    (``M(r)`` for ``(k, V)`` residuals), ``cell`` the first aggregation cell as a length; ``default_cell``:
    the default ``coarse_cell`` in mean edge lengths (0: no coarse level)."""

    build: Callable
    default_cell: float


#: Preconditioners by name (:class:`PreconditionerEntry`).
PRECONDITIONERS: Registry = Registry("preconditioner")


def register_preconditioner(name: str, cell: float = 0.0):
    """Register a preconditioner factory under ``name`` (a decorator); ``cell``: its default ``coarse_cell``
    in mean edge lengths. The factory is ``fn(diag, K, x, normal, tangents, cell, max_coarse) -> M``."""

    def deco(fn):
        PRECONDITIONERS.register(name, PreconditionerEntry(fn, float(cell)))
        return fn

    return deco


@register_preconditioner("block_jacobi")
def _block_jacobi(diag, K, x, normal, tangents, cell, max_coarse):
    return BlockJacobi(diag)


@register_preconditioner("two_level", cell=8.0)
def _two_level(diag, K, x, normal, tangents, cell, max_coarse):
    return TwoLevel(diag, K, x, tangent_plane_modes(x, normal, tangents), cell, max_coarse)


@register_preconditioner("multigrid", cell=3.0)
def _multigrid(diag, K, x, normal, tangents, cell, max_coarse):
    try:
        # ω = 2/3 on the finest level: K ≤ 2D there (each edge term w (gᵢaᵢ − gⱼaⱼ)² is at most twice its
        # two diagonal parts), so the damped block Jacobi smoother is SPD-convergent without an estimate.
        return AggregationMultigrid(diag, K, x, tangent_plane_modes(x, normal, tangents), cell,
                                    max_coarse=max_coarse, omega=2.0 / 3.0)
    except CoarseSolveError:  # numerically singular coarse matrix: block Jacobi alone (slower, same system)
        return BlockJacobi(diag)


def _make_preconditioner(name: str, coarse_cell: Optional[float], diag: Tensor, K: Tensor, x: Tensor,
                         normal: Tensor, tangents: Tensor, h: float, max_coarse: int):
    entry = PRECONDITIONERS.get(name)  # name and cell checked by isometric_solve
    cell = entry.default_cell if coarse_cell is None else float(coarse_cell)
    if h <= 0 or cell == 0 or diag.shape[0] < 2:  # no edges to measure a cell by, or nothing to coarsen
        return BlockJacobi(diag)
    return entry.build(diag, K, x, normal, tangents, cell * h, int(max_coarse))


# --- The solve and its implicit derivative -------------------------------------------------------------

class _ImplicitSolve(torch.autograd.Function):
    """``a = K(blocks, gi, gj)⁻¹ rhs`` by PCG; backward: one adjoint PCG solve (K is symmetric).

    ``K`` (sparse, :func:`isometric_operator`) and the preconditioner are built from detached inputs by the
    caller and reused by the adjoint solve.
    """

    @staticmethod
    def forward(ctx, rhs, blocks, gi, gj, edges, w_edge, K, pre, a0, rtol, max_iter, stats, defl):
        mv = lambda a: torch.mv(K, a.reshape(-1)).reshape(a.shape)  # noqa: E731
        # CG on (k, V) tensors: the component-major order of K (see torchsurf.linalg.block_csr).
        a, it, res, status = pcg(mv, rhs.t().contiguous(), pre, None if a0 is None else a0.t().contiguous(), rtol,
                                 max_iter, defl)
        a = a.t().contiguous()
        stats.update(iterations=it, relative_residual=res, status=status)
        ctx.save_for_backward(a, blocks, gi, gj, edges)
        ctx.w_edge, ctx.rtol, ctx.max_iter, ctx.stats, ctx.K, ctx.pre = w_edge, rtol, max_iter, stats, K, pre
        ctx.defl = defl
        return a

    @staticmethod
    def backward(ctx, grad_a):
        a, blocks, gi, gj, edges = ctx.saved_tensors
        w, K = ctx.w_edge, ctx.K
        mv = lambda z: torch.mv(K, z.reshape(-1)).reshape(z.shape)  # noqa: E731
        lam, it, res, status = pcg(mv, grad_a.t().contiguous(), ctx.pre, None, ctx.rtol, ctx.max_iter, ctx.defl)
        lam = lam.t()
        ctx.stats.update(adjoint_iterations=it, adjoint_relative_residual=res, adjoint_status=status)
        # dL/dθ = −λᵀ (∂K/∂θ) a: differentiate the bilinear form at fixed λ and a.
        with torch.enable_grad():
            B, Gi, Gj = (t.detach().requires_grad_(t.requires_grad or ctx.needs_input_grad[k])
                         for k, t in zip((1, 2, 3), (blocks, gi, gj)))
            needed = [t for t in (B, Gi, Gj) if t.requires_grad]
            grads = {}
            if needed:
                form = -(lam.detach() * isometric_matvec(B, Gi, Gj, edges, w, a.detach())).sum()
                gs = torch.autograd.grad(form, needed, allow_unused=True)
                grads = {id(t): g for t, g in zip(needed, gs)}
        return (lam, grads.get(id(B)), grads.get(id(Gi)), grads.get(id(Gj))) + (None,) * 9


def edge_rows(x: Tensor, edges: Tensor, normal: Tensor, tangents: Tensor, normal_velocity: Tensor):
    """Edge rows ``ê·(v_i − v_j) = 0`` in the tangential unknowns.

    Args:
        x: ``(V, D)`` vertices.
        edges: ``(E, 2)`` long.
        normal: ``(V, D)`` unit normals (unused: the normal part enters through ``normal_velocity``).
        tangents: ``(V, D, k)`` tangent bases.
        normal_velocity: ``(V, D)`` eq 4's normal velocities ``v_n n``.

    Returns:
        ``(gi, gj, c)``: ``gi = T_iᵀê``, ``gj = T_jᵀê`` ``(E, k)`` and the known part
        ``c = ê·(v_n,i n_i − v_n,j n_j)`` ``(E,)``, so the row is ``gi·a_i − gj·a_j + c``.
    """
    return _edge_rows(x, edges, tangents, normal_velocity)[:3]


def _edge_rows(x: Tensor, edges: Tensor, tangents: Tensor, normal_velocity: Tensor):
    """:func:`edge_rows` plus the edge lengths ``(E,)``."""
    i, j = edges[:, 0], edges[:, 1]
    e = x[i] - x[j]
    length = torch.linalg.vector_norm(e, dim=-1, keepdim=True)
    ehat = (e / length).unsqueeze(1)  # (E, 1, D)
    # Project ê on [T | v_n n] of both ends: one gather and one bmm per end (~2x faster than sums over D).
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


def _warm_start_candidates(a0: Optional[Tensor], v0: Optional[Tensor], x: Tensor, tangents: Tensor,
                           like: Tensor) -> Optional[Tensor]:
    """``a0`` ``(V, k)`` / ``(c, V, k)``, or ``v0`` ``(V, D)`` / ``(c, V, D)`` in tangent coordinates; checked,
    detached, in ``like``'s dtype and device."""
    if a0 is None and v0 is not None:  # warm start from full velocities (e.g. the previous step's)
        if v0.shape != x.shape and (v0.dim() != 3 or v0.shape[1:] != x.shape or v0.shape[0] < 1):
            raise ValueError(f"v0 must have shape {tuple(x.shape)} or (c, *{tuple(x.shape)}), got {tuple(v0.shape)}")
        a0 = (tangents.transpose(-1, -2) @ v0.detach().to(x).unsqueeze(-1)).squeeze(-1)
    if a0 is not None:
        if a0.shape != like.shape and (a0.dim() != 3 or a0.shape[1:] != like.shape or a0.shape[0] < 1):
            raise ValueError(f"a0 must have shape {tuple(like.shape)} or (c, *{tuple(like.shape)}), "
                             f"got {tuple(a0.shape)}")
        a0 = a0.detach().to(like)
    return a0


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
    tau = rank_threshold(sym_eigvalsh_cf(N1)[-1].detach(), tol=tol)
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


@register_solver("isometric", unbatched="its global conjugate-gradient solve stops on values (and takes the edges of one mesh)")
def isometric_solve(system: LinearSystem, ctx: SolveContext, edges: Optional[Tensor] = None,
                    isometry_weight: float = DEFAULT_ISOMETRY_WEIGHT, a0: Optional[Tensor] = None,
                    v0: Optional[Tensor] = None, rtol: Optional[float] = None, max_iter: int = 2000,
                    tikhonov: Optional[float] = None, tol: Optional[float] = None,
                    preconditioner: str = DEFAULT_PRECONDITIONER, coarse_cell: Optional[float] = None,
                    max_coarse: int = DEFAULT_MAX_COARSE) -> Tuple[Tensor, Dict]:
    """Global solve of the per-vertex rows plus the edge rows (see the module docstring).

    Args:
        system: the per-vertex rows (their normal equations are the operator's diagonal part).
        ctx: points, frame (tangent bases, normal velocities, validity) and whether to return diagnostics.
        edges: ``(E, 2)`` the mesh's edges (required).
        isometry_weight: weight of the edge rows (default 10).
        a0: ``(V, D−1)`` warm start (tangential coordinates in this call's tangent basis; use
            ``info["tangential"]`` of a previous call), or a stack ``(c, V, D−1)`` of candidates.
        v0: ``(V, D)`` warm start from a full velocity (its tangential part is used), or ``(c, V, D)``.
            CG starts from the candidates' combination closest to the solution in the energy norm
            (:func:`torchsurf.linalg.galerkin_start`; for a single warm start, its best multiple).
        rtol: relative residual of the conjugate gradients (default
            :func:`torchsurf.linalg.default_rtol`: 1e-10 in float64, 1.2e-6 in float32; CG stops earlier
            at the attainable accuracy of the dtype, ``info["cg_status"] == "attainable"``).
        max_iter: most CG iterations (a ``RuntimeWarning`` when reached).
        tikhonov: ``ε`` relative to the mean diagonal (default :func:`default_tikhonov`: 1e-10 in float64,
            1.2e-9 in float32).
        tol: absolute eigenvalue threshold for the directions the first level of a prioritised system
            fixes (default None: the rank rule of :func:`torchsurf.linalg.rank_threshold`, from the dtype).
        preconditioner: a name in :data:`PRECONDITIONERS` (default ``"multigrid"``; ``"two_level"``,
            ``"block_jacobi"``).
        coarse_cell: edge of the first aggregation cell in mean edge lengths (default: the
            preconditioner's own, 3 for ``"multigrid"``, 8 for ``"two_level"``).
        max_coarse: most unknowns of the dense coarsest level (default :data:`DEFAULT_MAX_COARSE`).

    Returns:
        ``(a, info)``: ``a`` ``(V, D−1)`` tangential coordinates; ``info`` with ``determined``, ``tangential``,
        ``cg_iterations``, ``cg_relative_residual``, ``cg_status`` (see :class:`torchsurf.linalg.PCGResult`),
        ``null_modes`` (global rotations this precision cannot hold: projected out, not divided by round-off)
        and, when asked for, ``eigenvalues`` and ``edge_residual``.

    Raises:
        ValueError: no or malformed ``edges``, negative ``isometry_weight``, an unknown ``preconditioner``,
            ``coarse_cell`` not > 0, negative ``rtol`` or ``tikhonov``, wrongly shaped ``a0`` or ``v0``.
    """
    x, fr = ctx.x, ctx.frame
    V = x.shape[0]
    # --- Options -------------------------------------------------------------------------------------
    edges = _check_edges(edges, V, x.device)
    PRECONDITIONERS.get(preconditioner)  # raises ValueError naming the closest one
    if coarse_cell is not None and not float(coarse_cell) > 0:
        raise ValueError(f"coarse_cell must be a number > 0 (mean edge lengths), got {coarse_cell!r}")
    w_edge = float(isometry_weight)
    if not w_edge >= 0:
        raise ValueError(f"isometry_weight must be >= 0, got {isometry_weight!r}")
    a_fix, P, Nm, r = _per_vertex_blocks(system, tol)  # (V, k) | None, (V, k, k) | None, (V, k, k), (V, k)
    k = Nm.shape[-1]
    rtol = default_rtol(Nm.dtype) if rtol is None else float(rtol)
    tikhonov = default_tikhonov(Nm.dtype) if tikhonov is None else float(tikhonov)
    if not (rtol >= 0 and tikhonov >= 0):
        raise ValueError(f"rtol and tikhonov must be >= 0, got rtol={rtol!r}, tikhonov={tikhonov!r}")

    # --- The rows --------------------------------------------------------------------------------------
    # Per-vertex rows (the method's row groups: curvature, Total Velocity): their normal equations Nm a = r.
    # Edge rows gi·a_i − gj·a_j + c = 0 with weight w_edge; edges touching an invalid vertex carry no
    # information.
    if not bool(fr.valid.all()):
        edges = edges[fr.valid[edges[:, 0]] & fr.valid[edges[:, 1]]]
    gi, gj, c, length = _edge_rows(x, edges, fr.tangents, fr.normal_velocity)
    i, j = edges[:, 0], edges[:, 1]
    if a_fix is not None:  # unknowns z with a = a_fix + P z: the edge rows see only the free directions
        c = c + (gi * a_fix[i]).sum(-1) - (gj * a_fix[j]).sum(-1)
        gi = (P[i] @ gi.unsqueeze(-1)).squeeze(-1)
        gj = (P[j] @ gj.unsqueeze(-1)).squeeze(-1)
    # Right-hand side: the per-vertex part plus −w c g of the edge rows at both ends (one scatter).
    rhs = r.index_add(0, torch.cat([i, j]), (-w_edge * c).repeat(2).unsqueeze(-1) * torch.cat([gi, -gj]))
    # Tikhonov ε, relative to the mean diagonal of the full operator (per-vertex plus edge part).
    with torch.no_grad():
        diag = Nm.diagonal(dim1=-2, dim2=-1).sum(-1).mean() / max(k, 1) + w_edge * (gi * gi).sum(-1).mean()
        eps = tikhonov * float(diag) if float(diag) > 0 else tikhonov
    eye = torch.eye(k, dtype=Nm.dtype, device=Nm.device)
    # Invalid vertices: identity blocks and zero right-hand side, so they solve to a = 0.
    blocks = torch.where(fr.valid[:, None, None], Nm + eps * eye, eye.expand_as(Nm))
    rhs = torch.where(fr.valid[:, None], rhs, torch.zeros_like(rhs))
    a0 = _warm_start_candidates(a0, v0, x, fr.tangents, rhs)
    if a0 is not None and a_fix is not None:  # in the unknowns z: the free part of a0 − a_fix
        a0 = (P.detach() @ (a0 - a_fix.detach()).unsqueeze(-1)).squeeze(-1)

    # --- Operator, preconditioner, deflation, warm start (no autograd: the backward is implicit) --------
    stats: Dict[str, object] = {}
    with torch.no_grad():
        Bd, gid, gjd = blocks.detach(), gi.detach(), gj.detach()
        diag, K = isometric_operator(Bd, gid, gjd, edges, w_edge)
        h = float(length.mean()) if edges.shape[0] else 0.0  # mean edge length: the unit of coarse_cell
        xd, nd, Td = x.detach(), fr.normal.detach(), fr.tangents.detach()  # Td: the unknowns' own bases
        pre = LazyPreconditioner(
            lambda: _make_preconditioner(preconditioner, coarse_cell, diag, K, xd, nd, Td, h, int(max_coarse)))
        defl = _deflation(xd, Td, K)  # the global rotations, exactly (see torchsurf.linalg.pcg)
        if a0 is not None:
            # Galerkin start in CG's component-major (k, V) layout, back to (V, k).
            mv = lambda a: torch.mv(K, a.reshape(-1)).reshape(a.shape)  # noqa: E731
            starts = torch.where(fr.valid[:, None], a0, torch.zeros_like(a0))
            a0 = galerkin_start(mv, rhs.detach().t(), starts.transpose(-1, -2)).t()
    a = _ImplicitSolve.apply(rhs, blocks, gi, gj, edges, w_edge, K, pre, a0, rtol, int(max_iter), stats, defl)
    if a_fix is not None:  # back to the tangential coordinates: a = a_fix + P z
        a = a_fix + (P @ a.unsqueeze(-1)).squeeze(-1)
    info = {"determined": fr.valid.clone(), "tangential": a.detach(),
            "cg_iterations": torch.tensor(stats.get("iterations", 0)),
            "cg_relative_residual": torch.tensor(stats.get("relative_residual", 0.0)),
            "cg_status": stats.get("status", "converged"),
            "null_modes": 0 if defl is None or defl.N is None else int(defl.N.shape[0])}
    if ctx.want_info:  # diagnostics only the caller's info dict reports
        with torch.no_grad():
            info["eigenvalues"] = sym_eigvalsh(Nm)
            info["edge_residual"] = (gi * a[i]).sum(-1) - (gj * a[j]).sum(-1) + c
    return a, info
