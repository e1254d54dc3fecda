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
equations, with the per-vertex ``(D−1)×(D−1)`` diagonal blocks as block-Jacobi preconditioner, warm
started from ``a0`` when given. For deforming surfaces the edge rows are a preference, not a truth: they
pick the least-distorting tangential motion that satisfies eq 2.

Differentiable by implicit differentiation: the backward pass solves the same system once more for the
adjoint (the operator is symmetric) instead of unrolling the iterations.
"""
from __future__ import annotations

import warnings
from typing import Callable, Dict, Optional, Tuple

import torch
from torch import Tensor

from .solvers import SolveContext, register_solver, sym_eigvalsh
from .system import LinearSystem

__all__ = ["isometric_solve", "pcg", "edge_rows", "DEFAULT_ISOMETRY_WEIGHT"]

#: Weight of the edge rows (speeds, like every other row). The issue's prototype used 10.
DEFAULT_ISOMETRY_WEIGHT = 10.0


def _block_inverse(B: Tensor) -> Tensor:
    """Inverse of SPD ``(V, k, k)`` blocks, k ∈ {1, 2}, in closed form."""
    if B.shape[-1] == 1:
        return 1.0 / B
    a, b, c, d = B[:, 0, 0], B[:, 0, 1], B[:, 1, 0], B[:, 1, 1]
    det = a * d - b * c
    inv = torch.stack([torch.stack([d, -b], -1), torch.stack([-c, a], -1)], -2)
    return inv / det[:, None, None]


def pcg(matvec: Callable[[Tensor], Tensor], rhs: Tensor, precond: Callable[[Tensor], Tensor], x0: Optional[Tensor] = None,
        rtol: float = 1e-10, max_iter: int = 2000) -> Tuple[Tensor, int, float]:
    """Preconditioned conjugate gradients for an SPD operator on ``(V, k)`` tensors.

    Returns ``(x, iterations, relative residual)``. Runs without autograd (see :class:`_ImplicitSolve`).
    """
    with torch.no_grad():
        x = torch.zeros_like(rhs) if x0 is None else x0.clone()
        r = rhs - matvec(x)
        bnorm = float(torch.linalg.vector_norm(rhs))
        if bnorm == 0.0:
            return torch.zeros_like(rhs), 0, 0.0
        z = precond(r)
        p = z
        rz = (r * z).sum()
        it = 0
        res = float(torch.linalg.vector_norm(r)) / bnorm
        while it < max_iter and res > rtol:
            Ap = matvec(p)
            alpha = rz / (p * Ap).sum()
            x = x + alpha * p
            r = r - alpha * Ap
            it += 1
            res = float(torch.linalg.vector_norm(r)) / bnorm
            if res <= rtol:
                break
            z = precond(r)
            rz_new = (r * z).sum()
            p = z + (rz_new / rz) * p
            rz = rz_new
        return x, it, res


def _matvec(blocks: Tensor, gi: Tensor, gj: Tensor, edges: Tensor, w_edge: float, a: Tensor) -> Tensor:
    """``K a`` with ``K = blocks ⊕ w Σ_e [g_i; −g_j][g_i; −g_j]ᵀ``: blocks ``(V, k, k)``, g ``(E, k)``."""
    out = (blocks @ a.unsqueeze(-1)).squeeze(-1)
    i, j = edges[:, 0], edges[:, 1]
    r = (gi * a[i]).sum(-1) - (gj * a[j]).sum(-1)  # (E,) edge-row residuals (homogeneous part)
    out = out.index_add(0, i, w_edge * r.unsqueeze(-1) * gi)
    return out.index_add(0, j, -w_edge * r.unsqueeze(-1) * gj)


def _assemble_sparse(blocks: Tensor, gi: Tensor, gj: Tensor, edges: Tensor, w_edge: float) -> Tensor:
    """The same operator as :func:`_matvec` as one sparse CSR matrix ``(V k, V k)`` (one kernel per product
    instead of a dozen small ones; ~10× faster CG iterations on a 1.6k-vertex mesh)."""
    V, k, _ = blocks.shape
    i, j = edges[:, 0], edges[:, 1]
    rr, cc = torch.meshgrid(torch.arange(k, device=blocks.device), torch.arange(k, device=blocks.device), indexing="ij")
    rr, cc = rr.reshape(-1), cc.reshape(-1)

    def entries(a_idx, b_idx, vals):  # vals (M, k, k) placed at block (a, b)
        return (a_idx[:, None] * k + rr).reshape(-1), (b_idx[:, None] * k + cc).reshape(-1), vals.reshape(-1)

    outer = lambda u, v: u.unsqueeze(-1) * v.unsqueeze(-2)  # noqa: E731
    ar = torch.arange(V, device=blocks.device)
    parts = [entries(ar, ar, blocks), entries(i, i, w_edge * outer(gi, gi)), entries(j, j, w_edge * outer(gj, gj)),
             entries(i, j, -w_edge * outer(gi, gj)), entries(j, i, -w_edge * outer(gj, gi))]
    rows = torch.cat([p[0] for p in parts])
    cols = torch.cat([p[1] for p in parts])
    vals = torch.cat([p[2] for p in parts])
    K = torch.sparse_coo_tensor(torch.stack([rows, cols]), vals, (V * k, V * k), check_invariants=False).coalesce()
    with warnings.catch_warnings():
        warnings.filterwarnings("ignore", message=".*Sparse CSR tensor support is in beta.*")
        return K.to_sparse_csr()


class _ImplicitSolve(torch.autograd.Function):
    """``a = K(blocks, gi, gj)⁻¹ rhs`` by PCG; backward: one adjoint PCG solve (K is symmetric)."""

    @staticmethod
    def forward(ctx, rhs, blocks, gi, gj, edges, w_edge, a0, rtol, max_iter, stats):
        K = _assemble_sparse(blocks.detach(), gi.detach(), gj.detach(), edges, w_edge)
        ctx.K = K
        mv = lambda a: (K @ a.reshape(-1, 1)).reshape(a.shape)  # noqa: E731
        pre = _preconditioner(blocks, gi, gj, edges, w_edge)
        a, it, res = pcg(mv, rhs, pre, a0, rtol, max_iter)
        stats.update(iterations=it, relative_residual=res)
        ctx.save_for_backward(a, blocks, gi, gj, edges)
        ctx.w_edge, ctx.rtol, ctx.max_iter, ctx.stats = w_edge, rtol, max_iter, stats
        return a

    @staticmethod
    def backward(ctx, grad_a):
        a, blocks, gi, gj, edges = ctx.saved_tensors
        w, K = ctx.w_edge, ctx.K
        mv = lambda z: (K @ z.reshape(-1, 1)).reshape(z.shape)  # noqa: E731
        lam, it, res = pcg(mv, grad_a, _preconditioner(blocks, gi, gj, edges, w), None, ctx.rtol, ctx.max_iter)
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
        return (lam, grads.get(id(B)), grads.get(id(Gi)), grads.get(id(Gj)), None, None, None, None, None, None)


def _preconditioner(blocks: Tensor, gi: Tensor, gj: Tensor, edges: Tensor, w_edge: float):
    """Block Jacobi: the exact per-vertex diagonal blocks of K (per-vertex rows + w Σ g gᵀ of its edges)."""
    D = blocks.detach().clone()
    i, j = edges[:, 0], edges[:, 1]
    D = D.index_add(0, i, w_edge * gi.detach().unsqueeze(-1) * gi.detach().unsqueeze(-2))
    D = D.index_add(0, j, w_edge * gj.detach().unsqueeze(-1) * gj.detach().unsqueeze(-2))
    inv = _block_inverse(D)
    return lambda r: (inv @ r.unsqueeze(-1)).squeeze(-1)


def edge_rows(x: Tensor, edges: Tensor, normal: Tensor, tangents: Tensor, normal_velocity: Tensor):
    """Edge rows ``ê·(v_i − v_j) = 0`` in the tangential unknowns: ``gi = T_iᵀê``, ``gj = T_jᵀê`` ``(E, k)``
    and the known part ``c = ê·(v_n,i n_i − v_n,j n_j)`` ``(E,)``, so the row is ``gi·a_i − gj·a_j + c``."""
    i, j = edges[:, 0], edges[:, 1]
    e = x[i] - x[j]
    ehat = e / torch.linalg.vector_norm(e, dim=-1, keepdim=True)
    gi = (tangents[i] * ehat.unsqueeze(-1)).sum(-2)
    gj = (tangents[j] * ehat.unsqueeze(-1)).sum(-2)
    c = (ehat * (normal_velocity[i] - normal_velocity[j])).sum(-1)
    return gi, gj, c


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


@register_solver("isometric")
def isometric_solve(system: LinearSystem, ctx: SolveContext, edges: Optional[Tensor] = None,
                    isometry_weight: float = DEFAULT_ISOMETRY_WEIGHT, a0: Optional[Tensor] = None,
                    v0: Optional[Tensor] = None,
                    rtol: float = 1e-10, max_iter: int = 2000, tikhonov: float = 1e-10, tol: float = 1e-6,
                    **_) -> Tuple[Tensor, Dict]:
    """Global solve of the per-vertex rows plus the edge rows (see the module docstring).

    Options: ``edges`` ``(E, 2)`` (required), ``isometry_weight`` (default 10), ``a0`` ``(V, D−1)`` warm start
    (tangential coordinates in this call's tangent basis; use ``info["tangential"]`` of a previous call),
    ``v0`` ``(V, D)`` warm start from a full velocity (its tangential part is used),
    ``rtol`` and ``max_iter`` of the conjugate gradients, ``tikhonov`` ``ε`` relative to the mean diagonal.
    """
    x, fr = ctx.x, ctx.frame
    V = x.shape[0]
    edges = _check_edges(edges, V, x.device)
    w_edge = float(isometry_weight)
    if not w_edge >= 0:
        raise ValueError(f"isometry_weight must be >= 0, got {isometry_weight!r}")
    Nm, r = system.normal_equations()  # (V, k, k), (V, k) of the per-vertex rows
    k = Nm.shape[-1]
    # Edges touching an invalid vertex carry no information.
    ok_e = fr.valid[edges[:, 0]] & fr.valid[edges[:, 1]]
    edges = edges[ok_e]
    gi, gj, c = edge_rows(x, edges, fr.normal, fr.tangents, fr.normal_velocity)
    i, j = edges[:, 0], edges[:, 1]
    rhs = r.index_add(0, i, -w_edge * c.unsqueeze(-1) * gi).index_add(0, j, w_edge * c.unsqueeze(-1) * gj)
    with torch.no_grad():
        diag = Nm.diagonal(dim1=-2, dim2=-1).sum(-1).mean() / max(k, 1) + w_edge * (gi * gi).sum(-1).mean()
        eps = float(tikhonov) * float(diag) if float(diag) > 0 else float(tikhonov)
    eye = torch.eye(k, dtype=Nm.dtype, device=Nm.device)
    # Invalid vertices: identity blocks and zero right-hand side, so they solve to a = 0.
    blocks = torch.where(fr.valid[:, None, None], Nm + eps * eye, eye.expand_as(Nm))
    rhs = torch.where(fr.valid[:, None], rhs, torch.zeros_like(rhs))
    if a0 is None and v0 is not None:  # warm start from a full velocity (e.g. the previous step's)
        if v0.shape != x.shape:
            raise ValueError(f"v0 must have shape {tuple(x.shape)}, got {tuple(v0.shape)}")
        a0 = (fr.tangents.transpose(-1, -2) @ v0.detach().to(x).unsqueeze(-1)).squeeze(-1)
    if a0 is not None:
        if a0.shape != rhs.shape:
            raise ValueError(f"a0 must have shape {tuple(rhs.shape)}, got {tuple(a0.shape)}")
        a0 = a0.detach().to(rhs)
    stats: Dict[str, float] = {}
    a = _ImplicitSolve.apply(rhs, blocks, gi, gj, edges, w_edge, a0, float(rtol), int(max_iter), stats)
    with torch.no_grad():
        eig = sym_eigvalsh(Nm)
    info = {"determined": fr.valid.clone(), "eigenvalues": eig, "tangential": a.detach(),
            "cg_iterations": torch.tensor(stats.get("iterations", 0)),
            "cg_relative_residual": torch.tensor(stats.get("relative_residual", 0.0)),
            "edge_residual": (gi * a[i]).sum(-1) - (gj * a[j]).sum(-1) + c}
    return a, info
