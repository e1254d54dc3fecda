"""Projection of points onto the zero set of a field, eq 11 of the paper: ``x ← x − f ∇f / |∇f|²``."""
from __future__ import annotations

from typing import Optional, Tuple

import torch
from torch import Tensor
from torch.func import grad_and_value, vmap

from .._checks import as_time, check_finite, check_points
from ..fields.base import Field, check_field_time, field_dim

__all__ = ["field_value_and_grad", "project"]


def field_value_and_grad(field: Field, x: Tensor, t: Tensor) -> Tuple[Tensor, Tensor]:
    """``f`` ``(N,)`` and ``∇f`` ``(N, D)`` of ``field`` at points ``x`` ``(N, D)`` and time ``t``.

    Uses ``torch.func`` (``vmap`` of ``grad_and_value``), so the result is differentiable with respect to
    ``x``, ``t`` and the field's parameters to any order (gradcheck works). No input checks: this is the
    inner-loop helper of :func:`project` and the fairing modules. A field with its own
    ``value_and_grad(x, t)`` method (e.g. :class:`~torchsurf.fields.FlowMapField`) supplies both instead.
    """
    own = getattr(field, "value_and_grad", None)
    if callable(own):
        return own(x, t)
    g, f = vmap(grad_and_value(lambda xi, ti: field(xi, ti)), in_dims=(0, None))(x, t)
    return f, g


def _newton_step(f: Tensor, g: Tensor, max_step: Optional[float]) -> Tensor:
    g2 = (g * g).sum(-1)
    ok = (g2 > torch.finfo(g.dtype).tiny ** 0.5) & torch.isfinite(g2) & torch.isfinite(f)
    safe = torch.where(ok, g2, torch.ones_like(g2))  # no 0/0 in forward or backward
    step = torch.where(ok.unsqueeze(-1), (torch.where(ok, f, torch.zeros_like(f)) / safe).unsqueeze(-1) * g,
                       torch.zeros_like(g))
    if max_step is not None:
        n = torch.linalg.vector_norm(step, dim=-1, keepdim=True)
        scale = torch.where(n > max_step, max_step / torch.where(n > 0, n, torch.ones_like(n)), torch.ones_like(n))
        step = step * scale
    return step


def project(field: Field, x: Tensor, t: Tensor | float, iterations: int = 3,
            max_step: Optional[float] = None, check: bool = True) -> Tensor:
    r"""Put points back on the surface ``f(·, t) = 0`` with the Newton-like iteration of eq 11.

    Each iteration applies ``x ← x − f(x) ∇f(x) / |∇f(x)|²`` to every point at once (batched; no loop over
    points). Points where ``∇f`` vanishes (e.g. outside every blob's support) are left where they are.
    Convergence is quadratic near a regular surface point.

    Args:
        field: any field ``f(x, t)`` (see :mod:`torchsurf.fields`).
        x: points ``(N, D)``, D = 2 or 3, floating, finite.
        t: time, float or 0-dim tensor.
        iterations: number of eq-11 steps, ``>= 0`` (0 returns ``x`` unchanged).
        max_step: optional cap on the length of one step (a safeguard far from the surface).
        check: validate inputs (``False`` skips the checks, for inner loops that already checked).

    Returns:
        Projected points ``(N, D)``, same dtype and device as ``x``. Differentiable with respect to ``x``,
        ``t`` and the field's parameters.

    Shape:
        - x: ``(N, D)`` → ``(N, D)``.

    Raises:
        ValueError: bad shape or non-finite ``x``, negative ``iterations``, D not matching the field.
        TypeError: ``x`` not a floating tensor.

    Example:
        >>> field = BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0)
        >>> y = project(field, torch.tensor([[0.5, 0.0, 0.0]], dtype=torch.float64), 0.0, iterations=5)
        >>> round(float(y[0, 0]), 6)  # the lone blob's surface radius sqrt(1 - 0.5**(1/3))
        0.454202
    """
    if check:
        x = check_points(x, "x")
        check_finite(x, "x")
        if not isinstance(iterations, int) or iterations < 0:
            raise ValueError(f"iterations must be a non-negative int, got {iterations!r}")
        d = field_dim(field)
        if d is not None and d != x.shape[-1]:
            raise ValueError(f"x must have shape (N, {d}) for this field, got {tuple(x.shape)}")
        t = as_time(t, x)
        check_field_time(field, t)
    else:
        t = as_time(t, x, check=False)
    for _ in range(iterations):
        f, g = field_value_and_grad(field, x, t)
        x = x - _newton_step(f, g, max_step)
    return x
