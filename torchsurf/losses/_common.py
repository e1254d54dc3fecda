"""Small helpers shared by the loss functions (not public API); their input checks are in :mod:`torchsurf._checks`."""
from __future__ import annotations

from typing import Sequence, Union

import torch
from torch import Tensor

# The input checks of the losses live with the library's other checks, in torchsurf._checks.
from .._checks import (REDUCTIONS, check_chunk_size, check_faces, check_point_batch,  # noqa: F401
                       check_reduction, check_weights)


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
                k = d.argmin(-1)  # argmin + gather: Tensor.min(dim) was orders of magnitude slower on CPU here
                v = d.gather(-1, k.unsqueeze(-1)).squeeze(-1)
                better = v < bi
                bi.copy_(torch.where(better, v, bi))
                ii.copy_(torch.where(better, k + j, ii))
        return idx
