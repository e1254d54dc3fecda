"""Closed-form linear algebra of many tiny symmetric systems (k ≤ 2 unknowns per point).

Everything works with the point index last (``(k, k, N)`` matrices, ``(k, N)`` vectors): each per-point
product is then a multiply-add over rows of N contiguous numbers, several times faster on CPU than
batched ``bmm`` over N tiny matrices. No LAPACK call is made, so nothing non-finite can abort one, and
every rank decision is a per-point ``torch.where`` (no host synchronisation, no value-dependent branch).

The rank rule (:func:`rank_threshold`): an eigenvalue ``λ`` of a normal matrix ``AᵀA`` counts as zero when

    ``λ ≤ τ = (c √ε)² · max(1, λ_max)``,   i.e. a singular value ``σ ≤ c √ε · max(1, σ_max)``,

with ``ε`` the machine epsilon of the dtype and ``c`` = :data:`RANK_FACTOR`. The rows are dimensionless
speeds of order one, so ``max(1, σ_max)`` is their size. A direction along which the rows are that small is
dominated by round-off (the jet's third derivatives lose a few digits to cancellation, and an exactly
spherical region has rows that are round-off only): solving along it would amplify round-off by
``1/σ`` past ``√ε`` of the speed. float32 and float64 get different thresholds by construction.

An absolute threshold (``tol=`` of the solvers) is raised to the round-off floor :func:`roundoff_floor`,
``16 ε λ_max``: an eigenvalue below it is the round-off of the closed-form eigenvalues and determinant, and
inverting along it divides by a number that can be exactly zero (NaN). The rank rule's ``τ`` is always
above the floor, so it never changes the default.
"""
from __future__ import annotations

from typing import Dict, Optional, Tuple

import torch
from torch import Tensor

__all__ = ["fma", "RANK_FACTOR", "ROUNDOFF_FACTOR", "rank_threshold", "roundoff_floor", "sym_eigvalsh", "sym_eigvalsh_cf", "rank_aware_solve_cf",
           "fixed_directions_cf", "prioritised_solve_cf", "solve2_cf"]

#: ``c`` of the rank rule: a singular value must exceed ``c √ε`` (float64: 1.5e-6; float32: 3.5e-2) of the
#: rows' size to count. Measured by ``benchmarks/velocity_accuracy.py``: rows of exactly spherical regions
#: are 1e-13 … 1e-10 in float64, and determined directions with σ just above the threshold still give
#: velocities exact to ~1e-9.
RANK_FACTOR = 100.0


def _wrapped(t) -> bool:
    return isinstance(t, Tensor) and torch._C._functorch.is_functorch_wrapped_tensor(t)


def fma(out: Tensor, a: Tensor, b: Tensor, value: float = 1.0) -> Tensor:
    """``out + value · a · b``, in place on ``out`` (one pass, no allocation: the multiply-add chains of the
    point-last code), except under ``torch.compile`` or a ``torch.func`` transform, where it is out of place
    (in-place ``addcmul_`` has no vmap batching rule: a per-sample loop). Use only on an ``out`` that the
    caller owns (a fresh temporary). Returns the result."""
    # ``out`` is wrapped whenever ``a`` or ``b`` is, in the chains that use this (``out`` starts as a product).
    if torch.compiler.is_compiling() or torch._C._functorch.is_functorch_wrapped_tensor(out):
        return torch.addcmul(out, a, b, value=value)
    return out.addcmul_(a, b, value=value)


def rank_threshold(lam_max: Tensor, factor: float = RANK_FACTOR, tol: Optional[float] = None) -> Tensor:
    """Eigenvalue threshold ``τ = factor² ε max(1, λ_max)`` of the rank rule, elementwise, in the dtype of
    ``lam_max`` (see the module docstring); with ``tol``, that absolute threshold instead, raised to
    :func:`roundoff_floor` (the solvers' ``tol=`` option)."""
    if tol is not None:
        return torch.full_like(lam_max, float(tol)).maximum(roundoff_floor(lam_max))
    eps = torch.finfo(lam_max.dtype).eps
    return (factor * factor * eps) * torch.clamp_min(lam_max, 1.0)


#: ``16`` of :func:`roundoff_floor`: the closed-form eigenvalues and Cramer determinant of a 2×2 normal matrix
#: lose about ``ε λ_max`` (a few ulps) to cancellation.
ROUNDOFF_FACTOR = 16.0


def roundoff_floor(lam_max: Tensor) -> Tensor:
    """``16 ε |λ_max|``, elementwise, in the dtype of ``lam_max``: the least eigenvalue threshold any solve
    uses, whatever absolute ``tol`` it was given (see the module docstring).

    Example:
        >>> import torch
        >>> from torchsurf.linalg import roundoff_floor
        >>> float(roundoff_floor(torch.tensor([1.0]))) == 16 * torch.finfo(torch.float32).eps
        True
    """
    return (ROUNDOFF_FACTOR * torch.finfo(lam_max.dtype).eps) * lam_max.abs()


def sym_eigvalsh(M: Tensor) -> Tensor:
    """Ascending eigenvalues of symmetric ``(N, k, k)`` matrices, k ∈ {0, 1, 2}, in closed form: ``(N, k)``.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import sym_eigvalsh
        >>> sym_eigvalsh(torch.tensor([[[2.0, 1.0], [1.0, 2.0]]]))
        tensor([[1., 3.]])
    """
    return sym_eigvalsh_cf(M.movedim(0, -1)).t()


def sym_eigvalsh_cf(M: Tensor) -> Tensor:
    """:func:`sym_eigvalsh` with the point index last: ``(k, k, N) -> (k, N)``."""
    k = M.shape[0]
    if k <= 1:
        return M.diagonal(dim1=0, dim2=1).t()
    a, b, d = M[0, 0], 0.5 * (M[0, 1] + M[1, 0]), M[1, 1]
    mean = 0.5 * (a + d)
    h = 0.5 * (a - d)
    rad = torch.sqrt(h * h + b * b)
    return torch.stack([mean - rad, mean + rad])


def _safe(den: Tensor, ok: Tensor) -> Tensor:
    """``den`` where ``ok``, else 1: a denominator whose quotient is discarded stays finite in the backward."""
    return torch.where(ok, den, torch.ones_like(den))


def solve2_cf(M: Tensor, r: Tensor, ok: Tensor) -> Tensor:
    """``M⁻¹ r`` for ``(2, 2, N)`` matrices by Cramer's rule where ``ok``, zero elsewhere: ``(2, N)``."""
    det = M[0, 0] * M[1, 1] - M[0, 1] * M[1, 0]
    det = _safe(det, ok)
    a = torch.stack([M[1, 1] * r[0] - M[0, 1] * r[1], M[0, 0] * r[1] - M[1, 0] * r[0]]) / det
    return torch.where(ok, a, torch.zeros_like(a))


def _top_eigenvector(M: Tensor, ok: Tensor) -> Tuple[Tensor, Tensor]:
    """Unit eigenvectors ``(u_max, u_min)`` ``(2, N)`` each of symmetric ``(2, 2, N)`` matrices where ``ok``
    (eigenvalues distinct there); elsewhere the axes, with finite gradients."""
    y = M[0, 1] + M[1, 0]
    x = M[0, 0] - M[1, 1]
    theta = 0.5 * torch.atan2(torch.where(ok, y, torch.zeros_like(y)), torch.where(ok, x, torch.ones_like(x)))
    c, s = torch.cos(theta), torch.sin(theta)
    return torch.stack([c, s]), torch.stack([-s, c])


def _matvec(M: Tensor, u: Tensor) -> Tensor:
    """``M u`` for ``(2, 2, N)`` and ``(2, N)``."""
    return torch.stack([M[0, 0] * u[0] + M[0, 1] * u[1], M[1, 0] * u[0] + M[1, 1] * u[1]])


def _quad(M: Tensor, u: Tensor) -> Tensor:
    """``uᵀ M u`` for ``(2, 2, N)`` and ``(2, N)``: ``(N,)``."""
    return (u * _matvec(M, u)).sum(0)


def rank_aware_solve_cf(Nm: Tensor, r: Tensor, tau: Tensor, eig: Optional[Tensor] = None
                        ) -> Tuple[Tensor, Tensor, Tensor]:
    """Minimal-norm least-squares solution of ``Nm a = r`` with eigenvalues ``≤ tau`` treated as zero, with
    the point index last: ``Nm`` ``(k, k, N)``, ``r`` ``(k, N)``, ``tau`` ``(N,)`` (``eig``: the eigenvalues of
    ``Nm`` if the caller has them).

    Returns ``a`` ``(k, N)``, the rank ``(N,)`` (int64) and the eigenvalues ``(k, N)`` (ascending).
    """
    k = Nm.shape[0]
    if eig is None:
        with torch.no_grad():
            eig = sym_eigvalsh_cf(Nm)
    if k == 0:
        return r, torch.zeros(r.shape[-1], dtype=torch.long, device=r.device), eig
    tau = torch.maximum(tau, roundoff_floor(eig[-1]))
    if k == 1:
        full = eig[0] > tau
        lam = Nm[0, 0]
        a = torch.where(full, r[0] / _safe(lam, full), torch.zeros_like(lam))
        return a.unsqueeze(0), full.long(), eig
    full = eig[0] > tau
    rank1 = ~full & (eig[1] > tau)
    a_full = solve2_cf(Nm, r, full)
    u, _ = _top_eigenvector(Nm, rank1)
    lam = _safe(_quad(Nm, u), rank1)
    a_r1 = u * ((u * r).sum(0) / lam)
    a = torch.where(full, a_full, torch.where(rank1, a_r1, torch.zeros_like(a_full)))
    return a, full.long() + (full | rank1).long(), eig


def _mm(A: Tensor, B: Tensor) -> Tensor:
    """``A B`` for ``(k, k, N)`` matrices."""
    return (A[:, :, None] * B[None]).sum(1)


def fixed_directions_cf(N1: Tensor, r1: Tensor, tau1: Tensor, eig: Optional[Tensor] = None
                        ) -> Tuple[Tensor, Tensor, Tensor]:
    """What the rows with normal equations ``N1 a = r1`` fix: the part ``a₁`` ``(k, N)`` of the solution in
    the directions they determine (eigenvalues above ``tau1`` ``(N,)``), the projector ``P`` ``(k, k, N)`` on
    the remaining (free) directions, and the rank ``(N,)``; the point index last, k ≤ 2.

    Every solution that the rows allow is ``a₁ + P z`` (up to round-off along the free directions).
    """
    k, N = r1.shape
    eye = torch.eye(k, dtype=r1.dtype, device=r1.device)[:, :, None].expand(k, k, N)
    if eig is None:
        with torch.no_grad():
            eig = sym_eigvalsh_cf(N1)
    tau1 = torch.maximum(tau1, roundoff_floor(eig[-1]))
    if k == 1:
        full = eig[0] > tau1
        a = torch.where(full, r1[0] / _safe(N1[0, 0], full), torch.zeros_like(r1[0])).unsqueeze(0)
        P = torch.where(full, torch.zeros_like(eye), eye)
        return a, P, full.long()
    full = eig[0] > tau1
    rank1 = ~full & (eig[1] > tau1)
    u, w = _top_eigenvector(N1, rank1)
    a_r1 = u * ((u * r1).sum(0) / _safe(_quad(N1, u), rank1))
    a = torch.where(full, solve2_cf(N1, r1, full), torch.where(rank1, a_r1, torch.zeros_like(a_r1)))
    P = torch.where(full, torch.zeros_like(eye), torch.where(rank1, w[:, None] * w[None], eye))
    return a, P, full.long() + (full | rank1).long()


def prioritised_solve_cf(N1: Tensor, r1: Tensor, N2: Optional[Tensor] = None, r2: Optional[Tensor] = None,
                         tau1: Optional[Tensor] = None, tau2: Optional[Tensor] = None,
                         want_reduced: bool = False) -> Tuple[Tensor, Dict[str, Tensor]]:
    """Lexicographic (prioritised) least squares for k ≤ 2 unknowns per point, with the point index last.

    The primary rows (normal equations ``N1 a = r1``) decide every direction of the unknown space that they
    determine (eigenvalues of ``N1`` above ``tau1``); the secondary rows (``N2 a = r2``) decide only the
    remaining directions, the numerical null space of the primary ones:

        ``a = a₁ + P z``,  ``a₁ = Σ_{λᵢ > τ₁} uᵢ (uᵢ·r1)/λᵢ``,  ``z = argmin ‖A₂ (a₁ + P z) − b₂‖``,

    ``P`` the projector on that null space (:func:`fixed_directions_cf`); the secondary system restricted to
    it is solved with the rank rule again (``tau2``). Without secondary rows the free directions get zero.

    Args:
        N1, N2: symmetric ``(k, k, N)``.
        r1, r2: ``(k, N)``.
        tau1, tau2: eigenvalue thresholds ``(N,)``; default :func:`rank_threshold` of each matrix; a given
            one is raised to :func:`roundoff_floor` of its matrix.
        want_reduced: also return ``reduced``: ``(Nr (k, k, N), rr (k, N))``, the normal equations of the
            reduced quadratic ``‖A₁ Q a − b₁‖² + ‖A₂ P a − (b₂ − A₂ a₁)‖²`` (``Q = I − P``) whose minimiser is
            this solution — what the iterative solvers minimise.

    Returns:
        ``a`` ``(k, N)`` and a dict: ``rank`` ``(N,)`` (the primary rank), ``eigenvalues`` ``(k, N)`` of ``N1``,
        ``threshold`` ``(N,)`` (``tau1`` as used), ``secondary_rank`` ``(N,)`` (the secondary rank on the free
        directions), and ``reduced`` if asked.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import prioritised_solve_cf
        >>> N1 = torch.tensor([[1.0, 0.0], [0.0, 0.0]])[:, :, None]  # the primary rows fix a[0] = 2
        >>> r1 = torch.tensor([2.0, 0.0])[:, None]
        >>> N2 = torch.eye(2)[:, :, None]  # the secondary rows want a = (5, 3)
        >>> r2 = torch.tensor([5.0, 3.0])[:, None]
        >>> prioritised_solve_cf(N1, r1, N2, r2)[0].squeeze(-1)
        tensor([2., 3.])
    """
    k, N = r1.shape
    with torch.no_grad():
        eig1 = sym_eigvalsh_cf(N1)
        if tau1 is None:
            tau1 = rank_threshold(eig1[-1] if k else r1.new_zeros(N))
        elif k:
            tau1 = torch.maximum(tau1, roundoff_floor(eig1[-1]))
    info: Dict[str, Tensor] = {"eigenvalues": eig1, "threshold": tau1}
    zero_rank = torch.zeros(N, dtype=torch.long, device=r1.device)
    if k == 0:
        info.update(rank=zero_rank, secondary_rank=zero_rank)
        return r1, info
    if N2 is None:
        a, rank, _ = rank_aware_solve_cf(N1, r1, tau1)
        info.update(rank=rank, secondary_rank=zero_rank)
        if want_reduced:
            info["reduced"] = (N1, r1)
        return a, info
    with torch.no_grad():
        eig2 = sym_eigvalsh_cf(N2)
        if tau2 is None:
            tau2 = rank_threshold(eig2[-1])
        else:
            tau2 = torch.maximum(tau2, roundoff_floor(eig2[-1]))
    if want_reduced or k == 1:
        a1, P, rank = fixed_directions_cf(N1, r1, tau1, eig1)
        # The secondary rows on the free directions: P N2 P z = P (r2 − N2 a₁), minimal norm, rank rule.
        N2f = _mm(P, _mm(N2, P))
        r2f = _pvec(P, r2 - _pvec(N2, a1))
        z, rank2, _ = rank_aware_solve_cf(N2f, r2f, tau2)
        info.update(rank=rank, secondary_rank=rank2)
        if want_reduced:
            Q = torch.eye(k, dtype=r1.dtype, device=r1.device)[:, :, None] - P
            info["reduced"] = (_mm(Q, _mm(N1, Q)) + N2f, _pvec(Q, r1) + r2f)
        return a1 + _pvec(P, z), info
    # k = 2, the hot path: the same solution case by case, without forming P (half the work).
    full = eig1[0] > tau1
    rank1 = ~full & (eig1[1] > tau1)
    none = ~(full | rank1)
    a_full = solve2_cf(N1, r1, full)  # rank 2: the primary rows alone
    u, w = _top_eigenvector(N1, rank1)  # rank 1: primary along u, secondary along w ⊥ u
    a1 = u * ((u * r1).sum(0) / _safe(_quad(N1, u), rank1))
    ww = _quad(N2, w)
    ok_w = rank1 & (ww > tau2)
    z = torch.where(ok_w, (w * (r2 - _matvec(N2, a1))).sum(0) / _safe(ww, ok_w), torch.zeros_like(ww))
    a_none, rank2, _ = rank_aware_solve_cf(N2, r2, tau2, eig2)  # rank 0: the secondary rows alone
    a = torch.where(full, a_full, torch.where(rank1, a1 + w * z, torch.where(none, a_none, torch.zeros_like(a_full))))
    zero = torch.zeros_like(rank2)
    info.update(rank=full.long() + (full | rank1).long(),
                secondary_rank=torch.where(rank1, ok_w.long(), torch.where(none, rank2, zero)))
    return a, info


def _pvec(M: Tensor, u: Tensor) -> Tensor:
    """``M u`` for ``(k, k, N)`` and ``(k, N)``."""
    return (M * u[None]).sum(1)
