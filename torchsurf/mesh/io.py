"""Mesh I/O: PLY in float64 with per-vertex colours and attributes (velocity, error, …); other formats
through trimesh.

PLY files are written here, not by trimesh, because trimesh's PLY exporter stores positions as float32
(a round trip then moves vertices by about 1e-8 relative); here positions and attributes are ``double``
properties, so a round trip is exact. Reading goes through trimesh's PLY parser.
"""
from __future__ import annotations

import os
from typing import Dict, NamedTuple, Optional

import numpy as np
import torch
import trimesh
from torch import Tensor

from .topology import validate_faces, validate_vertices

__all__ = ["save_mesh", "load_mesh", "to_trimesh", "LoadedMesh"]

#: PLY property names of the attributes :func:`save_mesh` knows by name (``velocity`` has three columns).
VELOCITY_NAMES = ("vx", "vy", "vz")
COLOR_NAMES = ("red", "green", "blue", "alpha")
_RESERVED = {"x", "y", "z", *VELOCITY_NAMES, *COLOR_NAMES}


class LoadedMesh(NamedTuple):
    """What :func:`load_mesh` returns.

    Attributes:
        vertices: ``(V, 3)``. faces: ``(F, 3)`` long. colors: ``(V, 4)`` RGBA in ``[0, 1]`` or ``None``.
        attributes: per-vertex attributes by name: ``"velocity"`` ``(V, 3)`` (from ``vx, vy, vz``),
            ``"error"`` ``(V,)`` and any other scalar vertex property of the file, ``(V,)``.
    """

    vertices: Tensor
    faces: Tensor
    colors: Optional[Tensor]
    attributes: Dict[str, Tensor]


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


def _attribute(value: object, name: str, V: int, columns: Optional[int]) -> np.ndarray:
    """A per-vertex attribute as float64 ``(V,)`` (``columns`` None) or ``(V, columns)``."""
    if not isinstance(value, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(value).__name__}")
    want = (V,) if columns is None else (V, columns)
    if tuple(value.shape) != want:
        shape = "(V,)" if columns is None else f"(V, {columns})"
        raise ValueError(f"{name} must have shape {shape} = {want}, got {tuple(value.shape)}")
    if not (value.is_floating_point() or value.dtype in (torch.int8, torch.int16, torch.int32, torch.int64, torch.uint8)):
        raise TypeError(f"{name} must be a real tensor, got {value.dtype}")
    return value.detach().cpu().double().numpy()


def to_trimesh(vertices: Tensor, faces: Tensor, colors: Optional[Tensor] = None) -> trimesh.Trimesh:
    """A :class:`trimesh.Trimesh` of a 3D triangle mesh (no processing: vertex order is kept).

    Args:
        vertices: ``(V, 3)``. faces: ``(F, 3)`` integer.
        colors: ``(V, 3)``/``(V, 4)``, floats in ``[0, 1]`` or integers in ``[0, 255]``.

    Example:
        >>> import torch, torchsurf as ts
        >>> m = ts.mesh.to_trimesh(*ts.icosphere(0))
        >>> m.vertices.shape, m.faces.shape
        ((12, 3), (20, 3))
    """
    vertices = validate_vertices(vertices)
    if vertices.shape[-1] != 3:
        raise ValueError(f"only 3D triangle meshes can be converted, got vertices of shape {tuple(vertices.shape)}")
    f = validate_faces(faces, vertices.shape[0], dim=3)
    vc = _colors_uint8(colors, vertices.shape[0]) if colors is not None else None
    return trimesh.Trimesh(vertices.detach().cpu().double().numpy(), f, vertex_colors=vc, process=False)


def _write_ply(path: str, vertices: np.ndarray, faces: np.ndarray, colors: Optional[np.ndarray],
               columns: Dict[str, np.ndarray]) -> None:
    """Binary little-endian PLY: double x y z, uchar red green blue alpha, double attributes; int32 faces."""
    V = vertices.shape[0]
    fields = [(n, "<f8") for n in ("x", "y", "z")]
    if colors is not None:
        fields += [(n, "u1") for n in COLOR_NAMES]
    fields += [(n, "<f8") for n in columns]
    data = np.empty(V, dtype=fields)
    for i, n in enumerate("xyz"):
        data[n] = vertices[:, i]
    if colors is not None:
        rgba = colors if colors.shape[1] == 4 else np.concatenate([colors, np.full((V, 1), 255, np.uint8)], 1)
        for i, n in enumerate(COLOR_NAMES):
            data[n] = rgba[:, i]
    for n, col in columns.items():
        data[n] = col
    face_data = np.empty(faces.shape[0], dtype=[("n", "u1"), ("idx", "<i4", (3,))])
    face_data["n"] = 3
    face_data["idx"] = faces
    ply_type = {"<f8": "double", "u1": "uchar"}
    header = ["ply", "format binary_little_endian 1.0", "comment written by torchsurf", f"element vertex {V}"]
    header += [f"property {ply_type[t]} {n}" for n, t in fields]
    header += [f"element face {faces.shape[0]}", "property list uchar int vertex_indices", "end_header"]
    with open(path, "wb") as fh:
        fh.write(("\n".join(header) + "\n").encode("ascii"))
        fh.write(data.tobytes())
        fh.write(face_data.tobytes())


def save_mesh(path: str, vertices: Tensor, faces: Tensor, colors: Optional[Tensor] = None,
              velocity: Optional[Tensor] = None, error: Optional[Tensor] = None,
              attributes: Optional[Dict[str, Tensor]] = None) -> None:
    """Write a triangle mesh; ``.ply`` keeps float64 positions, per-vertex colours and attributes exactly.

    Other extensions go through :meth:`trimesh.Trimesh.export` (positions only, at the format's precision).

    Args:
        path: output file, e.g. ``"mesh.ply"``.
        vertices: ``(V, 3)``.
        faces: ``(F, 3)`` integer.
        colors: optional ``(V, 3)``/``(V, 4)``: floats in ``[0, 1]`` or integers in ``[0, 255]`` (stored as
            8-bit ``red green blue alpha``).
        velocity: optional ``(V, 3)``, stored as the double properties ``vx vy vz``.
        error: optional ``(V,)``, stored as the double property ``error``.
        attributes: optional further scalar attributes ``{name: (V,)}``, stored as double properties.

    Raises:
        ValueError / TypeError: invalid mesh (see :class:`~torchsurf.mesh.MeshTopology`), colours or
            attributes; attributes given for a format other than PLY.

    Example:
        >>> import torch, torchsurf as ts
        >>> v, f = ts.icosphere(0, dtype=torch.float64)
        >>> ts.save_mesh("/tmp/ico.ply", v, f, colors=torch.rand(12, 3), velocity=torch.randn(12, 3, dtype=torch.float64))
    """
    vertices = validate_vertices(vertices)
    if vertices.shape[-1] != 3:
        raise ValueError(f"only 3D triangle meshes can be saved, got vertices of shape {tuple(vertices.shape)}")
    V = vertices.shape[0]
    f = validate_faces(faces, V, dim=3)
    vc = _colors_uint8(colors, V) if colors is not None else None
    columns: Dict[str, np.ndarray] = {}
    if velocity is not None:
        vel = _attribute(velocity, "velocity", V, 3)
        columns.update({n: vel[:, i] for i, n in enumerate(VELOCITY_NAMES)})
    if error is not None:
        columns["error"] = _attribute(error, "error", V, None)
    for name, value in (attributes or {}).items():
        if not isinstance(name, str) or not name.isidentifier() or name in _RESERVED or name in columns:
            raise ValueError(f"attribute name {name!r} must be an identifier other than {sorted(_RESERVED | set(columns))}")
        columns[name] = _attribute(value, f"attributes[{name!r}]", V, None)
    if os.fspath(path).lower().endswith(".ply"):
        _write_ply(os.fspath(path), vertices.detach().cpu().double().numpy(), f, vc, columns)
        return
    if columns:
        raise ValueError(f"velocity, error and attributes can only be written to .ply files, got {path!r}")
    trimesh.Trimesh(vertices.detach().cpu().double().numpy(), f, vertex_colors=vc, process=False).export(path)


def load_mesh(path: str, dtype: Optional[torch.dtype] = None, device=None) -> LoadedMesh:
    """Read a triangle mesh without reordering vertices, with the vertex attributes :func:`save_mesh` wrote.

    Args:
        path: a mesh file (PLY, OBJ, … as trimesh reads them).
        dtype: of the vertices, colours and attributes; default ``torch.get_default_dtype()``.
        device: of every returned tensor.

    Returns:
        :class:`LoadedMesh` ``(vertices (V, 3), faces (F, 3) long, colors, attributes)``: ``colors`` is
        ``(V, 4)`` float RGBA in ``[0, 1]`` when the file has per-vertex colours, else ``None``;
        ``attributes`` maps ``"velocity"`` to ``(V, 3)`` (PLY ``vx vy vz``) and every other scalar vertex
        property of a PLY file (``"error"``, …) to ``(V,)``; empty for other formats.

    Example:
        >>> import torch, torchsurf as ts
        >>> v, f = ts.icosphere(0, dtype=torch.float64)
        >>> ts.save_mesh("/tmp/ico.ply", v, f, colors=torch.rand(12, 3), error=torch.arange(12.0))
        >>> m = ts.load_mesh("/tmp/ico.ply", dtype=torch.float64)
        >>> torch.equal(m.vertices, v), m.colors.shape, m.attributes["error"][:3]
        (True, torch.Size([12, 4]), tensor([0., 1., 2.], dtype=torch.float64))
    """
    m = trimesh.load(path, process=False, force="mesh")
    dtype = dtype or torch.get_default_dtype()
    v = torch.as_tensor(np.ascontiguousarray(m.vertices), device=device).to(dtype)
    f = torch.as_tensor(np.asarray(m.faces, dtype=np.int64), device=device)
    colors = None
    if m.visual.kind == "vertex":
        colors = torch.as_tensor(np.asarray(m.visual.vertex_colors), device=device).to(dtype) / 255.0
    attributes: Dict[str, Tensor] = {}
    raw = m.metadata.get("_ply_raw", {}).get("vertex", {}).get("data")
    names = getattr(getattr(raw, "dtype", None), "names", None) or ()
    as_t = lambda a: torch.as_tensor(np.ascontiguousarray(a), device=device).to(dtype)  # noqa: E731
    if all(n in names for n in VELOCITY_NAMES):
        attributes["velocity"] = as_t(np.stack([raw[n] for n in VELOCITY_NAMES], axis=-1))
    for n in names:
        if n not in _RESERVED and raw[n].ndim == 1:
            attributes[n] = as_t(raw[n])
    return LoadedMesh(v, f, colors, attributes)
