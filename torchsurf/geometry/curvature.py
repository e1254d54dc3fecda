"""Curvatures of the level sets of ``f`` from its gradient and Hessian (eq 9).

Sign convention: ``f`` is positive inside, and curvatures are signed so that spheres and circles are
positive (a lone blob's level set of radius r has H = 1/r, K = 1/r², κ = 1/r). The paper's eq 9 writes
H for the opposite sign of f; K is the same for both signs.
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["mean_curvature", "gaussian_curvature", "curve_curvature", "curvatures", "CURVATURE_NAMES"]

#: Names of the curvature columns, by dimension.
CURVATURE_NAMES = {2: ("kappa",), 3: ("K", "H")}


def _parts(q: Tensor, hess: Tensor):
    qq = (q * q).sum(-1)
    qn = qq.sqrt()
    lap = torch.diagonal(hess, dim1=-2, dim2=-1).sum(-1)
    Hq = (hess @ q.unsqueeze(-1)).squeeze(-1)
    qHq = (q * Hq).sum(-1)
    return qq, qn, lap, Hq, qHq


def mean_curvature(q: Tensor, hess: Tensor) -> Tensor:
    """Mean curvature ``H = −½ (Δf/|q| − qᵀHq/|q|³)`` (eq 9, sign for f positive inside). ``(N, 3), (N, 3, 3) -> (N,)``."""
    qq, qn, lap, _, qHq = _parts(q, hess)
    return -0.5 * (lap / qn - qHq / (qq * qn))


def gaussian_curvature(q: Tensor, hess: Tensor) -> Tensor:
    """Gaussian curvature ``K`` of eq 9. ``(N, 3), (N, 3, 3) -> (N,)``."""
    qq, _, lap, Hq, qHq = _parts(q, hess)
    trH2 = (hess * hess.transpose(-1, -2)).sum((-1, -2))
    qH2q = (Hq * Hq).sum(-1)  # qᵀH²q for symmetric H
    return (lap * lap - trH2) / (2 * qq) + (qH2q - lap * qHq) / (qq * qq)


def curve_curvature(q: Tensor, hess: Tensor) -> Tensor:
    """Curvature of a 2D level-set curve, ``κ = −(Δf/|q| − qᵀHq/|q|³)``. ``(N, 2), (N, 2, 2) -> (N,)``."""
    qq, qn, lap, _, qHq = _parts(q, hess)
    return -(lap / qn - qHq / (qq * qn))


def curvatures(q: Tensor, hess: Tensor) -> Tensor:
    """The curvature columns the invariance conditions use: ``(K, H)`` in 3D, ``(κ,)`` in 2D. ``-> (N, C)``."""
    if q.shape[-1] == 3:
        return torch.stack([gaussian_curvature(q, hess), mean_curvature(q, hess)], dim=-1)
    return curve_curvature(q, hess).unsqueeze(-1)
