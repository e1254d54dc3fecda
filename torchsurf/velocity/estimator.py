"""The public surface: :func:`surface_velocity` and its module form :class:`VelocityEstimator`."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, Optional, Tuple, Union

import torch
from torch import Tensor, nn

from .._checks import as_time, check_finite, check_points
from ..fields.base import Field
from ..geometry.jet import SurfaceJet, jet as compute_jet
from .frame import SurfaceFrame, surface_frame
from .normal import level_set_residual
from .solvers import SOLVERS, SolveContext, sym_eigvalsh_cf
from .system import LinearSystem, assemble

__all__ = ["METHODS", "MethodRows", "register_method", "surface_velocity", "VelocityEstimator", "DEFAULT_TOTAL_WEIGHT"]

#: Default weight of the Total-Velocity rows in ``method="curvature"``. Chosen by ``benchmarks/total_weight.py``
#: (random rigid motions of a 3-blob cluster): 1e-5…1e-4 gave the lowest median error over all points (0.299;
#: 1e-2: 0.300, 1: 0.325, 0: 0.78) while the error where curvature alone is determined grows linearly with
#: the weight (1e-4: 1.9e-4, 1e-2: 1.8e-2, 1: 0.33); 1e-4 keeps a margin above the rank tolerance ``tol``.
DEFAULT_TOTAL_WEIGHT = 1e-4

@dataclass(frozen=True)
class MethodRows:
    """What a method is: the weight of each row group (:data:`~torchsurf.velocity.system.ROW_GROUPS`) and the
    *primary* groups, the method's own conditions. A point is ``determined`` when the primary rows alone fix
    its tangential velocity; the other groups (the Total-Velocity rows of ``"curvature"``) only fill in
    directions the primary rows leave free."""

    weights: Dict[str, float]
    primary: Tuple[str, ...]
    #: The solver this method needs when the caller names none (``None``: ``"lstsq"``).
    solver: Optional[str] = None


MethodFn = Callable[..., MethodRows]
#: Registry of methods: ``name -> fn(**method_options) -> MethodRows``.
METHODS: Dict[str, MethodFn] = {}


def register_method(name: str):
    """Register ``fn(**options) -> MethodRows`` under ``name`` (options it does not know are ignored)."""

    def deco(fn: MethodFn) -> MethodFn:
        METHODS[name] = fn
        return fn

    return deco


@register_method("normal")
def _normal(**_) -> MethodRows:
    """Eq 4: no tangential rows, the tangential part is zero."""
    return MethodRows({}, ())


@register_method("total")
def _total(**_) -> MethodRows:
    """Stam & Schmidt's Total Velocity (eq 5 with eq 2)."""
    return MethodRows({"total": 1.0}, ("total",))


@register_method("curvature")
def _curvature(total_weight: float = DEFAULT_TOTAL_WEIGHT, **_) -> MethodRows:
    """The paper's estimator (eq 10): curvature invariance (eq 8/7) plus Total Velocity × ``total_weight``."""
    tw = float(total_weight)
    if not tw >= 0 or tw != tw or tw == float("inf"):
        raise ValueError(f"total_weight must be a finite number >= 0, got {total_weight!r}")
    return MethodRows({"curvature": 1.0, "total": tw}, ("curvature",))


@register_method("isometric")
def _isometric(total_weight: float = 0.0, **_) -> MethodRows:
    """Beyond the paper: curvature rows (and Total Velocity × ``total_weight``, default 0) of every vertex
    plus the edge rows ``ê·(v_i − v_j) = 0``, solved together (:mod:`torchsurf.velocity.isometric`)."""
    rows = _curvature(total_weight=total_weight)
    return MethodRows(rows.weights, (), solver="isometric")


#: Options consumed by the methods (the rest go to the solver).
METHOD_OPTIONS = ("total_weight",)


def _solve(field: Field, x: Tensor, t: Tensor, j: SurfaceJet, method: str, solver: Optional[str],
           options: Dict, want_info: bool = True) -> Tuple[Tensor, Dict[str, Tensor], LinearSystem, SurfaceFrame]:
    frame = surface_frame(j)
    method_opts = {k: options[k] for k in METHOD_OPTIONS if k in options}
    rows = METHODS[method](**method_opts)
    solver = solver or rows.solver or "lstsq"
    if rows.solver is not None and solver != rows.solver:
        raise ValueError(f"method {method!r} is solved by solver {rows.solver!r}, got solver={solver!r}")
    if solver not in SOLVERS:
        raise ValueError(f"solver must be one of {sorted(SOLVERS)}, got {solver!r}")
    system = assemble(j, frame, rows.weights)
    solver_opts = {k: v for k, v in options.items() if k not in method_opts}
    ctx = SolveContext(field=field, x=x, t=t, jet=j, frame=frame, options=options, want_info=want_info)
    a, sinfo = SOLVERS[solver](system, ctx, **solver_opts)
    v = sinfo.pop("velocity", None)
    all_valid = bool(frame.valid.all())
    if v is None:
        # v = v_n n + T a with the point index last (products over leading dimensions, fast on CPU).
        T, a_cf = frame.tangents.movedim(0, -1), a.t()  # (D, D-1, N), (D-1, N)
        v = frame.normal.t() * frame.normal_speed
        for m in range(T.shape[1]):
            v.addcmul_(T[:, m], a_cf[m])
        v = torch.stack(v.unbind(0), dim=1)  # (N, D) contiguous (several times faster than .t().contiguous())
    if not all_valid:
        v = torch.where(frame.valid[:, None], v, torch.zeros_like(v))
    # Determined: the primary rows alone have full rank (eigenvalues of their normal matrix above tol).
    tol = float(solver_opts.get("tol", 1e-6))
    with torch.no_grad():
        primary = system.subset(rows.primary)
        if not rows.primary and "determined" in sinfo:  # a global solve decides for itself
            pass
        elif primary.A.shape[1]:
            eig = sym_eigvalsh_cf(primary.normal_equations_cf()[0])
            sinfo["determined"] = eig[0] > tol
        else:
            sinfo["determined"] = torch.zeros_like(frame.valid)
    return v, sinfo, system, frame


def surface_velocity(field: Field, x: Tensor, t: Union[float, Tensor], method: str = "curvature",
                     solver: Optional[str] = None, return_info: bool = False, jet: Optional[SurfaceJet] = None,
                     backend: str = "auto", **options):
    r"""Surface velocity of material points on the zero set of ``field`` at time ``t``.

    Every method solves, per point, one weighted least-squares system in the tangential velocity ``a``
    with the normal part fixed by eq 4 (``v = −f_t ∇f/|∇f|² + T a``); the methods differ by their rows:

    - ``"normal"``: eq 4 alone (``a = 0``).
    - ``"total"``: Total Velocity, ``P(∇f_t + ∇²f v) = 0`` (eq 5).
    - ``"curvature"``: the paper's eq 10: ``dK/dt = dH/dt = 0`` (3D) or ``dκ/dt = 0`` (2D), plus the
      Total-Velocity rows weighted by ``total_weight`` (default :data:`DEFAULT_TOTAL_WEIGHT`; 1 is the paper's
      plain sum, 0 pure curvature invariance).
    - ``"isometric"`` (beyond the paper): the curvature rows of every point plus the edge rows
      ``ê·(v_i − v_j) = 0`` of a mesh, one global solve (needs ``edges``; see
      :mod:`torchsurf.velocity.isometric`).

    Rows are dimensionless (scaled to speeds by the length ``ℓ = |∇f|/‖∇²f‖``), so the answer does not
    change when space is scaled or ``f`` is multiplied by a constant.

    Args:
        field: a field ``f(x, t)``.
        x: points on (or near) the zero set, ``(N, D)``, D = 2 or 3.
        t: time, float or 0-dim tensor.
        method: a name in :data:`METHODS`.
        solver: a name in :data:`~torchsurf.velocity.solvers.SOLVERS` (``"lstsq"``, ``"adam"``, ``"lbfgs"``,
            ``"finite_step"``); default: the method's own (``"isometric"`` for that method), else ``"lstsq"``.
        return_info: also return per-point diagnostics.
        jet: a precomputed :class:`~torchsurf.geometry.SurfaceJet` at ``(x, t)`` to reuse.
        backend: jet backend (see :func:`torchsurf.jet`).
        **options: ``total_weight``; solver options (``tol`` — eigenvalue threshold of the dimensionless
            normal matrix below which a point is not determined, default 1e-6; ``steps``; ``dt`` for
            ``"finite_step"``; ``edges`` ``(E, 2)``, ``isometry_weight``, ``a0``, ``rtol``, ``max_iter`` for
            ``"isometric"``).

    Returns:
        ``v`` ``(N, D)``, or ``(v, info)`` with ``info`` a dict of ``(N, ...)`` tensors: ``residuals`` (dict:
        ``level_set`` ``(N,)`` and one ``(N, m)`` entry per row group, in speed units), ``objective`` ``(N,)``,
        ``eigenvalues`` ``(N, D-1)`` of the normal matrix, ``rcond`` ``(N,)`` (smallest over largest
        eigenvalue, 0 where undetermined), ``determined`` ``(N,)`` bool, ``valid`` ``(N,)`` bool (False where
        ``|∇f| = 0`` or the jet is not finite; ``v`` is zero there).

    Raises:
        ValueError: unknown method or solver, bad shapes, non-finite points. TypeError: non-float points.

    Example:
        >>> blob = BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0)
        >>> field = RigidMotion(blob, torch.zeros(3, dtype=torch.float64), linear_velocity=torch.tensor([1.0, 0, 0]))
        >>> x = torch.tensor([[0.0, 0.45, 0.0]], dtype=torch.float64)
        >>> surface_velocity(field, x, 0.0, method="total")
        tensor([[1.0000e+00, 0.0000e+00, 0.0000e+00]], dtype=torch.float64)
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
    if solver is not None and solver not in SOLVERS:
        raise ValueError(f"solver must be one of {sorted(SOLVERS)}, got {solver!r}")
    x = check_points(x, "x")
    check_finite(x, "x")
    t = as_time(t, x)
    j = jet if jet is not None else compute_jet(field, x, t, backend=backend)
    if j.f.shape[0] != x.shape[0]:
        raise ValueError(f"jet has {j.f.shape[0]} points but x has {x.shape[0]}")
    v, sinfo, system, frame = _solve(field, x, t, j, method, solver, options, want_info=return_info)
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
    info = {"residuals": residuals, "objective": system.objective(a), "rcond": rcond,
            "determined": sinfo["determined"] & frame.valid, "valid": frame.valid}
    info.update({k: val for k, val in sinfo.items() if k not in info})
    return v, info


class VelocityEstimator(nn.Module):
    """Module form of :func:`surface_velocity` with the same options; ``estimator(field, x, t)``.

    Example:
        >>> est = VelocityEstimator(method="total")
        >>> blob = BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0)
        >>> est(blob, torch.tensor([[0.0, 0.45, 0.0]], dtype=torch.float64), 0.0).shape
        torch.Size([1, 3])
    """

    def __init__(self, method: str = "curvature", solver: Optional[str] = None, backend: str = "auto", **options) -> None:
        super().__init__()
        if method not in METHODS:
            raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
        if solver is not None and solver not in SOLVERS:
            raise ValueError(f"solver must be one of {sorted(SOLVERS)}, got {solver!r}")
        self.method, self.solver, self.backend, self.options = method, solver, backend, dict(options)

    def forward(self, field: Field, x: Tensor, t: Union[float, Tensor], return_info: bool = False,
                jet: Optional[SurfaceJet] = None):
        return surface_velocity(field, x, t, method=self.method, solver=self.solver, return_info=return_info,
                                jet=jet, backend=self.backend, **self.options)

    def extra_repr(self) -> str:
        return f"method={self.method!r}, solver={self.solver!r}, options={self.options}"
