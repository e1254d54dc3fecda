r"""A field advected by a given velocity: ``f(x, t) = f₀(Φ(x; t → t₀))``, exact material motion included.

``Φ(x; t → t₀)`` is the flow map of a velocity field ``u(x, t)``: the position at ``t₀`` of the material
point that is at ``x`` at time ``t``, integrated backward with classical RK4. The zero set of ``f`` is the
material image of the zero set of ``f₀``, so the exact material velocity of every surface point is
``u(x, t)`` and a material point's path is the forward flow (:meth:`FlowMapField.material_position`).

The jet of this field has a dedicated backend, ``"flow_map"`` (:mod:`torchsurf.geometry.flow_map_jet`),
that carries the derivatives of ``Φ`` along the characteristics instead of differentiating through the
integrator; ``jet(..., backend="autodiff")`` still works (torch.func through the RK4 steps).
"""
from __future__ import annotations

import math
from typing import Callable, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor
from torch.func import jacfwd

from .._checks import as_time, check_tensor, strict_options, vmap_points
from .base import Field, ImplicitField, field_dim

__all__ = ["FlowMapField", "GradientMemo", "flow_map", "velocity_jet_autodiff", "rk4_steps"]

Velocity = Callable[[Tensor, Tensor], Tensor]
#: ``velocity_jet(x (N, D), t (), order) -> (u (N, D), Du (N, D, D), D²u (N, D, D, D), D³u (N, D, D, D, D))``
#: truncated to ``order + 1`` entries, with ``Du[n, a, b] = ∂u_a/∂x_b`` and so on.
VelocityJet = Callable[[Tensor, Tensor, int], Tuple[Tensor, ...]]


def rk4_steps(t_from: Tensor, t_to: Tensor, substeps: Optional[int], max_step: Optional[float]) -> int:
    """Number of RK4 steps from ``t_from`` to ``t_to``: ``substeps`` if given, else ``ceil(|Δt| / max_step)``
    (at least 1, so that ``t`` stays differentiable at ``t = t₀``)."""
    if substeps is not None:
        return int(substeps)
    span = abs(float(t_to.detach()) - float(t_from.detach()))
    # The small relative slack keeps a span that is a whole number of max_steps (up to rounding) at that number.
    return max(1, math.ceil(span / max_step * (1.0 - 1e-12)))


def flow_map(velocity: Velocity, x: Tensor, t_from: Tensor | float, t_to: Tensor | float, steps: int) -> Tensor:
    r"""Integrate ``dy/ds = u(y, s)`` from ``y(t_from) = x`` to ``s = t_to`` with ``steps`` classical RK4 steps.

    Args:
        velocity: ``u(x (..., D), t ()) -> (..., D)``.
        x: start positions ``(..., D)``.
        t_from, t_to: start and end time (floats or 0-dim tensors; ``t_to < t_from`` integrates backward).
        steps: number of equal RK4 steps, at least 1.

    Returns:
        ``(..., D)``: ``Φ(x; t_from → t_to)``. Plain torch arithmetic: differentiable in ``x``, both times and
        the velocity's parameters, and usable inside ``torch.func`` transforms.

    Example:
        >>> import torch, torchsurf as ts
        >>> u = lambda x, t: torch.stack([-x[..., 1], x[..., 0]], -1)    # rotation, ω = 1
        >>> y = ts.fields.flow_map(u, torch.tensor([[1.0, 0.0]], dtype=torch.float64), 0.0, torch.pi / 2, 32)
        >>> [round(float(v), 6) for v in y[0]]
        [0.0, 1.0]
    """
    if not isinstance(steps, int) or steps < 1:
        raise ValueError(f"steps must be an int >= 1, got {steps!r}")
    t_from = as_time(t_from, x, "t_from", check=False)
    t_to = as_time(t_to, x, "t_to", check=False)
    h = (t_to - t_from) / steps
    y = x
    for k in range(steps):
        s = t_from + k * h
        k1 = velocity(y, s)
        k2 = velocity(y + (0.5 * h) * k1, s + 0.5 * h)
        k3 = velocity(y + (0.5 * h) * k2, s + 0.5 * h)
        k4 = velocity(y + h * k3, s + h)
        y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
    return y


def velocity_jet_autodiff(velocity: Velocity) -> VelocityJet:
    """A :data:`VelocityJet` for any velocity callable, by torch.func (vmap over points of nested ``jacfwd``).

    Used when no analytic derivatives are given: still no derivative through the integrator, only through
    one velocity evaluation per RK4 stage.
    """

    def lift(fn):
        # d/dx of fn, carrying fn's own value (and everything below it) as aux: one nested pass for all orders
        def wrapped(xi, ti):
            d, aux = jacfwd(fn, has_aux=True)(xi, ti)
            return d, (d,) + aux
        return wrapped

    def base(xi, ti):
        u = velocity(xi, ti)
        return u, (u,)

    nested = [base]
    for _ in range(3):
        nested.append(lift(nested[-1]))

    def jet(x: Tensor, t: Tensor, order: int) -> Tuple[Tensor, ...]:
        if order == 0:
            return (velocity(x, t),)
        _, aux = vmap_points(nested[order], x, t)
        return tuple(reversed(aux))

    return jet


class GradientMemo:
    r"""``f`` and ``∇f`` of a field's recent evaluations at a few times, found again by the points' exact bits.

    A flow-map field integrates back to ``t₀`` at every evaluation, and a tracker evaluates the same points
    more than once at one time: the step's zero-gradient check and the remesher's guards and normals at
    ``t_n`` are where the next step's velocity estimate takes its jet at ``t_n`` (in between, the remesher
    projects carried start positions at ``t₀``: hence more than one time). :meth:`store` keeps copies;
    :meth:`lookup` finds rows whose coordinates are bit for bit a stored row's (a 64-bit hash of the
    coordinates' bits, sorted, then an exact comparison: a collision is a miss, never a wrong value).
    Past ``max_times`` times the least recently stored one is dropped, past ``max_rows`` the oldest batches.

    Args:
        max_rows: most rows kept (default ``2**20``: about 60 MB in float64, 3D).
        max_times: most times kept (default 4). A time is a key: ``(float(t), dtype, device)`` for a field.

    Example:
        >>> import torch, torchsurf as ts
        >>> memo = ts.fields.GradientMemo()
        >>> x = torch.tensor([[0.1, 0.2], [0.3, 0.4]], dtype=torch.float64)
        >>> memo.store("t=0", x, x.sum(-1), 2 * x)
        >>> hit, f, g = memo.lookup("t=0", torch.tensor([[0.3, 0.4], [0.5, 0.6]], dtype=torch.float64))
        >>> hit.tolist(), f[hit].tolist()
        ([True, False], [0.7])
    """

    def __init__(self, max_rows: int = 1 << 20, max_times: int = 4) -> None:
        for name, v in (("max_rows", max_rows), ("max_times", max_times)):
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name} must be an int >= 1, got {v!r}")
        self.max_rows, self.max_times = max_rows, max_times
        self.no_graph = False  # set once an evaluation in grad mode gave a result without a graph
        #: rows asked for by :meth:`lookup`, found there, and stored (since construction; :meth:`clear` keeps them)
        self.stats = {"lookup_rows": 0, "hit_rows": 0, "stored_rows": 0}
        self.clear()

    def clear(self) -> None:
        # key -> [batches [(x (N, D), f (N,), g (N, D))] oldest first, index or None]; least recently stored first
        self._times: dict = {}
        self.rows = 0

    @staticmethod
    def time_key(x: Tensor, t: Tensor):
        return float(t), x.dtype, x.device

    @staticmethod
    def _hash(x: Tensor) -> Tensor:
        ints = {8: torch.int64, 4: torch.int32, 2: torch.int16}[x.element_size()]  # same-width integers
        bits = x.contiguous().view(ints).to(torch.int64)
        h = bits[:, 0]
        for c in range(1, x.shape[1]):
            h = h * 0x100000001B3 + bits[:, c]  # wraps in int64: FNV's multiplier, only to spread the bits
        return h

    def store(self, key, x: Tensor, f: Tensor, g: Tensor) -> None:
        """Keep copies of ``x (N, D)``, ``f (N,)``, ``g (N, D)`` evaluated at the time ``key``."""
        if x.shape[0] == 0:
            return
        entry = self._times.pop(key, None) or [[], None]
        entry[0].append((x.detach().clone(), f.detach().clone(), g.detach().clone()))
        entry[1] = None  # the index is rebuilt at the next lookup
        self._times[key] = entry
        self.rows += x.shape[0]
        self.stats["stored_rows"] += x.shape[0]
        while len(self._times) > self.max_times:
            self.rows -= sum(b[0].shape[0] for b in self._times.pop(next(iter(self._times)))[0])
        while self.rows > self.max_rows and sum(len(e[0]) for e in self._times.values()) > 1:
            k = next(iter(self._times))
            old = self._times[k]
            self.rows -= old[0].pop(0)[0].shape[0]
            old[1] = None
            if not old[0]:
                del self._times[k]

    def lookup(self, key, x: Tensor):
        """``(hit (N,) bool, f (N,), g (N, D))`` for ``x (N, D)`` at the time ``key``: ``f``, ``g`` hold the
        stored values where ``hit`` (elsewhere any row), or ``None`` when nothing is stored for ``key``."""
        self.stats["lookup_rows"] += x.shape[0]
        entry = self._times.get(key)
        if entry is None or x.shape[0] == 0:
            return None
        if entry[1] is None:
            X, F, G = (torch.cat(parts) for parts in zip(*entry[0]))
            h, order = torch.sort(self._hash(X))
            entry[1] = (h, order, X, F, G)
        h, order, X, F, G = entry[1]
        q = self._hash(x)
        pos = torch.searchsorted(h, q).clamp(max=h.shape[0] - 1)
        row = order[pos]
        hit = (h[pos] == q) & (X[row] == x).all(-1)
        self.stats["hit_rows"] += int(hit.sum())
        return hit, F[row], G[row]


def _as_box(value, dim: int, name: str) -> Tensor:
    v = torch.as_tensor(value, dtype=torch.get_default_dtype()) if not isinstance(value, Tensor) else value
    if v.shape != (dim,):
        raise ValueError(f"{name} must have shape ({dim},), got {tuple(v.shape)}")
    return v


@strict_options
class FlowMapField(ImplicitField):
    r"""An initial field advected by a velocity field: ``f(x, t) = f₀(Φ(x; t → t₀), t₀)``.

    ``Φ(x; t → t₀)`` integrates ``dy/ds = u(y, s)`` from ``y(t) = x`` back to ``s = t₀`` with classical RK4 in
    equal steps: ``substeps`` of them if given (then ``f`` is smooth in ``t``), else ``ceil(|t − t₀| /
    max_step)`` (then the step count, and ``f`` by the integration error, jumps where that count changes).
    The zero set is the material image of ``f₀``'s zero set; the material velocity is ``u`` itself.

    Args:
        initial: ``f₀(x, t)``, any field (evaluated at ``t₀``); its dimension, if declared, must match.
        velocity: ``u(x (..., D), t ()) -> (..., D)``, plain torch arithmetic (it is called inside
            ``torch.func`` transforms by the generic jet backend).
        t0: the time at which ``f = f₀``.
        dim: spatial dimension D (2 or 3); default the initial field's ``dim``.
        substeps: fixed number of RK4 steps per evaluation, or ``None`` (default) for ``max_step``.
        max_step: largest RK4 step when ``substeps`` is ``None``; default 0.02: on
            :func:`~torchsurf.fields.enright` at ``t = T/2`` (48 steps in ``G``, see ``reparametrize``) the
            zero set moves by at most 3.2e-6 (1.1e-5 of the sphere's diameter; rms 6.8e-7) against a 4×
            finer integration; 0.04 gives 5.6e-5, 0.01 gives 1.9e-7 (``benchmarks/flow_map.py``).
        velocity_jet: analytic derivatives of ``u``, ``(x (N, D), t (), order) -> (u, Du, D²u, D³u)[:order+1]``
            with ``Du (N, D, D)``, ``D²u (N, D, D, D)``, ``D³u (N, D, D, D, D)`` (``Du[n, a, b] = ∂u_a/∂x_b``).
            Default: torch.func derivatives of ``velocity`` (:func:`velocity_jet_autodiff`).
        bounds: a box holding the zero set at every time, ``(lo (D,), hi (D,))``, or a callable
            ``t -> (lo, hi)``; ``None`` (default) makes :meth:`bounds` raise.
        reparametrize: for a velocity ``u = g(t) U(x)`` that provides ``time_integral(t)`` (``G = ∫ g``),
            ``autonomous(x)`` (``U``) and ``autonomous_jet(x, order)`` (like
            :class:`~torchsurf.fields.SeparableVelocity`), integrate ``U`` over ``s = G(t)`` instead (default
            True): the same flow map, with steps counted in ``|G(t) − G(t₀)|``, so a reversing flow needs
            fewer of them (on :func:`~torchsurf.fields.enright`, ``G(T) = 0``: the flow map at ``T`` is the
            identity, to rounding). Ignored for other velocities.
        memo: keep ``f`` and ``∇f`` of every order-1 evaluation at the latest few times (:meth:`value_and_grad`,
            behind projection and the remesher, and order-1 jets; a :class:`GradientMemo`) and take them
            again where an order-1 jet with time derivatives (eq 4 of the velocity estimators) is asked for
            at bit for bit the same points: the same values, without integrating again. Default False.
            Only where no gradient can be lost: nothing is stored or looked up when an input or parameter
            requires grad in grad mode, and an evaluation whose result carries a graph (a tensor the
            velocity closes over) turns the memo off. It cannot see an in-place change of the initial
            field or the velocity: use it for a field that stays fixed, or call :meth:`clear_memo`.

    Shape:
        - x: ``(..., D)``; output ``(...)``.

    Jets: ``jet(field, x, t)`` picks the ``"flow_map"`` backend, which integrates the variational equations
    of ``Φ`` (its first three spatial derivatives) with the same RK4 steps and obtains every time derivative
    from ``f_t = −u·∇f`` and its spatial derivatives (:mod:`torchsurf.geometry.flow_map_jet`).
    :meth:`value_and_grad` carries the Jacobian only, for projection and fairing. Every evaluation costs
    in proportion to the number of RK4 steps back to ``t₀``; per point and step, measured by
    ``benchmarks/flow_map.py`` on 1000 points (float64, one CPU thread, a shared machine): about 0.6 µs
    (value), 1.6 µs (f, ∇f, f_t) and 23 µs (the full jet) in 3D on :func:`~torchsurf.fields.enright`, and
    100-270× less than the generic jet on the same 20 points.

    Example:
        >>> import torch, torchsurf as ts
        >>> disc = ts.fields.SphereField(torch.tensor([0.5, 0.0], dtype=torch.float64), 0.25)
        >>> u = lambda x, t: torch.stack([-x[..., 1], x[..., 0]], -1)    # rotation about 0, ω = 1
        >>> field = ts.FlowMapField(disc, u)
        >>> x = field.material_position(torch.tensor([[0.75, 0.0]], dtype=torch.float64), torch.pi / 2)
        >>> [round(float(v), 6) for v in x[0]], round(float(field(x, torch.pi / 2)[0]), 6)
        ([0.0, 0.75], 0.0)
    """

    jet_backend = "flow_map"  # torchsurf.geometry.flow_map_jet, chosen by jet(..., backend="auto")

    def __init__(
        self,
        initial: Field,
        velocity: Velocity,
        t0: float = 0.0,
        dim: Optional[int] = None,
        substeps: Optional[int] = None,
        max_step: Optional[float] = 0.02,
        velocity_jet: Optional[VelocityJet] = None,
        bounds: Union[None, Tuple[Sequence[float], Sequence[float]], Callable[[Tensor], Tuple[Tensor, Tensor]]] = None,
        reparametrize: bool = True,
        memo: bool = False,
    ) -> None:
        super().__init__()
        if not callable(initial):
            raise TypeError(f"initial must be callable f0(x, t), got {type(initial).__name__}")
        if not callable(velocity):
            raise TypeError(f"velocity must be callable u(x, t), got {type(velocity).__name__}")
        if velocity_jet is not None and not callable(velocity_jet):
            raise TypeError(f"velocity_jet must be callable (x, t, order) or None, got {type(velocity_jet).__name__}")
        d0 = field_dim(initial)
        if dim is None:
            dim = d0
        if dim not in (2, 3):
            raise ValueError(f"dim must be 2 or 3 (or declared by the initial field), got {dim!r}")
        if d0 is not None and d0 != dim:
            raise ValueError(f"dim={dim} but the initial field has D={d0}")
        if not isinstance(t0, (int, float)) or not math.isfinite(t0):
            raise TypeError(f"t0 must be a finite float, got {t0!r}")
        if substeps is not None:
            if not isinstance(substeps, int) or isinstance(substeps, bool) or substeps < 1:
                raise ValueError(f"substeps must be an int >= 1 or None, got {substeps!r}")
        elif not isinstance(max_step, (int, float)) or not (max_step > 0 and math.isfinite(max_step)):
            raise ValueError(f"max_step must be a positive float when substeps is None, got {max_step!r}")
        self.initial = initial
        self.velocity = velocity
        self.velocity_jet = velocity_jet if velocity_jet is not None else velocity_jet_autodiff(velocity)
        self.dim = int(dim)
        self.t0 = float(t0)
        self.substeps = substeps
        self.max_step = None if substeps is not None else float(max_step)
        if bounds is not None and not callable(bounds):
            if not isinstance(bounds, (tuple, list)) or len(bounds) != 2:
                raise ValueError("bounds must be a pair (lo (D,), hi (D,)), a callable t -> (lo, hi), or None")
            lo, hi = (_as_box(b, self.dim, n) for b, n in zip(bounds, ("bounds[0]", "bounds[1]")))
            if not bool((lo < hi).all()):
                raise ValueError(f"bounds must have lo < hi in every coordinate, got {lo.tolist()} and {hi.tolist()}")
            bounds = (lo, hi)
        self._bounds = bounds
        if not isinstance(reparametrize, bool):
            raise TypeError(f"reparametrize must be a bool, got {type(reparametrize).__name__}")
        self._separable = reparametrize and all(callable(getattr(velocity, n, None))
                                                for n in ("time_integral", "autonomous", "autonomous_jet"))
        if not isinstance(memo, bool):
            raise TypeError(f"memo must be a bool, got {type(memo).__name__}")
        self.memo: Optional[GradientMemo] = GradientMemo() if memo else None

    def clear_memo(self) -> None:
        """Forget the memo's values (after changing the field in place)."""
        if self.memo is not None:
            self.memo.clear()

    def memo_key(self, x: Tensor, t: Tensor):
        """The memo's time key for an evaluation at ``x``, ``t``, or ``None`` when the memo is off or the
        result may need a gradient (then nothing is stored or looked up)."""
        if self.memo is None:
            return None
        if torch.is_grad_enabled() and (x.requires_grad or t.requires_grad
                                        or any(p.requires_grad for p in self.parameters())):
            return None
        return GradientMemo.time_key(x, t)

    def integration(self, t: Tensor):
        """How ``Φ(·; t → t₀)`` is integrated: ``(u(y, s), u_jet(y, s, order), s_t, s_0, steps)``, RK4 from
        ``s_t`` to ``s_0``. Plain time (``u``, ``s_t = t``, ``s_0 = t₀``), or, for a velocity ``g(t) U(x)``
        that says so (see ``reparametrize``), the autonomous ``U`` in the time ``s = G(t) = ∫ g``."""
        t0 = torch.as_tensor(self.t0, dtype=t.dtype, device=t.device)
        if self._separable:
            v = self.velocity
            s_t, s_0 = v.time_integral(t), v.time_integral(t0)
            def jet(y, s, order):
                return v.autonomous_jet(y, order)

            if callable(getattr(v, "autonomous_jet_cf", None)):
                # channels-first (D, N) jet: the order-1 and order-2 variational RK4 run on contiguous per-component rows
                jet.channels_first = lambda yc, s, order: v.autonomous_jet_cf(yc, order)
            return (lambda y, s: v.autonomous(y)), jet, s_t, s_0, rk4_steps(s_t, s_0, self.substeps, self.max_step)
        return self.velocity, self.velocity_jet, t, t0, rk4_steps(t, t0, self.substeps, self.max_step)

    def steps(self, t: Tensor) -> int:
        """Number of RK4 steps between ``t`` and ``t₀``."""
        return self.integration(t)[-1]

    def _check_x(self, x: Tensor, name: str) -> Tensor:
        x = check_tensor(x, name)
        if x.dim() < 1 or x.shape[-1] != self.dim:
            raise ValueError(f"{name} must have shape (..., {self.dim}), got {tuple(x.shape)}")
        if not x.is_floating_point():
            raise TypeError(f"{name} must be a floating point tensor, got {x.dtype}")
        return x

    def back_to_start(self, x: Tensor, t: Tensor | float) -> Tensor:
        """``Φ(x; t → t₀)``: where the material point at ``x`` at time ``t`` was at ``t₀``, ``(..., D)``."""
        x = self._check_x(x, "x")
        vel, _, s_t, s_0, steps = self.integration(as_time(t, x, check=False))
        return flow_map(vel, x, s_t, s_0, steps)

    def forward(self, x: Tensor, t: Tensor | float = 0.0) -> Tensor:
        X = self.back_to_start(x, t)
        return self.initial(X, torch.as_tensor(self.t0, dtype=X.dtype, device=X.device))

    def value_and_grad(self, x: Tensor, t: Tensor | float) -> Tuple[Tensor, Tensor]:
        """``f (N,)`` and ``∇f (N, D)`` at ``x (N, D)``: RK4 on ``Φ`` and its Jacobian only (the first-order
        variational equation), several times cheaper than autograd through the integrator. Plain torch
        arithmetic, so it is differentiable in ``x``, ``t`` and the parameters.
        (:func:`~torchsurf.mesh.field_value_and_grad`, behind projection and fairing, uses it.)"""
        from ..geometry.flow_map_jet import flow_map_derivatives  # geometry imports fields: import late

        x = self._check_x(x, "x")
        if x.dim() != 2:
            raise ValueError(f"x must have shape (N, {self.dim}), got {tuple(x.shape)}")
        d = flow_map_derivatives(self, x, as_time(t, x, check=False), order=1, time_derivatives=False)
        return d["f"], d["grad"]

    def material_position(self, X0: Tensor, t: Tensor | float) -> Tensor:
        """Where the material points ``X0`` (at ``t₀``), ``(..., D)``, are at time ``t``: ``Φ(X0; t₀ → t)``,
        ``(..., D)``, by the same RK4 step rule as the field."""
        X0 = self._check_x(X0, "X0")
        vel, _, s_t, s_0, steps = self.integration(as_time(t, X0, check=False))
        return flow_map(vel, X0, s_0, s_t, steps)

    def material_velocity(self, x: Tensor, t: Tensor | float) -> Tensor:
        """Exact velocity of the material point at ``x`` at time ``t``: ``u(x, t)``, ``(..., D)``."""
        x = self._check_x(x, "x")
        return self.velocity(x, as_time(t, x, check=False))

    def bounds(self, t: Tensor | float = 0.0) -> Tuple[Tensor, Tensor]:
        """An axis-aligned box ``(lo (D,), hi (D,))`` holding the zero set at time ``t`` (as given at
        construction). Raises ``NotImplementedError`` when none was given."""
        if self._bounds is None:
            raise NotImplementedError("this FlowMapField was built without bounds=")
        if callable(self._bounds):
            return self._bounds(t)
        return self._bounds

    def extra_repr(self) -> str:
        steps = f"substeps={self.substeps}" if self.substeps is not None else f"max_step={self.max_step}"
        return f"dim={self.dim}, t0={self.t0}, {steps}"
