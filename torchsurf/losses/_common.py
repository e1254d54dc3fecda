"""Input checks and small helpers shared by the loss functions (not public API)."""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple, Union

import torch
from torch import Tensor

from .._checks import check_finite, check_tensor

REDUCTIONS = ("mean", "sum", "none")


def check_reduction(reduction: object) -> str:
    if reduction not in REDUCTIONS:
        raise ValueError(f"reduction must be one of {REDUCTIONS}, got {reduction!r}")
    return reduction  # type: ignore[return-value]


def check_chunk_size(chunk_size: object, name: str = "chunk_size") -> int:
    if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
        raise ValueError(f"{name} must be a positive int, got {chunk_size!r}")
    return chunk_size


def check_weights(weights: object) -> Tuple[float, float]:
    """``None`` → ``(1, 1)``; else two finite non-negative numbers (per-direction weights)."""
    if weights is None:
        return 1.0, 1.0
    if isinstance(weights, Tensor):
        weights = weights.detach().cpu().reshape(-1).tolist()
    try:
        w = tuple(float(v) for v in weights)  # type: ignore[union-attr]
    except (TypeError, ValueError):
        raise ValueError(f"weights must be a pair (w_xy, w_yx) of non-negative numbers, got {weights!r}") from None
    if len(w) != 2 or not all(math.isfinite(v) and v >= 0 for v in w):
        raise ValueError(f"weights must be a pair (w_xy, w_yx) of finite non-negative numbers, got {weights!r}")
    return w  # type: ignore[return-value]


def check_point_batch(x: object, name: str, dims: Optional[Sequence[int]] = None) -> Tuple[Tensor, bool]:
    """Check ``x`` is a finite floating ``(N, D)`` or ``(B, N, D)`` tensor with ``N >= 1``.

    Returns ``(x as (B, N, D), batched)``.
    """
    x = check_tensor(x, name)
    if x.dim() not in (2, 3):
        want = "(N, D) or (B, N, D)" if dims is None else f"(N, D) or (B, N, D) with D in {tuple(dims)}"
        raise ValueError(f"{name} must have shape {want}, got {tuple(x.shape)}")
    if dims is not None and x.shape[-1] not in dims:
        raise ValueError(f"{name} must have shape (N, D) or (B, N, D) with D in {tuple(dims)}, got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a floating point tensor, got {x.dtype}")
    if x.shape[-2] == 0 or x.shape[-1] == 0 or (x.dim() == 3 and x.shape[0] == 0):
        raise ValueError(f"{name} must be non-empty, got shape {tuple(x.shape)}")
    check_finite(x, name)
    return (x if x.dim() == 3 else x.unsqueeze(0)), x.dim() == 3


def check_faces(faces: object, num_vertices: int, name: str = "faces", dim: Optional[int] = None) -> Tensor:
    """Check an integer ``(F, 3)`` (triangles) or ``(F, 2)`` (segments) tensor with indices in ``[0, V)``.

    Lighter than :func:`torchsurf.mesh.validate_faces`: a loss target need not be manifold. ``dim`` (the
    vertices' D) forbids triangles in 2D.
    """
    f = check_tensor(faces, name)
    if f.dim() != 2 or f.shape[-1] not in (2, 3):
        raise ValueError(f"{name} must have shape (F, 3) (triangles) or (F, 2) (segments), got {tuple(f.shape)}")
    if f.dtype.is_floating_point or f.dtype.is_complex or f.dtype == torch.bool:
        raise TypeError(f"{name} must be an integer tensor, got {f.dtype}")
    if f.shape[0] == 0:
        raise ValueError(f"{name} is empty: the mesh must have at least one face")
    if dim is not None and f.shape[1] == 3 and dim != 3:
        raise ValueError(f"{name} has triangles (F, 3), which need 3D vertices, got D={dim}")
    lo, hi = int(f.min()), int(f.max())
    if lo < 0 or hi >= num_vertices:
        raise ValueError(f"{name} has indices out of range [0, {num_vertices}) (min {lo}, max {hi})")
    return f.long()


def reduce(values: Tensor, reduction: str) -> Tensor:
    if reduction == "mean":
        return values.mean()
    if reduction == "sum":
        return values.sum()
    return values


def safe_sqrt(sq: Tensor) -> Tensor:
    """``sqrt(sq)`` for ``sq >= 0`` with a zero (not NaN/inf) gradient at 0."""
    pos = sq > 0
    return torch.where(pos, torch.sqrt(torch.where(pos, sq, torch.ones_like(sq))), torch.zeros_like(sq))


def is_list(x: object) -> bool:
    return isinstance(x, (list, tuple))


ListOrTensor = Union[Tensor, Sequence[Tensor]]


def chunked_argmin(distance, n: int, m: int, chunk_size: int, like: Tensor) -> Tensor:
    """Index ``(B, n)`` of the smallest ``distance(i0, i1, j0, j1) -> (B, i1 − i0, j1 − j0)`` over ``j`` for
    every ``i``, in blocks of ``chunk_size × chunk_size`` pairs (memory bounded by a block). No gradient;
    ties go to the lowest index. Shared by the nearest-point and the nearest-face searches.
    """
    with torch.no_grad():
        B = like.shape[0]
        best = torch.full((B, n), float("inf"), dtype=like.dtype, device=like.device)
        idx = torch.zeros((B, n), dtype=torch.long, device=like.device)
        for i in range(0, n, chunk_size):
            i1 = min(i + chunk_size, n)
            bi, ii = best[:, i:i1], idx[:, i:i1]
            for j in range(0, m, chunk_size):
                d = distance(i, i1, j, min(j + chunk_size, m))
                k = d.argmin(-1)  # argmin + gather: Tensor.min(dim) is ~1000x slower on CPU here
                v = d.gather(-1, k.unsqueeze(-1)).squeeze(-1)
                better = v < bi
                bi.copy_(torch.where(better, v, bi))
                ii.copy_(torch.where(better, k + j, ii))
        return idx
