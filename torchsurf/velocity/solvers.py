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

from ..linalg.small import prioritised_solve_cf, rank_threshold, sym_eigvalsh, sym_eigvalsh_cf  # noqa: F401  (re-exported)
from .._registry import Registry
from .system import LinearSystem

__all__ = ["SOLVERS", "register_solver", "SolveContext", "sym_eigvalsh", "sym_eigvalsh_cf", "lstsq_solve", "adam_solve",
           "lbfgs_solve", "batched_lbfgs", "prioritised_solution"]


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
#: Registry of solvers: ``name -> fn(system, ctx, **options) -> (a (N, k), info)``; the options a solver
#: accepts are its keyword parameters (unknown ones raise ``TypeError`` in :func:`~torchsurf.surface_velocity`).
SOLVERS: Registry = Registry("solver")


def register_solver(name: str, unbatched: Optional[str] = None):
    """Register ``fn(system, ctx, **options) -> (a (N, k), info)``.

    ``unbatched``: why the solver cannot run under the ``torch.func.vmap`` over a batch of scenes (stored as
    ``fn.unbatched``; :func:`~torchsurf.surface_velocity` then raises a ValueError for ``x`` ``(B, N, D)``)."""
    def deco(fn):
        fn.unbatched = unbatched
        return SOLVERS.register(name, fn)

    return deco


def _level_equations(system: LinearSystem):
    """Normal equations of the first two priority levels, point index last (``None`` for a missing one)."""
    levels = system.level_normal_equations_cf()
    if len(levels) > 2:
        raise ValueError(f"at most two priority levels are supported, got {len(levels)}")
    k, N = system.A.shape[-1], system.A.shape[0]
    if not levels:
        z = system.A.new_zeros(k, N)
        return (system.A.new_zeros(k, k, N), z), None
    return levels[0], (levels[1] if len(levels) > 1 else None)


def _thresholds(tol: Optional[float], like: Tensor) -> Optional[Tensor]:
    """An absolute eigenvalue threshold ``tol`` as a per-point tensor, or ``None`` for the rank rule."""
    if tol is None:
        return None
    tol = float(tol)
    if not tol >= 0:
        raise ValueError(f"tol must be None or a number >= 0, got {tol!r}")
    return torch.full_like(like, tol)


def prioritised_solution(system: LinearSystem, tol: Optional[float] = None, want_reduced: bool = False):
    """Closed-form prioritised least-squares solution of ``system`` (see :mod:`torchsurf.velocity.system`):
    ``a`` ``(k, N)`` with the point index last, and the info of
    :func:`torchsurf.linalg.prioritised_solve_cf`."""
    (N1, r1), second = _level_equations(system)
    N2, r2 = second if second is not None else (None, None)
    tau = _thresholds(tol, r1[0] if r1.shape[0] else system.b.new_zeros(system.b.shape[0]))
    return prioritised_solve_cf(N1, r1, N2, r2, tau, tau, want_reduced=want_reduced)


def _solver_info(info: Dict[str, Tensor], k: int) -> Dict[str, Tensor]:
    return {"determined": info["rank"] == k if k else torch.zeros_like(info["rank"], dtype=torch.bool),
            "rank": info["rank"], "secondary_rank": info["secondary_rank"], "eigenvalues": info["eigenvalues"].t(),
            "threshold": info["threshold"]}


@register_solver("lstsq")
def lstsq_solve(system: LinearSystem, ctx: Optional[SolveContext] = None, tol: Optional[float] = None
                ) -> Tuple[Tensor, Dict]:
    """Closed-form minimiser: prioritised where the system has two levels, rank-aware in each.

    ``tol``: ``None`` (default) for the rank rule of :func:`torchsurf.linalg.rank_threshold` (from the dtype
    and the size of the rows), or an absolute threshold on the eigenvalues of the dimensionless normal
    matrices. Returns ``a`` ``(N, k)`` and ``determined`` (the first level has full rank), ``rank``,
    ``eigenvalues`` ``(N, k)`` of the first level's normal matrix and ``threshold`` ``(N,)``."""
    a, info = prioritised_solution(system, tol)
    return a.t(), _solver_info(info, system.A.shape[-1])


def _scale(Nm: Tensor, r: Tensor, tau: Tensor) -> Tensor:
    """A per-point bound on the size of the solution, ``|r| / λ`` with ``λ`` the smallest eigenvalue above
    ``tau`` ``(N,)`` (``|a*| ≤ |r|/λ_min``) — the step-size unit of Adam, so that ill-conditioned points still
    reach the minimiser within the step budget."""
    with torch.no_grad():
        if not Nm.shape[-1]:
            return torch.zeros(Nm.shape[0], dtype=Nm.dtype, device=Nm.device)
        eig = sym_eigvalsh(Nm)
        lam = torch.where(eig[:, 0] > tau, eig[:, 0], eig[:, -1])
        s = torch.linalg.vector_norm(r, dim=-1) / lam.clamp_min(torch.finfo(Nm.dtype).tiny)
        return torch.where(lam > tau, s, torch.zeros_like(s))


def _reduced(system: LinearSystem, tol: Optional[float]):
    """The reduced quadratic of the prioritised problem (``(N, k, k)``, ``(N, k)``) and the solver info:
    what the iterative solvers minimise (its minimiser is the closed-form prioritised solution)."""
    _, info = prioritised_solution(system, tol, want_reduced=True)
    Nr, rr = info.pop("reduced")
    return Nr.movedim(-1, 0), rr.t(), info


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
               betas: Tuple[float, float] = (0.9, 0.999), tol: Optional[float] = None) -> Tuple[Tensor, Dict]:
    """Batched Adam from ``a = 0`` with a cosine-decayed step ``lr · |r|/λ_min`` per point, on the same
    problem as ``"lstsq"``: for a prioritised system the reduced quadratic of :func:`_reduced` (the first
    level's rows along the directions they determine, the second level's along the rest), else ``e(a)``.

    Adam runs in the coordinates of the normal matrix's eigenvectors (a rotation, computed in closed form):
    its per-coordinate step normalisation is then a diagonal preconditioner in the right axes, which is
    what lets it reach the closed form at points with condition numbers of 1e4 and more in a few hundred
    steps. In the raw tangent coordinates it stalled there (relative error up to 0.7 after 500 steps).
    """
    Nm, r, pinfo = _reduced(system, tol)
    tau = rank_threshold(sym_eigvalsh(Nm)[:, -1], tol=tol)
    U = _eigenbasis(Nm)  # a = U b
    Nb = U.transpose(-1, -2) @ Nm @ U
    rb = (U.transpose(-1, -2) @ r.unsqueeze(-1)).squeeze(-1)
    scale = _scale(Nm, r, tau).unsqueeze(-1)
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
    return a, _solver_info(pinfo, r.shape[-1])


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
                tol: Optional[float] = None) -> Tuple[Tensor, Dict]:
    """Batched L-BFGS from ``a = 0`` with exact line search, on the same quadratic as ``"adam"``."""
    Nm, r, pinfo = _reduced(system, tol)
    k = r.shape[-1]
    if system.A.shape[1] == 0:
        return torch.zeros_like(r), _solver_info(pinfo, k)

    def fun(a):
        Na = (Nm @ a.unsqueeze(-1)).squeeze(-1)
        return (a * (Na - 2.0 * r)).sum(-1), 2.0 * (Na - r)  # the quadratic up to a constant

    def exact(a, p):
        g = 2.0 * ((Nm @ a.unsqueeze(-1)).squeeze(-1) - r)
        curv = 2.0 * (p * (Nm @ p.unsqueeze(-1)).squeeze(-1)).sum(-1)
        ok = curv > torch.finfo(a.dtype).tiny
        return torch.where(ok, -(g * p).sum(-1) / torch.where(ok, curv, torch.ones_like(curv)), torch.zeros_like(curv))

    a0 = torch.zeros_like(r)
    a, _ = batched_lbfgs(fun, a0, steps=steps, history=max(history, k), exact_step=exact,
                         gtol=0.0)
    return a, _solver_info(pinfo, k)
