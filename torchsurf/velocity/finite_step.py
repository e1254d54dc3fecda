"""Finite-step curvature conditions (solver ``"finite_step"``), for large time steps.

The linear rows ask that ``dC/dt = 0`` at ``t``. Over a step ``dt`` the chord of the material path is what
an explicit step actually moves along, so this solver asks instead, with ``y = x + v dt``:

- level set: ``(f(y, t+dt) − f(x, t)) / (|∇f| dt) = 0``;
- curvature: ``ℓ^(p+1) (C(y, t+dt) − C(x, t)) / dt = 0`` for each curvature (K, H or κ);
- Total Velocity: ``ℓ Tᵀ (n(y, t+dt) − n(x, t)) / dt = 0``;

with the row-group weights of the chosen method and ``level_set_weight`` on the first row, solved for the
full ``v`` by batched L-BFGS (Armijo line search) from the closed-form linear solution. For a rigid motion
the chord ``(x(t+dt) − x)/dt`` zeroes every curvature row exactly, so one Euler step with it lands on the
material position. The solve is not differentiated through (inputs are detached).
"""
from __future__ import annotations

from typing import Optional, Dict, Tuple

import torch
from torch import Tensor
from torch.func import grad_and_value, jacfwd

from .._checks import vmap_points
from ..geometry.curvature import curvatures
from .curvature_invariance import CURVATURE_ORDER
from .solvers import SolveContext, batched_lbfgs, lstsq_solve, register_solver
from .system import LinearSystem

__all__ = ["finite_step_solve", "value_grad_hess"]


def value_grad_hess(field, y: Tensor, t: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
    """``f (N,)``, ``∇f (N, D)``, ``∇²f (N, D, D)`` by torch.func."""

    def order1(xi, ti):
        g, f = grad_and_value(lambda a, b: field(a, b))(xi, ti)
        return g, (g, f)

    def order2(xi, ti):
        h, (g, f) = jacfwd(order1, has_aux=True)(xi, ti)
        return f, g, h

    return vmap_points(order2, y, t)


@register_solver("finite_step", unbatched="its L-BFGS minimiser differentiates with torch.autograd inside")
def finite_step_solve(system: LinearSystem, ctx: SolveContext, dt: float | None = None, steps: int = 20,
                      history: int = 5, level_set_weight: float = 100.0, tol: Optional[float] = None,
                      max_move: float = 0.1) -> Tuple[Tensor, Dict]:
    """Starts from the closed-form (prioritised) solution and minimises the finite-step conditions of the
    system's first priority level (with their weights) plus the level set; directions about which those
    conditions say nothing keep their start value (their gradient is zero), i.e. the later levels' choice."""
    if dt is None or not float(dt) > 0:
        raise ValueError(f"solver 'finite_step' needs a positive time step dt, got {dt!r}")
    a_lin, info = lstsq_solve(system, ctx, tol=tol)
    j, fr = ctx.jet, ctx.frame
    D = j.dim
    with torch.no_grad():
        x, t = ctx.x.detach(), ctx.t.detach()
        n0, T0, vn, ell, ok = (z.detach() for z in (fr.normal, fr.tangents, fr.normal_speed, fr.length, fr.valid))
        f0 = j.f.detach()
        qn0 = torch.where(ok, j.grad_norm.detach(), torch.ones_like(f0))
        C0 = j.curvature.detach()
        p = torch.tensor(CURVATURE_ORDER[D], dtype=x.dtype, device=x.device)
        first = system.priority_levels[0] if system.priority_levels else ()
        ws = {g: float(system.w[s][0]) for g, s in system.groups.items() if g in first}
    B = torch.cat([n0.unsqueeze(-1), T0], dim=-1)  # (N, D, D): v = B u
    t1 = t + float(dt)

    def residual_terms(u: Tensor) -> Tensor:
        v = (B @ u.unsqueeze(-1)).squeeze(-1)
        f1, q1, h1 = value_grad_hess(ctx.field, x + v * float(dt), t1)
        loss = level_set_weight * ((f1 - f0) / (qn0 * float(dt))) ** 2
        q1n = torch.linalg.vector_norm(q1, dim=-1).clamp_min(torch.finfo(x.dtype).tiny)
        if "curvature" in ws:
            r = ell.unsqueeze(-1) ** (p + 1) * (curvatures(q1, h1) - C0) / float(dt)
            loss = loss + ws["curvature"] * (r * r).sum(-1)
        if "total" in ws:
            dn = q1 / q1n.unsqueeze(-1) - n0
            r = ell.unsqueeze(-1) * (T0.transpose(-1, -2) @ dn.unsqueeze(-1)).squeeze(-1) / float(dt)
            loss = loss + ws["total"] * (r * r).sum(-1)
        # y must stay where the field is regular: elsewhere the step is infeasible (value inf, so the line
        # search rejects it; a zero there would make leaving the field's support look like a solution).
        feasible = torch.isfinite(loss) & (q1n > torch.finfo(x.dtype).tiny ** (1.0 / 6.0))
        return torch.where(feasible, loss, torch.zeros_like(loss)), feasible

    def fun(u: Tensor):
        with torch.enable_grad():
            u = u.detach().requires_grad_(True)
            loss, feasible = residual_terms(u)
            (g,) = torch.autograd.grad(loss.sum(), u)
        value = torch.where(feasible | ~ok, loss.detach(), torch.full_like(loss, float("inf")))
        return torch.where(ok, value, torch.zeros_like(value)), torch.where(ok[:, None], g.detach(), torch.zeros_like(g))

    u0 = torch.cat([vn.unsqueeze(-1), a_lin.detach()], dim=-1)
    # Trust radius: one search step moves y = x + v dt by at most max_move · ℓ.
    radius = max_move * ell / float(dt)
    u, _ = batched_lbfgs(fun, u0, steps=steps, history=history, max_step=torch.where(ok, radius, torch.zeros_like(radius)))
    v = (B @ u.unsqueeze(-1)).squeeze(-1)
    info = dict(info)
    info["velocity"] = v
    return u[:, 1:], info
