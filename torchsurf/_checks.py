"""Input checks shared by the public entry points.

Every check raises ``ValueError`` or ``TypeError`` whose message names the argument and the expected
shape or range, as kornia does at its boundaries.
"""
from __future__ import annotations

from typing import Sequence

import torch
from torch import Tensor

__all__ = ["check_tensor", "check_points", "check_finite", "as_time", "floating_dtype_of"]


def check_tensor(x: object, name: str) -> Tensor:
    if not isinstance(x, Tensor):
        raise TypeError(f"{name} must be a torch.Tensor, got {type(x).__name__}")
    return x


def check_points(x: object, name: str = "x", dims: Sequence[int] = (2, 3), batched: bool = True) -> Tensor:
    """Check ``x`` has shape ``(N, D)`` (``batched``) or ``(..., D)`` with ``D`` in ``dims``, floating."""
    x = check_tensor(x, name)
    if batched and x.dim() != 2:
        raise ValueError(f"{name} must have shape (N, D) with D in {tuple(dims)}, got {tuple(x.shape)}")
    if x.dim() < 1 or x.shape[-1] not in dims:
        raise ValueError(f"{name} must have shape (..., D) with D in {tuple(dims)}, got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise TypeError(f"{name} must be a floating point tensor, got {x.dtype}")
    return x


def check_finite(x: Tensor, name: str) -> Tensor:
    # A finite sum has only finite terms: one reduction, several times cheaper than an elementwise test on
    # CPU; the elementwise test runs only when the sum is not finite (a NaN/inf entry, or an overflow).
    if bool(torch.isfinite(x.detach().sum())):
        return x
    if not bool(torch.isfinite(x).all()):
        raise ValueError(f"{name} must be finite, got {int((~torch.isfinite(x)).sum())} non-finite entries")
    return x


def as_time(t: object, like: Tensor, name: str = "t", check: bool = True) -> Tensor:
    """Return ``t`` as a 0-dim tensor with ``like``'s dtype and device (gradients are kept).

    ``check=False`` skips the value check, for use inside torch.func transforms where ``t`` may be a
    dual tensor whose value cannot be read.
    """
    if isinstance(t, Tensor):
        if t.numel() != 1:
            raise ValueError(f"{name} must be a float or a 0-dim tensor, got shape {tuple(t.shape)}")
        t = t.reshape(())
        if t.dtype != like.dtype or t.device != like.device:
            t = t.to(dtype=like.dtype, device=like.device)
    elif isinstance(t, (int, float)):
        t = torch.tensor(float(t), dtype=like.dtype, device=like.device)
    else:
        raise TypeError(f"{name} must be a float or a 0-dim tensor, got {type(t).__name__}")
    if check and not bool(torch.isfinite(t)):
        raise ValueError(f"{name} must be finite, got {float(t)}")
    return t


def floating_dtype_of(*tensors: Tensor) -> torch.dtype:
    for x in tensors:
        if isinstance(x, Tensor) and x.is_floating_point():
            return x.dtype
    return torch.get_default_dtype()
