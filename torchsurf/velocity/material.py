"""``method="material"``: the velocity is known; eq 4 still decides its normal part.

The tangential part comes from a given velocity ``u(x, t)``: the field's own ``material_velocity`` (as
:class:`~torchsurf.fields.RigidMotion` and :class:`~torchsurf.fields.FlowMapField` provide) or a
``velocity=`` callable the user passes (SPH particle velocities interpolated to the vertices, a learned
scene flow). The normal part is eq 4's ``−f_t/|∇f|``, not ``u·n``: the mesh stays on the surface
``f = 0`` even when ``u`` is only approximate. With an exact ``u`` both agree, and this is the oracle
baseline of the deforming-surface experiments.
"""
from __future__ import annotations

from typing import Callable, Dict, Optional, Tuple

import torch
from torch import Tensor

from .estimator import MethodRows, register_method
from .solvers import SolveContext, register_solver
from .system import LinearSystem

__all__ = ["material_solve"]


@register_method("material")
def _material() -> MethodRows:
    """The tangential part of a known velocity (``velocity=`` or the field's ``material_velocity``)."""
    return MethodRows((), (), solver="material")


@register_solver("material")
def material_solve(system: LinearSystem, ctx: SolveContext,
                   velocity: Optional[Callable[[Tensor, Tensor], Tensor]] = None) -> Tuple[Tensor, Dict]:
    """``a = Tᵀ u(x, t)``: the tangential coordinates of the given velocity.

    Args:
        velocity: ``u(x (N, D), t) -> (N, D)``; default the field's ``material_velocity``.

    Raises:
        ValueError: no ``velocity`` and the field has no ``material_velocity``; ``u`` of the wrong shape.
    """
    if velocity is None:
        velocity = getattr(ctx.field, "material_velocity", None)
        if not callable(velocity):
            raise ValueError("method 'material' needs velocity=callable(x, t) -> (N, D), or a field with a "
                             f"material_velocity method; {type(ctx.field).__name__} has none")
    u = velocity(ctx.x, ctx.t)
    if not isinstance(u, Tensor) or u.shape != ctx.x.shape:
        got = tuple(u.shape) if isinstance(u, Tensor) else type(u).__name__
        raise ValueError(f"velocity(x, t) must return a tensor of shape {tuple(ctx.x.shape)} (N, D), got {got}")
    u = u.to(dtype=ctx.x.dtype, device=ctx.x.device)
    T = ctx.frame.tangents  # (N, D, D-1)
    a = (T.transpose(-1, -2) @ u.unsqueeze(-1)).squeeze(-1)
    a = torch.where(ctx.frame.valid[:, None], a, torch.zeros_like(a))
    return a, {"determined": ctx.frame.valid.clone()}
