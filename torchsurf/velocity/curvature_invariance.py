"""Curvature invariance (eq 7/8): the curvatures are carried unchanged by the material point.

``dC/dt = ∇C·v + ∂C/∂t = 0`` for C = K, H in 3D (eq 8) and C = κ in 2D (eq 7): one linear row per
curvature. The space-time gradients come from the jet (:mod:`torchsurf.geometry.jet`), which builds them
by the chain rule through (∇f, ∇²f) — the automatic-differentiation form of the paper's appendix A.
"""
from __future__ import annotations

from typing import Tuple

import torch
from torch import Tensor

from ..geometry.jet import SurfaceJet
from .frame import SurfaceFrame

__all__ = ["curvature_rows", "CURVATURE_ORDER"]

#: Curvature C scales as length^-p (K: 2, H: 1, κ: 1); its row is multiplied by ℓ^(p+1) to be a speed.
CURVATURE_ORDER = {3: (2, 1), 2: (1,)}


def curvature_rows(j: SurfaceJet, frame: SurfaceFrame) -> Tuple[Tensor, Tensor]:
    """Rows ``A a = b`` of eq 8 (3D) / eq 7 (2D) in the tangential unknowns.

    Returns:
        ``A`` ``(N, C, D-1)`` and ``b`` ``(N, C)`` with C = 2 (K, H) in 3D and 1 (κ) in 2D.
    """
    p = torch.tensor(CURVATURE_ORDER[j.dim], dtype=frame.length.dtype, device=frame.length.device)
    s = frame.length.unsqueeze(-1) ** (p + 1)  # (N, C)
    G = j.curvature_grad  # (N, C, D)
    A = s.unsqueeze(-1) * (G @ frame.tangents)
    Gn = (G * frame.normal.unsqueeze(-2)).sum(-1)
    b = -s * (j.curvature_t + frame.normal_speed.unsqueeze(-1) * Gn)
    return A, b
