"""Curvature invariance (eq 7/8): the curvatures are carried unchanged by the material point.

``dC/dt = ∇C·v + ∂C/∂t = 0`` for C = K, H in 3D (eq 8) and C = κ in 2D (eq 7): one linear row per
curvature. The space-time gradients come from the jet (:mod:`torchsurf.geometry.jet`), which builds them
by the chain rule through (∇f, ∇²f) — the automatic-differentiation form of the paper's appendix A.
"""
from __future__ import annotations

from typing import Tuple

import torch
from torch import Tensor

from ..linalg.small import fma

from ..geometry.jet import SurfaceJet
from .frame import SurfaceFrame

__all__ = ["curvature_rows", "CURVATURE_ORDER"]

#: Curvature C scales as length^-p (K: 2, H: 1, κ: 1); its row is multiplied by ℓ^(p+1) to be a speed.
CURVATURE_ORDER = {3: (2, 1), 2: (1,)}


def curvature_rows(j: SurfaceJet, frame: SurfaceFrame) -> Tuple[Tensor, Tensor]:
    """Rows ``A a = b`` of eq 8 (3D) / eq 7 (2D) in the tangential unknowns.

    Returns:
        ``A`` ``(N, C, D-1)`` and ``b`` ``(N, C)`` with C = 2 (K, H) in 3D and 1 (κ) in 2D (views of
        point-last storage, see :mod:`torchsurf.geometry.jet`).
    """
    ell = frame.length
    ell2 = ell * ell
    # ℓ^(p+1) per curvature, by products (pow is several times slower on CPU), (C, N).
    s = torch.stack([ell2 * ell if p == 2 else ell2 for p in CURVATURE_ORDER[j.dim]])
    G = j.curvature_grad.movedim(0, -1)  # (C, D, N)
    T, n = frame.tangents.movedim(0, -1), frame.normal.t()  # (D, D-1, N), (D, N)
    # ∇C·T and ∇C·n as multiply-add chains over the D axes (no broadcast temporaries; a fixed order).
    GT = G[:, 0, None] * T[0]  # (C, D-1, N)
    Gn = G[:, 0] * n[0]  # (C, N)
    for i in range(1, G.shape[1]):
        GT = fma(GT, G[:, i, None], T[i])
        Gn = fma(Gn, G[:, i], n[i])
    A = GT * s[:, None]
    b = torch.addcmul(j.curvature_t.t(), Gn, frame.normal_speed).mul_(-s)
    return A.movedim(-1, 0), b.t()
