"""The public surface: :func:`surface_velocity` and its module form :class:`VelocityEstimator`."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, Optional, Tuple, Union

import torch
from torch import Tensor, nn

from .._checks import as_time, check_finite, check_points, checks, check_tensor
from ..fields.base import Field
from ..geometry.jet import SurfaceJet, jet as compute_jet
from .frame import SurfaceFrame, surface_frame
from .normal import level_set_residual
from .._registry import Registry, bind_options, option_names
from ..linalg.small import fma, rank_threshold, sym_eigvalsh_cf
from .solvers import SOLVERS, SolveContext
from .system import LinearSystem, assemble

__all__ = ["METHODS", "MethodRows", "register_method", "surface_velocity", "VelocityEstimator", "DEFAULT_TOTAL_WEIGHT",
           "valid_options", "jet_order", "ROW_GROUP_JET_ORDERS", "SOLVER_JET_ORDERS"]

#: The weight of the Total-Velocity rows in ``method="curvature"`` before prioritised least squares became
#: the default (``total_weight=DEFAULT_TOTAL_WEIGHT`` gives that weighted sum back).
DEFAULT_TOTAL_WEIGHT = 1e-4


@dataclass(frozen=True)
class MethodRows:
    """What a method is: its priority levels, each a mapping from row group
    (:data:`~torchsurf.velocity.system.ROW_GROUPS`) to weight, earlier levels first, and the *primary*
    groups, the method's own conditions. A point is ``determined`` when the primary rows alone fix its
    tangential velocity. With two levels the second (the Total-Velocity rows of ``"curvature"``) decides only
    the directions the first leaves free."""

    levels: Tuple[Dict[str, float], ...]
    primary: Tuple[str, ...]
    #: The solver this method needs when the caller names none (``None``: ``"lstsq"``).
    solver: Optional[str] = None
    #: Whether the method needs the mesh's ``edges`` (a global solve over the mesh).
    needs_edges: bool = False
    #: The jet order the method needs (:func:`~torchsurf.geometry.jet`'s ``order``); ``None``: from its row
    #: groups (:data:`ROW_GROUP_JET_ORDERS`) and its solver (:data:`SOLVER_JET_ORDERS`).
    jet_order: Optional[int] = None


#: The jet order each row group reads: ``"total"`` ``∇²f, ∇f_t`` (2), ``"curvature"`` the curvature rates
#: (3), ``"damping"`` only the frame (1). A row group registered without an entry here gets the full jet.
ROW_GROUP_JET_ORDERS: Dict[str, int] = {"total": 2, "curvature": 3, "damping": 1}
#: Solvers that read more of the jet than the rows: ``"finite_step"`` re-evaluates the curvature.
SOLVER_JET_ORDERS: Dict[str, int] = {"finite_step": 3}


def _rows_jet_order(rows: "MethodRows", solver: str) -> int:
    if rows.jet_order is not None:
        return int(rows.jet_order)
    order = SOLVER_JET_ORDERS.get(solver, 1)  # 1: the frame (normal, eq-4 speed) alone
    for level in rows.levels:
        for name, w in level.items():
            if w != 0:
                order = max(order, ROW_GROUP_JET_ORDERS.get(name, 3))
    return order


MethodFn = Callable[..., MethodRows]
#: Registry of methods: ``name -> fn(**method_options) -> MethodRows``; a method's options are the keyword
#: parameters of its function.
METHODS: Registry = Registry("method")


def register_method(name: str):
    """Register ``fn(**options) -> MethodRows`` under ``name``; its keyword parameters are its options."""
    return METHODS.register(name)


def _check_weight(weight, name: str = "total_weight") -> float:
    w = float(weight)
    if not w >= 0 or w == float("inf"):
        raise ValueError(f"{name} must be a finite number >= 0, got {weight!r}")
    return w


@register_method("normal")
def _normal() -> MethodRows:
    """Eq 4: no tangential rows, the tangential part is zero."""
    return MethodRows((), ())


def _damped(level: Dict[str, float], damping: float) -> Dict[str, float]:
    """``level`` with the damping rows (:mod:`torchsurf.velocity.damping`) at weight ``damping`` if > 0 (at
    0 the level is exactly as before: no row added)."""
    mu = _check_weight(damping, "damping")
    return {**level, "damping": mu} if mu > 0 else level


@register_method("total")
def _total(damping: float = 0.0) -> MethodRows:
    """Stam & Schmidt's Total Velocity (eq 5 with eq 2).

    ``damping=μ`` (default 0, beyond the paper): damped least squares, ``min ‖A a − b‖² + μ‖a‖²``, the
    tangential velocity pulled toward zero where the rows hardly determine it
    (:mod:`torchsurf.velocity.damping`; biased by ``λ/(λ+μ)`` even where they do, so inexact for
    translations)."""
    return MethodRows((_damped({"total": 1.0}, damping),), ("total",))


@register_method("curvature")
def _curvature(total_weight: Optional[float] = None, damping: float = 0.0) -> MethodRows:
    """Curvature invariance (eq 8/7) with Total Velocity to fill in (§3.3).

    ``total_weight=None`` (default): prioritised least squares, the curvature rows decide every direction
    they determine and Total Velocity only the rest. A number: the paper's weighted sum (eq 10) with that
    weight on the Total-Velocity rows (``1`` is the paper's plain sum, also ``method="paper"``; ``0`` pure
    curvature invariance).

    ``damping=μ`` (default 0, beyond the paper): the damping rows join the curvature rows' level
    (:mod:`torchsurf.velocity.damping`). That level then has full rank everywhere, so with the prioritised
    default the Total-Velocity rows decide nothing; ``determined`` still reports the curvature rows alone."""
    if total_weight is None:
        return MethodRows((_damped({"curvature": 1.0}, damping), {"total": 1.0}), ("curvature",))
    return MethodRows((_damped({"curvature": 1.0, "total": _check_weight(total_weight)}, damping),), ("curvature",))


@register_method("paper")
def _paper() -> MethodRows:
    """The paper's eq 10 as written: curvature rows plus Total-Velocity rows, plain sum (weight 1)."""
    return _curvature(total_weight=1.0)


@register_method("isometric")
def _isometric(total_weight: float = 0.0, prioritised: bool = False, curvature_weight: float = 1.0) -> MethodRows:
    """Beyond the paper: the curvature rows of every vertex plus the edge rows ``ê·(v_i − v_j) = 0`` (and
    Total Velocity × ``total_weight``, default 0), solved together (:mod:`torchsurf.velocity.isometric`).

    ``prioritised=True``: the curvature rows fix the directions they determine at each vertex and the edge
    (and Total-Velocity) rows decide only the rest; under a rigid motion the determined vertices then get the
    per-vertex curvature velocity exactly instead of to the CG tolerance. Off by default: on deforming
    fields (keyframed blobs, the SPH fluid) curvature is not carried by the material, well-determined
    curvature rows give large wrong velocities, and without the edge rows to temper them the tracker loses
    vertices (``tests/test_prioritised.py::test_isometric_prioritised_on_a_deforming_field``). The default
    (``False``) lets every row compete in one weighted sum, as before.

    ``curvature_weight`` (default 1): weight of the curvature rows. ``0`` leaves the edge rows (and Total
    Velocity × ``total_weight``) alone: the least-edge-strain tangential motion that satisfies eq 2. With
    ``total_weight=0`` as well it reads only the order-1 jet (``f, ∇f, f_t``), which on a flow-map field
    costs about 1/16 of the order-3 one (``benchmarks/jet_order.py``); the curvature rows are exact under
    rigid motions but wrong where the flow does not carry curvature with the material (the Enright
    deformation, docs/deforming.md). Without them a rigid motion of a closed surface in 3D is still
    recovered, one of a closed polyline in 2D is not (a polygon with fixed edge lengths is flexible;
    docs/isometric.md). ``prioritised=True`` needs ``curvature_weight > 0``."""
    tw = _check_weight(total_weight)
    cw = _check_weight(curvature_weight, "curvature_weight")
    if prioritised and cw == 0:
        raise ValueError("prioritised=True needs curvature rows: curvature_weight must be > 0")
    levels = ({"curvature": cw}, {"total": tw}) if prioritised else ({"curvature": cw, "total": tw},)
    return MethodRows(levels, (), solver="isometric", needs_edges=True)


#: Options some method takes (kept for callers that pick method options out of a mixed dict).
METHOD_OPTIONS = ("total_weight", "prioritised", "curvature_weight", "damping")


def _split_options(method: str, solver: Optional[str], options: Dict) -> Tuple[Dict, Dict, str, MethodRows]:
    """Bind ``options`` to the method's and the solver's keyword parameters (unknown ones raise TypeError);
    returns the method's options, the solver's, the solver's name and the method's rows."""
    method_fn = METHODS.get(method)
    m_names = option_names(method_fn)
    method_opts = {k: v for k, v in options.items() if k in m_names}
    rows = method_fn(**method_opts)
    solver = solver or rows.solver or "lstsq"
    if rows.solver is not None and solver != rows.solver:
        raise ValueError(f"method {method!r} is solved by solver {rows.solver!r}, got solver={solver!r}")
    s_names = option_names(SOLVERS.get(solver), skip=2)
    bind_options(options, set(m_names) | set(s_names), f"surface_velocity(method={method!r}, solver={solver!r})")
    return method_opts, {k: v for k, v in options.items() if k not in method_opts}, solver, rows


def valid_options(method: str = "curvature", solver: Optional[str] = None) -> Tuple[str, ...]:
    """The option names :func:`surface_velocity` accepts for ``method`` and ``solver`` (default: the
    method's own solver, else ``"lstsq"``).

    Example:
        >>> import torchsurf as ts
        >>> ts.velocity.valid_options("curvature")
        ('damping', 'tol', 'total_weight')
    """
    method_fn = METHODS.get(method)
    solver = solver or method_fn().solver or "lstsq"
    return tuple(sorted(set(option_names(method_fn)) | set(option_names(SOLVERS.get(solver), skip=2))))


def jet_order(method: str = "curvature", solver: Optional[str] = None, **options) -> int:
    """The jet order (1, 2 or 3) :func:`surface_velocity` computes for ``method`` with these options: the
    highest order any of its row groups with a non-zero weight, or its solver, reads.

    ``"normal"`` and ``"material"``: 1 (``f, ∇f, f_t``: eq 4 and the tangent plane); ``"total"``: 2
    (``∇²f, ∇f_t``); ``"curvature"``, ``"paper"`` and ``"isometric"`` (its curvature rows): 3.
    ``"curvature"`` with ``total_weight=0`` is still 3, ``solver="finite_step"`` always 3.

    Example:
        >>> import torchsurf as ts
        >>> [ts.velocity.jet_order(m) for m in ("normal", "material", "total", "curvature", "isometric")]
        [1, 1, 2, 3, 3]
    """
    _, _, solver, rows = _split_options(method, solver, options)
    return _rows_jet_order(rows, solver)


def _solve(field: Field, x: Tensor, t: Tensor, j: SurfaceJet, method: str, solver: Optional[str],
           options: Dict, want_info: bool = True, split=None) -> Tuple[Tensor, Dict[str, Tensor], LinearSystem, SurfaceFrame]:
    frame = surface_frame(j)
    _, solver_opts, solver, rows = split if split is not None else _split_options(method, solver, options)
    system = assemble(j, frame, rows.levels)
    ctx = SolveContext(field=field, x=x, t=t, jet=j, frame=frame, options=options, want_info=want_info)
    a, sinfo = SOLVERS.get(solver)(system, ctx, **solver_opts)
    v = sinfo.pop("velocity", None)
    if v is None:
        # v = v_n n + T a with the point index last (products over leading dimensions, fast on CPU).
        T, a_cf = frame.tangents.movedim(0, -1), a.t()  # (D, D-1, N), (D-1, N)
        v = frame.normal.t() * frame.normal_speed
        for m in range(T.shape[1]):
            v = fma(v, T[:, m], a_cf[m])
        v = torch.stack(v.unbind(0), dim=1)  # (N, D) contiguous (several times faster than .t().contiguous())
    v = torch.where(frame.valid[:, None], v, 0.0)
    # Determined: the primary rows alone have full rank under the rank rule (or an absolute ``tol``).
    first = system.priority_levels[0] if system.priority_levels else ()
    if rows.primary and (tuple(rows.primary) != tuple(first) or "rank" not in sinfo):
        with torch.no_grad():
            primary = system.subset(rows.primary)
            Nm, _ = primary.normal_equations_cf()
            eig = sym_eigvalsh_cf(Nm)
            tol = solver_opts.get("tol")
            tau = rank_threshold(eig[-1], tol=tol)
            sinfo.update(eigenvalues=eig.t(), threshold=tau, rank=(eig > tau).sum(0),
                         determined=eig[0] > tau)
    elif not rows.primary and "determined" not in sinfo:
        sinfo["determined"] = torch.zeros_like(frame.valid)
    return v, sinfo, system, frame


def surface_velocity(field: Field, x: Tensor, t: Union[float, Tensor], method: str = "curvature",
                     solver: Optional[str] = None, return_info: bool = False, jet: Optional[SurfaceJet] = None,
                     backend: str = "auto", **options):
    r"""Surface velocity of material points on the zero set of ``field`` at time ``t``.

    Every method solves, per point, one least-squares system in the tangential velocity ``a`` with the
    normal part fixed by eq 4 (``v = −f_t ∇f/|∇f|² + T a``); the methods differ by their rows:

    - ``"normal"``: eq 4 alone (``a = 0``).
    - ``"total"``: Total Velocity, ``P(∇f_t + ∇²f v) = 0`` (eq 5).
    - ``"curvature"``: curvature invariance ``dK/dt = dH/dt = 0`` (3D, eq 8) or ``dκ/dt = 0`` (2D, eq 7),
      with the Total-Velocity rows filling in (§3.3). By default prioritised: the curvature rows decide
      every direction they determine, Total Velocity only the rest. ``total_weight=w`` gives the paper's
      weighted sum (eq 10) instead.
    - ``"paper"``: eq 10 as written, the plain sum (``"curvature"`` with ``total_weight=1``).
    - ``"isometric"`` (beyond the paper): the curvature rows of every point plus the edge rows
      ``ê·(v_i − v_j) = 0`` of a mesh, one global solve (needs ``edges``; see
      :mod:`torchsurf.velocity.isometric`).

    Rows are dimensionless (scaled to speeds by the length ``ℓ = |∇f|/‖∇²f‖``), so the answer does not
    change when space is scaled or ``f`` is multiplied by a constant.

    Args:
        field: a field ``f(x, t)``.
        x: points on (or near) the zero set, ``(N, D)``, D = 2 or 3; or ``(B, N, D)`` for a batch of scenes
            (a field with ``batch_size == B``, e.g. a :class:`~torchsurf.BlobField` with centres
            ``(B, P, D)`` and a padding ``mask``), then ``v`` is ``(B, N, D)`` and every info entry gets a
            leading ``B`` (one ``torch.func.vmap`` over the scenes, so the per-scene code runs with the value
            checks off inside and the blob backend takes its dense path; the points are checked here). Not
            with the ``"isometric"`` method or the ``"finite_step"`` solver (ValueError): call once per scene.
        t: time, float or 0-dim tensor.
        method: a name in :data:`METHODS`.
        solver: a name in :data:`~torchsurf.velocity.solvers.SOLVERS` (``"lstsq"``, ``"adam"``, ``"lbfgs"``,
            ``"finite_step"``); default: the method's own (``"isometric"`` for that method), else ``"lstsq"``.
        return_info: also return per-point diagnostics.
        jet: a precomputed :class:`~torchsurf.geometry.SurfaceJet` at ``(x, t)`` to reuse, of at least the
            method's :func:`jet_order`. Without it, the jet of exactly that order is computed.
        backend: jet backend (see :func:`torchsurf.jet`).
        **options: the method's (``total_weight``; ``damping`` for ``"total"`` and ``"curvature"``: the
            weight μ of damped least squares, :mod:`torchsurf.velocity.damping`) and the solver's keyword
            options (:func:`valid_options` lists them): ``tol`` — ``None`` (default) for the rank rule of
            :func:`torchsurf.linalg.rank_threshold` (a direction counts when its singular value exceeds
            ``100 √ε`` of the rows' size, from the dtype), or an absolute threshold on the eigenvalues of the
            dimensionless normal matrices; ``steps``; ``dt`` for ``"finite_step"``; ``edges`` ``(E, 2)``,
            ``isometry_weight``, ``a0``, ``rtol``, ``max_iter`` for ``"isometric"``. Unknown options raise.

    Returns:
        ``v`` ``(N, D)``, or ``(v, info)`` with ``info`` a dict of ``(N, ...)`` tensors: ``residuals`` (dict:
        ``level_set`` ``(N,)`` and one ``(N, m)`` entry per row group, in speed units), ``objective`` ``(N,)``,
        ``eigenvalues`` ``(N, D-1)`` of the primary rows' normal matrix, ascending, ``threshold`` ``(N,)`` (the
        rank rule's eigenvalue threshold), ``rank`` ``(N,)`` (how many of its eigenvalues are above it),
        ``rcond`` ``(N,)`` (smallest over largest eigenvalue), ``determined`` ``(N,)`` bool (the primary rows
        fix every tangential direction), ``valid`` ``(N,)`` bool (False where ``|∇f| = 0`` or the jet is not
        finite; ``v`` is zero there).

    Raises:
        ValueError: unknown method or solver, bad shapes, non-finite points, a batch of scenes with the
        ``"isometric"`` method or the ``"finite_step"`` solver. TypeError: non-float points, unknown options.

    Sync-free: with the value checks off (:func:`torchsurf.set_checks` / ``with ts.checks(False):``) the
    finiteness and time-range checks are skipped and the per-point methods (``"normal"``, ``"total"``,
    ``"curvature"``, solver ``"lstsq"``) make no host synchronisation, on the blob (dense) and autodiff
    backends: every mask is a ``torch.where``, so non-finite inputs give zero velocities at invalid points
    rather than an error. That path works under ``torch.func.vmap`` (value checks are skipped on
    transformed tensors in any case) and compiles with ``torch.compile(fullgraph=True, dynamic=True)``
    without a graph break or a recompilation per point count.

    Example:
        >>> import torch, torchsurf as ts
        >>> blob = ts.BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0)
        >>> field = ts.RigidMotion(blob, torch.zeros(3, dtype=torch.float64), linear_velocity=torch.tensor([1.0, 0, 0]))
        >>> x = torch.tensor([[0.0, 0.45, 0.0]], dtype=torch.float64)
        >>> v = ts.surface_velocity(field, x, 0.0, method="total")
        >>> torch.allclose(v, torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64))
        True
    """
    METHODS.get(method)
    if solver is not None:
        SOLVERS.get(solver)
    if isinstance(x, Tensor) and x.dim() == 3:
        return _batched_velocity(field, x, t, method, solver, return_info, jet, backend, options)
    x = check_points(x, "x")
    check_finite(x, "x")
    t = as_time(t, x)
    split = _split_options(method, solver, options)
    order = _rows_jet_order(split[3], split[2])
    # Only the derivatives the method reads: an order-1 flow-map jet carries ∂Φ/∂x alone along the
    # characteristics instead of its second and third derivatives too.
    j = jet if jet is not None else compute_jet(field, x, t, backend=backend, order=order)
    if j.f.shape[0] != x.shape[0]:
        raise ValueError(f"jet has {j.f.shape[0]} points but x has {x.shape[0]}")
    if getattr(j, "order", 3) < order:
        raise ValueError(f"method {method!r} needs a jet of order {order}, got jet= of order {j.order}")
    v, sinfo, system, frame = _solve(field, x, t, j, method, solver, options, want_info=return_info, split=split)
    if not return_info:
        return v
    with torch.no_grad():
        a = (frame.tangents.transpose(-1, -2) @ v.unsqueeze(-1)).squeeze(-1)
        res = system.residuals(a)
        residuals = {"level_set": level_set_residual(j, frame, v)}
        residuals.update({g: res[:, s] for g, s in system.groups.items()})
        eig = sinfo.get("eigenvalues")
        rcond = torch.where(eig[:, -1] > 0, eig[:, 0].clamp_min(0) / eig[:, -1].clamp_min(torch.finfo(v.dtype).tiny),
                            torch.zeros_like(eig[:, 0])) if eig is not None and eig.shape[-1] else torch.zeros_like(v[:, 0])
    info = {"residuals": residuals, "objective": system.objective(a), "rcond": rcond.clamp_max(1.0),
            "determined": sinfo["determined"] & frame.valid, "valid": frame.valid}
    info.update({k: val for k, val in sinfo.items() if k not in info})
    return v, info


class _SceneVelocity(nn.Module):
    """``surface_velocity`` of one scene of a batched field, for ``functional_call`` under ``vmap``."""

    def __init__(self, field: nn.Module, method, solver, return_info, backend, options) -> None:
        super().__init__()
        self.field = field
        self.args = (method, solver, return_info, backend, options)

    def forward(self, x: Tensor, t: Tensor):
        method, solver, return_info, backend, options = self.args
        return surface_velocity(self.field, x, t, method=method, solver=solver, return_info=return_info,
                                backend=backend, **options)


def _batched_velocity(field, x: Tensor, t, method: str, solver: Optional[str], return_info: bool,
                      jet: Optional[SurfaceJet], backend: str, options: Dict):
    """:func:`surface_velocity` of points ``(B, N, D)`` on a batched field: one vmap over the scenes."""
    B = getattr(field, "batch_size", None)
    if not isinstance(field, nn.Module) or B is None:
        raise ValueError(f"x of shape (B, N, D) = {tuple(x.shape)} needs a batched field (batch_size B, e.g. a "
                         f"BlobField with centers (B, P, D)), got {type(field).__name__} with batch_size {B}")
    if jet is not None:
        raise ValueError("jet= is not supported for a batch of scenes (x of shape (B, N, D))")
    if x.shape[0] != B or x.shape[-1] not in (2, 3) or x.shape[1] < 1:
        raise ValueError(f"x must have shape (B, N, D) = ({B}, N, D) with N >= 1 and D in (2, 3) for this "
                         f"batch of {B} scenes, got {tuple(x.shape)}")
    check_tensor(x, "x")
    if not x.is_floating_point():
        raise TypeError(f"x must be a floating point tensor, got {x.dtype}")
    check_finite(x, "x")
    t = as_time(t, x)
    name = _split_options(method, solver, options)[2]  # unknown options raise here, outside the transform
    why = getattr(SOLVERS.get(name), "unbatched", None)  # declared at registration (register_solver)
    if why:
        # Under vmap these fail deep inside torch.func (data-dependent control flow, requires_grad_).
        raise ValueError(f"solver {name!r} (method {method!r}) does not run on a batch of scenes (x of shape "
                         f"(B, N, D) = {tuple(x.shape)}): {why}; call surface_velocity "
                         f"once per scene with x[b] (N, D) instead")
    scene = _SceneVelocity(field, method, solver, return_info, backend, options)
    state = {f"field.{k}": v for k, v in list(field.named_parameters()) + list(field.named_buffers())
             if v is not None}
    for k, v in state.items():
        if v.dim() == 0 or v.shape[0] != B:
            raise ValueError(f"every tensor of a batched field must have a leading batch dimension B = {B}, "
                             f"got {k[6:]} of shape {tuple(v.shape)}")

    def one(st, xb):
        return torch.func.functional_call(scene, st, (xb, t))

    with checks(False):
        return torch.func.vmap(one, in_dims=(0, 0))(state, x)


class VelocityEstimator(nn.Module):
    """Module form of :func:`surface_velocity` with the same options; ``estimator(field, x, t)``.

    Example:
        >>> import torch, torchsurf as ts
        >>> est = ts.VelocityEstimator(method="total")
        >>> blob = ts.BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0)
        >>> est(blob, torch.tensor([[0.0, 0.45, 0.0]], dtype=torch.float64), 0.0).shape
        torch.Size([1, 3])
    """

    def __init__(self, method: str = "curvature", solver: Optional[str] = None, backend: str = "auto", **options) -> None:
        super().__init__()
        _split_options(method, solver, options)  # unknown method, solver or option: raise now, not at forward
        self.method, self.solver, self.backend, self.options = method, solver, backend, dict(options)

    def forward(self, field: Field, x: Tensor, t: Union[float, Tensor], return_info: bool = False,
                jet: Optional[SurfaceJet] = None):
        return surface_velocity(field, x, t, method=self.method, solver=self.solver, return_info=return_info,
                                jet=jet, backend=self.backend, **self.options)

    def extra_repr(self) -> str:
        return f"method={self.method!r}, solver={self.solver!r}, options={self.options}"
