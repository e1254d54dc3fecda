"""Warm starts for global velocity solves: the previous velocity carried along with the mesh.

The tracker warm-starts the isometric solve (:mod:`torchsurf.velocity.isometric`) from the velocity of
its previous call. Between calls the mesh has moved, and under a rotation the velocity of each material
point turns with it (9° per step at 40 steps per revolution): the previous velocity as it stands is a
warm start that saves about 3 of 42 CG iterations. Carried along with each vertex's local frame (one
incident triangle, or segment in 2D), it is exact for every rigid motion of constant twist, since
``v(φ(x)) = dφ v(x)`` along the motion's own flow and the frame turns by ``dφ``.
"""
from __future__ import annotations

from typing import Callable, List, Optional, Tuple

import torch
from torch import Tensor

from .._registry import Registry
from ..mesh.topology import MeshTopology

__all__ = ["vertex_corners", "corner_frames", "frame_transport", "WARM_STARTS", "WARM_START_HISTORY"]

WarmStart = Callable[[List[Tuple[Tensor, Tensor]], Tensor, Tensor], Optional[Tensor]]
#: Warm starts of a global velocity solve by name (a :class:`~torchsurf._registry.Registry`):
#: ``fn(history, x, corners) -> v0`` (``(V, D)``, a stack ``(c, V, D)`` of candidates the solver combines,
#: or None), with ``history`` the last :data:`WARM_START_HISTORY` velocity results, newest first, as
#: ``(v, x_at)`` pairs, ``x`` where the next solve is, and ``corners`` from :func:`vertex_corners`.
WARM_STARTS: Registry[WarmStart] = Registry("warm_start")
#: How many previous velocity results the tracker keeps for its warm starts.
WARM_START_HISTORY = 2


def vertex_corners(topology: MeshTopology) -> Tensor:
    """For each vertex, the other vertices of its lowest-numbered face: ``(V, k − 1)`` long (k = 3 for
    triangles, 2 for segments). A vertex in no face gets its own index (its frame is then invalid)."""
    faces = topology.faces
    F, k = faces.shape
    V = topology.num_vertices
    fid = torch.arange(F, device=faces.device).repeat_interleave(k)
    first = torch.full((V,), F, dtype=torch.long, device=faces.device).scatter_reduce(
        0, faces.reshape(-1), fid, reduce="amin")  # deterministic: the lowest face index per vertex
    own = torch.arange(V, device=faces.device)
    has = first < F
    f = faces[first.clamp_max(F - 1)]  # MeshTopology has at least one face
    # The face's vertices after this one, in cyclic order (keeps the frame's handedness consistent).
    pos = (f == own[:, None]).long().argmax(-1)
    idx = (pos[:, None] + torch.arange(1, k, device=faces.device)) % k
    corners = torch.gather(f, 1, idx)
    return torch.where(has[:, None], corners, own[:, None].expand_as(corners))


def corner_frames(x: Tensor, corners: Tensor) -> Tuple[Tensor, Tensor]:
    """Orthonormal frames ``(V, D, D)`` (columns) from each vertex's corner edges, and their validity ``(V,)``.

    3D: Gram–Schmidt on the two edges to the corners, third column their cross product. 2D: the edge to
    the corner and its left normal. A frame is invalid where an edge is zero or the two edges are parallel
    (to 1e-6 of their length product).
    """
    D = x.shape[-1]
    tiny = torch.finfo(x.dtype).tiny
    e1 = x[corners[:, 0]] - x
    n1 = torch.linalg.vector_norm(e1, dim=-1, keepdim=True)
    t1 = e1 / n1.clamp_min(tiny)
    if D == 2:
        t2 = torch.stack([-t1[:, 1], t1[:, 0]], -1)
        return torch.stack([t1, t2], -1), n1.squeeze(-1) > 0
    e2 = x[corners[:, 1]] - x
    u = e2 - (e2 * t1).sum(-1, keepdim=True) * t1
    nu = torch.linalg.vector_norm(u, dim=-1, keepdim=True)
    t2 = u / nu.clamp_min(tiny)
    ok = (n1.squeeze(-1) > 0) & (nu.squeeze(-1) > 1e-6 * torch.linalg.vector_norm(e2, dim=-1))
    return torch.stack([t1, t2, torch.linalg.cross(t1, t2, dim=-1)], -1), ok


def frame_transport(v: Tensor, x_from: Tensor, x_to: Tensor, corners: Tensor) -> Tensor:
    """Carry vectors ``v`` ``(V, D)`` at ``x_from`` ``(V, D)`` to ``x_to`` with each vertex's local frame:
    ``R_to R_fromᵀ v`` (a rotation per vertex, so lengths are kept). Vertices whose frame is invalid at
    either end keep ``v``.

    Args:
        v: ``(V, D)`` vectors, e.g. velocities computed at ``x_from``.
        x_from, x_to: ``(V, D)`` the same vertices before and after a move.
        corners: ``(V, D − 1)`` long, from :func:`vertex_corners`.

    Returns:
        ``(V, D)``, like ``v``. Exact for rigid motions: ``frame_transport(v, x, x Rᵀ + b, c) = v Rᵀ``.

    Example:
        >>> import torch
        >>> from torchsurf.tracking import frame_transport, vertex_corners
        >>> from torchsurf.mesh import MeshTopology
        >>> x = torch.tensor([[0.0, 0, 0], [1, 0, 0], [0, 1, 0]], dtype=torch.float64)
        >>> c = vertex_corners(MeshTopology(torch.tensor([[0, 1, 2]]), num_vertices=3))
        >>> R = torch.tensor([[0.0, -1, 0], [1, 0, 0], [0, 0, 1]], dtype=torch.float64)  # 90° about z
        >>> frame_transport(torch.eye(3, dtype=torch.float64), x, x @ R.T, c)[0].tolist()
        [0.0, 1.0, 0.0]
    """
    if v.shape != x_from.shape or x_to.shape != x_from.shape:
        raise ValueError(f"v, x_from and x_to must have one shape (V, D), got {tuple(v.shape)}, "
                         f"{tuple(x_from.shape)}, {tuple(x_to.shape)}")
    if corners.dim() != 2 or corners.shape != (x_from.shape[0], x_from.shape[-1] - 1):
        raise ValueError(f"corners must have shape {(x_from.shape[0], x_from.shape[-1] - 1)}, got {tuple(corners.shape)}")
    R0, ok0 = corner_frames(x_from, corners)
    R1, ok1 = corner_frames(x_to, corners)
    w = (R1 @ (R0.transpose(-1, -2) @ v.unsqueeze(-1))).squeeze(-1)
    return torch.where((ok0 & ok1)[:, None], w, v)


@WARM_STARTS.register("carried")
def _carried(history: List[Tuple[Tensor, Tensor]], x: Tensor, corners: Tensor) -> Tensor:
    """Each previous result carried to ``x`` with the vertices' frames, and as it stands: a stack."""
    return torch.stack([frame_transport(v, xa, x, corners) for v, xa in history] + [v for v, _ in history])


@WARM_STARTS.register("previous")
def _previous(history: List[Tuple[Tensor, Tensor]], x: Tensor, corners: Tensor) -> Tensor:
    """The last result as it stands."""
    return history[0][0]


@WARM_STARTS.register("none")
def _none(history: List[Tuple[Tensor, Tensor]], x: Tensor, corners: Tensor) -> None:
    """A cold start."""
    return None
