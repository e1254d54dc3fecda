r"""Symmetric Chamfer distance between point sets and between meshes, chunked and differentiable.

The nearest neighbours are found by brute force in blocks of ``chunk_size × chunk_size`` pairs under
``torch.no_grad`` (memory ``O(chunk_size²)``, never a dense ``N × M`` matrix), then the distances of the
selected pairs are recomputed with autograd, so the gradient flows to both points of every nearest pair
(as ``min`` would give it) at ``O(N + M)`` memory for the graph.

With the defaults (``squared=True, reduction="mean"``) :func:`chamfer_distance` is the usual symmetric
Chamfer distance: the mean squared nearest distance from ``x`` to ``y`` plus that from ``y`` to ``x``.
"""
from __future__ import annotations

from typing import List, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor, nn

from .._checks import strict_options
from ._common import (check_chunk_size, check_point_batch, check_reduction, check_weights, chunked_argmin,
                      is_list, safe_sqrt)
from .sampling import _check_mesh, sample_points_on_mesh

__all__ = ["nearest_neighbors", "chamfer_distance", "mesh_chamfer_distance", "ChamferDistance",
           "MeshChamferDistance"]

Points = Union[Tensor, Sequence[Tensor]]


def _nearest_index(x: Tensor, y: Tensor, chunk_size: int) -> Tensor:
    """Index ``(B, N)`` of the nearest row of ``y`` ``(B, M, D)`` for every row of ``x`` ``(B, N, D)``.

    No gradient. Blocks of ``chunk_size × chunk_size`` pairs; the distances are ``|x − y|`` computed
    directly (not through ``|x|² + |y|² − 2 x·y``), so the choice is as exact as the dtype allows. Ties
    go to the lowest index.
    """
    x, y = x.detach(), y.detach()
    return chunked_argmin(lambda i0, i1, j0, j1: torch.cdist(x[:, i0:i1], y[:, j0:j1],
                                                              compute_mode="donot_use_mm_for_euclid_dist"),
                          x.shape[1], y.shape[1], chunk_size, x)


def _gather(y: Tensor, idx: Tensor) -> Tensor:
    """``y[b, idx[b, n]]``: ``(B, N, D)`` from ``y`` ``(B, M, D)`` and ``idx`` ``(B, N)``."""
    return y.gather(1, idx.unsqueeze(-1).expand(-1, -1, y.shape[-1]))


def _nn_sq(x: Tensor, y: Tensor, chunk_size: int) -> Tuple[Tensor, Tensor]:
    idx = _nearest_index(x, y, chunk_size)
    d = x - _gather(y, idx)
    return (d * d).sum(-1), idx


@strict_options
def nearest_neighbors(x: Tensor, y: Tensor, chunk_size: int = 2048) -> Tuple[Tensor, Tensor]:
    r"""Nearest point of ``y`` for every point of ``x``: squared distances and indices.

    Args:
        x: query points ``(N, D)`` or ``(B, N, D)``, floating, finite.
        y: reference points ``(M, D)`` or ``(B, M, D)``, same batch size, dimension, dtype and device.
        chunk_size: block side of the brute-force search (memory ``chunk_size²`` per block).

    Returns:
        ``(sq_dist, index)``: ``sq_dist[..., i] = |x_i − y_{index_i}|²`` ``(N,)`` or ``(B, N)``,
        differentiable with respect to ``x`` and ``y`` (through the selected pair); ``index`` long, no
        gradient, ties to the lowest index.

    Shape:
        - x ``(N, D)``, y ``(M, D)`` → ``(N,)``, ``(N,)``; batched ``(B, N, D)``, ``(B, M, D)`` → ``(B, N)``.

    Example:
        >>> import torch
        >>> from torchsurf.losses import nearest_neighbors
        >>> x = torch.tensor([[0.0, 0.0], [2.0, 0.0]])
        >>> y = torch.tensor([[0.0, 1.0], [2.0, 0.5]])
        >>> nearest_neighbors(x, y)
        (tensor([1.0000, 0.2500]), tensor([0, 1]))
    """
    x3, bx = check_point_batch(x, "x")
    y3, by = check_point_batch(y, "y")
    _check_pair(x3, y3, bx, by, "x", "y")
    chunk_size = check_chunk_size(chunk_size)
    sq, idx = _nn_sq(x3, y3, chunk_size)
    return (sq, idx) if bx else (sq[0], idx[0])


def _check_pair(x3: Tensor, y3: Tensor, bx: bool, by: bool, nx: str, ny: str) -> None:
    if bx != by:
        raise ValueError(f"{nx} and {ny} must both be batched (B, N, D) or both unbatched (N, D), got "
                         f"{nx} {tuple(x3.shape if bx else x3.shape[1:])} and {ny} {tuple(y3.shape if by else y3.shape[1:])}")
    if bx and x3.shape[0] != y3.shape[0]:
        raise ValueError(f"{nx} and {ny} must have the same batch size, got {x3.shape[0]} and {y3.shape[0]}")
    if x3.shape[-1] != y3.shape[-1]:
        raise ValueError(f"{nx} and {ny} must have the same point dimension D, got {x3.shape[-1]} and {y3.shape[-1]}")
    if x3.dtype != y3.dtype or x3.device != y3.device:
        raise ValueError(f"{nx} and {ny} must have the same dtype and device, got {x3.dtype}/{x3.device} and "
                         f"{y3.dtype}/{y3.device}")


def _terms(x3: Tensor, y3: Tensor, squared: bool, chunk_size: int) -> Tuple[Tensor, Tensor]:
    dxy, _ = _nn_sq(x3, y3, chunk_size)
    dyx, _ = _nn_sq(y3, x3, chunk_size)
    if not squared:
        dxy, dyx = safe_sqrt(dxy), safe_sqrt(dyx)
    return dxy, dyx


def _combine(dxy: List[Tensor], dyx: List[Tensor], w: Tuple[float, float], reduction: str) -> Tensor:
    """Per-sample ``w0·red(d_xy) + w1·red(d_yx)``, then the same reduction over the batch."""
    if reduction == "mean":
        return torch.stack([w[0] * a.mean() + w[1] * b.mean() for a, b in zip(dxy, dyx)]).mean()
    return torch.stack([w[0] * a.sum() + w[1] * b.sum() for a, b in zip(dxy, dyx)]).sum()


@strict_options
def chamfer_distance(x: Points, y: Points, squared: bool = True, reduction: str = "mean",
                     weights: Optional[Sequence[float]] = None, chunk_size: int = 2048):
    r"""Symmetric Chamfer distance between point sets ``x`` and ``y``.

    .. math::
        C(x, y) = w_{xy}\,\mathop{\mathrm{red}}_i \min_j d(x_i, y_j) + w_{yx}\,\mathop{\mathrm{red}}_j \min_i d(x_i, y_j),

    with ``d = |x_i − y_j|²`` (``squared=True``) or ``|x_i − y_j|``, ``red`` the mean or the sum over
    points. Nearest neighbours by chunked brute force (see :func:`nearest_neighbors`); differentiable with
    respect to both sets through the selected nearest pairs (a zero distance has a zero, not NaN, gradient
    when ``squared=False``).

    Args:
        x: ``(N, D)``, ``(B, N, D)``, or a list of ``B`` tensors ``(N_b, D)`` (sizes may differ).
        y: ``(M, D)``, ``(B, M, D)``, or a list of ``B`` tensors ``(M_b, D)``; batched like ``x``.
        squared: squared Euclidean distances (default) or plain distances.
        reduction: ``"mean"`` (mean over the points of each direction, then mean over the batch),
            ``"sum"`` (sums), or ``"none"``.
        weights: ``(w_xy, w_yx)``, non-negative weights of the two directions (default ``(1, 1)``).
        chunk_size: block side of the nearest-neighbour search.

    Returns:
        A 0-dim tensor; for ``reduction="none"`` the pair ``(w_xy·d_xy, w_yx·d_yx)`` of per-point nearest
        distances, shapes ``(N,)``, ``(M,)`` (``(B, N)``, ``(B, M)`` batched; lists for list inputs), whose
        sums give ``reduction="sum"``.

    Shape:
        - x ``(N, D)`` / ``(B, N, D)``, y ``(M, D)`` / ``(B, M, D)`` → ``()``.

    Raises:
        ValueError: bad shapes, mismatched batch/dimension/dtype, non-finite points, bad options.
        TypeError: non-tensor or non-floating points.

    Example:
        >>> import torch
        >>> from torchsurf.losses import chamfer_distance
        >>> a = torch.tensor([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
        >>> chamfer_distance(a, a + torch.tensor([0.0, 0.1, 0.0]))
        tensor(0.0200)
    """
    reduction = check_reduction(reduction)
    w = check_weights(weights)
    chunk_size = check_chunk_size(chunk_size)
    if is_list(x) or is_list(y):
        if not (is_list(x) and is_list(y)):
            raise ValueError("x and y must both be lists of (N_b, D) tensors or both tensors, got "
                             f"{type(x).__name__} and {type(y).__name__}")
        if len(x) == 0 or len(x) != len(y):
            raise ValueError(f"x and y must be non-empty lists of the same length, got {len(x)} and {len(y)}")
        dxy, dyx = [], []
        for b, (xb, yb) in enumerate(zip(x, y)):
            x3, bx = check_point_batch(xb, f"x[{b}]")
            y3, by = check_point_batch(yb, f"y[{b}]")
            if bx or by:
                raise ValueError(f"list entries must be unbatched (N, D), got x[{b}] {tuple(xb.shape)}, y[{b}] {tuple(yb.shape)}")
            _check_pair(x3, y3, False, False, f"x[{b}]", f"y[{b}]")
            a, c = _terms(x3, y3, squared, chunk_size)
            dxy.append(a[0])
            dyx.append(c[0])
        if reduction == "none":
            return [w[0] * a for a in dxy], [w[1] * c for c in dyx]
        return _combine(dxy, dyx, w, reduction)
    x3, bx = check_point_batch(x, "x")
    y3, by = check_point_batch(y, "y")
    _check_pair(x3, y3, bx, by, "x", "y")
    dxy, dyx = _terms(x3, y3, squared, chunk_size)
    if reduction == "none":
        dxy, dyx = w[0] * dxy, w[1] * dyx
        return (dxy, dyx) if bx else (dxy[0], dyx[0])
    if reduction == "mean":
        return (w[0] * dxy.mean(-1) + w[1] * dyx.mean(-1)).mean()
    return w[0] * dxy.sum() + w[1] * dyx.sum()


@strict_options
def mesh_chamfer_distance(vertices: Points, faces: Union[Tensor, Sequence[Tensor]], target_vertices: Points,
                          target_faces: Union[Tensor, Sequence[Tensor]], num_samples: int = 4096,
                          source_samples: Optional[int] = None, generator: Optional[torch.Generator] = None,
                          squared: bool = True, reduction: str = "mean", weights: Optional[Sequence[float]] = None,
                          chunk_size: int = 2048):
    r"""Chamfer distance between a mesh and a target mesh, with points sampled on the target's faces.

    ``num_samples`` points are drawn on the target's faces, area-weighted (length-weighted for segments;
    :func:`sample_points_on_mesh`), and compared with :func:`chamfer_distance` to the source's vertices
    (``source_samples=None``) or to ``source_samples`` points drawn the same way on the source's faces.
    Samples are fixed barycentric combinations of vertices, so the result is differentiable with respect
    to ``vertices`` and ``target_vertices``. Pass a seeded ``generator`` for reproducible samples.

    Args:
        vertices: source ``(V, D)``, ``(B, V, D)`` (sharing ``faces``) or a list of ``(V_b, D)``.
        faces: source faces ``(F, 3)`` / ``(F, 2)``, or a list (one per list entry of ``vertices``); only
            used when ``source_samples`` is set, but always checked.
        target_vertices, target_faces: the target mesh, batched like the source.
        num_samples: points sampled on the target (per mesh), ``>= 1``.
        source_samples: ``None`` (use the source's vertices) or the number of points sampled on the source.
        generator: optional ``torch.Generator`` (on the vertices' device) for the sampling.
        squared, reduction, weights, chunk_size: as :func:`chamfer_distance` (``x`` = source, ``y`` = target).

    Returns:
        As :func:`chamfer_distance`.

    Example:
        >>> import torch
        >>> from torchsurf.losses import mesh_chamfer_distance
        >>> from torchsurf import icosphere
        >>> v, f = icosphere(1, dtype=torch.float64)
        >>> g = torch.Generator().manual_seed(0)
        >>> near = mesh_chamfer_distance(v, f, v, f, num_samples=2000, generator=g)  # vertices vs samples
        >>> far = mesh_chamfer_distance(v, f, 1.5 * v, f, num_samples=2000, generator=g)
        >>> bool(near < 0.1 < far)
        True
    """
    if isinstance(num_samples, bool) or not isinstance(num_samples, int) or num_samples < 1:
        raise ValueError(f"num_samples must be a positive int, got {num_samples!r}")
    if source_samples is not None and (isinstance(source_samples, bool) or not isinstance(source_samples, int)
                                       or source_samples < 1):
        raise ValueError(f"source_samples must be None or a positive int, got {source_samples!r}")
    if is_list(vertices) or is_list(target_vertices):
        if not (is_list(vertices) and is_list(target_vertices)) or len(vertices) != len(target_vertices) or len(vertices) == 0:
            raise ValueError("vertices and target_vertices must both be non-empty lists of the same length or both tensors")
        fs = list(faces) if is_list(faces) else [faces] * len(vertices)
        tfs = list(target_faces) if is_list(target_faces) else [target_faces] * len(vertices)
        if len(fs) != len(vertices) or len(tfs) != len(vertices):
            raise ValueError(f"faces and target_faces must be single tensors or lists of length {len(vertices)}")
        xs, ys = [], []
        for b in range(len(vertices)):
            ys.append(sample_points_on_mesh(target_vertices[b], tfs[b], num_samples, generator=generator))
            xs.append(_source_points(vertices[b], fs[b], source_samples, generator))
        return chamfer_distance(xs, ys, squared=squared, reduction=reduction, weights=weights, chunk_size=chunk_size)
    y = sample_points_on_mesh(target_vertices, target_faces, num_samples, generator=generator)
    x = _source_points(vertices, faces, source_samples, generator)
    return chamfer_distance(x, y, squared=squared, reduction=reduction, weights=weights, chunk_size=chunk_size)


def _source_points(vertices: Tensor, faces: Tensor, n: Optional[int], generator) -> Tensor:
    if n is None:
        # Check the faces anyway, so a bad source mesh is reported whatever source_samples is.
        _check_mesh(vertices, faces, "vertices", "faces")
        return vertices
    return sample_points_on_mesh(vertices, faces, n, generator=generator)


@strict_options
class ChamferDistance(nn.Module):
    r"""Module form of :func:`chamfer_distance`: ``ChamferDistance(...)(x, y)``.

    Args:
        squared, reduction, weights, chunk_size: as :func:`chamfer_distance`.

    Example:
        >>> import torch
        >>> from torchsurf.losses import ChamferDistance
        >>> loss = ChamferDistance(squared=False)
        >>> loss(torch.zeros(1, 3), torch.ones(1, 3))  # 2 · √3
        tensor(3.4641)
    """

    def __init__(self, squared: bool = True, reduction: str = "mean", weights: Optional[Sequence[float]] = None,
                 chunk_size: int = 2048) -> None:
        super().__init__()
        self.squared = bool(squared)
        self.reduction = check_reduction(reduction)
        self.weights = check_weights(weights)
        self.chunk_size = check_chunk_size(chunk_size)

    def forward(self, x: Points, y: Points):
        return chamfer_distance(x, y, self.squared, self.reduction, self.weights, self.chunk_size)

    def extra_repr(self) -> str:
        return f"squared={self.squared}, reduction={self.reduction!r}, weights={self.weights}, chunk_size={self.chunk_size}"


@strict_options
class MeshChamferDistance(nn.Module):
    r"""Module form of :func:`mesh_chamfer_distance`:
    ``MeshChamferDistance(...)(vertices, faces, target_vertices, target_faces)``.

    Args:
        num_samples, source_samples, squared, reduction, weights, chunk_size: as :func:`mesh_chamfer_distance`.
        seed: ``None`` (the global RNG; new samples every call) or an int: every call draws the same samples
            from a fresh ``torch.Generator`` seeded with it, on the vertices' device.

    Example:
        >>> import torch
        >>> from torchsurf.losses import MeshChamferDistance
        >>> from torchsurf import icosphere
        >>> v, f = icosphere(1, dtype=torch.float64)
        >>> loss = MeshChamferDistance(num_samples=500, seed=0)
        >>> bool(loss(v, f, 1.1 * v, f) == loss(v, f, 1.1 * v, f))
        True
    """

    def __init__(self, num_samples: int = 4096, source_samples: Optional[int] = None, squared: bool = True,
                 reduction: str = "mean", weights: Optional[Sequence[float]] = None, chunk_size: int = 2048,
                 seed: Optional[int] = None) -> None:
        super().__init__()
        if isinstance(num_samples, bool) or not isinstance(num_samples, int) or num_samples < 1:
            raise ValueError(f"num_samples must be a positive int, got {num_samples!r}")
        if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int)):
            raise ValueError(f"seed must be None or an int, got {seed!r}")
        self.num_samples, self.source_samples, self.seed = num_samples, source_samples, seed
        self.squared = bool(squared)
        self.reduction = check_reduction(reduction)
        self.weights = check_weights(weights)
        self.chunk_size = check_chunk_size(chunk_size)

    def forward(self, vertices: Points, faces, target_vertices: Points, target_faces):
        gen = None
        if self.seed is not None:
            ref = target_vertices[0] if is_list(target_vertices) else target_vertices
            gen = torch.Generator(device=ref.device if isinstance(ref, Tensor) else "cpu").manual_seed(self.seed)
        return mesh_chamfer_distance(vertices, faces, target_vertices, target_faces, self.num_samples,
                                     self.source_samples, gen, self.squared, self.reduction, self.weights,
                                     self.chunk_size)
