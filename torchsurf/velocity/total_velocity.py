"""Stam & Schmidt's Total Velocity (eq 5): the unit normal is carried unchanged by the material point.

``d/dt (q/|q|) = P(∇f_t + ∇²f v)/|q| = 0``: D rows of rank D−1; projected on the tangent basis T they
are D−1 independent rows. Exact for translations, wrong for rotations (normals rotate).
"""
from __future__ import annotations

from typing import Tuple

import torch
from torch import Tensor

from ..linalg.small import fma

from ..geometry.jet import SurfaceJet
from .frame import SurfaceFrame

__all__ = ["total_velocity_rows"]


def total_velocity_rows(j: SurfaceJet, frame: SurfaceFrame) -> Tuple[Tensor, Tensor]:
    """Rows ``A a = b`` in the tangential unknowns ``a`` (``v = v_n n + T a``), scaled by ``ℓ`` to speeds.

    Returns:
        ``A`` ``(N, D-1, D-1)`` and ``b`` ``(N, D-1)`` (views of point-last storage: the products below
        run over leading dimensions, see :mod:`torchsurf.geometry.jet`).
    """
    T, n = frame.tangents.movedim(0, -1), frame.normal.t()  # (D, D-1, N), (D, N)
    H = j.hess.movedim(0, -1)  # (D, D, N)
    D = H.shape[0]
    qn = torch.where(frame.valid, j.grad_norm, torch.ones_like(j.grad_norm))  # always masked: no host sync
    s = torch.where(frame.valid, frame.length / qn, 0.0)
    # Contractions as multiply-add chains over the D axes (no broadcast temporaries; a fixed order).
    HT = H[:, 0, None] * T[0]  # ∇²f T, (D, D-1, N)
    Hn = H[:, 0] * n[0]  # ∇²f n, (D, N)
    for i in range(1, D):
        HT = fma(HT, H[:, i, None], T[i])
        Hn = fma(Hn, H[:, i], n[i])
    rhs = torch.addcmul(j.grad_t.t(), Hn, frame.normal_speed)  # ∇f_t + v_n ∇²f n, (D, N)
    A = T[0, :, None] * HT[0]  # Tᵀ ∇²f T, (D-1, D-1, N)
    b = T[0] * rhs[0]  # Tᵀ rhs, (D-1, N)
    for i in range(1, D):
        A = fma(A, T[i, :, None], HT[i])
        b = fma(b, T[i], rhs[i])
    return (A * s).movedim(-1, 0), (b * -s).t()
