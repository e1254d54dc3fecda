"""Solvers of the per-point weighted least-squares problem ``min_a Σ w (A a − b)²`` (a registry).

- ``"lstsq"``: closed form through the ``k×k`` normal equations (k = D−1 ≤ 2), rank-aware: where the
  system is rank-deficient the minimal-norm ``a`` is taken (the eq-4 normal part is kept by construction)
  and the point is marked not determined. No LAPACK call, so no NaN/inf can reach one.
- ``"adam"``, ``"lbfgs"``: few-step batched iterative solvers of the same objective, differentiable by
  unrolling; they converge to the closed form.
- ``"finite_step"`` (in :mod:`torchsurf.velocity.finite_step`): finite-difference curvature conditions
  between ``t`` and ``t + dt``, solved by L-BFGS from the closed-form solution.
"""
from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Callable, Dict, Optional, Tuple

import torch
from torch import Tensor

from .system import LinearSystem

__all__ = ["SOLVERS", "register_solver", "SolveContext", "sym_eigvalsh", "sym_eigvalsh_cf", "lstsq_solve", "adam_solve",
           "lbfgs_solve", "batched_lbfgs"]


@dataclass
class SolveContext:
    """What a solver may need beyond the linear system: the field, points, time, jet and frame;
    ``want_info``: whether the caller returns the diagnostics (a solver may skip those it only reports)."""

    field: Any
    x: Tensor
    t: Tensor
    jet: Any
    frame: Any
    options: Dict[str, Any]
    want_info: bool = True


SolverFn = Callable[..., Tuple[Tensor, Dict[str, Tensor]]]
SOLVERS: Dict[str, SolverFn] = {}


def register_solver(name: str):
    """Register ``fn(system, ctx, **options) -> (a (N, k), info)``."""

    def deco(fn: SolverFn) -> SolverFn:
        SOLVERS[name] = fn
        return fn

    return deco


def sym_eigvalsh(M: Tensor) -> Tensor:
    """Ascending eigenvalues of symmetric ``(N, k, k)`` matrices, k ∈ {0, 1, 2}, in closed form: ``(N, k)``."""
    return sym_eigvalsh_cf(M.movedim(0, -1)).t()


def sym_eigvalsh_cf(M: Tensor) -> Tensor:
    """:func:`sym_eigvalsh` with the point index last: ``(k, k, N) -> (k, N)``."""
    k = M.shape[0]
    if k <= 1:
        return M.diagonal(dim1=0, dim2=1).t()
    a, b, d = M[0, 0], 0.5 * (M[0, 1] + M[1, 0]), M[1, 1]
    mean = 0.5 * (a + d)
    h = 0.5 * (a - d)
    rad = torch.sqrt(h * h + b * b)
    return torch.stack([mean - rad, mean + rad])


def _rank_aware_solve(Nm: Tensor, r: Tensor, tol: float) -> Tuple[Tensor, Tensor, Tensor]:
    """Minimal-norm solution of ``Nm a = r`` with eigenvalues ≤ ``tol`` treated as zero, with the point
    index last: ``Nm (k, k, N)``, ``r (k, N)``.

    Returns ``a (k, N)``, ``determined (N,)`` (full rank) and the eigenvalues ``(k, N)``.
    """
    k = Nm.shape[0]
    with torch.no_grad():
        eig = sym_eigvalsh_cf(Nm)
    full = eig[0] > tol
    if k == 1:
        lam = Nm[0, 0]
        a = torch.where(full, r[0] / torch.where(full, lam, torch.ones_like(lam)), torch.zeros_like(lam))
        return a.unsqueeze(0), full, eig
    if bool(full.all()):  # the usual case: Cramer's rule everywhere, no masking (torch.where is slow on CPU)
        det = Nm[0, 0] * Nm[1, 1] - Nm[0, 1] * Nm[1, 0]
        a = torch.stack([Nm[1, 1] * r[0] - Nm[0, 1] * r[1], Nm[0, 0] * r[1] - Nm[1, 0] * r[0]]) / det
        return a, full, eig
    rank1 = ~full & (eig[1] > tol)
    eye = torch.eye(2, dtype=Nm.dtype, device=Nm.device)[:, :, None]
    Ns = torch.where(full, Nm, eye)
    det = Ns[0, 0] * Ns[1, 1] - Ns[0, 1] * Ns[1, 0]
    a_full = torch.stack([Ns[1, 1] * r[0] - Ns[0, 1] * r[1], Ns[0, 0] * r[1] - Ns[1, 0] * r[0]]) / det
    # Rank one: Nm ≈ λ u uᵀ, whose pseudo-inverse is Nm / tr(Nm)² (smooth, no eigenvectors needed).
    tr = torch.where(rank1, Nm[0, 0] + Nm[1, 1], torch.ones_like(det))
    a_r1 = (Nm * r[None]).sum(1) / (tr * tr)
    zero = torch.zeros_like(a_full)
    a = torch.where(full, a_full, torch.where(rank1, a_r1, zero))
    return a, full, eig


@register_solver("lstsq")
def lstsq_solve(system: LinearSystem, ctx: Optional[SolveContext] = None, tol: float = 1e-6, **_) -> Tuple[Tensor, Dict]:
    """Closed-form minimiser. ``tol``: eigenvalues of the (dimensionless) normal matrix at or below it count
    as zero; such points are not determined. Returns ``a`` ``(N, k)`` and ``eigenvalues`` ``(N, k)`` as
    views of point-last storage (see :meth:`~torchsurf.velocity.system.LinearSystem.normal_equations_cf`)."""
    Nm, r = system.normal_equations_cf()
    a, full, eig = _rank_aware_solve(Nm, r, tol)
    return a.t(), {"determined": full, "eigenvalues": eig.t()}


def _scale(Nm: Tensor, r: Tensor, tol: float) -> Tensor:
    """A per-point bound on the size of the solution, ``|r| / λ`` with ``λ`` the smallest eigenvalue above
    ``tol`` (``|a*| ≤ |r|/λ_min``) — the step-size unit of Adam, so that ill-conditioned points still reach
    the minimiser within the step budget."""
    with torch.no_grad():
        if not Nm.shape[-1]:
            return torch.zeros(Nm.shape[0], dtype=Nm.dtype, device=Nm.device)
        eig = sym_eigvalsh(Nm)
        lam = torch.where(eig[:, 0] > tol, eig[:, 0], eig[:, -1])
        s = torch.linalg.vector_norm(r, dim=-1) / lam.clamp_min(torch.finfo(Nm.dtype).tiny)
        return torch.where(lam > tol, s, torch.zeros_like(s))


def _eigenbasis(Nm: Tensor) -> Tensor:
    """Orthonormal eigenvectors of symmetric ``(N, k, k)`` matrices, k ≤ 2, in closed form (no gradient: a
    change of coordinates only)."""
    k = Nm.shape[-1]
    with torch.no_grad():
        if k <= 1:
            return torch.ones_like(Nm)
        theta = 0.5 * torch.atan2(Nm[:, 0, 1] + Nm[:, 1, 0], Nm[:, 0, 0] - Nm[:, 1, 1])
        c, s = torch.cos(theta), torch.sin(theta)
        return torch.stack([torch.stack([c, -s], -1), torch.stack([s, c], -1)], -2)


@register_solver("adam")
def adam_solve(system: LinearSystem, ctx: Optional[SolveContext] = None, steps: int = 500, lr: float = 0.1,
               betas: Tuple[float, float] = (0.9, 0.999), tol: float = 1e-6, **_) -> Tuple[Tensor, Dict]:
    """Batched Adam on ``e(a)`` from ``a = 0`` with a cosine-decayed step ``lr · |r|/λ_min`` per point.

    Adam runs in the coordinates of the normal matrix's eigenvectors (a rotation, computed in closed form):
    its per-coordinate step normalisation is then a diagonal preconditioner in the right axes, which is
    what lets it reach the closed form at points with condition numbers of 1e4 and more in a few hundred
    steps. In the raw tangent coordinates it stalled there (relative error up to 0.7 after 500 steps).
    """
    Nm, r = system.normal_equations()
    U = _eigenbasis(Nm)  # a = U b
    Nb = U.transpose(-1, -2) @ Nm @ U
    rb = (U.transpose(-1, -2) @ r.unsqueeze(-1)).squeeze(-1)
    scale = _scale(Nm, r, tol).unsqueeze(-1)
    b = torch.zeros_like(r)
    m = torch.zeros_like(r)
    v = torch.zeros_like(r)
    b1, b2 = betas
    eps = torch.finfo(r.dtype).tiny ** 0.5
    for i in range(steps):
        g = 2.0 * ((Nb @ b.unsqueeze(-1)).squeeze(-1) - rb)
        m = b1 * m + (1 - b1) * g
        v = b2 * v + (1 - b2) * g * g
        mhat = m / (1 - b1 ** (i + 1))
        vhat = v / (1 - b2 ** (i + 1))
        step = lr * 0.5 * (1 + math.cos(math.pi * i / steps))
        b = b - step * scale * mhat / (vhat.sqrt() + eps)
    a = (U @ b.unsqueeze(-1)).squeeze(-1)
    with torch.no_grad():
        eig = sym_eigvalsh(Nm)
    determined = eig[:, 0] > tol if eig.shape[-1] else torch.zeros_like(r[:, 0], dtype=torch.bool)
    return a, {"determined": determined, "eigenvalues": eig}


def batched_lbfgs(fun: Callable[[Tensor], Tuple[Tensor, Tensor]], a0: Tensor, steps: int = 20, history: int = 5,
                  exact_step: Optional[Callable[[Tensor, Tensor], Tensor]] = None, max_backtracks: int = 30,
                  gtol: float = 0.0, max_step: Optional[Tensor] = None) -> Tuple[Tensor, Tensor]:
    """Independent L-BFGS minimisations of ``N`` objectives, vectorised over the batch.

    Args:
        fun: ``a (N, k) -> (loss (N,), grad (N, k))``.
        a0: start ``(N, k)``.
        steps: iterations.
        history: curvature pairs kept.
        exact_step: optional ``(a, p) -> α (N,)`` exact line search (for quadratics); else Armijo backtracking.
        gtol: points whose gradient norm falls below it stop moving.
        max_step: optional ``(N,)`` trust radius: a search direction longer than it is shortened to it, so the
            first (unscaled gradient) step of a badly scaled objective cannot jump far from ``a0``. Objectives
            may return ``inf`` where ``a`` is infeasible; Armijo backtracking then rejects the step.

    Returns:
        ``(a (N, k), loss (N,))``. Differentiable by unrolling.
    """
    a = a0
    loss, g = fun(a)
    S, Y = [], []
    for _ in range(steps):
        # Two-loop recursion, batched.
        q = g
        alphas = []
        for s, y in reversed(list(zip(S, Y))):
            rho = 1.0 / (y * s).sum(-1, keepdim=True)
            al = rho * (s * q).sum(-1, keepdim=True)
            q = q - al * y
            alphas.append((rho, al))
        if S:
            s, y = S[-1], Y[-1]
            gamma = (s * y).sum(-1, keepdim=True) / (y * y).sum(-1, keepdim=True)
            q = q * gamma
        for (s, y), (rho, al) in zip(zip(S, Y), reversed(alphas)):
            be = rho * (y * q).sum(-1, keepdim=True)
            q = q + s * (al - be)
        p = -q
        if max_step is not None:
            pn = torch.linalg.vector_norm(p, dim=-1)
            shrink = torch.where(pn > max_step, max_step / pn.clamp_min(torch.finfo(p.dtype).tiny), torch.ones_like(pn))
            p = p * shrink.unsqueeze(-1)
        active = torch.linalg.vector_norm(g, dim=-1) > gtol
        if exact_step is not None:
            alpha = exact_step(a, p)
            a_new = a + alpha.unsqueeze(-1) * p
            loss_new, g_new = fun(a_new)
        else:
            alpha = torch.ones_like(loss)
            slope = (g * p).sum(-1)
            a_new, loss_new, g_new = a, loss, g
            done = torch.zeros_like(active)
            for _ in range(max_backtracks):
                cand = a + alpha.unsqueeze(-1) * p
                lc, gc = fun(cand)
                ok = (lc <= loss + 1e-4 * alpha * slope) & ~done
                a_new = torch.where(ok[:, None], cand, a_new)
                loss_new = torch.where(ok, lc, loss_new)
                g_new = torch.where(ok[:, None], gc, g_new)
                done = done | ok
                if bool(done.all()):
                    break
                alpha = torch.where(done, alpha, 0.5 * alpha)
            active = active & done
        a_new = torch.where(active[:, None], a_new, a)
        loss_new = torch.where(active, loss_new, loss)
        g_new = torch.where(active[:, None], g_new, g)
        s, y = a_new - a, g_new - g
        # Keep a pair only where it carries curvature; elsewhere store a harmless identity pair.
        sy = (s * y).sum(-1, keepdim=True)
        good = sy > torch.finfo(a.dtype).eps * (s * s).sum(-1, keepdim=True).sqrt() * (y * y).sum(-1, keepdim=True).sqrt()
        good = good & (sy > 0)
        unit = torch.ones_like(s)
        S.append(torch.where(good, s, unit))
        Y.append(torch.where(good, y, unit))
        S, Y = S[-history:], Y[-history:]
        a, loss, g = a_new, loss_new, g_new
    return a, loss


@register_solver("lbfgs")
def lbfgs_solve(system: LinearSystem, ctx: Optional[SolveContext] = None, steps: int = 10, history: int = 5,
                tol: float = 1e-6, **_) -> Tuple[Tensor, Dict]:
    """Batched L-BFGS from ``a = 0`` with exact line search (the objective is quadratic)."""
    Nm, r = system.normal_equations()
    k = r.shape[-1]
    with torch.no_grad():
        eig = sym_eigvalsh(Nm)
    if system.A.shape[1] == 0:
        return torch.zeros_like(r), {"determined": torch.zeros_like(r[:, 0], dtype=torch.bool), "eigenvalues": eig}

    def fun(a):
        Na = (Nm @ a.unsqueeze(-1)).squeeze(-1)
        return system.objective(a), 2.0 * (Na - r)

    def exact(a, p):
        g = 2.0 * ((Nm @ a.unsqueeze(-1)).squeeze(-1) - r)
        curv = 2.0 * (p * (Nm @ p.unsqueeze(-1)).squeeze(-1)).sum(-1)
        ok = curv > torch.finfo(a.dtype).tiny
        return torch.where(ok, -(g * p).sum(-1) / torch.where(ok, curv, torch.ones_like(curv)), torch.zeros_like(curv))

    a0 = torch.zeros_like(r)
    a, _ = batched_lbfgs(fun, a0, steps=steps, history=max(history, k), exact_step=exact,
                         gtol=0.0)
    return a, {"determined": eig[:, 0] > tol, "eigenvalues": eig}
