"""Meshes on the zero set of a field: marching cubes / contours (scikit-image) then eq-11 projection; icospheres."""
from __future__ import annotations

from typing import Optional, Sequence, Tuple

import numpy as np
import torch
import trimesh
from skimage import measure
from torch import Tensor

from .._checks import as_time, check_field_output, check_tensor, strict_options
from ..fields.base import Field, field_dim
from .projection import project

__all__ = ["from_field", "field_bounds", "icosphere"]


def field_bounds(field: Field, t: Tensor | float = 0.0) -> Optional[Tensor]:
    """The box ``(2, D)`` (min row, max row) of ``field.bounds(t)`` (see
    :meth:`~torchsurf.fields.ImplicitField.bounds`), or ``None`` when the field has no bounds (a plain
    callable, or a field whose ``bounds`` raises ``NotImplementedError``).

    Example:
        >>> import torch, torchsurf as ts
        >>> ts.mesh.field_bounds(ts.BlobField(torch.zeros(1, 2), radii=1.0))
        tensor([[-1., -1.],
                [ 1.,  1.]])
        >>> ts.mesh.field_bounds(lambda x, t: 1 - (x * x).sum(-1)) is None
        True
    """
    fn = getattr(field, "bounds", None)
    if not callable(fn):
        return None
    try:
        lo, hi = fn(t)
    except NotImplementedError:
        return None
    return torch.stack([lo, hi]).detach()


def _grid_values(field: Field, axes: Sequence[Tensor], t: Tensor, chunk: int = 1 << 16) -> np.ndarray:
    own = getattr(field, "grid_values", None)
    if callable(own):  # blob fields scatter their particles onto the grid: no work at empty nodes
        vals = own(axes, t)
        if not isinstance(vals, Tensor) or tuple(vals.shape) != tuple(int(a.shape[0]) for a in axes):
            raise ValueError(f"field.grid_values must return the grid's shape {[int(a.shape[0]) for a in axes]}, "
                             f"got {getattr(vals, 'shape', type(vals).__name__)}")
        return vals.detach().cpu().to(torch.float64).numpy()  # numpy has no bfloat16
    grids = torch.meshgrid(*axes, indexing="ij")
    pts = torch.stack([g.reshape(-1) for g in grids], dim=-1)
    with torch.no_grad():
        vals = torch.cat([check_field_output(field(pts[i:i + chunk], t), pts[i:i + chunk])
                          for i in range(0, pts.shape[0], chunk)])
    return vals.reshape(grids[0].shape).cpu().to(torch.float64).numpy()


@strict_options
def from_field(field: Field, t: Tensor | float = 0.0, resolution: int = 64, bounds: Optional[Tensor] = None,
               project_iterations: int = 5, dim: Optional[int] = None, dtype: Optional[torch.dtype] = None,
               device=None) -> Tuple[Tensor, Tensor]:
    r"""Mesh the zero set ``f(·, t) = 0``: marching cubes (3D) or contours (2D), then eq-11 projection.

    The field is sampled on a regular grid of ``resolution`` cells per axis over ``bounds`` (padded by one
    cell; a field with a ``grid_values(axes, t)`` method, e.g. :meth:`~torchsurf.fields.BlobField.grid_values`,
    samples the grid itself), the zero level is extracted with :func:`skimage.measure.marching_cubes` (3D; faces oriented
    with normals pointing out of the positive inside) or :func:`skimage.measure.find_contours` (2D; one
    closed or open polyline per component), the mesh is cleaned with trimesh (merged duplicate vertices,
    degenerate and duplicate faces removed) and every vertex is moved onto the surface by
    :func:`~torchsurf.mesh.project`.

    Args:
        field: a field ``f(x, t)``.
        t: time.
        resolution: grid cells per axis, ``>= 2``.
        bounds: box ``(2, D)`` (min row, max row). Optional for fields with a ``bounds(t)`` method
            (:class:`~torchsurf.fields.BlobField`, a :class:`~torchsurf.fields.RigidMotion` of one, …; see
            :func:`field_bounds`), required for plain callables.
        project_iterations: eq-11 iterations applied to the extracted vertices (0: raw marching-cubes output).
        dim: spatial dimension when neither the field nor ``bounds`` tells it.
        dtype, device: of the output vertices; default the bounds' (blob fields: the centres') dtype/device.

    Returns:
        ``(vertices, faces)``: ``(V, D)`` floating and ``(F, 3)`` long triangles (3D) or ``(E, 2)`` long
        segments (2D).

    Raises:
        ValueError: no bounds for a field without ``bounds(t)``; bad bounds; ``resolution < 2``; no zero
            crossing inside the box; a field that does not return shape ``(N,)`` for points ``(N, D)``.
        TypeError: a field that does not return a floating tensor.

    Example:
        >>> import torch
        >>> from torchsurf import BlobField, from_field
        >>> field = BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0)
        >>> v, f = from_field(field, 0.0, resolution=16)
        >>> v.shape[1], f.shape[1]
        (3, 3)
    """
    if not isinstance(resolution, int) or resolution < 2:
        raise ValueError(f"resolution must be an int >= 2, got {resolution!r}")
    if bounds is None:
        bounds = field_bounds(field, t)
        if bounds is None:
            raise ValueError(f"bounds (2, D) are required for a field without a bounds(t) method (got "
                             f"{type(field).__name__}): pass a box holding the zero set, e.g. "
                             f"bounds=torch.tensor([[-1.0, -1, -1], [1, 1, 1]])")
    bounds = check_tensor(bounds, "bounds")
    D = field_dim(field) or dim or (bounds.shape[-1] if bounds.dim() == 2 else None)
    if bounds.dim() != 2 or bounds.shape[0] != 2 or bounds.shape[1] not in (2, 3) or (D is not None and bounds.shape[1] != D):
        raise ValueError(f"bounds must have shape (2, D) with D = {D if D else '2 or 3'}, got {tuple(bounds.shape)}")
    if not bounds.is_floating_point():
        bounds = bounds.to(torch.get_default_dtype())
    if not bool(torch.isfinite(bounds).all()) or not bool((bounds[1] > bounds[0]).all()):
        raise ValueError(f"bounds must be finite with max > min on every axis, got {bounds.tolist()}")
    D = bounds.shape[1]
    dtype = dtype or bounds.dtype
    device = device or bounds.device
    lo, hi = bounds[0].to(dtype=dtype, device=device), bounds[1].to(dtype=dtype, device=device)
    spacing = (hi - lo) / resolution
    lo, hi = lo - spacing, hi + spacing  # one padding cell: the zero set never touches the box
    n = resolution + 3
    axes = [torch.linspace(float(lo[i]), float(hi[i]), n, dtype=dtype, device=device) for i in range(D)]
    spacing_np = tuple(float(a[1] - a[0]) for a in axes)
    tt = as_time(t, lo)
    vol = _grid_values(field, axes, tt)
    if not (vol.min() < 0.0 < vol.max()):
        raise ValueError(f"the field has no zero crossing inside bounds {bounds.tolist()} at t={float(tt)} "
                         f"(values in [{vol.min():.3g}, {vol.max():.3g}])")
    origin = lo.detach().cpu().to(torch.float64).numpy()
    if D == 3:
        verts, faces, _, _ = measure.marching_cubes(vol, level=0.0, spacing=spacing_np, gradient_direction="ascent")
        mesh = trimesh.Trimesh(verts.astype(np.float64) + origin, faces, process=True)  # merge duplicate vertices
        mesh.update_faces(mesh.nondegenerate_faces())
        mesh.update_faces(mesh.unique_faces())
        mesh.remove_unreferenced_vertices()
        verts_np, faces_np = np.asarray(mesh.vertices), np.asarray(mesh.faces, dtype=np.int64)
    else:
        contours = measure.find_contours(vol, level=0.0)
        vs, segs, offset = [], [], 0
        for c in contours:
            closed = c.shape[0] > 2 and np.allclose(c[0], c[-1])
            pts = c[:-1] if closed else c
            # drop consecutive duplicates (contours through grid nodes)
            keep = np.ones(pts.shape[0], dtype=bool)
            keep[1:] = np.any(np.abs(np.diff(pts, axis=0)) > 1e-12, axis=1)
            pts = pts[keep]
            m = pts.shape[0]
            if m < 2:
                continue
            idx = np.arange(m) + offset
            seg = np.stack([idx[:-1], idx[1:]], axis=1)
            if closed and m > 2:
                seg = np.concatenate([seg, [[idx[-1], idx[0]]]])
            vs.append(pts * np.asarray(spacing_np) + origin)
            segs.append(seg)
            offset += m
        verts_np, faces_np = np.concatenate(vs), np.concatenate(segs).astype(np.int64)
    vertices = torch.as_tensor(verts_np, dtype=dtype, device=device)
    faces_t = torch.as_tensor(faces_np, dtype=torch.long, device=device)
    if project_iterations:
        with torch.no_grad():
            vertices = project(field, vertices, tt, iterations=project_iterations, max_step=2.0 * max(spacing_np))
    return vertices, faces_t


@strict_options
def icosphere(subdivisions: int = 2, radius: float = 1.0, center: Optional[Sequence[float] | Tensor] = None,
              dtype: Optional[torch.dtype] = None, device=None) -> Tuple[Tensor, Tensor]:
    """A geodesic sphere (:func:`trimesh.creation.icosphere`): ``(vertices (V, 3), faces (F, 3))``.

    Args:
        subdivisions: subdivisions of the icosahedron (0 → 12 vertices, 1 → 42, 2 → 162, 3 → 642).
        radius: sphere radius, positive.
        center: ``(3,)`` centre, default the origin.
        dtype, device: of the vertices (default dtype: ``torch.get_default_dtype()``).

    Returns:
        vertices ``(V, 3)``, faces ``(F, 3)`` long, outward orientation.

    Example:
        >>> from torchsurf import icosphere
        >>> v, f = icosphere(1, radius=2.0)
        >>> v.shape, f.shape
        (torch.Size([42, 3]), torch.Size([80, 3]))
    """
    if not isinstance(subdivisions, int) or subdivisions < 0:
        raise ValueError(f"subdivisions must be a non-negative int, got {subdivisions!r}")
    if not float(radius) > 0:
        raise ValueError(f"radius must be positive, got {radius!r}")
    m = trimesh.creation.icosphere(subdivisions=subdivisions, radius=float(radius))
    dtype = dtype or torch.get_default_dtype()
    v = torch.as_tensor(np.asarray(m.vertices), dtype=dtype, device=device)
    if center is not None:
        c = torch.as_tensor(center, dtype=dtype, device=device)
        if c.shape != (3,):
            raise ValueError(f"center must have shape (3,), got {tuple(c.shape)}")
        v = v + c
    return v, torch.as_tensor(np.asarray(m.faces), dtype=torch.long, device=device)
