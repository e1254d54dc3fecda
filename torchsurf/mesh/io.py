"""Mesh I/O through trimesh: PLY (or any format trimesh writes) with per-vertex colours."""
from __future__ import annotations

from typing import Optional, Tuple

import numpy as np
import torch
import trimesh
from torch import Tensor

from .topology import validate_faces, validate_vertices

__all__ = ["save_mesh", "load_mesh", "to_trimesh"]


def _colors_uint8(colors: Tensor, V: int) -> np.ndarray:
    if not isinstance(colors, Tensor):
        raise TypeError(f"colors must be a torch.Tensor, got {type(colors).__name__}")
    if colors.dim() != 2 or colors.shape[0] != V or colors.shape[1] not in (3, 4):
        raise ValueError(f"colors must have shape (V, 3) or (V, 4) with V = {V}, got {tuple(colors.shape)}")
    c = colors.detach().cpu()
    if c.is_floating_point():
        if not bool(torch.isfinite(c).all()) or float(c.min()) < 0.0 or float(c.max()) > 1.0:
            raise ValueError("floating colors must be finite and in [0, 1]")
        c = (c * 255.0).round()
    elif c.dtype != torch.uint8:
        if int(c.min()) < 0 or int(c.max()) > 255:
            raise ValueError("integer colors must be in [0, 255]")
    return c.numpy().astype(np.uint8)


def to_trimesh(vertices: Tensor, faces: Tensor, colors: Optional[Tensor] = None) -> trimesh.Trimesh:
    """A :class:`trimesh.Trimesh` of a 3D triangle mesh (no processing: vertex order is kept).

    ``colors``: ``(V, 3)``/``(V, 4)``, floats in ``[0, 1]`` or integers in ``[0, 255]``.
    """
    vertices = validate_vertices(vertices)
    if vertices.shape[-1] != 3:
        raise ValueError(f"only 3D triangle meshes can be converted, got vertices of shape {tuple(vertices.shape)}")
    f = validate_faces(faces, vertices.shape[0])
    if f.shape[1] != 3:
        raise ValueError(f"faces must be triangles (F, 3), got {tuple(faces.shape)}")
    vc = _colors_uint8(colors, vertices.shape[0]) if colors is not None else None
    return trimesh.Trimesh(vertices.detach().cpu().double().numpy(), f, vertex_colors=vc, process=False)


def save_mesh(path: str, vertices: Tensor, faces: Tensor, colors: Optional[Tensor] = None) -> None:
    """Write a triangle mesh (format from the file extension; ``.ply`` keeps per-vertex colours).

    Args:
        path: output file, e.g. ``"mesh.ply"``.
        vertices: ``(V, 3)``; faces: ``(F, 3)``; colors: optional ``(V, 3)``/``(V, 4)`` in ``[0, 1]`` (float)
            or ``[0, 255]`` (integer).

    Raises:
        ValueError / TypeError: invalid mesh or colours (see :class:`~torchsurf.mesh.MeshTopology`).

    Example:
        >>> v, f = icosphere(0)
        >>> save_mesh("/tmp/ico.ply", v, f, colors=torch.rand(12, 3))
    """
    to_trimesh(vertices, faces, colors).export(path)


def load_mesh(path: str, dtype: Optional[torch.dtype] = None, device=None) -> Tuple[Tensor, Tensor, Optional[Tensor]]:
    """Read a triangle mesh without reordering vertices.

    Returns:
        ``(vertices (V, 3), faces (F, 3) long, colors)``; ``colors`` is ``(V, 4)`` float RGBA in ``[0, 1]``
        when the file has per-vertex colours, else ``None``.

    Example:
        >>> save_mesh("/tmp/ico.ply", *icosphere(0), colors=torch.rand(12, 3))
        >>> v, f, c = load_mesh("/tmp/ico.ply")
        >>> v.shape, c.shape
        (torch.Size([12, 3]), torch.Size([12, 4]))
    """
    m = trimesh.load(path, process=False, force="mesh")
    dtype = dtype or torch.get_default_dtype()
    v = torch.as_tensor(np.asarray(m.vertices), dtype=dtype, device=device)
    f = torch.as_tensor(np.asarray(m.faces, dtype=np.int64), device=device)
    colors = None
    if m.visual.kind == "vertex":
        colors = torch.as_tensor(np.asarray(m.visual.vertex_colors), device=device).to(dtype) / 255.0
    return v, f, colors
