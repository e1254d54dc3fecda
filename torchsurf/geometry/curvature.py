"""Curvatures of the level sets of ``f`` from its gradient and Hessian (eq 9).

Sign convention: ``f`` is positive inside, and curvatures are signed so that spheres and circles are
positive (a lone blob's level set of radius r has H = 1/r, K = 1/r², κ = 1/r). The paper's eq 9 writes
H for the opposite sign of f; K is the same for both signs.
"""
from __future__ import annotations

import torch
from torch import Tensor

from ..linalg.small import fma

__all__ = ["mean_curvature", "gaussian_curvature", "curve_curvature", "curvatures", "curvature_partials",
           "curvature_rates_cf", "CURVATURE_NAMES"]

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


def curvature_rates_cf(q: Tensor, hess: Tensor, third: Tensor, q_t: Tensor, hess_t: Tensor):
    r"""Curvature columns and their space-time derivatives, with the point index last.

    The chain rule of :func:`curvature_partials` (∇C = ∂C/∂q · ∇²f + ∂C/∂M : ∇³f, ∂C/∂t = ∂C/∂q · ∇f_t +
    ∂C/∂M : ∂t∇²f) with the contractions done in closed form, so the partials are never formed: for a
    symmetric ``X``, ``∂S/∂M : X = tr X/g − qᵀXq/g³`` and
    ``∂K/∂M : X = (L tr X − M:X)/g² + (2 (Mq)ᵀXq − Q tr X − L qᵀXq)/g⁴``, and ``∂C/∂q · M`` needs only
    ``Mq``, ``M²q``, ``M³q`` (notation of :func:`curvature_partials`). About half the arithmetic of forming
    the partials and contracting them, every product over rows of ``N`` contiguous points (fast on CPU), and
    every sum in a fixed order (a point's values do not depend on its batch).

    Args:
        q: ``(D, N)`` gradients (non-zero), D = 2 or 3.
        hess: ``(D, D, N)`` symmetric Hessians ``M``.
        third: ``(D, D, D, N)`` symmetric third derivatives.
        q_t: ``(D, N)`` time derivatives of the gradients.
        hess_t: ``(D, D, N)`` time derivatives of the Hessians (symmetric).

    Returns:
        ``C (C, N)``, ``∇C (C, D, N)``, ``∂C/∂t (C, N)``, columns as in :func:`curvatures`.
    """
    D = q.shape[0]
    # Symmetric matrices are used by rows (M[j] = M[:, j], contiguous); vector expressions are built as
    # multiply-add chains (one allocation each, and a fixed order: a point's values do not depend on its
    # batch). Rows and entries are unbound once (indexing costs a dispatch each).
    rows = lambda A: A.unbind(0)  # noqa: E731
    entries = lambda A: [r.unbind(0) for r in A.unbind(0)]  # noqa: E731

    def mv(A_rows, v) -> Tensor:  # symmetric (D, D, N) by rows @ (D, N) rows -> (D, N)
        out = A_rows[0] * v[0]
        for j in range(1, D):
            out = fma(out, A_rows[j], v[j])
        return out

    def dot(a, b) -> Tensor:  # rows of two (D, N) -> (N,)
        out = a[0] * b[0]
        for i in range(1, D):
            out = fma(out, a[i], b[i])
        return out

    def frob(A, B) -> Tensor:  # A : B of symmetric (D, D, N) given by entries -> (N,), over i ≤ j
        out = A[0][0] * B[0][0]
        for i in range(D):
            for j in range(i, D):
                if i or j:
                    out = fma(out, A[i][j], B[i][j], value=1.0 if i == j else 2.0)
        return out

    def trace(A) -> Tensor:  # entries -> Σ A[i][i]
        out = A[0][0].clone()
        for i in range(1, D):
            out.add_(A[i][i])
        return out

    def combo(*terms) -> Tensor:  # Σ vector · coefficient, (D, N) · (N,)
        out = terms[0][0] * terms[0][1]
        for vec, coef in terms[1:]:
            out = fma(out, vec, coef)
        return out

    qs, gts, M_r, M_e, Mt_r, Mt_e = rows(q), rows(q_t), rows(hess), entries(hess), rows(hess_t), entries(hess_t)
    T_r, T_e = rows(third), entries(third)  # (D, D, N) slabs; (D, N) entries T[i][j] = ∂_k M_ij
    qq = dot(qs, qs)
    ig2 = 1.0 / qq
    ig1 = ig2 * qq.sqrt()  # 1/g
    ig3 = ig2 * ig1
    L = trace(M_e)
    Mq = mv(M_r, qs)
    Mqs = rows(Mq)
    M2q = mv(M_r, Mqs)
    Q = dot(qs, Mqs)
    Tq = T_r[0] * qs[0]  # Σ_i q_i ∇³f_ijk, (D, D, N), symmetric in (j, k)
    for i in range(1, D):
        Tq = fma(Tq, T_r[i], qs[i])
    Tq_r = rows(Tq)
    qTq = mv(Tq_r, qs)  # qᵀ (∂_k M) q
    trT = trace(T_e)  # tr ∂_k M
    Mtq = mv(Mt_r, qs)
    qgt, Mqgt, trMt, qMtq = dot(qs, gts), dot(Mqs, gts), trace(Mt_e), dot(qs, rows(Mtq))

    S = L * ig1 - Q * ig3  # H = −S/2, κ = −S
    alpha = 3.0 * Q * ig3 * ig2 - L * ig3  # ∂S/∂q = α q − 2 Mq/g³
    # ∇S = α Mq − 2 M²q/g³ + tr(∂M)/g − qᵀ(∂M)q/g³ and the same with ∂t.
    S_x = combo((Mq, alpha), (M2q, -2.0 * ig3), (trT, ig1), (qTq, -ig3))
    S_t = alpha * qgt - 2.0 * ig3 * Mqgt + ig1 * trMt - ig3 * qMtq
    if D == 2:
        return (-S).unsqueeze(0), (-S_x).unsqueeze(0), (-S_t).unsqueeze(0)

    ig4 = ig2 * ig2
    F = frob(M_e, M_e)
    M2qs = rows(M2q)
    A, B = L * L - F, dot(Mqs, Mqs) - L * Q
    K = 0.5 * A * ig2 + B * ig4
    gamma = -(A * ig4) - 4.0 * B * ig4 * ig2  # ∂K/∂q = γ q + 2 (M²q − L Mq)/g⁴
    MT = frob(M_e, T_e)  # M : ∂_k M, (D, N)
    # ∇K = γ Mq + 2 (M³q − L M²q)/g⁴ + (L tr ∂M − M:∂M)/g² + (2 (Mq)ᵀ(∂M)q − Q tr ∂M − L qᵀ(∂M)q)/g⁴
    two_ig4 = 2.0 * ig4
    K_x = combo((Mq, gamma), (mv(M_r, M2qs), two_ig4), (M2q, -two_ig4 * L), (trT, ig2 * L - ig4 * Q),
                (MT, -ig2), (mv(Tq_r, Mqs), two_ig4), (qTq, -ig4 * L))
    MMt = frob(M_e, Mt_e)
    K_t = gamma * qgt + two_ig4 * (dot(M2qs, gts) - L * Mqgt) + ig2 * (L * trMt - MMt) \
        + ig4 * (2.0 * dot(Mqs, rows(Mtq)) - Q * trMt - L * qMtq)
    return torch.stack([K, -0.5 * S]), torch.stack([K_x, -0.5 * S_x]), torch.stack([K_t, -0.5 * S_t])
