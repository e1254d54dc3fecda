"""Projection of points onto the zero set of a field, eq 11 of the paper: ``x ← x − f ∇f / |∇f|²``."""
from __future__ import annotations

import warnings
from typing import Optional, Tuple

import torch
from torch import Tensor
from torch.func import grad_and_value

from .._checks import as_time, check_finite, check_points, strict_options, vmap_points
from ..fields.base import Field, check_field_time, field_dim

__all__ = ["field_value_and_grad", "project", "check_on_surface", "OffSurfaceWarning"]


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
    g, f = vmap_points(grad_and_value(lambda xi, ti: field(xi, ti)), x, t)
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


@strict_options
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
        >>> import torch
        >>> from torchsurf import BlobField, project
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
        x = x - _newton_step(f, g, max_step).to(x.dtype)  # the points' dtype, whatever the field computes in
    return x


class OffSurfaceWarning(UserWarning):
    """Issued by :func:`check_on_surface` (``on_fail="warn"``) for points that are not on the zero set."""


def check_on_surface(field: Field, vertices: Tensor, t: Tensor | float, mesh_size: Optional[float] = None,
                     rtol: float = 0.1, on_fail: str = "warn", name: str = "vertices") -> Tensor:
    r"""Check that points lie on the zero set ``f(·, t) = 0``, to a tolerance relative to ``|∇f|`` and the mesh size.

    The distance of a point to the zero set is estimated by the first-order (eq-11) step length
    ``|f| / |∇f|``; a point is *off* the surface when ``|f| > rtol · h · |∇f|``, with ``h = mesh_size``. So
    the test does not change when ``f`` is multiplied by a constant or when space and the mesh are scaled
    together. A point where ``∇f = 0`` and ``f ≠ 0`` (outside every blob's support) or where ``f`` or ``∇f``
    is not finite is off.

    Args:
        field: the field ``f(x, t)``.
        vertices: ``(V, D)`` points.
        t: time, float or 0-dim tensor.
        mesh_size: the length ``h`` the tolerance is relative to, e.g. the mesh's mean edge length (what
            :class:`~torchsurf.tracking.SurfaceTracker` passes); default: the bounding-box diagonal of
            ``vertices`` (0 for a single point, then only exact zeros pass).
        rtol: tolerance as a fraction of ``h`` (default 0.1: a tenth of an edge; marching-cubes vertices
            before any projection are within about that).
        on_fail: ``"warn"`` (an :class:`OffSurfaceWarning` naming the count and the largest distance),
            ``"raise"`` (``ValueError``) or ``"ignore"`` (only return the mask).
        name: the argument name used in the message.

    Returns:
        ``(V,)`` bool, True where the point is off the surface (on ``vertices``' device).

    Raises:
        ValueError: some point is off and ``on_fail="raise"``; bad shapes, ``rtol`` not ``>= 0``,
            ``mesh_size`` negative or not finite, unknown ``on_fail``.
        TypeError: ``vertices`` not a floating tensor.

    Example:
        >>> import torch, torchsurf as ts
        >>> from torchsurf.mesh.projection import check_on_surface
        >>> field = ts.BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0)
        >>> v, f = ts.from_field(field, 0.0, resolution=8)
        >>> bool(check_on_surface(field, v, 0.0).any())
        False
        >>> bool(check_on_surface(field, 1.5 * v, 0.0, on_fail="ignore").all())  # scaled: all off
        True
    """
    x = check_points(vertices, name)
    if on_fail not in ("warn", "raise", "ignore"):
        raise ValueError(f"on_fail must be 'warn', 'raise' or 'ignore', got {on_fail!r}")
    if isinstance(rtol, bool) or not isinstance(rtol, (int, float)) or not (0.0 <= float(rtol) < float("inf")):
        raise ValueError(f"rtol must be a finite number >= 0, got {rtol!r}")
    with torch.no_grad():
        x = x.detach()
        if mesh_size is None:
            h = float(torch.linalg.vector_norm(x.max(0).values - x.min(0).values))
        else:
            h = float(mesh_size)
            if not (0.0 <= h < float("inf")):
                raise ValueError(f"mesh_size must be a finite number >= 0, got {mesh_size!r}")
        tt = as_time(t, x)
        check_field_time(field, tt)
        f, g = field_value_and_grad(field, x, tt)
        gn = torch.linalg.vector_norm(g, dim=-1)
        off = ~(f.abs() <= float(rtol) * h * gn)  # NaN compares False: off
        n = int(off.sum())
        if n and on_fail != "ignore":
            dist = torch.where(gn > 0, f.abs() / torch.where(gn > 0, gn, torch.ones_like(gn)),
                               torch.full_like(gn, float("inf")))
            worst = float(dist[off].max())
            msg = (f"{name}: {n} of {x.shape[0]} points are off the surface f(x, t) = 0 at t = {float(tt):.6g} "
                   f"(|f|/|∇f| > {rtol} × {h:.3g}; largest {worst:.3g}). Are they for this field and this time? "
                   f"Project them first (torchsurf.project) or extract the mesh with torchsurf.from_field.")
            if on_fail == "raise":
                raise ValueError(msg)
            warnings.warn(msg, OffSurfaceWarning, stacklevel=2)
    return off
