"""Mesh-quality measures (differentiable): triangle angles, edge-length statistics."""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["triangle_angles", "min_triangle_angle"]


def triangle_angles(vertices: Tensor, faces: Tensor) -> Tensor:
    """Interior angles (radians) of every triangle: ``(F, 3)``, column ``k`` at vertex ``faces[:, k]``.

    Example:
        >>> import torch
        >>> from torchsurf.mesh import triangle_angles
        >>> v = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]])
        >>> torch.rad2deg(triangle_angles(v, torch.tensor([[0, 1, 2]])))
        tensor([[90., 45., 45.]])
    """
    p = vertices[faces]  # (F, 3, 3)
    a = p.roll(-1, dims=1) - p  # to the next corner
    b = p.roll(1, dims=1) - p  # to the previous corner
    cos = (a * b).sum(-1)
    sin = torch.linalg.vector_norm(torch.linalg.cross(a, b, dim=-1), dim=-1)
    return torch.atan2(sin, cos)


def min_triangle_angle(vertices: Tensor, faces: Tensor) -> Tensor:
    """Smallest interior angle over the mesh (radians), a 0-dim tensor."""
    return triangle_angles(vertices, faces).min()
