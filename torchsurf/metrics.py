"""Metrics shared by experiments, benchmarks and learning code: velocity error, vertex error, mesh quality.

Every function is a plain tensor function (differentiable where it makes sense) with the dtype and device
of its inputs.
"""
from __future__ import annotations

import math
from typing import Dict

import torch
from torch import Tensor

from .mesh.quality import triangle_angles

__all__ = ["velocity_error", "vertex_error", "error_summary", "mesh_quality", "bbox_diagonal"]


def velocity_error(v: Tensor, v_ref: Tensor, floor: float = 1e-12) -> Tensor:
    """Relative velocity error ``|v − v_ref| / |v_ref|`` per point.

    Points whose reference speed is at most ``floor`` × the largest reference speed (where a relative error
    means nothing) get NaN, so that ``nanmedian`` / ``nanquantile`` leave them out instead of being swamped.

    Args:
        v: velocities ``(N, D)``.
        v_ref: reference velocities ``(N, D)``.
        floor: relative speed below which a point is left out.

    Returns:
        ``(N,)``.

    Example:
        >>> import torch
        >>> from torchsurf.metrics import velocity_error
        >>> velocity_error(torch.tensor([[1.0, 0.1], [0.0, 0.0]]), torch.tensor([[1.0, 0.0], [0.0, 0.0]]))
        tensor([0.1000,    nan])
    """
    if v.shape != v_ref.shape:
        raise ValueError(f"v and v_ref must have the same shape (N, D), got {tuple(v.shape)} and {tuple(v_ref.shape)}")
    n = torch.linalg.vector_norm(v_ref, dim=-1)
    ok = n > floor * n.max().clamp_min(torch.finfo(n.dtype).tiny) if n.numel() else n > 0
    err = torch.linalg.vector_norm(v - v_ref, dim=-1) / torch.where(ok, n, torch.ones_like(n))
    return torch.where(ok, err, torch.full_like(err, float("nan")))


def vertex_error(tracked: Tensor, exact: Tensor) -> Tensor:
    """``|tracked − exact|`` per vertex, ``(V, D), (V, D) -> (V,)`` (e.g. ``exact`` from a field's
    ``material_position``)."""
    if tracked.shape != exact.shape:
        raise ValueError(f"tracked and exact must have the same shape (V, D), got {tuple(tracked.shape)} and "
                         f"{tuple(exact.shape)}")
    return torch.linalg.vector_norm(tracked - exact, dim=-1)


def error_summary(err: Tensor, prefix: str = "", scale: float = 1.0) -> Dict[str, float]:
    """Mean, median, 90th percentile and maximum of ``err`` ``(N,)`` (NaN entries left out), each divided by
    ``scale``, as floats keyed ``{prefix}mean`` … ``{prefix}max``; NaN where no entry is finite. The median
    and percentile interpolate linearly between order statistics (``torch.quantile``).

    Example:
        >>> import torch
        >>> from torchsurf.metrics import error_summary
        >>> error_summary(torch.tensor([1.0, 2.0, 3.0, float("nan")]), "e_")
        {'e_mean': 2.0, 'e_median': 2.0, 'e_p90': 2.8, 'e_max': 3.0}
    """
    e = err.detach().flatten()
    e = e[~torch.isnan(e)].double()
    if not e.numel():
        nan = float("nan")
        return {f"{prefix}mean": nan, f"{prefix}median": nan, f"{prefix}p90": nan, f"{prefix}max": nan}
    q = torch.quantile(e, torch.tensor([0.5, 0.9], dtype=e.dtype, device=e.device))
    vals = [float(e.mean()), float(q[0]), float(q[1]), float(e.max())]
    return {f"{prefix}{k}": val / scale for k, val in zip(("mean", "median", "p90", "max"), vals)}


def bbox_diagonal(vertices: Tensor) -> float:
    """Length of the diagonal of the bounding box of ``vertices`` ``(V, D)``."""
    return float(torch.linalg.vector_norm(vertices.max(0).values - vertices.min(0).values))


def mesh_quality(vertices: Tensor, faces: Tensor) -> Dict[str, float]:
    """Quality summary of a triangle mesh: ``min_angle_deg``, ``fraction_below_10deg``,
    ``fraction_below_20deg`` (of the triangles whose smallest angle is below that), and
    ``edge_length_spread`` (variance / mean² of the edge lengths).

    Args:
        vertices: ``(V, 3)``.
        faces: ``(F, 3)`` long.

    Example:
        >>> import torch
        >>> from torchsurf.metrics import mesh_quality
        >>> v = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]])
        >>> round(mesh_quality(v, torch.tensor([[0, 1, 2]]))["min_angle_deg"], 4)
        45.0
    """
    with torch.no_grad():
        ang = triangle_angles(vertices, faces).min(-1).values
        e = vertices[faces.roll(-1, dims=1)] - vertices[faces]
        length = torch.linalg.vector_norm(e, dim=-1).flatten()
        spread = float(length.var(unbiased=False) / length.mean().square()) if length.numel() else float("nan")
        return {"min_angle_deg": math.degrees(float(ang.min())),
                "fraction_below_10deg": float((ang < math.radians(10)).double().mean()),
                "fraction_below_20deg": float((ang < math.radians(20)).double().mean()),
                "edge_length_spread": spread}
