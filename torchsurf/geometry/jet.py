"""The jet: every derivative of ``f`` that the velocity estimators need, computed once per call.

One batched call returns f, ∇f, ∇²f, ∇³f, f_t, ∇f_t, ∇²f_t, the unit normal, the curvatures and their
space-time gradients (the rows of the curvature-invariance conditions, eq 8). Backends produce the raw
derivatives; the rest is derived here, the same way for every backend, so that every method and every
backend share one code path.
"""
from __future__ import annotations

from dataclasses import dataclass, fields as dc_fields
import inspect
from typing import Callable, Dict, Optional

import torch
from torch import Tensor
from torch.func import grad_and_value, jacfwd, jvp

from .._checks import (as_time, check_field_output, check_finite, check_points, checks_enabled, strict_options,
                       vmap_points)
from .._registry import Registry
from ..fields.base import Field, check_field_time, field_dim
from .curvature import CURVATURE_NAMES, curvature_rates_cf

__all__ = ["SurfaceJet", "jet", "JET_BACKENDS", "register_jet_backend", "surface_jet_from_derivatives",
           "autodiff_derivatives", "RAW_KEYS", "ORDER_KEYS", "JET_ORDERS"]

#: Raw-derivative names every backend must return (for the full, order-3 jet).
RAW_KEYS = ("f", "grad", "hess", "third", "f_t", "grad_t", "hess_t")
#: The raw derivatives of a jet of each order. Order 1: eq 4 (the normal speed ``−f_t/|∇f|``); order 2 adds
#: what the Total-Velocity rows read (``∇²f``, ``∇f_t``); order 3 adds what curvature and its rates need.
ORDER_KEYS = {1: ("f", "grad", "f_t"), 2: ("f", "grad", "hess", "f_t", "grad_t"), 3: RAW_KEYS}
JET_ORDERS = (1, 2, 3)


@dataclass
class SurfaceJet:
    r"""Derivatives and differential geometry of a field at ``N`` points.

    Attributes (``N`` points, ``D`` dimensions, ``C`` curvatures: 2 = (K, H) in 3D, 1 = (κ,) in 2D):
        f: ``(N,)``; grad: ``(N, D)``; hess: ``(N, D, D)``; third: ``(N, D, D, D)`` with
        ``third[n, i, j, k] = ∂³f/∂xᵢ∂xⱼ∂xₖ``; f_t: ``(N,)``; grad_t: ``(N, D)``; hess_t: ``(N, D, D)``.
        grad_norm: ``|∇f|``, ``(N,)``. normal: ``∇f/|∇f|`` (points inside), ``(N, D)``, zero where invalid.
        valid: ``(N,)`` bool, False where ``|∇f|`` vanishes (outside every particle's support, critical
            points) or a derived quantity is not finite; derived quantities are zero there.
        curvature: ``(N, C)``; curvature_grad: ``∇C``, ``(N, C, D)``; curvature_t: ``∂C/∂t``, ``(N, C)``.
        order: 3 for the full jet; a lower-order jet (``jet(..., order=1 | 2)``) holds only the raw
            derivatives of :data:`ORDER_KEYS` ``[order]`` and ``None`` in the others, and no curvature
            (``curvature``, ``curvature_grad``, ``curvature_t`` are ``None``). Its ``valid`` tests what it
            has (``|∇f|``, finite ``∇f`` and at order 2 ``∇²f``); the full jet's also needs finite
            curvatures, so a point where only those are not finite is valid at order 1 or 2 only.

    The jets of :func:`jet` are computed with the point index last (fast on CPU), so some fields are
    non-contiguous ``(N, ...)`` views of that storage: use ``reshape`` rather than ``view`` on them.
    """

    f: Tensor
    grad: Tensor
    hess: Optional[Tensor]
    third: Optional[Tensor]
    f_t: Tensor
    grad_t: Optional[Tensor]
    hess_t: Optional[Tensor]
    grad_norm: Tensor
    normal: Tensor
    valid: Tensor
    curvature: Optional[Tensor]
    curvature_grad: Optional[Tensor]
    curvature_t: Optional[Tensor]
    order: int = 3

    @property
    def dim(self) -> int:
        return int(self.grad.shape[-1])

    @property
    def curvature_names(self):
        return CURVATURE_NAMES[self.dim]

    @property
    def mean_curvature(self) -> Tensor:
        """``(N,)``, 3D only."""
        self._need(3, "mean_curvature")
        return self.curvature[:, 1]

    @property
    def gaussian_curvature(self) -> Tensor:
        """``(N,)``, 3D only."""
        self._need(3, "gaussian_curvature")
        return self.curvature[:, 0]

    @property
    def kappa(self) -> Tensor:
        """``(N,)``, 2D only."""
        self._need(2, "kappa")
        return self.curvature[:, 0]

    def _need(self, d: int, name: str) -> None:
        if self.dim != d:
            raise AttributeError(f"{name} is defined for D={d}, this jet has D={self.dim}")
        if self.curvature is None:
            raise AttributeError(f"{name} needs a jet of order 3, this jet has order {self.order}")

    def __getitem__(self, index) -> "SurfaceJet":
        """The jet at a subset of points (any index of the point dimension)."""
        def take(v):
            return v[index] if isinstance(v, Tensor) else v

        return SurfaceJet(**{f.name: take(getattr(self, f.name)) for f in dc_fields(self)})


JetBackend = Callable[[Field, Tensor, Tensor], Dict[str, Tensor]]
#: Registry of jet backends: ``name -> fn(field, x (N, D), t ()[, order=3]) -> dict`` of the raw derivatives.
JET_BACKENDS: Registry = Registry("jet backend")
#: Backend name -> whether it takes ``order=`` (set by :func:`register_jet_backend`).
_TAKES_ORDER: Dict[str, bool] = {}


def _takes_order(fn) -> bool:
    try:
        return "order" in inspect.signature(fn).parameters
    except (TypeError, ValueError):
        return False


def register_jet_backend(name: str):
    """Register ``fn(field, x (N, D), t ()) -> dict`` of the raw derivatives :data:`RAW_KEYS`.

    A backend that takes an ``order`` keyword computes only :data:`ORDER_KEYS` ``[order]`` (it may return
    more); one that does not always computes the full jet and :func:`jet` drops what was not asked for."""

    def deco(fn: JetBackend) -> JetBackend:
        # Read once here, not per call (inspect inside a compiled region would break the graph).
        _TAKES_ORDER[name] = _takes_order(fn)
        return JET_BACKENDS.register(name, fn)

    return deco


@register_jet_backend("autodiff")
def autodiff_derivatives(field: Field, x: Tensor, t: Tensor, order: int = 3) -> Dict[str, Tensor]:
    """Generic derivatives of any field with torch.func: vmap over points of nested forward-mode jets.

    ``order`` 1 takes the gradient and one ``jvp`` in ``t``, ``order`` 2 one forward level over the gradient
    (in ``x`` and ``t`` together) instead of three nested derivatives; the same operations as order 3's give
    the entries, so they equal the full jet's bit for bit (``tests/test_jet_order.py`` checks it).

    Args:
        field: any field ``f(x (N, D), t) -> (N,)``.
        x: ``(N, D)`` points. t: 0-dim time.
        order: 1, 2 or 3 (default): the keys of :data:`ORDER_KEYS` ``[order]``.

    Returns:
        dict of raw derivatives, each ``(N, ...)``."""

    def f0(xi, ti):
        return field(xi, ti)

    if order in (1, 2):
        # The same derivatives as order 3 takes, so the entries are equal bit for bit: ∇f by reverse mode
        # in x, the t-derivatives by forward mode (a reverse-mode f_t rounds differently).
        def low(xi, ti):
            if order == 1:  # one jvp in t beside the gradient: no forward pass over the reverse one
                g, f = grad_and_value(f0)(xi, ti)
                f_t = jvp(lambda tj: f0(xi, tj), (ti,), (torch.ones_like(ti),))[1]
                return dict(f=f, grad=g, f_t=f_t)

            def first(xi, ti):
                g, f = grad_and_value(f0)(xi, ti)
                return (g, f), (g, f)

            # One forward level over (x, t) instead of order 3's two nested ones.
            ((h, grad_t), (_, f_t)), (g, f) = jacfwd(first, argnums=(0, 1), has_aux=True)(xi, ti)
            return dict(f=f, grad=g, hess=h, f_t=f_t, grad_t=grad_t)

        return vmap_points(low, x, t)

    def order1(xi, ti):
        g, f = grad_and_value(f0)(xi, ti)
        return g, (g, f)

    def order2(xi, ti):
        h, (g, f) = jacfwd(order1, has_aux=True)(xi, ti)
        return (h, g, f), (h, g, f)

    def order3(xi, ti):
        jac, (h, g, f) = jacfwd(order2, argnums=(0, 1), has_aux=True)(xi, ti)
        (third, hess_t), (_, grad_t), (_, f_t) = jac
        return dict(f=f, grad=g, hess=h, third=third, f_t=f_t, grad_t=grad_t, hess_t=hess_t)

    return vmap_points(order3, x, t)


def all_finite(*tensors: Tensor) -> bool:
    """Whether every entry of every tensor is finite, by one sum each: a sum is finite only if all its terms
    are (a NaN or inf term makes it NaN or inf). A finite-but-huge sum that overflows reads as False, which
    only sends a caller to its exact per-entry path. Much cheaper than ``torch.isfinite(t).all()`` on CPU."""
    with torch.no_grad():
        return bool(torch.isfinite(sum(t.detach().sum() for t in tensors)))


def _cf(t: Tensor) -> Tensor:
    """``(N, ...)`` -> contiguous ``(..., N)`` (free for the component-first views the blob backend returns)."""
    return t.movedim(0, -1).contiguous()


def _normal_frame(d: Dict[str, Tensor], q: Tensor, hess: Optional[Tensor]):
    """What every order shares: the ``(N, D)`` gradient, ``|∇f|``, the validity and the safe stand-in
    ``q_s`` of ``q = ∇f`` ``(D, N)`` (``e₀`` where not valid). ``hess``: ``(D, D, N)`` or None (order 1).

    Always masked (no value test, so no host sync and no data-dependent branch: torch.compile and vmap see
    one graph). A sum over the components is finite only if every term is (NaN and inf propagate): one
    cheap sum over leading rows instead of an elementwise test and a reduction over a strided axis. (A
    finite sum that overflows marks a point invalid whose entries are within a factor D² of the dtype's
    largest number.)"""
    tiny = torch.finfo(q.dtype).tiny ** (1.0 / 6.0)  # keeps |q|⁵ (in ∇K) representable
    # vector_norm (its backward is finite at q = 0) over the last dimension of a contiguous (N, D) gradient:
    # over other layouts it is ~10x slower on CPU (and rounds differently).
    grad = d["grad"] if d["grad"].is_contiguous() else torch.stack(q.unbind(0), dim=1)  # (a fast transpose)
    grad_norm = torch.linalg.vector_norm(grad, dim=-1)
    fin = q.sum(0) if hess is None else q.sum(0) + hess.sum(0).sum(0)
    ok = (grad_norm > tiny) & torch.isfinite(fin)
    e0 = torch.zeros_like(q)
    e0[0] = 1.0
    return grad, grad_norm, ok, torch.where(ok, q, e0)


def _low_order_jet(d: Dict[str, Tensor], order: int) -> SurfaceJet:
    """A jet of order 1 or 2: the normal and validity from ``∇f`` (and the finiteness of ``∇²f``), no curvature.
    Same masking as the full jet's (:func:`_normal_frame`), so its entries are the full jet's bit for bit."""
    hess = d["hess"] if order >= 2 else None
    grad, grad_norm, ok, q_s = _normal_frame(d, _cf(d["grad"]), None if hess is None else _cf(hess))
    normal = torch.where(ok, q_s / torch.where(ok, grad_norm, torch.ones_like(grad_norm)), 0.0)
    return SurfaceJet(
        f=d["f"], grad=grad, hess=hess, third=None, f_t=d["f_t"], grad_t=d["grad_t"] if order >= 2 else None,
        hess_t=None, grad_norm=grad_norm, normal=normal.t(), valid=ok, curvature=None, curvature_grad=None,
        curvature_t=None, order=order,
    )


def surface_jet_from_derivatives(d: Dict[str, Tensor], order: int = 3) -> SurfaceJet:
    """Derive normals, curvatures and the curvature rows from raw derivatives (shared by all backends).

    ``order`` 1 or 2: only :data:`ORDER_KEYS` ``[order]`` are read; the jet has no curvature.

    Computed with the point index last (component-first, see :func:`~torchsurf.geometry.curvature.curvature_rates_cf`);
    the derived fields of the jet are ``(N, ...)`` views of that storage. Invalid points are masked with
    ``torch.where`` (never skipped on a value test: no host synchronisation).
    """
    if order not in JET_ORDERS:
        raise ValueError(f"order must be 1, 2 or 3, got {order!r}")
    if order < 3:
        return _low_order_jet(d, order)
    q, hess = _cf(d["grad"]), _cf(d["hess"])  # (D, N), (D, D, N)
    third, grad_t, hess_t = _cf(d["third"]), _cf(d["grad_t"]), _cf(d["hess_t"])
    # Safe stand-ins where not ok, so neither the forward nor the backward pass meets 0/0.
    grad, grad_norm, ok, q_s = _normal_frame(d, q, hess)
    # The other inputs only need to be finite (the results at invalid points are masked below, and a finite
    # stand-in keeps their backward finite): nan_to_num is about twice as fast as torch.where on CPU.
    h_s = torch.nan_to_num(hess, nan=0.0, posinf=0.0, neginf=0.0)
    third = torch.nan_to_num(third, nan=0.0, posinf=0.0, neginf=0.0)
    grad_t = torch.nan_to_num(grad_t, nan=0.0, posinf=0.0, neginf=0.0)
    hess_t = torch.nan_to_num(hess_t, nan=0.0, posinf=0.0, neginf=0.0)

    # ∇C and ∂C/∂t by the chain rule through (q, ∇²f) (appendix A): ∂C/∂q · ∂q + ∂C/∂M : ∂M, with the D
    # spatial directions (∂q = ∇²f, ∂M = ∇³f) and the time direction (∂q = ∇f_t, ∂M = ∇²f_t).
    curv, curv_grad, curv_t = curvature_rates_cf(q_s, h_s, third, grad_t, hess_t)  # (C, N), (C, D, N), (C, N)
    normal = q_s / torch.where(ok, grad_norm, torch.ones_like(grad_norm))
    ok = ok & torch.isfinite(curv.sum(0) + curv_grad.sum(0).sum(0) + curv_t.sum(0))
    normal = torch.where(ok, normal, 0.0)
    curv = torch.where(ok, curv, 0.0)
    curv_grad = torch.where(ok, curv_grad, 0.0)
    curv_t = torch.where(ok, curv_t, 0.0)
    return SurfaceJet(
        f=d["f"], grad=grad, hess=d["hess"], third=d["third"], f_t=d["f_t"], grad_t=d["grad_t"],
        hess_t=d["hess_t"], grad_norm=grad_norm, normal=normal.t(), valid=ok, curvature=curv.t(),
        curvature_grad=curv_grad.movedim(-1, 0), curvature_t=curv_t.t(),
    )


def _auto_backend(field: Field) -> str:
    name = getattr(field, "jet_backend", None)
    return name if name in JET_BACKENDS else "autodiff"


@strict_options
def jet(field: Field, x: Tensor, t: Tensor | float, backend: str = "auto", order: int = 3) -> SurfaceJet:
    r"""Compute the :class:`SurfaceJet` of ``field`` at points ``x`` and time ``t``.

    Args:
        field: any field ``f(x, t)`` (see :mod:`torchsurf.fields`).
        x: points ``(N, D)``, D = 2 or 3, finite. Dtype and device of all outputs follow ``x``.
        t: time, a float or 0-dim tensor.
        backend: ``"auto"`` (the field's fast backend if it declares one, else ``"autodiff"``) or a name
            in :data:`JET_BACKENDS`.
        order: 3 (default) for the full jet; 1 for ``f, ∇f, f_t`` (what eq 4 and ``method="normal"`` or
            ``"material"`` read), 2 adds ``∇²f, ∇f_t`` (``method="total"``). Backends that take an ``order``
            (``"flow_map"``, ``"autodiff"``, ``"blob"``) compute only that much; the entries a lower-order
            jet has equal the full jet's bit for bit (the same operations). Each method's order:
            :func:`torchsurf.velocity.jet_order`.

    Returns:
        :class:`SurfaceJet`. Gradients flow to ``x``, ``t`` and the field's parameters.

    Raises:
        ValueError: wrong shape of ``x``, non-finite ``x``, ``t`` outside the field's time range, an
            unknown backend, an ``order`` other than 1, 2, 3, or a field that does not return shape ``(N,)`` for
            ``x`` ``(N, D)``.
            TypeError: ``x`` not a floating tensor, or a field that does not return a floating tensor.

    Example:
        >>> import torch, torchsurf as ts
        >>> field = ts.BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0)
        >>> j = ts.jet(field, torch.tensor([[0.3, 0.0, 0.0]], dtype=torch.float64), 0.0)
        >>> round(float(j.mean_curvature[0]), 6)
        3.333333
        >>> j1 = ts.jet(field, torch.tensor([[0.3, 0.0, 0.0]], dtype=torch.float64), 0.0, order=1)
        >>> j1.order, j1.hess is None, torch.equal(j1.normal, j.normal)
        (1, True, True)
    """
    x = check_points(x, "x")
    check_finite(x, "x")
    d = field_dim(field)
    if d is not None and d != x.shape[-1]:
        raise ValueError(f"x must have shape (N, {d}) for this field, got {tuple(x.shape)}")
    t = as_time(t, x)
    check_field_time(field, t)
    if order not in JET_ORDERS:
        raise ValueError(f"order must be 1, 2 or 3, got {order!r}")
    name = _auto_backend(field) if backend == "auto" else backend
    JET_BACKENDS.get(name)  # an unknown name raises ValueError naming the closest one
    if name == "autodiff" and x.shape[0] and checks_enabled():
        # One point, outside the transforms, so that a field returning (N, 1), a scalar or a NumPy array
        # gets the documented error instead of a torch.func one (closed-form backends never call the field).
        check_field_output(field(x[:1], t), x[:1])
    fn = JET_BACKENDS[name]
    raw = fn(field, x, t, order=order) if order < 3 and _TAKES_ORDER.get(name, False) else fn(field, x, t)
    if order < 3:
        raw = {k: raw[k] for k in ORDER_KEYS[order]}
    # Outputs follow x's dtype even where the field computes in another one (e.g. a float64 field at
    # float32 points gives float64 f and f_t but float32 spatial derivatives).
    raw = {k: v if v.dtype == x.dtype else v.to(x.dtype) for k, v in raw.items()}
    return surface_jet_from_derivatives(raw, order)
