"""Stam & Schmidt's Total Velocity (eq 5): the unit normal is carried unchanged by the material point.

``d/dt (q/|q|) = P(∇f_t + ∇²f v)/|q| = 0``: D rows of rank D−1; projected on the tangent basis T they
are D−1 independent rows. Exact for translations, wrong for rotations (normals rotate).
"""
from __future__ import annotations

from typing import Tuple

import torch
from torch import Tensor

from ..geometry.jet import SurfaceJet
from .frame import SurfaceFrame

__all__ = ["total_velocity_rows"]


def total_velocity_rows(j: SurfaceJet, frame: SurfaceFrame) -> Tuple[Tensor, Tensor]:
    """Rows ``A a = b`` in the tangential unknowns ``a`` (``v = v_n n + T a``), scaled by ``ℓ`` to speeds.

    Returns:
        ``A`` ``(N, D-1, D-1)`` and ``b`` ``(N, D-1)``.
    """
    T, n = frame.tangents, frame.normal
    qn = torch.where(frame.valid, j.grad_norm, torch.ones_like(j.grad_norm))
    s = torch.where(frame.valid, frame.length / qn, torch.zeros_like(qn))[:, None, None]
    HT = j.hess @ T  # (N, D, D-1)
    A = s * (T.transpose(-1, -2) @ HT)
    rhs = j.grad_t + frame.normal_speed.unsqueeze(-1) * (j.hess @ n.unsqueeze(-1)).squeeze(-1)
    b = -s[..., 0] * (T.transpose(-1, -2) @ rhs.unsqueeze(-1)).squeeze(-1)
    return A, b
