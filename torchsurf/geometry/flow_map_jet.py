r"""Jet backend ``"flow_map"`` for :class:`~torchsurf.fields.FlowMapField`: derivatives along the characteristics.

For ``f(x, t) = f₀(X)``, ``X = Φ(x; t → t₀)``, the spatial derivatives follow from those of ``f₀`` at ``X``
and of ``Φ`` at ``x`` (``J = ∂X/∂x``, ``H = ∂²X/∂x²``, ``T = ∂³X/∂x³``) by the chain rule::

    ∇f_i    = F_a J_ai
    ∇²f_ij  = F_ab J_ai J_bj + F_a H_aij
    ∇³f_ijk = F_abc J_ai J_bj J_ck + F_ab (H_aij J_bk + H_aik J_bj + J_ai H_bjk) + F_a T_aijk

``J, H, T`` solve the variational equations of ``dy/ds = u(y, s)`` (``y(t) = x``, ``J(t) = I``,
``H(t) = T(t) = 0``), integrated from ``t`` to ``t₀`` together with ``y`` by the same RK4 steps as the
field::

    J' = Du J
    H'_aij  = Du_ab H_bij + D²u_abc J_bi J_cj
    T'_aijk = Du_ab T_bijk + D²u_abc (H_bij J_ck + H_bik J_cj + J_bi H_cjk) + D³u_abcd J_bi J_cj J_dk

RK4 applied to this augmented system is exactly the forward-mode derivative of RK4 applied to ``y`` alone,
so the spatial derivatives equal those of the generic backend (torch.func through the integrator) to
rounding. No derivative through the integrator with respect to ``t`` is taken: ``f`` is advected, so
``f_t + u·∇f = 0`` for every ``x`` and ``t``, and differentiating that identity in space gives::

    f_t       = −u_l ∇f_l
    ∂_i f_t   = −(Du_li ∇f_l + u_l ∇²f_li)
    ∂_ij f_t  = −(D²u_lij ∇f_l + Du_li ∇²f_lj + Du_lj ∇²f_li + u_l ∇³f_lij)

These are the time derivatives of the exact advected field evaluated with the integrated spatial
derivatives; the generic backend instead differentiates the discrete flow map in ``t``. The two differ by
the RK4 error (``O(h⁴)``), which the tests bound.

The velocity's derivatives come from the field's ``velocity_jet`` (closed form for
:func:`~torchsurf.fields.enright`, torch.func of one velocity evaluation otherwise). The initial field's
spatial jet comes from its ``spatial_jet(x, t)`` method when it has one, else from its own jet backend when
it declares a registered one other than ``"autodiff"`` (e.g. blob fields), else from torch.func.

Everything is plain torch arithmetic: gradients flow to ``x``, ``t`` and the fields' parameters.
"""
from __future__ import annotations

from typing import Dict, Tuple

import torch
from torch import Tensor
from torch.func import grad_and_value, hessian, jacfwd, vmap

from .jet import _TAKES_ORDER, JET_BACKENDS, register_jet_backend

__all__ = ["flow_map_derivatives", "flow_map_variations", "initial_spatial_jet"]


#: the fewest points for which the order-3 variations run channels first (the same values either way)
_CF3_MIN_POINTS = 64
#: points per block of the channels-first order-3 variations (12,500 Enright points at T/2, one CPU thread:
#: 19.1 s in one block, 7.8 / 7.3 / 8.1 s in blocks of 2048 / 1024 / 512; benchmarks/flow_map.py --parts layout)
_CF3_BLOCK = 1024


def _rhs(vel_jet, order: int, y: Tensor, *var: Tensor, s: Tensor):
    """Right-hand side of ``y`` and its first ``order`` variations (``var = (J, H, T)[:order]``).

    Batched matrix products over the points (``@`` on ``(N, …)`` blocks) rather than ``einsum``: the same
    arithmetic with less per-call overhead (1.1-1.4x faster on 141 points, equal on 1000, measured here).
    """
    du = vel_jet(y, s, order)
    u, Du = du[0], du[1]
    J = var[0]
    N, D = y.shape
    out = [u, Du @ J]
    if order >= 2:
        H, D2u = var[1], du[2]
        Jt = J.transpose(1, 2)[:, None]  # (N, 1, i, b)
        A = torch.matmul(Jt, D2u)  # A[n, a, i, c] = Σ_b J_bi D²u_abc
        out.append((Du @ H.reshape(N, D, D * D)).reshape(N, D, D, D) + A @ J[:, None])
    if order >= 3:
        T, D3u = var[2], du[3]
        # Q[a, k, i, j] = Σ_b A_akb H_bij; the three H-J terms of T' are Q[a,k,i,j] + Q[a,j,i,k] + Q[a,i,j,k].
        Q = torch.matmul(A, H.reshape(N, 1, D, D * D)).reshape(N, D, D, D, D)
        C = (D3u.reshape(N, D ** 3, D) @ J).reshape(N, D * D, D, D)  # Σ_d D³u_abcd J_dk  -> [ab, c, k]
        C = torch.matmul(Jt, C).reshape(N, D, D, D * D)  # Σ_c J_cj (·)  -> [a, b, jk]
        C = torch.matmul(Jt, C).reshape(N, D, D, D, D)  # Σ_b J_bi (·)  -> [a, i, j, k]
        dT = (Du @ T.reshape(N, D, D ** 3)).reshape(N, D, D, D, D) + C
        out.append(dT + Q + Q.permute(0, 1, 3, 4, 2) + Q.permute(0, 1, 3, 2, 4))
    return out


def flow_map_variations(vel_jet, x: Tensor, t_from: Tensor, t_to: Tensor, steps: int, order: int = 3) -> Tuple[Tensor, ...]:
    r"""``Φ(x; t_from → t_to)`` and its first ``order`` spatial derivatives, by RK4 on the variational equations.

    Args:
        vel_jet: ``(y (N, D), s (), order) -> (u, Du, D²u, D³u)[:order + 1]`` (see
            :class:`~torchsurf.fields.FlowMapField`). If it has a ``channels_first`` attribute,
            ``(yc (D, N), s (), order) -> (u (D, N), Du (D, D, N), ...)``, orders 1 and 2 run channels first, and
            order 3 from ``_CF3_MIN_POINTS`` (64) points (the same values; the separable velocities of
            :mod:`torchsurf.fields.enright` provide it).
        x: ``(N, D)``. t_from, t_to: 0-dim tensors of ``x``'s dtype. steps: number of equal RK4 steps.
        order: 1, 2 or 3.

    Returns:
        ``(X (N, D), J (N, D, D), H (N, D, D, D), T (N, D, D, D, D))[:order + 1]`` with ``J[n, a, i] = ∂X_a/∂x_i``.
    """
    if order not in (1, 2, 3):
        raise ValueError(f"order must be 1, 2 or 3, got {order!r}")
    N, D = x.shape
    cf = getattr(vel_jet, "channels_first", None)
    if order <= 2 and cf is not None:
        # channels first: the per-point 3×3 products become D multiply-adds of contiguous rows instead of a
        # bmm over N tiny blocks (one product at N = 12,500, one CPU thread: 0.2 ms against 1.4-1.6 ms; the
        # whole order-1 derivatives: benchmarks/flow_map.py --parts layout). Order 2 is the remesher's
        # curvature (an order-2 jet at every vertex: 26 % of an Enright run with chord targets).
        state = [x.t().contiguous(), torch.eye(D, dtype=x.dtype, device=x.device)[:, :, None].expand(D, D, N)]
        if order == 1:
            y, J = _rk4(lambda y, J, s: _rhs_cf1(cf, y, J, s), state, t_from, t_to, steps)
            return y.t().contiguous(), J.permute(2, 0, 1).contiguous()  # the layout the callers' einsums expect
        state.append(x.new_zeros((D, D, D, N)))
        y, J, H = _rk4(lambda y, J, H, s: _rhs_cf2(cf, y, J, H, s), state, t_from, t_to, steps)
        return y.t().contiguous(), J.permute(2, 0, 1).contiguous(), H.permute(3, 0, 1, 2).contiguous()
    if cf is not None and N >= _CF3_MIN_POINTS:
        # order 3 (the curvature rows' jet) channels first as well, in blocks of _CF3_BLOCK points: its
        # (D, D, D, D, N) temporaries stay in cache (every point's RK4 is independent, so the values do not
        # change). Its ~50 small kernels a step cost more than the batched path's below about 60 points.
        parts = [_variations_cf3(cf, xb, t_from, t_to, steps) for xb in x.split(_CF3_BLOCK)]
        return tuple(torch.cat(p) for p in zip(*parts)) if len(parts) > 1 else parts[0]
    state = [x, torch.eye(D, dtype=x.dtype, device=x.device).expand(N, D, D)]
    for m in range(2, order + 1):
        state.append(x.new_zeros((N,) + (D,) * (m + 1)))
    return tuple(_rk4(lambda *var, s: _rhs(vel_jet, order, *var, s=s), state, t_from, t_to, steps))


def _variations_cf3(cf, x: Tensor, t_from: Tensor, t_to: Tensor, steps: int) -> Tuple[Tensor, ...]:
    """:func:`flow_map_variations` at order 3, channels first, for one block of points ``x (N, D)``."""
    N, D = x.shape
    state = [x.t().contiguous(), torch.eye(D, dtype=x.dtype, device=x.device)[:, :, None].expand(D, D, N),
             x.new_zeros((D, D, D, N)), x.new_zeros((D, D, D, D, N))]
    y, J, H, T = _rk4(lambda y, J, H, T, s: _rhs_cf3(cf, y, J, H, T, s), state, t_from, t_to, steps)
    return (y.t().contiguous(), J.permute(2, 0, 1).contiguous(), H.permute(3, 0, 1, 2).contiguous(),
            T.permute(4, 0, 1, 2, 3).contiguous())


def _rk4(rhs, state, t_from: Tensor, t_to: Tensor, steps: int):
    """``steps`` equal classical RK4 steps of ``state' = rhs(*state, s=s)`` (a list of tensors) from
    ``t_from`` to ``t_to``."""
    h = (t_to - t_from) / steps
    for k in range(steps):
        s = t_from + k * h
        k1 = rhs(*state, s=s)
        k2 = rhs(*(a + (0.5 * h) * b for a, b in zip(state, k1)), s=s + 0.5 * h)
        k3 = rhs(*(a + (0.5 * h) * b for a, b in zip(state, k2)), s=s + 0.5 * h)
        k4 = rhs(*(a + h * b for a, b in zip(state, k3)), s=s + h)
        state = [a + (h / 6.0) * (b1 + 2.0 * b2 + 2.0 * b3 + b4) for a, b1, b2, b3, b4 in zip(state, k1, k2, k3, k4)]
    return state


def _rhs_cf1(cf, y: Tensor, J: Tensor, s: Tensor) -> Tuple[Tensor, Tensor]:
    """:func:`_rhs` at order 1 channels first: ``y (D, N)``, ``J (D, D, N)``; ``J' = Du J`` as ``D`` products
    of contiguous rows, summed in order b = 0, 1, …, which gave the batched ``bmm``'s values bit for bit on
    this project's CPU."""
    u, Du = cf(y, s, 1)
    dJ = Du[:, 0:1] * J[0:1]
    for b in range(1, y.shape[0]):
        dJ = dJ + Du[:, b:b + 1] * J[b:b + 1]
    return u, dJ


def _rhs_cf2(cf, y: Tensor, J: Tensor, H: Tensor, s: Tensor) -> Tuple[Tensor, Tensor, Tensor]:
    """:func:`_rhs` at order 2 channels first: ``y (D, N)``, ``J (D, D, N)``, ``H (D, D, D, N)``. Every
    contraction is a sum of contiguous-row products in the order of :func:`_rhs`'s matmuls (``Du H`` over b;
    ``A_aic = Σ_b J_bi D²u_abc``, then ``Σ_c A_aic J_cj``), which gave its values bit for bit here."""
    u, Du, D2u = cf(y, s, 2)
    D, N = y.shape
    dJ = Du[:, 0:1] * J[0:1]
    Hf = H.reshape(D, D * D, N)
    dH = Du[:, 0:1] * Hf[0:1]
    A = J[0][None, :, None] * D2u[:, 0][:, None]  # (a, i, c, N)
    for b in range(1, D):
        dJ = dJ + Du[:, b:b + 1] * J[b:b + 1]
        dH = dH + Du[:, b:b + 1] * Hf[b:b + 1]
        A = A + J[b][None, :, None] * D2u[:, b][:, None]
    AJ = A[:, :, 0, None] * J[0][None, None]  # (a, i, j, N)
    for c in range(1, D):
        AJ = AJ + A[:, :, c, None] * J[c][None, None]
    return u, dJ, dH.reshape(D, D, D, N) + AJ


def _rhs_cf3(cf, y: Tensor, J: Tensor, H: Tensor, T: Tensor, s: Tensor) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
    """:func:`_rhs` at order 3 channels first: ``T (D, D, D, D, N)`` as well. The sums run in the order of
    :func:`_rhs`'s matmuls (``Du T`` over b; ``Q_amp q = Σ_c A_amc H_cpq``; ``D³u J J J`` contracted over d,
    then c, then b) and the three ``Q`` terms are added in its order, which gave its values bit for bit here
    (tests/test_flow_map.py)."""
    u, Du, D2u, D3u = cf(y, s, 3)
    D, N = y.shape
    Hf = H.reshape(D, D * D, N)
    Tf = T.reshape(D, D ** 3, N)
    dJ = Du[:, 0:1] * J[0:1]
    dH = Du[:, 0:1] * Hf[0:1]
    dT = Du[:, 0:1] * Tf[0:1]
    A = J[0][None, :, None] * D2u[:, 0][:, None]  # (a, i, c, N)
    for b in range(1, D):
        dJ = dJ + Du[:, b:b + 1] * J[b:b + 1]
        dH = dH + Du[:, b:b + 1] * Hf[b:b + 1]
        dT = dT + Du[:, b:b + 1] * Tf[b:b + 1]
        A = A + J[b][None, :, None] * D2u[:, b][:, None]
    AJ = A[:, :, 0, None] * J[0][None, None]  # (a, i, j, N)
    Q = A[:, :, 0, None] * Hf[0][None, None]  # (a, m, pq, N)
    C = D3u[:, :, :, 0, None] * J[0][None, None, None]  # Σ_d D³u_abcd J_dk -> (a, b, c, k, N)
    for c in range(1, D):
        AJ = AJ + A[:, :, c, None] * J[c][None, None]
        Q = Q + A[:, :, c, None] * Hf[c][None, None]
        C = C + D3u[:, :, :, c, None] * J[c][None, None, None]
    C2 = J[0][None, None, :, None] * C[:, :, 0, None]  # Σ_c J_cj (·) -> (a, b, j, k, N)
    for c in range(1, D):
        C2 = C2 + J[c][None, None, :, None] * C[:, :, c, None]
    C3 = J[0][None, :, None, None] * C2[:, 0, None]  # Σ_b J_bi (·) -> (a, i, j, k, N)
    for b in range(1, D):
        C3 = C3 + J[b][None, :, None, None] * C2[:, b, None]
    Q = Q.reshape(D, D, D, D, N)  # Q[a, m, p, q]: the m-th J column with H_·pq
    dT = dT.reshape(D, D, D, D, N) + C3
    return u, dJ, dH.reshape(D, D, D, N) + AJ, dT + Q + Q.permute(0, 2, 3, 1, 4) + Q.permute(0, 2, 1, 3, 4)


def initial_spatial_jet(initial, X: Tensor, t0: Tensor, order: int = 3) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
    """``f₀ (N,)``, ``∇f₀ (N, D)``, ``∇²f₀ (N, D, D)``, ``∇³f₀ (N, D, D, D)`` at ``X (N, D)``, time ``t0``, in
    ``X``'s dtype. ``order`` 1 or 2 may return ``None`` for the derivatives above that order (a closed-form
    ``spatial_jet`` always gives all four; a jet backend that takes ``order`` is asked for that much only)."""
    own = getattr(initial, "spatial_jet", None)
    if callable(own):
        return tuple(a.to(X.dtype) for a in own(X, t0))
    name = getattr(initial, "jet_backend", None)
    if name in JET_BACKENDS and name not in ("autodiff", "flow_map"):
        fn = JET_BACKENDS[name]
        d = fn(initial, X, t0, order=order) if order < 3 and _TAKES_ORDER.get(name, False) else fn(initial, X, t0)
        keys = ("f", "grad", "hess", "third")
        return tuple(d[k].to(X.dtype) if i <= order else None for i, k in enumerate(keys))
    if order == 1:
        g, v = vmap(grad_and_value(lambda xi: initial(xi, t0)))(X)
        return v.to(X.dtype), g.to(X.dtype), None, None

    def f(xi):
        return initial(xi, t0)

    def order2(xi):
        return hessian(f)(xi), (jacfwd(f)(xi), f(xi))

    if order == 2:
        def first2(xi):
            h, (g, v) = order2(xi)
            return v, g, h

        return tuple(a.to(X.dtype) for a in vmap(first2)(X)) + (None,)

    def order3(xi):
        third, (h, (g, v)) = jacfwd(order2, has_aux=True)(xi)
        return v, g, h, third

    return tuple(a.to(X.dtype) for a in vmap(order3)(X))


def flow_map_derivatives(field, x: Tensor, t: Tensor, order: int = 3, time_derivatives: bool = True) -> Dict[str, Tensor]:
    """Raw derivatives of a :class:`~torchsurf.fields.FlowMapField` at ``x (N, D)``, time ``t ()`` (see the
    module notes).

    ``order`` 3 (the registered ``"flow_map"`` backend) gives every key of
    :data:`~torchsurf.geometry.jet.RAW_KEYS`; ``order`` 1 only ``f``, ``grad``, ``f_t`` (what eq 4 needs) and
    ``order`` 2 adds ``hess`` and ``grad_t`` (what the Total-Velocity rows need), at a fraction of the cost:
    only ``J`` (and ``H``) are carried. ``time_derivatives=False`` leaves out the ``*_t`` keys.
    """
    if order not in (1, 2, 3):
        raise ValueError(f"order must be 1, 2 or 3, got {order!r}")
    if order == 1:
        F0, grad = _value_and_grad(field, x, t, lookup=time_derivatives)
        if not time_derivatives:
            return dict(f=F0, grad=grad)
        u = field.velocity_jet(x, t, 0)[0]
        return dict(f=F0, grad=grad, f_t=-(u * grad).sum(-1))
    (F0, F1, F2, F3), J, higher, grad = _integrated(field, x, t, order)
    du = field.velocity_jet(x, t, order - 1)
    u = du[0]
    out = dict(f=F0, grad=grad, f_t=-(u * grad).sum(-1))
    H = higher[0]
    F2J = torch.einsum("nab,nbj->naj", F2, J)  # F_ab J_bj
    hess = torch.einsum("nai,naj->nij", J, F2J) + torch.einsum("na,naij->nij", F1, H)
    Du = du[1]
    out.update(hess=hess, grad_t=-(torch.einsum("nli,nl->ni", Du, grad) + torch.einsum("nl,nli->ni", u, hess)))
    if order == 2:
        return out if time_derivatives else _spatial(out)
    T, D2u = higher[1], du[2]
    M = torch.einsum("nab,nbjk->najk", F2, H)  # F_ab H_bjk; R_ijk = Σ_a M_aij J_ak
    R = torch.einsum("naij,nak->nijk", M, J)
    F3J = torch.einsum("nabc,nck->nabk", F3, J)
    F3J = torch.einsum("nabk,nbj->najk", F3J, J)
    third = (torch.einsum("najk,nai->nijk", F3J, J) + R + R.permute(0, 1, 3, 2) + R.permute(0, 3, 1, 2)
             + torch.einsum("na,naijk->nijk", F1, T))
    Dh = torch.einsum("nli,nlj->nij", Du, hess)
    hess_t = -(torch.einsum("nlij,nl->nij", D2u, grad) + Dh + Dh.transpose(-1, -2)
               + torch.einsum("nl,nlij->nij", u, third))
    out.update(third=third, hess_t=hess_t)
    return out if time_derivatives else _spatial(out)


def _value_and_grad(field, x: Tensor, t: Tensor, lookup: bool) -> Tuple[Tensor, Tensor]:
    """``f (N,)``, ``∇f (N, D)`` by RK4 on ``Φ`` and ``J`` only. With the field's memo
    (:class:`~torchsurf.fields.flow_map.GradientMemo`) every evaluation is stored, and with ``lookup`` the
    rows stored at bit for bit the same points and time are taken from it instead of integrated again."""
    memo = getattr(field, "memo", None)
    key = field.memo_key(x, t) if memo is not None else None
    if key is None:
        return _integrated_value_and_grad(field, x, t)
    # in grad mode a stored value is only given back once an evaluation there showed that the result carries
    # no graph (a velocity or initial field may close over tensors that require grad, which memo_key cannot see)
    trusted = not torch.is_grad_enabled() or memo.no_graph
    found = memo.lookup(key, x) if trusted and lookup else None
    if found is None or not bool(found[0].any()):
        return _integrate_and_store(field, memo, key, x, t)
    hit, F0, grad = found  # fresh tensors (gathered): written in place below
    miss = torch.nonzero(~hit).squeeze(1)
    if miss.numel():
        F0[miss], grad[miss] = _integrate_and_store(field, memo, key, x[miss], t)
    return F0, grad


def _integrate_and_store(field, memo, key, x: Tensor, t: Tensor) -> Tuple[Tensor, Tensor]:
    F0, grad = _integrated_value_and_grad(field, x, t)
    if F0.requires_grad or grad.requires_grad:
        field.memo = None  # a closed-over tensor requires grad: the memo is off for good
    else:
        memo.no_graph = memo.no_graph or torch.is_grad_enabled()
        memo.store(key, x, F0, grad)
    return F0, grad


def _integrated(field, x: Tensor, t: Tensor, order: int):
    """``Φ``'s variations up to ``order`` and ``f₀``'s jet at ``Φ(x)``: ``((F0, F1, F2, F3), J, [H, T][:order − 1],
    ∇f = F1 J)`` (entries of ``F`` above ``order`` may be None)."""
    _, flow_jet, s_t, s_0, steps = field.integration(t)
    X, J, *higher = flow_map_variations(flow_jet, x, s_t, s_0, steps, order)
    F = initial_spatial_jet(field.initial, X, torch.as_tensor(field.t0, dtype=x.dtype, device=x.device), order)
    return F, J, higher, torch.einsum("na,nai->ni", F[1], J)


def _integrated_value_and_grad(field, x: Tensor, t: Tensor) -> Tuple[Tensor, Tensor]:
    F, _, _, grad = _integrated(field, x, t, 1)
    return F[0], grad


def _spatial(d: Dict[str, Tensor]) -> Dict[str, Tensor]:
    return {k: v for k, v in d.items() if not k.endswith("_t")}


@register_jet_backend("flow_map")
def _flow_map_backend(field, x: Tensor, t: Tensor, order: int = 3) -> Dict[str, Tensor]:
    # jet(order=k) carries only J (k = 1) or J, H (k = 2) along the characteristics.
    return flow_map_derivatives(field, x, t, order=order)
