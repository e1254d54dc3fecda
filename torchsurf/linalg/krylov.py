"""Preconditioned conjugate gradients with deflation and Galerkin (projected) warm starts.

The operator is a callable ``matvec(x) -> K x`` on tensors of one shape (any shape: they are flattened for
the inner products), symmetric positive definite; the preconditioner ``precond(r) -> M⁻¹ r`` alike, SPD.

Tolerances follow the dtype (:func:`default_rtol`), and :func:`pcg` never divides by a zero or negative
curvature: it stops, with a status, on a breakdown (``(r, z) ≤ 0`` or ``pᵀKp ≤ 0`` in floating point), on
stagnation at the attainable accuracy, and it warns when it runs out of iterations.
"""
from __future__ import annotations

import math
import warnings
from typing import Callable, NamedTuple, Optional

import torch
from torch import Tensor

__all__ = ["pcg", "PCGResult", "Deflation", "deflation", "galerkin_start", "LazyPreconditioner", "default_rtol",
           "identity_preconditioner"]

Operator = Callable[[Tensor], Tensor]

#: The relative residual PCG aims at in float64 (the value every float64 measurement of this project used).
_RTOL_FLOAT64 = 1e-10
#: In a lower precision: this many unit roundoffs (float32: 1.2e-6). pcg stops earlier, with status
#: "attainable", where the dtype cannot deliver it (see :func:`pcg`).
_RTOL_ULPS = 10.0


def default_rtol(dtype: torch.dtype) -> float:
    """Default relative residual of :func:`pcg` for ``dtype``: ``max(1e-10, 10·eps)`` with ``eps =
    torch.finfo(dtype).eps``, i.e. 1e-10 in float64 (the value every float64 measurement of this project
    used) and 1.2e-6 in float32.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import default_rtol
        >>> default_rtol(torch.float64), round(default_rtol(torch.float32), 7)
        (1e-10, 1.2e-06)
    """
    return max(_RTOL_FLOAT64, _RTOL_ULPS * torch.finfo(dtype).eps)


class PCGResult(NamedTuple):
    """What :func:`pcg` returns.

    ``x``: the solution, shaped like ``rhs``; ``iterations``: CG iterations done; ``relative_residual``:
    ``‖rhs − K x‖ / ‖rhs‖`` of the recursively updated residual; ``status``: ``"converged"`` (reached
    ``rtol``), ``"attainable"`` (reached the attainable accuracy of the dtype, above ``rtol``),
    ``"stagnated"`` (near that accuracy, no halving of the residual in ``stagnation_window`` iterations),
    ``"breakdown"`` (a zero or negative ``(r, M⁻¹r)`` or ``pᵀKp`` in floating point: the residual is at
    round-off level, or the operator or the preconditioner is not SPD in this precision), or
    ``"max_iter"`` (ran out of iterations; warned).
    """

    x: Tensor
    iterations: int
    relative_residual: float
    status: str


class Deflation(NamedTuple):
    """A deflation subspace for :func:`pcg` (build it with :func:`deflation`): ``W`` ``(g, *shape)`` g
    vectors shaped like the right-hand side, ``KW`` their products with K, ``Einv`` ``(g, g)`` the inverse of
    ``E = Wᵀ K W``; ``N`` ``(m, *shape)`` (or None): orthonormal modes that K annihilates in this precision
    (their energy is at round-off level), which :func:`pcg` projects out instead of dividing by that
    round-off: the solution has no part along them beyond the start's."""

    W: Tensor
    KW: Tensor
    Einv: Tensor
    N: Optional[Tensor] = None


def identity_preconditioner(r: Tensor) -> Tensor:
    """``M⁻¹ = I`` (plain CG): returns a copy of ``r``."""
    return r.clone()


def _norm_estimate(matvec: Operator, like: Tensor, steps: int = 8) -> float:
    """A lower estimate of ‖K‖₂ by a few power iterations from a fixed (deterministic) start."""
    n = like.numel()
    v = torch.cos(torch.arange(n, dtype=like.dtype, device=like.device) * 0.7 + 0.3).reshape(like.shape)
    est = 0.0
    for _ in range(steps):
        nv = float(torch.linalg.vector_norm(v))
        if not nv > 0:
            break
        v = matvec(v / nv)
        est = float(torch.linalg.vector_norm(v))
    return est


def deflation(W: Tensor, matvec: Operator, null_tol: Optional[float] = None) -> Optional[Deflation]:
    """The deflation subspace spanned by ``W`` for :func:`pcg`.

    A mode of ``span(W)`` whose energy ``wᵀKw / wᵀw`` is at most ``null_tol`` is numerically null: in this
    precision, ``Kw`` is round-off (e.g. the rigid rotations of a sphere in float32, held only by a Tikhonov
    term below float32's resolution), so dividing by ``wᵀKw`` would amplify round-off. Such modes go to
    :attr:`Deflation.N` and :func:`pcg` projects them out (the minimal-norm choice); the others are deflated.

    Args:
        W: ``(g, *shape)`` g linearly independent vectors shaped like the right-hand side (orthonormal ones
            give the best-conditioned ``E``).
        matvec: ``K``, on tensors of ``shape``.
        null_tol: energy at or below which a mode counts as null (default ``100·eps·‖K‖``, ``eps`` of the dtype,
            ``‖K‖`` from a few power iterations: the round-off level of ``wᵀKw``).

    Returns:
        :class:`Deflation`, or None if ``g = 0`` or ``W`` is zero.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import deflation
        >>> K = torch.diag(torch.tensor([1e-8, 1.0, 2.0], dtype=torch.float64))
        >>> d = deflation(torch.eye(3, dtype=torch.float64)[:1], lambda x: K @ x)
        >>> d.W.shape, round(float(d.Einv), 3), d.N is None
        (torch.Size([1, 3]), 100000000.0, True)
        >>> d32 = deflation(torch.eye(3)[:1], lambda x: K.float() @ x, null_tol=1e-6)  # below the tolerance
        >>> d32.W.shape, d32.N.shape
        (torch.Size([0, 3]), torch.Size([1, 3]))
    """
    g = W.shape[0]
    if g == 0:
        return None
    with torch.no_grad():
        KW = torch.stack([matvec(w) for w in W])  # g: a handful of products
        Wf, KWf = W.reshape(g, -1), KW.reshape(g, -1)
        # Energies of the orthonormalised modes: Qᵀ K Q with W = Rᵀ Qᵀ (QR of Wᵀ).
        Q, R = torch.linalg.qr(Wf.t())
        d = R.diagonal().abs()
        keep = d > max(1e-10, 1000.0 * torch.finfo(W.dtype).eps) * d.max().clamp_min(torch.finfo(W.dtype).tiny)
        if not bool(keep.any()):
            return None
        if not bool(keep.all()):  # drop the dependent vectors, then the basis of the rest
            Q, R = torch.linalg.qr(Wf[keep].t())
        KQ = torch.linalg.solve_triangular(R.t(), KWf[keep], upper=False)  # rows (K Q)ᵀ = R⁻ᵀ (K W)ᵀ
        EQ = Q.t() @ KQ.t()
        lam, V = torch.linalg.eigh(0.5 * (EQ + EQ.t()))
        if null_tol is None:
            null_tol = 100.0 * torch.finfo(W.dtype).eps * _norm_estimate(matvec, W[0])
        null = lam <= float(null_tol)
        if not bool(null.any()):  # every mode has energy above round-off: deflate W as given
            E = Wf @ KWf.t()
            L, info = torch.linalg.cholesky_ex(0.5 * (E + E.t()))
            if int(info) == 0:
                return Deflation(W, KW, torch.cholesky_inverse(L))
        # The modes' eigenbasis: QV (orthonormal) with energies lam; null ones projected, the rest deflated.
        B = (Q @ V).t()  # (g', n)
        KB = V.t() @ KQ  # (g', n): K applied to each row of B
        shape = W.shape[1:]
        live = ~null
        Wd = B[live].reshape(-1, *shape)
        return Deflation(Wd, KB[live].reshape(-1, *shape), torch.diag(1.0 / lam[live]),
                         B[null].reshape(-1, *shape))


def pcg(matvec: Operator, rhs: Tensor, precond: Optional[Operator] = None, x0: Optional[Tensor] = None,
        rtol: Optional[float] = None, max_iter: int = 2000, deflation: Optional[Deflation] = None,
        stagnation_window: int = 50) -> PCGResult:
    """Preconditioned conjugate gradients for an SPD operator.

    Stops when ``‖rhs − K x‖ ≤ rtol ‖rhs‖`` (the recursively updated residual). Runs without autograd
    (differentiate a solve implicitly, as :mod:`torchsurf.velocity.isometric` does). It does not break
    down in a low precision:

    - it stops at the attainable accuracy, ``eps (1 + ‖K‖ ‖x‖ / ‖rhs‖)`` relative (``eps`` of the dtype,
      ``‖K‖`` estimated by the largest ``‖Kp‖/‖p‖`` seen): below it the recursively updated residual no
      longer follows the true one (status ``"attainable"``);
    - near that accuracy, a residual whose best value has not halved in ``stagnation_window`` iterations
      stops it (``"stagnated"``);
    - a zero or negative ``(r, M⁻¹r)`` or ``pᵀKp`` in floating point stops it (``"breakdown"``) instead of
      dividing by it;
    - running out of ``max_iter`` warns (a ``RuntimeWarning``, once per call).

    ``deflation`` (deflated PCG, Saad, Yeung, Erhel & Guyomarc'h 2000): the solution's part in span(W) is
    solved exactly and every search direction is made K-orthogonal to W, so a preconditioner cannot leave
    an uncontrolled component there (e.g. near-null modes held only by a tiny regularisation). Its null
    modes :attr:`Deflation.N` (energy at round-off level) are projected out of the right-hand side, the
    residual and every search direction: CG then solves the system on their orthogonal complement (the
    minimal-norm solution along them; ``x0``'s part along them is kept), and ``relative_residual`` is that
    of the projected system.

    Args:
        matvec: ``K``, a callable on tensors shaped like ``rhs``.
        rhs: ``(*shape)`` right-hand side.
        precond: ``M⁻¹``, SPD, a callable on tensors shaped like ``rhs`` (default: the identity). It may
            return its argument.
        x0: ``(*shape)`` initial guess (default zero).
        rtol: relative residual to reach (default :func:`default_rtol` of ``rhs.dtype``).
        max_iter: most iterations.
        deflation: a :class:`Deflation` (from :func:`deflation`), or None.
        stagnation_window: iterations without halving the best residual after which it stops, once within
            100 times the attainable accuracy.

    Returns:
        :class:`PCGResult` ``(x, iterations, relative_residual, status)``, ``x`` shaped like ``rhs``.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import pcg
        >>> A = torch.tensor([[4.0, 1.0], [1.0, 3.0]], dtype=torch.float64)
        >>> b = torch.tensor([1.0, 2.0], dtype=torch.float64)
        >>> res = pcg(lambda x: A @ x, b)
        >>> res.status, res.iterations, bool(torch.allclose(res.x, torch.linalg.solve(A, b)))
        ('converged', 2, True)
    """
    if not isinstance(rhs, Tensor) or not rhs.is_floating_point():
        raise TypeError(f"rhs must be a floating-point tensor, got {type(rhs).__name__}"
                        f"{'' if not isinstance(rhs, Tensor) else ' of ' + str(rhs.dtype)}")
    if x0 is not None and x0.shape != rhs.shape:
        raise ValueError(f"x0 must have the shape of rhs {tuple(rhs.shape)}, got {tuple(x0.shape)}")
    if int(max_iter) < 0:
        raise ValueError(f"max_iter must be >= 0, got {max_iter!r}")
    if int(stagnation_window) < 1:
        raise ValueError(f"stagnation_window must be >= 1, got {stagnation_window!r}")
    rtol = default_rtol(rhs.dtype) if rtol is None else float(rtol)
    if not rtol >= 0:
        raise ValueError(f"rtol must be >= 0, got {rtol!r}")
    precond = identity_preconditioner if precond is None else precond
    with torch.no_grad():
        dot = lambda u, v: float(torch.dot(u.reshape(-1), v.reshape(-1)))  # noqa: E731
        Nf = None
        if deflation is not None:
            W, KW, Einv = deflation.W, deflation.KW, deflation.Einv
            Wf, KWf = W.reshape(W.shape[0], rhs.numel()), KW.reshape(KW.shape[0], rhs.numel())  # (g, n)
            if deflation.N is not None and deflation.N.shape[0] > 0:
                Nf = deflation.N.reshape(deflation.N.shape[0], -1)  # (m, n), orthonormal
                KWf = KWf - (KWf @ Nf.t()) @ Nf  # the projected operator's K W
                if W.shape[0] == 0:
                    deflation = None

            def deflate(z):  # z − W E⁻¹ (KW)ᵀ z: z made K-orthogonal to W
                return z - (Wf.t() @ (Einv @ (KWf @ z.reshape(-1)))).reshape(z.shape)

        def project(z):  # z − Nᵀ N z: z orthogonal to the null modes (identity without them)
            return z if Nf is None else z - (Nf.t() @ (Nf @ z.reshape(-1))).reshape(z.shape)

        op = matvec if Nf is None else (lambda v: project(matvec(v)))  # noqa: E731
        x = torch.zeros_like(rhs) if x0 is None else x0.detach().clone()
        rhs_p = project(rhs)
        r = project(rhs - matvec(x))
        bnorm = float(torch.linalg.vector_norm(rhs_p))
        if bnorm == 0.0:
            return PCGResult(torch.zeros_like(rhs), 0, 0.0, "converged")
        it = 0
        res = float(torch.linalg.vector_norm(r)) / bnorm
        if res <= rtol:  # before the preconditioner: a good warm start needs none built
            return PCGResult(x, it, res, "converged")
        if max_iter <= 0:
            return PCGResult(x, it, res, "max_iter")
        if deflation is not None:  # x += W E⁻¹ Wᵀ r: then Wᵀ r = 0, and it stays 0
            c = Einv @ (Wf @ r.reshape(-1))
            x.add_((Wf.t() @ c).reshape(x.shape))
            r.sub_((KWf.t() @ c).reshape(r.shape))
            res = float(torch.linalg.vector_norm(r)) / bnorm
            if res <= rtol:
                return PCGResult(x, it, res, "converged")
        z = project(precond(r))
        p = z if deflation is None else deflate(z)
        # (r, z) with the deflated z: the same in exact arithmetic (Wᵀ r = 0), and it keeps round-off in Wᵀ r
        # (which no deflated direction can reduce) out of the recursions.
        rz = dot(r, p)
        status = "max_iter"
        eps = torch.finfo(rhs.dtype).eps
        knorm = 0.0  # running lower bound of ‖K‖: max ‖Kp‖/‖p‖ over the search directions
        best, best_it = res, 0  # best residual so far, and the iteration that last halved it
        while it < max_iter:
            if not (rz > 0.0 and math.isfinite(rz)):  # M⁻¹ not SPD here in floating point, or r at round-off
                status = "breakdown"
                break
            Ap = op(p)
            pAp = dot(p, Ap)
            if not (pAp > 0.0 and math.isfinite(pAp)):  # K not SPD along p in floating point
                status = "breakdown"
                break
            alpha = rz / pAp
            x.add_(p, alpha=alpha)  # x and r are this function's own tensors: update in place
            r.sub_(Ap, alpha=alpha)
            it += 1
            # One host sync for the four norms.
            rn, apn, pn, xn = torch.stack([torch.linalg.vector_norm(t) for t in (r, Ap, p, x)]).tolist()
            res = rn / bnorm
            if res <= rtol:
                status = "converged"
                break
            # The attainable accuracy: the recursively updated residual drifts from rhs − K x by about
            # eps (‖rhs‖ + ‖K‖ ‖x‖) (Greenbaum 1997); below that, iterating improves nothing true.
            knorm = max(knorm, apn / pn) if pn > 0 else knorm
            attainable = eps * (1.0 + knorm * xn / bnorm)
            if res <= attainable:
                status = "attainable"
                break
            if res <= 0.5 * best:
                best, best_it = res, it
            elif it - best_it >= stagnation_window and res <= 100.0 * attainable:
                status = "stagnated"  # near the attainable accuracy and no longer converging
                break
            z = project(precond(r))
            if deflation is not None:
                z = deflate(z)
            rz_new = dot(r, z)
            p = torch.add(z, p, alpha=rz_new / rz)  # not in place: precond may return its argument
            rz = rz_new
        if status == "max_iter":
            warnings.warn(f"pcg: no convergence in max_iter={max_iter} iterations (relative residual {res:.3g}, "
                          f"rtol {rtol:.3g}); raise max_iter or rtol", RuntimeWarning, stacklevel=2)
        return PCGResult(x, it, res, status)


def galerkin_start(matvec: Operator, rhs: Tensor, starts: Tensor, drop_tol: Optional[float] = None) -> Tensor:
    """The warm start closest to the solution of ``K x = rhs`` in K's energy norm among the combinations
    of ``starts`` (a Galerkin projection, as for sequences of systems in Fischer 1998).

    ``Q β`` with Q an orthonormal basis of the candidates (QR; dependent ones dropped where R's diagonal is
    at most ``drop_tol`` of its largest) and ``(Qᵀ K Q) β = Qᵀ rhs``. Never worse, in that norm (the one CG
    minimises), than any one candidate or its multiples. The QR keeps nearly parallel candidates (a
    tracker's successive velocities) from costing digits, which the candidates' own normal equations do.

    Args:
        matvec: ``K``, SPD, on tensors shaped like ``rhs``.
        rhs: ``(*shape)`` right-hand side.
        starts: ``(*shape)`` one candidate or ``(c, *shape)`` candidates.
        drop_tol: relative size of R's diagonal below which a candidate counts as dependent (default
            ``max(1e-10, 1000·eps)`` of the dtype: 1e-10 in float64, 1.2e-4 in float32).

    Returns:
        ``(*shape)``: the combination; zero if every candidate is zero; the first candidate as given if
        ``QᵀKQ`` is not positive definite in floating point.

    Example:
        >>> import torch
        >>> from torchsurf.linalg import galerkin_start
        >>> A = torch.diag(torch.tensor([1.0, 2.0, 3.0], dtype=torch.float64))
        >>> b = torch.tensor([1.0, 1.0, 1.0], dtype=torch.float64)
        >>> galerkin_start(lambda x: A @ x, b, torch.tensor([2.0, 1.0, 0.0], dtype=torch.float64))  # best multiple
        tensor([1.0000, 0.5000, 0.0000], dtype=torch.float64)
    """
    S = starts.unsqueeze(0) if starts.shape == rhs.shape else starts
    if S.shape[1:] != rhs.shape or S.shape[0] < 1:
        raise ValueError(f"starts must have shape {tuple(rhs.shape)} or (c, *{tuple(rhs.shape)}), "
                         f"got {tuple(starts.shape)}")
    if drop_tol is None:
        drop_tol = max(1e-10, 1000.0 * torch.finfo(rhs.dtype).eps)
    with torch.no_grad():
        c = S.shape[0]
        Q, R = torch.linalg.qr(S.reshape(c, -1).t())  # (n, c)
        d = R.diagonal().abs()
        Q = Q[:, d > drop_tol * d.max().clamp_min(torch.finfo(d.dtype).tiny)]
        if Q.shape[1] == 0:  # every candidate is zero: start from zero
            return torch.zeros_like(rhs)
        KQ = torch.stack([matvec(q.reshape(rhs.shape)).reshape(-1) for q in Q.t()], 1)  # c ≤ a handful of products
        L, info = torch.linalg.cholesky_ex(0.5 * (Q.t() @ KQ + KQ.t() @ Q))
        if int(info) != 0:  # no energy along the candidates in floating point: keep the first as given
            return S[0].clone()
        beta = torch.cholesky_solve((Q.t() @ rhs.reshape(-1)).unsqueeze(-1), L).squeeze(-1)
        return (Q @ beta).reshape(rhs.shape)


class LazyPreconditioner:
    """A preconditioner built on its first use: a warm start that already meets the tolerance costs no setup.

    Args:
        build: ``() -> M⁻¹`` (a callable ``r -> M⁻¹ r``).

    Example:
        >>> from torchsurf.linalg import LazyPreconditioner
        >>> built = []
        >>> M = LazyPreconditioner(lambda: built.append(1) or (lambda r: 2 * r))
        >>> len(built), M(3.0), M(4.0), len(built)
        (0, 6.0, 8.0, 1)
    """

    def __init__(self, build: Callable[[], Operator]):
        self._build, self._pre = build, None

    @property
    def built(self) -> bool:
        """Whether the preconditioner has been built."""
        return self._pre is not None

    def __call__(self, r: Tensor) -> Tensor:
        if self._pre is None:
            self._pre = self._build()
        return self._pre(r)
