"""Curvatures of the level sets of ``f`` from its gradient and Hessian (eq 9).

Sign convention: ``f`` is positive inside, and curvatures are signed so that spheres and circles are
positive (a lone blob's level set of radius r has H = 1/r, K = 1/r², κ = 1/r). The paper's eq 9 writes
H for the opposite sign of f; K is the same for both signs.
"""
from __future__ import annotations

import torch
from torch import Tensor

__all__ = ["mean_curvature", "gaussian_curvature", "curve_curvature", "curvatures", "curvature_partials",
           "CURVATURE_NAMES"]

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


def curvature_partials(q: Tensor, hess: Tensor):
    """Curvature columns and their partial derivatives in ``q = ∇f`` and ``M = ∇²f`` (appendix A's chain rule).

    With ``g = |q|``, ``L = tr M``, ``Q = qᵀMq``, ``Q₂ = qᵀM²q``, ``F = M:M`` and ``S = L/g − Q/g³``
    (so ``H = −S/2``, ``κ = −S``):

    - ``∂S/∂q = −L q/g³ − 2 M q/g³ + 3 Q q/g⁵``, ``∂S/∂M = I/g − q qᵀ/g³``;
    - ``∂K/∂q = −(L² − F) q/g⁴ + 2(M²q − L Mq)/g⁴ − 4(Q₂ − L Q) q/g⁶``,
      ``∂K/∂M = (L I − M)/g² + (q(Mq)ᵀ + (Mq)qᵀ − Q I − L q qᵀ)/g⁴``.

    The ``M`` partials are the symmetric ones: contract them only with symmetric tensors (Hessians, slices
    of the third derivative, ``∂t ∇²f``). Closed form because it is ~5× faster than forward-mode AD through
    :func:`curvatures`; the tests hold the two equal.

    Args:
        q: ``(N, D)`` gradients (non-zero), D = 2 or 3.
        hess: ``(N, D, D)`` symmetric Hessians.

    Returns:
        ``C (N, C)``, ``dC_dq (N, C, D)``, ``dC_dM (N, C, D, D)``, columns as in :func:`curvatures`.
    """
    D = q.shape[-1]
    qq, g, L, Mq, Q = _parts(q, hess)
    g3 = qq * g
    g5 = g3 * qq
    eye = torch.eye(D, dtype=q.dtype, device=q.device)
    qqT = q.unsqueeze(-1) * q.unsqueeze(-2)
    S = L / g - Q / g3
    dS_dq = (-(L / g3)).unsqueeze(-1) * q - (2.0 / g3).unsqueeze(-1) * Mq + (3.0 * Q / g5).unsqueeze(-1) * q
    dS_dM = (1.0 / g)[:, None, None] * eye - (1.0 / g3)[:, None, None] * qqT
    if D == 2:
        return (-S).unsqueeze(-1), (-dS_dq).unsqueeze(1), (-dS_dM).unsqueeze(1)
    M2q = (hess * Mq.unsqueeze(-2)).sum(-1)
    Q2 = (Mq * Mq).sum(-1)  # qᵀM²q for symmetric M
    F = (hess * hess).sum((-1, -2))
    g4 = qq * qq
    g6 = g4 * qq
    A, B = L * L - F, Q2 - L * Q
    K = A / (2 * qq) + B / g4
    dK_dq = (-(A / g4)).unsqueeze(-1) * q + (2.0 / g4).unsqueeze(-1) * (M2q - L.unsqueeze(-1) * Mq) \
        - (4.0 * B / g6).unsqueeze(-1) * q
    qMq = q.unsqueeze(-1) * Mq.unsqueeze(-2)
    dK_dM = (1.0 / qq)[:, None, None] * (L[:, None, None] * eye - hess) \
        + (1.0 / g4)[:, None, None] * (qMq + qMq.transpose(-1, -2) - Q[:, None, None] * eye - L[:, None, None] * qqT)
    C = torch.stack([K, -0.5 * S], dim=-1)
    return C, torch.stack([dK_dq, -0.5 * dS_dq], dim=1), torch.stack([dK_dM, -0.5 * dS_dM], dim=1)
