r"""Mesh-quality regularisers: edge-length spread, uniform Laplacian, normal consistency.

Each takes ``vertices`` ``(V, D)`` or a batch ``(B, V, D)`` sharing one connectivity, and either a faces
tensor (``(F, 3)`` triangles or ``(E, 2)`` polyline segments; validated and turned into a
:class:`~torchsurf.mesh.MeshTopology` per call) or a prebuilt :class:`~torchsurf.mesh.MeshTopology`
(cheaper in a training loop). All are differentiable with respect to ``vertices``.
"""
from __future__ import annotations

import weakref
from typing import Union

import numpy as np
import torch
from torch import Tensor, nn

from ..mesh.topology import MeshTopology
from .._checks import safe_norm, strict_options
from ._common import check_point_batch, check_reduction, reduce

__all__ = ["edge_length_spread", "laplacian_regularizer", "normal_consistency", "face_adjacency",
           "EdgeLengthSpread", "LaplacianRegularizer", "NormalConsistency"]

Topology = Union[Tensor, MeshTopology]
_ADJACENCY: "weakref.WeakKeyDictionary[MeshTopology, Tensor]" = weakref.WeakKeyDictionary()


def _prepare(vertices: object, topology: object):
    v3, batched = check_point_batch(vertices, "vertices", dims=(2, 3))
    V = v3.shape[1]
    if isinstance(topology, MeshTopology):
        topo = topology
        if topo.num_vertices != V:
            raise ValueError(f"topology has {topo.num_vertices} vertices but vertices has shape {tuple(vertices.shape)} "
                             f"(V = {V})")
    elif isinstance(topology, Tensor):
        topo = MeshTopology(topology, num_vertices=V)
    else:
        raise TypeError(f"faces must be a faces tensor (F, 3) / (E, 2) or a MeshTopology, got {type(topology).__name__}")
    if not topo.is_polyline and v3.shape[-1] != 3:
        raise ValueError(f"triangle faces need 3D vertices, got vertices of shape {tuple(vertices.shape)}")
    if topo.faces.device != v3.device:
        topo = MeshTopology(topo.faces.to(v3.device), num_vertices=V)
    return v3, batched, topo


def _finish(values: Tensor, batched: bool, reduction: str) -> Tensor:
    return reduce(values if batched else values[0], reduction)


@strict_options
def edge_length_spread(vertices: Tensor, faces: Topology, reduction: str = "mean") -> Tensor:
    r"""Spread of the edge lengths: ``Var(ℓ) / mean(ℓ)²`` over the unique edges (population variance).

    Zero exactly when all edges have the same length; scale-invariant.

    Args:
        vertices: ``(V, D)`` or ``(B, V, D)``.
        faces: ``(F, 3)`` / ``(E, 2)`` or a :class:`~torchsurf.mesh.MeshTopology`.
        reduction: over the batch: ``"mean"``, ``"sum"`` or ``"none"`` (``()`` or ``(B,)``).

    Returns:
        0-dim tensor (``(B,)`` for batched input with ``reduction="none"``).

    Example:
        >>> import torch
        >>> from torchsurf.losses import edge_length_spread
        >>> v = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0.5, 3 ** 0.5 / 2, 0]])
        >>> float(edge_length_spread(v, torch.tensor([[0, 1, 2]]))) < 1e-12
        True
    """
    reduction = check_reduction(reduction)
    v3, batched, topo = _prepare(vertices, faces)
    e = topo.edges
    length = safe_norm(v3[:, e[:, 1]] - v3[:, e[:, 0]])[0]  # (B, E)
    m = length.mean(-1)
    var = ((length - m.unsqueeze(-1)) ** 2).mean(-1)
    tiny = torch.finfo(v3.dtype).tiny
    return _finish(var / (m * m).clamp_min(tiny), batched, reduction)


@strict_options
def laplacian_regularizer(vertices: Tensor, faces: Topology, reduction: str = "mean") -> Tensor:
    r"""Uniform (umbrella) Laplacian: ``mean_i |x_i − mean_{j ∈ N(i)} x_j|²`` over vertices with neighbours.

    Zero on a flat regular grid's interior; on a closed mesh it measures curvature and irregularity.
    Vertices used by no face are left out (their per-vertex value is 0 and they do not count in the mean).

    Args:
        vertices: ``(V, D)`` or ``(B, V, D)``.
        faces: ``(F, 3)`` / ``(E, 2)`` or a :class:`~torchsurf.mesh.MeshTopology`.
        reduction: ``"mean"`` (over vertices with neighbours and the batch), ``"sum"``, or ``"none"``
            (per vertex, ``(V,)`` / ``(B, V)``).

    Example:
        >>> import torch
        >>> from torchsurf.losses import laplacian_regularizer
        >>> v = torch.tensor([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])  # unit square, closed polyline
        >>> laplacian_regularizer(v, torch.tensor([[0, 1], [1, 2], [2, 3], [3, 0]]))
        tensor(0.5000)
    """
    reduction = check_reduction(reduction)
    v3, batched, topo = _prepare(vertices, faces)
    mask = topo.neighbor_mask.to(v3.dtype)  # (V, K)
    val = topo.valence.to(v3.dtype)
    has = topo.valence > 0
    nb = v3[:, topo.neighbors]  # (B, V, K, D)
    mean_nb = (nb * mask[..., None]).sum(-2) / val.clamp_min(1)[:, None]
    d = v3 - mean_nb
    per = torch.where(has, (d * d).sum(-1), torch.zeros((), dtype=v3.dtype, device=v3.device))  # (B, V)
    if reduction == "mean":
        return per.sum() / (has.sum() * per.shape[0])
    return _finish(per, batched, reduction)


@strict_options
def face_adjacency(topology: MeshTopology) -> Tensor:
    """Pairs of faces sharing an edge (triangles) or a vertex (segments): ``(P, 2)`` long, cached per topology.

    Example:
        >>> import torch
        >>> from torchsurf import MeshTopology
        >>> from torchsurf.losses import face_adjacency
        >>> face_adjacency(MeshTopology(torch.tensor([[0, 1, 2], [0, 2, 3]]), num_vertices=4))
        tensor([[0, 1]])
    """
    if not isinstance(topology, MeshTopology):
        raise TypeError(f"topology must be a MeshTopology, got {type(topology).__name__}")
    cached = _ADJACENCY.get(topology)
    if cached is not None and cached.device == topology.faces.device:
        return cached
    f = topology.faces.cpu().numpy()
    F, k = f.shape
    if k == 3:
        keys = np.sort(f[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        key = keys[:, 0] * topology.num_vertices + keys[:, 1]
        owner = np.repeat(np.arange(F), 3)
    else:
        key = f.reshape(-1)
        owner = np.repeat(np.arange(F), 2)
    order = np.argsort(key, kind="stable")
    key, owner = key[order], owner[order]
    same = np.flatnonzero(key[1:] == key[:-1])  # manifold (validated): at most two owners per key
    pairs = np.stack([owner[same], owner[same + 1]], axis=1) if same.size else np.zeros((0, 2), dtype=np.int64)
    out = torch.as_tensor(pairs, dtype=torch.long, device=topology.faces.device)
    _ADJACENCY[topology] = out
    return out


@strict_options
def normal_consistency(vertices: Tensor, faces: Topology, reduction: str = "mean") -> Tensor:
    r"""Normal consistency ``mean over adjacent face pairs of (1 − cos θ)``, θ the angle between their normals.

    Triangles: pairs sharing an edge, unit normals ``(b − a) × (c − a)``; segments (polylines): pairs
    sharing a vertex, with the segment directions (in 2D the angle between normals equals the angle
    between directions). Zero on a flat mesh; assumes consistently oriented faces (a flipped neighbour
    counts as 2). A zero-area face has a zero normal (value 1 against its neighbours). A mesh without
    adjacent pairs gives 0.

    Args:
        vertices: ``(V, D)`` or ``(B, V, D)``.
        faces: ``(F, 3)`` / ``(E, 2)`` or a :class:`~torchsurf.mesh.MeshTopology`.
        reduction: ``"mean"``, ``"sum"``, or ``"none"`` (per pair ``(P,)`` / ``(B, P)``, in the order of
            :func:`face_adjacency`).

    Example:
        >>> import torch
        >>> from torchsurf.losses import normal_consistency
        >>> from torchsurf import icosphere
        >>> v, f = icosphere(0, dtype=torch.float64)  # regular icosahedron: cos = √5/3 between neighbours
        >>> round(float(normal_consistency(v, f)), 12) == round(1 - 5 ** 0.5 / 3, 12)
        True
    """
    reduction = check_reduction(reduction)
    v3, batched, topo = _prepare(vertices, faces)
    pairs = face_adjacency(topo)
    p = v3[:, topo.faces]  # (B, F, k, D)
    if topo.is_polyline:
        n = p[:, :, 1] - p[:, :, 0]
    else:
        n = torch.linalg.cross(p[:, :, 1] - p[:, :, 0], p[:, :, 2] - p[:, :, 0], dim=-1)
    norm = safe_norm(n)[0]
    n = n / torch.where(norm > 0, norm, torch.ones_like(norm)).unsqueeze(-1)
    per = 1 - (n[:, pairs[:, 0]] * n[:, pairs[:, 1]]).sum(-1)  # (B, P)
    if per.shape[-1] == 0 and reduction == "mean":
        return per.sum()
    return _finish(per, batched, reduction)


class _Regularizer(nn.Module):
    _fn = None

    def __init__(self, reduction: str = "mean") -> None:
        super().__init__()
        self.reduction = check_reduction(reduction)

    def forward(self, vertices: Tensor, faces: Topology) -> Tensor:
        return type(self)._fn(vertices, faces, self.reduction)

    def extra_repr(self) -> str:
        return f"reduction={self.reduction!r}"


@strict_options
class EdgeLengthSpread(_Regularizer):
    r"""Module form of :func:`edge_length_spread`: ``EdgeLengthSpread(reduction)(vertices, faces)``.

    Example:
        >>> import torch
        >>> from torchsurf.losses import EdgeLengthSpread
        >>> from torchsurf import icosphere
        >>> v, f = icosphere(1, dtype=torch.float64)
        >>> float(EdgeLengthSpread()(v, f)) < 0.01
        True
    """
    _fn = staticmethod(edge_length_spread)


@strict_options
class LaplacianRegularizer(_Regularizer):
    r"""Module form of :func:`laplacian_regularizer`: ``LaplacianRegularizer(reduction)(vertices, faces)``.

    Example:
        >>> import torch
        >>> from torchsurf.losses import LaplacianRegularizer
        >>> from torchsurf import icosphere
        >>> v, f = icosphere(0, dtype=torch.float64)
        >>> round(float(LaplacianRegularizer()(v, f)), 12) == round((1 - 5 ** -0.5) ** 2, 12)
        True
    """
    _fn = staticmethod(laplacian_regularizer)


@strict_options
class NormalConsistency(_Regularizer):
    r"""Module form of :func:`normal_consistency`: ``NormalConsistency(reduction)(vertices, faces)``.

    Example:
        >>> import torch
        >>> from torchsurf.losses import NormalConsistency
        >>> from torchsurf import icosphere
        >>> v, f = icosphere(1, dtype=torch.float64)
        >>> 0 < float(NormalConsistency()(v, f)) < 0.1
        True
    """
    _fn = staticmethod(normal_consistency)
