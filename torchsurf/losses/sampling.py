"""Area-weighted random points on a triangle mesh (length-weighted on a polyline), differentiable."""
from __future__ import annotations

from typing import Optional, Tuple, Union

import torch
from torch import Tensor

from .._checks import strict_options
from ._common import check_faces, check_point_batch

__all__ = ["sample_points_on_mesh", "face_areas"]


def _check_mesh(vertices: object, faces: object, vname: str, fname: str) -> Tuple[Tensor, bool, Tensor]:
    v3, batched = check_point_batch(vertices, vname, dims=(2, 3))
    f = check_faces(faces, v3.shape[1], fname, dim=v3.shape[-1])
    return v3, batched, f.to(v3.device)


@strict_options
def face_areas(vertices: Tensor, faces: Tensor) -> Tensor:
    """Triangle areas ``(..., F)`` (or segment lengths for ``(F, 2)`` faces) of ``vertices`` ``(..., V, D)``.

    No input checks (inner helper); differentiable.

    Example:
        >>> import torch
        >>> from torchsurf.losses import face_areas
        >>> face_areas(torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]]), torch.tensor([[0, 1, 2]]))
        tensor([0.5000])
    """
    p = vertices[..., faces, :]  # (..., F, k, D)
    if faces.shape[1] == 2:
        d = p[..., 1, :] - p[..., 0, :]
        return torch.linalg.vector_norm(d, dim=-1)
    n = torch.linalg.cross(p[..., 1, :] - p[..., 0, :], p[..., 2, :] - p[..., 0, :], dim=-1)
    return 0.5 * torch.linalg.vector_norm(n, dim=-1)


@strict_options
def sample_points_on_mesh(vertices: Tensor, faces: Tensor, n: int, generator: Optional[torch.Generator] = None,
                          return_faces: bool = False) -> Union[Tensor, Tuple[Tensor, Tensor, Tensor]]:
    r"""``n`` random points on the surface of a mesh, uniform with respect to area.

    A face is drawn with probability proportional to its area (segment: its length; the areas are detached),
    then a uniform point inside it: barycentric weights ``(1 − √r₁, √r₁ (1 − r₂), √r₁ r₂)`` for triangles,
    ``(1 − r, r)`` for segments, ``r`` uniform on ``[0, 1)``. The points are those fixed combinations of the
    vertices, so they are differentiable with respect to ``vertices``.

    Args:
        vertices: ``(V, 3)`` (triangles) or ``(V, D)`` (segments), or batched ``(B, V, D)`` sharing ``faces``
            (each mesh of the batch is sampled independently, with its own areas).
        faces: ``(F, 3)`` triangles or ``(F, 2)`` segments, integer, indices in ``[0, V)``.
        n: number of points, ``>= 1``.
        generator: optional ``torch.Generator`` on the vertices' device; the same seed gives the same points.
        return_faces: also return the face index ``(..., n)`` and barycentric weights ``(..., n, k)``.

    Returns:
        points ``(n, D)`` (``(B, n, D)`` batched), and with ``return_faces`` ``(points, face_index, weights)``.

    Raises:
        ValueError: bad shapes or indices, non-finite vertices, ``n < 1``, a mesh of zero total area.
        TypeError: non-tensor inputs, non-floating vertices, non-integer faces.

    Example:
        >>> import torch
        >>> from torchsurf.losses import sample_points_on_mesh
        >>> v = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]])
        >>> p = sample_points_on_mesh(v, torch.tensor([[0, 1, 2]]), 100, generator=torch.Generator().manual_seed(0))
        >>> p.shape, bool((p[:, 0] + p[:, 1] <= 1).all())
        (torch.Size([100, 3]), True)
    """
    v3, batched, f = _check_mesh(vertices, faces, "vertices", "faces")
    if isinstance(n, bool) or not isinstance(n, int) or n < 1:
        raise ValueError(f"n must be a positive int, got {n!r}")
    if generator is not None and not isinstance(generator, torch.Generator):
        raise TypeError(f"generator must be a torch.Generator or None, got {type(generator).__name__}")
    B, D = v3.shape[0], v3.shape[-1]
    k = f.shape[1]
    with torch.no_grad():
        areas = face_areas(v3.detach(), f)  # (B, F)
        total = areas.sum(-1)
        if not bool((total > 0).all()):
            raise ValueError("vertices/faces: the mesh has zero total area (length), nothing to sample")
        face_idx = torch.multinomial(areas, n, replacement=True, generator=generator)  # (B, n)
        r = torch.rand((B, n, 2), generator=generator, dtype=v3.dtype, device=v3.device)
        if k == 3:
            s = torch.sqrt(r[..., 0])
            bary = torch.stack([1 - s, s * (1 - r[..., 1]), s * r[..., 1]], dim=-1)  # (B, n, 3)
        else:
            bary = torch.stack([1 - r[..., 0], r[..., 0]], dim=-1)
    corners = f[face_idx]  # (B, n, k)
    p = v3.gather(1, corners.reshape(B, n * k, 1).expand(-1, -1, D)).reshape(B, n, k, D)
    points = (bary.unsqueeze(-1) * p).sum(-2)
    if not batched:
        points, face_idx, bary = points[0], face_idx[0], bary[0]
    return (points, face_idx, bary) if return_faces else points
