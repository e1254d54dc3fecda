"""The tracker: integrate the surface velocity, project (eq 11), fair (§3.4), remesh, step after step."""
from __future__ import annotations

import difflib
import inspect
import warnings
from dataclasses import dataclass, field as dc_field
from typing import Any, Callable, Dict, List, Mapping, Optional, Tuple, Union

import torch
from torch import Tensor, nn
from tqdm.auto import tqdm

from .._checks import check_tensor, checks_enabled
from .._registry import option_names
from ..fairing.spring import SpringFairing, spring_rest_lengths
from ..fields.base import Field, field_dim
from ..geometry.jet import jet as compute_jet
from ..mesh.projection import check_on_surface, field_value_and_grad, project
from ..mesh.topology import MeshTopology, validate_vertices
from ..velocity.estimator import METHODS, VelocityEstimator, jet_order, surface_velocity
from ..velocity.frame import surface_frame
from ..velocity.solvers import SOLVERS
from .integrators import INTEGRATORS
from .warm_start import WARM_START_HISTORY, WARM_STARTS, vertex_corners

__all__ = ["SurfaceTracker", "WARM_STARTS", "WARM_START_HISTORY", "TrackResult", "TrackFrame", "TrackState",
           "SpeedGuardWarning", "DEFAULT_MAX_DISPLACEMENT", "PROGRESS_MIN_STEPS"]

#: The speed guard's threshold (mean edge lengths per step) for per-vertex methods; see :class:`SurfaceTracker`.
DEFAULT_MAX_DISPLACEMENT = 4.0
#: With ``progress=None`` a progress bar is shown for runs of at least this many steps.
PROGRESS_MIN_STEPS = 100
#: Options the tracker itself passes to a global solve; a user may not set them.
_TRACKER_SET = ("edges", "v0", "a0")
#: Attribute keys under which the warm-start history rides through a remesher or topology repair.
_WARM_KEY = "_tracker_warm_start_{}_{}"


class SpeedGuardWarning(UserWarning):
    """Issued once per tracker run when the speed guard replaced velocities by the normal velocity."""


def _takes_info(callback) -> bool:
    """Whether ``callback`` accepts a fourth positional argument (the step's info dict)."""
    try:
        inspect.signature(callback).bind(0, 0.0, None, None)
        return True
    except (TypeError, ValueError):
        return False


def _takes_gradients(hook) -> bool:
    """Whether the remesh hook accepts ``gradients=`` (``∇f`` at its input vertices, as
    :class:`~torchsurf.mesh.Remesher` does)."""
    try:  # a module's own call signature is (*args, **kwargs): its forward's tells
        return "gradients" in inspect.signature(hook.forward if isinstance(hook, nn.Module) else hook).parameters
    except (TypeError, ValueError):
        return False


def _check_time(t: object, name: str) -> float:
    if isinstance(t, bool) or not isinstance(t, (int, float, Tensor)):
        raise TypeError(f"{name} must be a float or a 0-dim tensor, got {type(t).__name__}")
    if isinstance(t, Tensor) and t.numel() != 1:
        raise ValueError(f"{name} must be a float or a 0-dim tensor, got shape {tuple(t.shape)}")
    if isinstance(t, Tensor) and t.requires_grad and torch.is_grad_enabled():
        # the step times are plain numbers (dt = (t1 - t0) / steps): a gradient on them would be lost silently
        raise ValueError(f"{name} requires grad, but the tracker's times are not differentiable: pass "
                         f"{name}.detach() (or a float); gradients reach the field's parameters and the vertices")
    t = float(t)
    if t != t or t in (float("inf"), float("-inf")):
        raise ValueError(f"t0 and t1 must be finite, got {name} = {t}")
    return t


def _check_int(value: object, name: str, minimum: int, allow_none: bool = False) -> Optional[int]:
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, int):
        raise TypeError(f"{name} must be an int >= {minimum}{' or None' if allow_none else ''}, "
                        f"got {type(value).__name__} {value!r}")
    if value < minimum:
        raise ValueError(f"{name} must be an int >= {minimum}, got {value!r}")
    return value


def _detached(d: Mapping[str, Tensor]) -> Dict[str, Tensor]:
    return {k: v.detach().clone() for k, v in d.items()}


@dataclass
class TrackFrame:
    """One saved mesh of :meth:`SurfaceTracker.track`: ``step`` (0 is the input), time ``t``, ``vertices``
    ``(V, D)``, ``faces`` ``(F, 3)``/``(E, 2)`` long and ``attributes`` (dict of ``(V, ...)``)."""

    step: int
    t: float
    vertices: Tensor
    faces: Tensor
    attributes: Dict[str, Tensor]

    def as_dict(self) -> Dict[str, Any]:
        return {"step": self.step, "t": self.t, "vertices": self.vertices, "faces": self.faces,
                "attributes": dict(self.attributes)}


@dataclass
class TrackResult:
    """What :meth:`SurfaceTracker.track` returns: the final mesh ``vertices`` ``(V', D)`` (differentiable),
    ``faces``, ``attributes`` (as given: a dict of ``(V', ...)`` tensors, empty when none were given, or
    one tensor), the saved
    ``frames`` (list of :class:`TrackFrame`) and ``info`` (per-step diagnostics, see :class:`SurfaceTracker`)."""

    vertices: Tensor
    faces: Tensor
    attributes: Union[Dict[str, Tensor], Tensor, None]
    frames: List[TrackFrame]
    info: Dict[str, Any]


@dataclass
class TrackState:
    """Where a :meth:`SurfaceTracker.track` run stands after ``step`` of ``steps`` steps (time ``t``), enough to
    continue it bit-identically: the mesh (``vertices``, ``faces``), ``attributes``, the fairing's
    ``rest_lengths``, the warm-start ``history`` (``(v, x_at)`` pairs, newest first), the per-step diagnostics
    so far (``info``: lists), the saved ``frames`` and the run's ``t0``, ``t1``. Every tensor is detached;
    the mesh is a copy, the saved frames are shared with the run (they never change). Save it with ``torch.save(state.as_dict(), path)`` (plain containers: it loads with
    ``torch.load(path, weights_only=True)``) and continue with ``tracker.track(..., state=loaded)``."""

    step: int
    steps: int
    t: float
    t0: float
    t1: float
    vertices: Tensor
    faces: Tensor
    attributes: Dict[str, Tensor]
    rest_lengths: Optional[Tensor]
    history: List[Tuple[Tensor, Tensor]]
    info: Dict[str, list]
    frames: List[Dict[str, Any]] = dc_field(default_factory=list)

    def as_dict(self) -> Dict[str, Any]:
        return {"step": self.step, "steps": self.steps, "t": self.t, "t0": self.t0, "t1": self.t1,
                "vertices": self.vertices, "faces": self.faces, "attributes": dict(self.attributes),
                "rest_lengths": self.rest_lengths, "history": [list(p) for p in self.history],
                "info": {k: list(v) for k, v in self.info.items()}, "frames": list(self.frames)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "TrackState":
        if isinstance(d, TrackState):
            return d
        if not isinstance(d, Mapping):
            raise TypeError(f"state must be a TrackState or its as_dict(), got {type(d).__name__}")
        missing = {"step", "steps", "t", "t0", "t1", "vertices", "faces", "attributes", "rest_lengths", "history",
                   "info"} - set(d)
        if missing:
            raise ValueError(f"state is missing {sorted(missing)}")
        return cls(step=int(d["step"]), steps=int(d["steps"]), t=float(d["t"]), t0=float(d["t0"]),
                   t1=float(d["t1"]), vertices=d["vertices"], faces=d["faces"], attributes=dict(d["attributes"]),
                   rest_lengths=d["rest_lengths"], history=[(v, x) for v, x in d["history"]],
                   info={k: list(v) for k, v in d["info"].items()}, frames=list(d.get("frames", [])))


class SurfaceTracker(nn.Module):
    r"""Carry a mesh along the moving surface ``f(x, t) = 0`` as material points.

    Every step from ``t`` to ``t + dt``: (1) integrate the surface velocity of ``method``
    (:func:`~torchsurf.velocity.surface_velocity`) with ``integrator``, with the speed guard below;
    (2) project every vertex onto ``f(·, t + dt) = 0`` with eq 11; (3) fair the mesh (default:
    :class:`~torchsurf.fairing.SpringFairing` with ``fairing_iterations`` passes whose rest lengths are the
    tangent-plane one-ring lengths of the *input* mesh at ``t0``, :func:`~torchsurf.fairing.spring_rest_lengths`,
    so an undistorted mesh under a rigid motion is not moved by the fairing); (4) check that no vertex sits
    where ``∇f = 0`` (outside every blob's support, where eq 11 cannot bring it back): such vertices are
    counted and a :class:`RuntimeWarning` is issued. With :meth:`track` also (5) a topology repair
    (``topology``, every ``topology_every`` steps) and (6) a remesh (``remesh``, every ``remesh_every``
    steps); fairing runs every step, so it acts between remeshes.

    Speed guard: Total Velocity (and, less often, the curvature rows) can give absurd speeds where its
    system is nearly rank-deficient (parabolic points; measured: a speed of 173 where the exact maximum
    is 2.2), and one such step can throw a vertex out of the field's support. At every velocity evaluation
    of the integrator, a vertex whose speed would carry it further than ``max_displacement`` mean edge
    lengths (of the mesh at the start of the step) in one step, ``|v| |dt| > max_displacement · h̄``, or
    whose velocity is not finite, gets the eq-4 normal velocity (method ``"normal"``) instead. The count of
    such vertices per step is reported (see *Diagnostics*), and a :class:`SpeedGuardWarning` with the total
    count and the fraction of all vertex steps is issued once per run when any was replaced.

    The default ``max_displacement="auto"`` is :data:`DEFAULT_MAX_DISPLACEMENT` (4.0) for the per-vertex
    methods and ``None`` (off) for a method solved over the whole mesh (one that needs the mesh's edges,
    ``"isometric"``) and for ``"material"``, whose velocity is given rather than estimated. (On the Enright
    flow with a curvature-adaptive remesh, ``chord_error=0.015`` at resolution 28, the mean edge shrank to a
    fraction of the start's while the speed did not, and a guard of 4 mean edges replaced 80 of 4659 exact
    velocities in one step at t = 0.28 by normal ones, which folded 15 pairs of triangles.) Measured by
    ``python benchmarks/tracker.py --guard-only`` (``fairing_iterations=0``, RK4):

    - where it prevents a blow-up: ``random_rigid_motion(blob_cluster(), 0)``, ``from_field`` resolution 8
      (122 vertices), ``method="total"``, t = 0 → 0.2 in 2 steps (dt = 0.1): unguarded, 4 vertices leave the
      field's support and the largest vertex error is 11.2; guarded, 16 replacements, none lost, largest
      error 0.35. On the 2D rotating ``blob_cluster(2)`` (one turn per unit time, 110 vertices, 40 steps per
      turn, one turn) ``"total"`` unguarded loses 83 vertices (largest error 2.5e3), guarded none (1.07).
    - ``"curvature"``: the guard never fired in either scene (identical results on and off); it stays on
      as a net for the rank-deficient points it shares with Total Velocity.
    - ``"isometric"`` (a global, smooth solve): on the 2D rotating scene the guard replaced 19 velocities
      and raised the largest vertex error from 2.7e-5 (off) to 0.29 (on); in the 3D scene it never fired.
      Hence off by default.

    Args:
        field: the field ``f(x, t)``; registered as a submodule when it is an ``nn.Module``.
        method: velocity method, a name in :data:`~torchsurf.velocity.METHODS` (``"normal"``, ``"total"``,
            ``"curvature"``, ``"isometric"`` — a method whose solver takes ``edges`` gets the mesh's edges
            and a warm start, see ``warm_start``).
        fairing_iterations: spring-fairing passes per step; 0 turns fairing off. Ignored when ``fairing``
            is given.
        integrator: a name in :data:`~torchsurf.tracking.INTEGRATORS` (``"euler"``, ``"rk2"``, ``"rk4"``).
        fairing: a fairing module called as ``fairing(vertices, topology, field, t, anchors=...,
            rest_lengths=...)`` (e.g. :class:`~torchsurf.fairing.LaplacianFairing`), instead of the count.
        projection_iterations: eq-11 iterations after each integration step (0: none).
        callback: called after every step as ``callback(step, t, vertices)`` (``step`` from 1), or as
            ``callback(step, t, vertices, info)`` when it takes four arguments (``info``: the step's
            diagnostics, see below).
        anchor_determined: hold the vertices whose velocity is determined (``info['determined']`` at the
            start of the step, less the vertices the speed guard caught) during fairing, the constraint
            points of §3.4.
        max_displacement: speed guard threshold, in mean edge lengths per step; ``"auto"`` (default, see
            above), a positive number, or ``None`` (off).
        suspect_rcond: a vertex is *suspect* when the speed guard caught it, or when its velocity counts as
            determined but the conditioning of its solve (``info['rcond']``, smallest over largest
            eigenvalue) is below this (default 1e-3): its tangential velocity then swings with tiny changes
            of the jet. This is our analogue of the paper's vertices that reached a wrong local solution
            (Powell stalls on exactly such points; the closed form has no local minima). Suspect vertices
            are never anchors, and ``info['suspect']`` counts them per step.
        progress: a tqdm progress bar: ``True`` always, ``False`` never, ``None`` (default) for runs of at
            least :data:`PROGRESS_MIN_STEPS` steps (and then only on a terminal, tqdm's own rule), so short
            runs in tests and loops stay quiet.
        warm_start: what a global solve (``"isometric"``) starts from, a name in :data:`WARM_STARTS`:
            ``"carried"`` (default) the best combination (in the solve's energy norm) of the last two
            velocity results, as they stand and carried to the new positions with each vertex's frame
            (:func:`~torchsurf.tracking.frame_transport`, exact for rigid motions); ``"previous"`` the last
            result as it stands; ``"none"`` a cold start. Measured by ``python benchmarks/isometric.py
            --tracker`` (rotation3, 10.5k vertices). After a remesh or topology repair the history is
            carried to the new vertices as attributes when the remesher returns them, else reset.
        check_surface: check the input vertices with :func:`~torchsurf.mesh.projection.check_on_surface`
            (tolerance a tenth of the mean edge length, relative to ``|∇f|``): ``"warn"`` (default),
            ``"raise"`` (``ValueError``) or ``None`` (no check).
        remesh: ``remesher(vertices, faces, field, t, attributes) -> RemeshResult`` (``(vertices (V', D),
            faces (F', 3) or (E', 2), attributes dict of (V', ...), info dict)``, e.g.
            ``torchsurf.mesh.Remesher``), applied by :meth:`track` after every ``remesh_every`` steps.
            ``None``: no remeshing. After a remesh the isometric solve gets the new edges and the spring
            rest lengths are re-measured on the remeshed mesh.
        remesh_every: steps between remeshes (int >= 1).
        topology: a topology repair ``repair(vertices, faces, field, t, attributes) -> (vertices, faces,
            attributes, events)`` (``events``: how many topology events it found and repaired), applied by
            :meth:`track` after every ``topology_every`` steps, before the remesh; counted per step in
            ``info["topology_events"]``.
        topology_every: steps between topology repairs (int >= 1).
        material_jacobian: with ``method="material"``, the name of an attribute ``(V, k, D)`` that holds the
            Jacobian ``∂X/∂x`` of a material attribute ``X`` (``(V, k)``, e.g. the start position, so ``J = I``
            at ``t0``). :meth:`track` advances it with the known velocity ``u`` (``velocity=`` or the field's
            ``material_velocity``) after every step, by ``dJ/dt = −J ∇u`` along the vertex path:
            ``J ← J expm(−dt Ā)``, ``Ā`` Simpson's average of ``∇u`` at the step's start, midpoint and end
            (``∇u`` by autograd, so ``u`` must be differentiable and act row by row). A remesher with
            ``interpolation="jacobian", jacobians={"X": "J"}`` then interpolates ``X`` at new vertices with
            it (a Taylor step from the endpoints, exact for ``X`` linear in space). Advanced without gradient
            (it steers only that interpolation). ``None`` (default): nothing is advanced.
        **velocity_options: options of the velocity method and its solver (``solver``, ``backend``,
            ``total_weight``, ``tol``, ``isometry_weight``, ...), checked here, at construction, by building
            :attr:`estimator` (a :class:`~torchsurf.velocity.VelocityEstimator`) and against the method's and
            solver's signatures: an unknown option raises ``TypeError``. ``edges``, ``v0`` and ``a0`` are the
            tracker's own (from the mesh and the warm start) and may not be given.

    Call:
        ``tracker(vertices, faces, t0, t1, steps, attributes=None, rest_lengths=None)``.

        - vertices: ``(V, D)`` on ``f(·, t0) = 0``; faces: ``(F, 3)``/``(E, 2)`` or a
          :class:`~torchsurf.mesh.MeshTopology`; ``steps >= 1`` uniform steps of ``dt = (t1 − t0)/steps``.
        - attributes: optional per-vertex tensor ``(V, ...)`` (colours, UVs) that rides along unchanged.
        - rest_lengths: spring rest lengths ``(V, K)`` per one-ring slot or ``(E,)`` per edge; default
          ``spring_rest_lengths(vertices, faces, field, t0)`` (not detached: gradients reach the input
          vertices and the field's parameters through them too). To continue a run with the first run's
          rest lengths, pass ``tracker.info["rest_lengths"]``.

        The call keeps the vertex set, so it refuses a tracker with ``remesh`` or ``topology``: use
        :meth:`track`.

    Returns:
        trajectory ``(steps + 1, V, D)`` (``trajectory[0]`` is the input), or ``(trajectory, attributes)``
        when ``attributes`` is given. Differentiable: gradients flow back to the field's parameters and to
        the input vertices. The trajectory has the input vertices' dtype and device, whatever the field's
        (a float64 field with float32 vertices gives a float32 trajectory; inside a step the velocity and
        the projection are evaluated in the field's precision and rounded once per stage).

    Diagnostics:
        after a call, ``tracker.info`` holds ``fallback`` ``(steps,)`` long (vertices the speed guard gave
        the normal velocity, in any stage of the step), ``suspect`` ``(steps,)`` long (see
        ``suspect_rcond``), ``zero_gradient`` ``(steps,)`` long (vertices
        where ``∇f = 0`` after the step), ``max_speed`` ``(steps,)`` (largest speed used, the vertices'
        dtype), ``topology_events`` and ``num_vertices`` ``(steps,)`` long, and ``rest_lengths`` (detached);
        :meth:`track` adds ``remesh`` (a list of ``{"step", "t", **remesher info}``). Every tensor is on the
        vertices' device. The per-step dict given to a four-argument callback has ``step``, ``t``,
        ``fallback`` (count), ``fallback_mask`` ``(V,)`` bool, ``suspect``, ``suspect_mask``, ``zero_gradient``
        (count), ``zero_gradient_mask`` ``(V,)`` bool, ``max_speed`` and ``topology_events``.

    Raises:
        ValueError: unknown method, integrator or warm start, ``steps < 1``, invalid mesh, attributes whose
            first dimension is not ``V``, non-finite times, a time that requires grad (the tracker's times are
            not differentiable), ``max_displacement`` not positive, input
            vertices off the surface with ``check_surface="raise"``.
        TypeError: an unknown velocity option, ``steps`` (or ``remesh_every``, ``topology_every``) not an int
            (``True`` included), times not numbers, ``field``/``fairing``/``remesh``/``topology``/``callback``
            not callable.
        RuntimeError: calling the tracker (``forward``) with ``remesh``, ``topology`` or
            ``material_jacobian`` set.

    Example:
        >>> import torch
        >>> from torchsurf import BlobField, SurfaceTracker, from_field
        >>> blob = BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0,
        ...                  velocities=torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64))
        >>> v, f = from_field(blob, 0.0, resolution=12)
        >>> tracker = SurfaceTracker(blob, method="total", fairing_iterations=0)
        >>> traj = tracker(v, f, 0.0, 0.1, 2)
        >>> traj.shape[0], tracker.info["fallback"].tolist()
        (3, [0, 0])
        >>> res = tracker.track(v, f, 0.0, 0.1, 2, save_every=1)
        >>> [fr.step for fr in res.frames], torch.equal(res.vertices, traj[-1])
        ([0, 1, 2], True)
    """

    def __init__(self, field: Field, method: str = "curvature", fairing_iterations: int = 10, integrator: str = "rk4",
                 fairing: Optional[nn.Module] = None, projection_iterations: int = 3,
                 callback: Optional[Callable[..., None]] = None, anchor_determined: bool = False,
                 max_displacement: Union[float, str, None] = "auto", suspect_rcond: float = 1e-3,
                 progress: Optional[bool] = None, warm_start: str = "carried", check_surface: Optional[str] = "warn",
                 remesh: Optional[Callable[..., Any]] = None, remesh_every: int = 1,
                 topology: Optional[Callable[..., Any]] = None, topology_every: int = 1,
                 material_jacobian: Optional[str] = None, **velocity_options) -> None:
        super().__init__()
        if not callable(field):
            raise TypeError(f"field must be callable f(x, t), got {type(field).__name__}")
        METHODS.get(method)  # unknown names raise ValueError naming the closest one
        INTEGRATORS.get(integrator)
        if isinstance(fairing_iterations, bool) or not isinstance(fairing_iterations, int) or fairing_iterations < 0:
            raise ValueError(f"fairing_iterations must be a non-negative int, got {fairing_iterations!r}")
        if isinstance(projection_iterations, bool) or not isinstance(projection_iterations, int) \
                or projection_iterations < 0:
            raise ValueError(f"projection_iterations must be a non-negative int, got {projection_iterations!r}")
        if fairing is not None and not callable(fairing):
            raise TypeError(f"fairing must be a callable module, got {type(fairing).__name__}")
        WARM_STARTS.get(warm_start)
        for name, fn in (("callback", callback), ("remesh", remesh), ("topology", topology)):
            if fn is not None and not callable(fn):
                raise TypeError(f"{name} must be callable or None, got {type(fn).__name__}")
        if check_surface not in ("warn", "raise", None):
            raise ValueError(f"check_surface must be 'warn', 'raise' or None, got {check_surface!r}")
        if progress is not None and not isinstance(progress, bool):
            raise TypeError(f"progress must be True, False or None, got {progress!r}")
        self.remesh_every = _check_int(remesh_every, "remesh_every", 1)
        self.topology_every = _check_int(topology_every, "topology_every", 1)
        self.field = field
        self.method, self.integrator = method, integrator
        # Velocity options are checked now, not at the first step: the estimator binds them (TypeError on an
        # unknown one), and so does the check against the method's and solver's signatures below.
        bad = [k for k in _TRACKER_SET if k in velocity_options]
        if bad:
            raise TypeError(f"SurfaceTracker sets {bad} itself (from the mesh and the warm start); do not pass them")
        self.needs_edges, self.takes_warm_start = self._capabilities(method, velocity_options)
        self.estimator = VelocityEstimator(method=method, **velocity_options)
        if max_displacement == "auto":
            # off for a global solve, and for "material", whose velocity is given, not estimated: the guard's
            # bound is the mesh's mean edge, which a curvature-adaptive remesh shrinks while the speed stays
            max_displacement = None if self.needs_edges or method == "material" else DEFAULT_MAX_DISPLACEMENT
        if max_displacement is not None:
            if isinstance(max_displacement, bool) or not isinstance(max_displacement, (int, float)) \
                    or not (0.0 < float(max_displacement) < float("inf")):
                raise ValueError(f"max_displacement must be a positive finite number, 'auto' or None, "
                                 f"got {max_displacement!r}")
            max_displacement = float(max_displacement)
        self.fairing = fairing if fairing is not None else (SpringFairing(fairing_iterations) if fairing_iterations > 0 else None)
        self.projection_iterations = projection_iterations
        self.callback = callback
        self.anchor_determined = bool(anchor_determined)
        if isinstance(suspect_rcond, bool) or not isinstance(suspect_rcond, (int, float)) or not float(suspect_rcond) >= 0:
            raise ValueError(f"suspect_rcond must be >= 0, got {suspect_rcond!r}")
        self.suspect_rcond = float(suspect_rcond)
        self.max_displacement = max_displacement
        self.progress = progress
        self.warm_start = warm_start
        self.check_surface = check_surface
        self.remesh, self.topology = remesh, topology
        if material_jacobian is not None:
            if not isinstance(material_jacobian, str):
                raise TypeError(f"material_jacobian must be None or an attribute name (str), "
                                f"got {type(material_jacobian).__name__}")
            if method != "material":
                raise ValueError(f"material_jacobian needs method='material' (the known velocity u, whose "
                                 f"Jacobian advances it), got method={method!r}")
        self.material_jacobian = material_jacobian
        self.velocity_options = dict(velocity_options)
        self.info: Dict[str, Any] = {}
        self._edges: Optional[Tensor] = None  # set per call, for methods that solve over the whole mesh
        self._corners: Optional[Tensor] = None  # each vertex's frame corners (warm_start.vertex_corners)
        self._history: List[Tuple[Tensor, Tensor]] = []  # the last velocity results and where, newest first
        # the last step's vertices and ∇f there (its zero-gradient check), handed to a remesh hook that takes
        # them, so the remesher does not evaluate the field at the same points again
        self._gradient: Optional[Tuple[Tensor, Tensor]] = None

    @staticmethod
    def _capabilities(method: str, options: Mapping[str, Any]) -> Tuple[bool, bool]:
        """``(needs_edges, takes_warm_start)`` of ``method`` with ``options``, from what the method says of
        itself (``MethodRows.needs_edges`` where it exists) or else from its solver's signature (a solver
        that takes ``edges`` solves over the mesh; one that takes ``v0`` can be warm-started). Also checks
        every option against the method's and the solver's signatures (``TypeError``)."""
        method_fn = METHODS[method]
        method_names = option_names(method_fn)
        rows = method_fn(**{k: v for k, v in options.items() if k in method_names})
        solver = options.get("solver") or getattr(rows, "solver", None) or "lstsq"
        SOLVERS.get(solver)
        solver_names = option_names(SOLVERS[solver], skip=2)
        allowed = (set(method_names) | set(solver_names) | {"solver", "backend"}) - set(_TRACKER_SET)
        own = option_names(SurfaceTracker.__init__, skip=2)  # self, field
        for key in options:
            if key not in allowed:  # the hint looks at the tracker's own options too (fairing_iters)
                close = difflib.get_close_matches(key, sorted(allowed | set(own)), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise TypeError(f"SurfaceTracker(method={method!r}) got an unknown option {key!r}{hint}; its own "
                                f"options are {sorted(own)}, the velocity options of this method {sorted(allowed)}")
        needs = getattr(rows, "needs_edges", None)
        if needs is None:
            needs = "edges" in solver_names
        return bool(needs), bool(needs) and "v0" in solver_names

    # ------------------------------------------------------------------------------------------ velocity
    def _options(self, x: Tensor) -> Dict:
        """Velocity options plus what a global method needs from the mesh: the edges and, as warm start,
        the previous velocity call's result, brought to ``x`` by ``warm_start`` (:data:`WARM_STARTS`)."""
        opts = dict(self.estimator.options)
        if self.needs_edges:
            if self._edges is None:
                raise ValueError(f"method {self.method!r} needs the mesh: call the tracker on (vertices, faces)")
            opts["edges"] = self._edges
            hist = [(v, xa) for v, xa in self._history if v.shape == x.shape]
            if hist and self.takes_warm_start:
                with torch.no_grad():
                    v0 = WARM_STARTS[self.warm_start](hist, x.detach(), self._corners)
                if v0 is not None:
                    opts["v0"] = v0
        return opts

    def _remember(self, v: Tensor, x: Tensor) -> None:
        self._history = [(v.detach(), x.detach())] + self._history[:WARM_START_HISTORY - 1]

    def velocity(self, x: Tensor, t: float, return_info: bool = False):
        """The surface velocity ``(N, D)`` of ``method`` (no speed guard), optionally with its info dict."""
        est = self.estimator
        out = surface_velocity(self.field, x, t, method=self.method, solver=est.solver, backend=est.backend,
                               return_info=return_info, **self._options(x))
        self._remember(out[0] if return_info else out, x)
        return out

    @property
    def jet_order(self) -> int:
        """The jet order the tracker's method reads (:func:`torchsurf.velocity.jet_order`)."""
        est = self.estimator  # not cached: method and options may be reassigned between steps
        return jet_order(self.method, est.solver, **est.options)

    def guarded_velocity(self, x: Tensor, t: float, max_speed: Optional[float], return_info: bool = False):
        """The velocity with the speed guard: ``(v, fallback (N,) bool[, info])``.

        Where ``|v| > max_speed`` or ``v`` is not finite, ``v`` is replaced by the eq-4 normal velocity.
        ``max_speed=None`` (or ``method="normal"``) applies no guard.
        """
        if max_speed is None or self.method == "normal":
            out = self.velocity(x, t, return_info=return_info)
            v = out[0] if return_info else out
            bad = torch.zeros(x.shape[0], dtype=torch.bool, device=x.device)
            return (v, bad, out[1]) if return_info else (v, bad)
        est = self.estimator
        # The jet of the method's order only (an order-1 flow-map jet for "material" carries ∂Φ/∂x alone).
        j = compute_jet(self.field, x, t, backend=est.backend, order=self.jet_order)
        out = surface_velocity(self.field, x, t, method=self.method, solver=est.solver, return_info=return_info,
                               jet=j, **self._options(x))
        v = out[0] if return_info else out
        self._remember(v, x)
        with torch.no_grad():
            bad = ~torch.isfinite(v).all(-1) | (torch.linalg.vector_norm(v, dim=-1) > max_speed)
        # Always masked (no value test: the step makes no host sync with the checks off).
        frame = surface_frame(j)
        vn = torch.where(frame.valid.unsqueeze(-1), frame.normal_velocity, torch.zeros_like(v))
        v = torch.where(bad.unsqueeze(-1), vn.to(v.dtype), v)
        return (v, bad, out[1]) if return_info else (v, bad)

    # ------------------------------------------------------------------------------------------ material jacobian
    def _velocity_gradient(self, y: Tensor, s: float) -> Tensor:
        """``∇u`` ``(N, D, D)`` (``[n, i, j] = ∂u_i/∂x_j``) of the known velocity at ``y`` ``(N, D)``, time ``s``:
        ``D`` backward passes through ``u`` (which acts row by row), detached."""
        u_fn = self.estimator.options.get("velocity") or getattr(self.field, "material_velocity", None)
        if not callable(u_fn):
            raise ValueError("material_jacobian needs velocity=callable(x, t) -> (N, D), or a field with a "
                             f"material_velocity method; {type(self.field).__name__} has none")
        with torch.enable_grad():
            yy = y.detach().requires_grad_(True)
            u = u_fn(yy, torch.as_tensor(s, dtype=y.dtype, device=y.device))
            if not isinstance(u, Tensor) or u.shape != y.shape:
                got = tuple(u.shape) if isinstance(u, Tensor) else type(u).__name__
                raise ValueError(f"velocity(x, t) must return a tensor of shape {tuple(y.shape)} (N, D), got {got}")
            if not u.requires_grad:  # a velocity that does not depend on x (a uniform translation)
                return torch.zeros(y.shape + (y.shape[1],), dtype=y.dtype, device=y.device)
            rows = [torch.autograd.grad(u[:, i].sum(), yy, retain_graph=i + 1 < y.shape[1], allow_unused=True)[0]
                    for i in range(y.shape[1])]
        rows = [r if r is not None else torch.zeros_like(y) for r in rows]
        return torch.stack(rows, 1).to(y.dtype)

    def _advance_jacobian(self, J: Tensor, x0: Tensor, x1: Tensor, t: float, dt: float) -> Tensor:
        """``J ← J expm(−dt Ā)`` (``dJ/dt = −J ∇u``, ``J = ∂X/∂x``): ``Ā`` Simpson's rule over the step."""
        with torch.no_grad():
            a = self._velocity_gradient(x0, t)
            a = a + 4.0 * self._velocity_gradient(0.5 * (x0.detach() + x1.detach()), t + 0.5 * dt)
            a = a + self._velocity_gradient(x1, t + dt)
            step = torch.linalg.matrix_exp(-(dt / 6.0) * a)
            return (J.detach() @ step.to(J.dtype)).to(J.dtype)

    # ------------------------------------------------------------------------------------------ checks
    def _check_input(self, vertices: Tensor, faces, t0, t1, steps) -> Tuple[Tensor, MeshTopology, float, float]:
        vertices = validate_vertices(vertices)
        d = field_dim(self.field)
        if d is not None and d != vertices.shape[-1]:
            raise ValueError(f"vertices must have shape (V, {d}) for this field, got {tuple(vertices.shape)}")
        _check_int(steps, "steps", 1)
        t0, t1 = _check_time(t0, "t0"), _check_time(t1, "t1")
        if isinstance(faces, MeshTopology):
            topo = faces
        else:
            topo = MeshTopology(check_tensor(faces, "faces"), vertices=vertices)
        if topo.num_vertices != vertices.shape[0]:
            raise ValueError(f"faces are for {topo.num_vertices} vertices but vertices has {vertices.shape[0]}")
        if self.check_surface is not None:
            with torch.no_grad():
                h = float(topo.edge_lengths(vertices.detach()).mean())
            check_on_surface(self.field, vertices, t0, mesh_size=h, rtol=0.1,
                             on_fail="raise" if self.check_surface == "raise" else "warn")
        return vertices, topo, t0, t1

    @staticmethod
    def _check_attributes(attributes, V: int) -> Dict[str, Tensor]:
        if attributes is None:
            return {}
        items = {"attributes": attributes} if isinstance(attributes, Tensor) else attributes
        if not isinstance(items, Mapping):
            raise TypeError(f"attributes must be a tensor (V, ...) or a dict of them, got {type(attributes).__name__}")
        out = {}
        for k, a in items.items():
            a = check_tensor(a, f"attributes[{k!r}]" if not isinstance(attributes, Tensor) else "attributes")
            if a.dim() < 1 or a.shape[0] != V:
                raise ValueError(f"attributes must have shape (V, ...) with V = {V}, got {tuple(a.shape)} for {k!r}")
            out[str(k)] = a
        return out

    # ------------------------------------------------------------------------------------------ one step
    def _step(self, x: Tensor, topo: MeshTopology, rest: Optional[Tensor], t: float, tn: float, dt: float):
        """Integrate, project, fair: the mesh at ``tn`` and the step's diagnostics.

        With the value checks off (:func:`torchsurf.set_checks`) the step makes no host synchronisation
        (the speed guard is a 0-dim tensor bound, always applied by ``torch.where``) and the counts and
        ``max_speed`` of the diagnostics are 0-dim tensors instead of ints and floats."""
        dtype, device = x.dtype, x.device
        record: Dict[str, Tensor] = {}
        max_speed = None
        sync_free = not checks_enabled()  # then the step makes no host sync: its diagnostics stay tensors
        if self.max_displacement is not None and dt != 0:
            with torch.no_grad():
                if sync_free:  # a 0-dim tensor bound (inf: no guard where the mesh has no length)
                    h = topo.edge_lengths(x).mean() if topo.edges.shape[0] else x.new_zeros(())
                    max_speed = torch.where(h > 0, self.max_displacement * h / abs(dt), torch.full_like(h, float("inf")))
                else:
                    h = float(topo.edge_lengths(x).mean()) if topo.edges.shape[0] else 0.0
                    max_speed = self.max_displacement * h / abs(dt) if h > 0 else None

        def velocity(y: Tensor, s: float) -> Tensor:
            first = "fallback" not in record  # every integrator's first stage is at (x, t)
            if first:  # the diagnostics of the step's first stage decide anchors and suspects
                v, bad, info = self.guarded_velocity(y, s, max_speed, return_info=True)
                record["determined"] = info["determined"]
                record["ill_conditioned"] = info["determined"] & (info["rcond"] < self.suspect_rcond)
            else:
                v, bad = self.guarded_velocity(y, s, max_speed)
            v = v.to(dtype=dtype, device=device)  # the trajectory follows the vertices, not the field
            record["fallback"] = bad if first else record["fallback"] | bad
            with torch.no_grad():
                sp = torch.linalg.vector_norm(v, dim=-1).max() if v.shape[0] else v.new_zeros(())
            record["max_speed"] = sp if first else torch.maximum(record["max_speed"], sp)
            return v

        x = INTEGRATORS[self.integrator](velocity, x, t, dt).to(dtype=dtype, device=device)
        fallback = record.get("fallback", torch.zeros(x.shape[0], dtype=torch.bool, device=device))
        suspect = fallback | record.get("ill_conditioned", torch.zeros_like(fallback))
        anchors = record.get("determined") if self.anchor_determined else None
        if anchors is not None:
            anchors = anchors & ~suspect
        if self.projection_iterations:
            x = project(self.field, x, tn, iterations=self.projection_iterations, check=False).to(dtype)
        if self.fairing is not None:
            x = self.fairing(x, topo, self.field, tn, anchors=anchors, rest_lengths=rest).to(dtype)
        with torch.no_grad():
            _, g = field_value_and_grad(self.field, x.detach(), torch.as_tensor(tn, dtype=dtype, device=device))
            g2 = (g * g).sum(-1)
            zero = ~(g2 > torch.finfo(g.dtype).tiny ** 0.5) | ~torch.isfinite(g2)
        if self.remesh is not None:
            self._gradient = (x, g)
        ms = record.get("max_speed")
        d = {"fallback_mask": fallback, "suspect_mask": suspect, "zero_gradient_mask": zero}
        if sync_free:
            d.update(fallback=fallback.sum(), suspect=suspect.sum(), zero_gradient=zero.sum(),
                     max_speed=ms if ms is not None else x.new_zeros(()))
            return x, d
        d.update(fallback=int(fallback.sum()), suspect=int(suspect.sum()), zero_gradient=int(zero.sum()),
                 max_speed=float(ms) if ms is not None else 0.0)
        return x, d

    def _set_mesh(self, topo: MeshTopology) -> None:
        self._edges, self._corners = topo.edges, vertex_corners(topo)

    def _warn_zero(self, n_zero: int, k: int, tn: float, stacklevel: int) -> None:
        warnings.warn(f"SurfaceTracker: {n_zero} vertices are where ∇f = 0 after step {k} (t = {tn:.6g}); "
                      f"eq 11 cannot bring them back to the surface. Smaller steps or a smaller "
                      f"max_displacement may help; see tracker.info['zero_gradient'].", RuntimeWarning,
                      stacklevel=stacklevel)

    def _warn_guard(self, fallback: List[int], sizes: List[int], stacklevel: int) -> None:
        n = sum(fallback)
        if n:
            total = sum(sizes)
            warnings.warn(f"SurfaceTracker: the speed guard replaced {n} of {total} vertex velocities "
                          f"({n / total:.2%}, over {sum(1 for c in fallback if c)} of {len(fallback)} steps) by the "
                          f"normal velocity (method={self.method!r}, max_displacement={self.max_displacement}); see "
                          f"tracker.info['fallback']. max_displacement=None turns the guard off.",
                          SpeedGuardWarning, stacklevel=stacklevel)

    def _progress(self, steps: int, start: int = 0):
        disable = (not self.progress) if self.progress is not None else (None if steps >= PROGRESS_MIN_STEPS else True)
        return tqdm(range(start, steps), disable=disable, desc="tracking", leave=False, initial=start, total=steps)

    def _finish_info(self, lists: Dict[str, list], rest, dtype, device) -> Dict[str, Any]:
        info: Dict[str, Any] = {k: torch.tensor(lists[k], dtype=torch.long, device=device)
                                for k in ("fallback", "suspect", "zero_gradient", "topology_events", "num_vertices")}
        info["max_speed"] = torch.tensor(lists["max_speed"], dtype=dtype, device=device)
        info["rest_lengths"] = rest.detach() if rest is not None else None
        return info

    def _call_callback(self, with_info: bool, k: int, tn: float, x: Tensor, d: Dict[str, Any]) -> None:
        if self.callback is None:
            return
        if with_info:
            self.callback(k, tn, x, {"step": k, "t": tn, **d})
        else:
            self.callback(k, tn, x)

    # ------------------------------------------------------------------------------------------ forward
    def forward(self, vertices: Tensor, faces: Union[Tensor, MeshTopology], t0: float, t1: float, steps: int,
                attributes: Optional[Tensor] = None,
                rest_lengths: Optional[Tensor] = None) -> Union[Tensor, Tuple[Tensor, Tensor]]:
        if self.material_jacobian is not None:
            raise RuntimeError("material_jacobian is an attribute that track() advances: use tracker.track(vertices, "
                               "faces, t0, t1, steps, attributes={..., name: J})")
        if self.remesh is not None or self.topology is not None:
            raise RuntimeError("this SurfaceTracker remeshes or repairs topology, so the vertex count can change "
                               "and there is no (steps + 1, V, D) trajectory: use tracker.track(vertices, faces, t0, "
                               "t1, steps, ...), which returns the final mesh and the saved frames")
        vertices, topo, t0, t1 = self._check_input(vertices, faces, t0, t1, steps)
        if attributes is not None:
            attributes = check_tensor(attributes, "attributes")
            if attributes.dim() < 1 or attributes.shape[0] != vertices.shape[0]:
                raise ValueError(f"attributes must have shape (V, ...) with V = {vertices.shape[0]}, "
                                 f"got {tuple(attributes.shape)}")
        rest = self._rest_lengths(vertices, topo, t0, rest_lengths)
        self._set_mesh(topo)
        self._history = []
        dt = (t1 - t0) / steps
        with_info = self.callback is not None and _takes_info(self.callback)
        x, out = vertices, [vertices]
        lists: Dict[str, list] = {k: [] for k in ("fallback", "suspect", "zero_gradient", "max_speed",
                                                  "topology_events", "num_vertices")}
        self.info = {}
        warned = False
        for k in self._progress(steps):
            t, tn = t0 + k * dt, t0 + (k + 1) * dt
            x, d = self._step(x, topo, rest, t, tn, dt)
            d["topology_events"] = 0
            out.append(x)
            if d["zero_gradient"] and not warned:
                self._warn_zero(d["zero_gradient"], k + 1, tn, stacklevel=5)
                warned = True
            for key in lists:
                lists[key].append(d[key] if key != "num_vertices" else x.shape[0])
            self._call_callback(with_info, k + 1, tn, x, d)
        self.info = self._finish_info(lists, rest, vertices.dtype, vertices.device)
        self._warn_guard(lists["fallback"], lists["num_vertices"], stacklevel=5)  # user, 2 nn.Module frames, forward
        traj = torch.stack(out)
        return traj if attributes is None else (traj, attributes)

    def _rest_lengths(self, vertices: Tensor, topo: MeshTopology, t: float, rest_lengths: Optional[Tensor]):
        if rest_lengths is not None:
            return topo.one_ring_rest_lengths(check_tensor(rest_lengths, "rest_lengths").to(vertices))
        if self.fairing is not None:
            return spring_rest_lengths(vertices, topo, self.field, t).to(vertices.dtype)
        return None

    # ------------------------------------------------------------------------------------------ track
    def _new_mesh(self, hook: str, x: Tensor, topo: MeshTopology, attrs: Dict[str, Tensor], tn: float):
        """Apply the remesher or topology repair to ``(x, topo, attrs)``; the warm-start history rides along
        as attributes (so it is interpolated to the new vertices). Returns ``(x, topo, attrs, events or
        info, changed)``."""
        dtype, device = x.dtype, x.device
        carried = dict(attrs)
        for i, (v, xa) in enumerate(self._history):
            if v.shape == x.shape:
                carried[_WARM_KEY.format("v", i)], carried[_WARM_KEY.format("x", i)] = v, xa
        if hook == "remesh":
            last, self._gradient = self._gradient, None
            if last is not None and last[0] is x and _takes_gradients(self.remesh):
                res = self.remesh(x, topo.faces, self.field, tn, carried, gradients=last[1])
            else:
                res = self.remesh(x, topo.faces, self.field, tn, carried)
            if len(res) != 4:
                raise ValueError(f"remesh must return (vertices, faces, attributes, info), got {len(res)} items")
            nx, nf, nattrs, extra = res
        else:
            res = self.topology(x, topo.faces, self.field, tn, carried)
            if len(res) != 4:
                raise ValueError(f"topology must return (vertices, faces, attributes, events), got {len(res)} items")
            nx, nf, nattrs, extra = res
            extra = int(extra)
            if extra < 0:
                raise ValueError(f"topology must return a count of events >= 0, got {extra}")
        nx = validate_vertices(nx, f"the {hook} hook's vertices").to(dtype=dtype, device=device)
        nf = check_tensor(nf, f"the {hook} hook's faces")
        nattrs = dict(nattrs or {})
        changed = not (nf is topo.faces or (nf.shape == topo.faces.shape and torch.equal(nf.to(topo.faces), topo.faces)))
        if changed or nx.shape[0] != topo.num_vertices:
            topo = MeshTopology(nf.to(device=device, dtype=torch.long), vertices=nx)
            changed = True
        hist = []
        for i in range(WARM_START_HISTORY):
            v, xa = nattrs.pop(_WARM_KEY.format("v", i), None), nattrs.pop(_WARM_KEY.format("x", i), None)
            if v is not None and xa is not None and v.shape == nx.shape and xa.shape == nx.shape:
                hist.append((v.detach().to(dtype=dtype, device=device), xa.detach().to(dtype=dtype, device=device)))
        self._history = hist if hist else ([] if changed else self._history)
        missing = set(attrs) - set(nattrs)
        if missing:
            raise ValueError(f"the {hook} hook dropped the attributes {sorted(missing)}")
        for k, a in nattrs.items():
            if a.shape[:1] != (nx.shape[0],):
                raise ValueError(f"the {hook} hook returned attributes[{k!r}] of shape {tuple(a.shape)} for "
                                 f"{nx.shape[0]} vertices")
        return nx, topo, nattrs, extra, changed

    def track(self, vertices: Optional[Tensor], faces: Union[Tensor, MeshTopology, None], t0: float, t1: float,
              steps: int, attributes: Union[Dict[str, Tensor], Tensor, None] = None,
              save_every: Optional[int] = None, rest_lengths: Optional[Tensor] = None,
              callback: Optional[Callable[[int, TrackState], None]] = None,
              state: Union[TrackState, Mapping[str, Any], None] = None) -> TrackResult:
        r"""Track a mesh whose vertex set may change (remeshing, topology repair) from ``t0`` to ``t1``.

        Each of the ``steps`` uniform steps is the step of the call (integrate, project, fair), then the
        ``topology`` repair (every ``topology_every`` steps) and the ``remesh`` (every ``remesh_every``
        steps). Attributes are carried by the hooks (interpolated to new vertices); without hooks they ride
        along unchanged. Without hooks the final mesh equals the call's ``trajectory[-1]`` exactly.

        Args:
            vertices: ``(V, D)`` on ``f(·, t0) = 0`` (ignored, may be None, when ``state`` is given).
            faces: ``(F, 3)``/``(E, 2)`` long or a :class:`~torchsurf.mesh.MeshTopology` (ignored with ``state``).
            t0, t1: start and end times; steps: number of steps (int >= 1).
            attributes: a dict of per-vertex tensors ``(V, ...)`` (colour, texture coordinates, the material
                start position), or one such tensor (then ``result.attributes`` is one tensor too).
            save_every: save a :class:`TrackFrame` every this many steps (int >= 1); the input (step 0) and
                the last step are always saved. ``None``: only those two.
            rest_lengths: as for the call (used until the first remesh, which re-measures them).
            callback: ``callback(step, state)`` after every step, with a :class:`TrackState` (detached copies)
                that ``track(..., state=state)`` continues from, e.g. to checkpoint with
                ``torch.save(state.as_dict(), path)``. The constructor's ``callback`` is called as well.
            state: a :class:`TrackState` or its ``as_dict()`` (e.g. from ``torch.load(..., weights_only=True)``):
                continue that run. ``t0``, ``t1``, ``steps`` must be the run's; the result equals that of
                the uninterrupted run bit for bit (same machine and thread count).

        Returns:
            :class:`TrackResult` ``(vertices, faces, attributes, frames, info)``; ``info`` as ``tracker.info``
            (see *Diagnostics*), plus ``remesh``.

        Raises:
            ValueError / TypeError: as the call; ``save_every`` not an int >= 1; a ``state`` of another run;
                a hook returning the wrong shapes or dropping attributes.
        """
        save_every = _check_int(save_every, "save_every", 1, allow_none=True)
        if callback is not None and not callable(callback):
            raise TypeError(f"callback must be callable, got {type(callback).__name__}")
        single = isinstance(attributes, Tensor)
        if state is None:
            x, topo, t0, t1 = self._check_input(vertices, faces, t0, t1, steps)
            attrs = self._check_attributes(attributes, x.shape[0])
            rest = self._rest_lengths(x, topo, t0, rest_lengths)
            self._history = []
            start = 0
            lists: Dict[str, list] = {k: [] for k in ("fallback", "suspect", "zero_gradient", "max_speed",
                                                      "topology_events", "num_vertices", "remesh")}
            frames = [TrackFrame(0, t0, x, topo.faces, dict(attrs))]
        else:
            st = TrackState.from_dict(state)
            _check_int(steps, "steps", 1)
            t0, t1 = _check_time(t0, "t0"), _check_time(t1, "t1")
            if (st.t0, st.t1, st.steps) != (t0, t1, steps):
                raise ValueError(f"state is of a run (t0, t1, steps) = {(st.t0, st.t1, st.steps)}, "
                                 f"not {(t0, t1, steps)}")
            x = validate_vertices(st.vertices, "state.vertices")
            topo = MeshTopology(st.faces.to(x.device), vertices=x)
            attrs = {k: a.to(x.device) for k, a in st.attributes.items()}
            single = bool(st.info.get("_single", [single])[0])
            rest = st.rest_lengths
            self._history = [(v, xa) for v, xa in st.history]
            start = st.step
            lists = {k: list(v) for k, v in st.info.items()}
            frames = [TrackFrame(**fr) for fr in st.frames]
        lists["_single"] = [single]
        if self.material_jacobian is not None:
            J = attrs.get(self.material_jacobian) if not single else None
            if J is None or J.dim() != 3 or J.shape[2] != x.shape[1]:
                got = tuple(J.shape) if J is not None else "absent"
                raise ValueError(f"material_jacobian={self.material_jacobian!r} names the attribute holding dX/dx, "
                                 f"shape (V, k, {x.shape[1]}); got {got} (attributes must be a dict holding it)")
        self._set_mesh(topo)
        dt = (t1 - t0) / steps
        with_info = self.callback is not None and _takes_info(self.callback)
        warned = False
        self.info = {}
        for k in self._progress(steps, start):
            t, tn = t0 + k * dt, t0 + (k + 1) * dt
            x_old = x
            x, d = self._step(x, topo, rest, t, tn, dt)
            if self.material_jacobian is not None:
                attrs[self.material_jacobian] = self._advance_jacobian(attrs[self.material_jacobian], x_old, x, t, dt)
            events = 0
            if self.topology is not None and (k + 1) % self.topology_every == 0:
                x, topo, attrs, events, changed = self._new_mesh("topology", x, topo, attrs, tn)
                if changed:
                    self._set_mesh(topo)
                    if self.fairing is not None:
                        rest = spring_rest_lengths(x, topo, self.field, tn).to(x.dtype)
            if self.remesh is not None and (k + 1) % self.remesh_every == 0:
                x, topo, attrs, rinfo, changed = self._new_mesh("remesh", x, topo, attrs, tn)
                lists["remesh"].append({"step": k + 1, "t": tn, **dict(rinfo or {})})
                if changed:
                    self._set_mesh(topo)
                if self.fairing is not None:  # the springs' rest state is the remeshed mesh
                    rest = spring_rest_lengths(x, topo, self.field, tn).to(x.dtype)
            d["topology_events"] = events
            if d["zero_gradient"] and not warned:
                self._warn_zero(d["zero_gradient"], k + 1, tn, stacklevel=3)
                warned = True
            for key in ("fallback", "suspect", "zero_gradient", "max_speed", "topology_events"):
                lists[key].append(d[key])
            lists["num_vertices"].append(x.shape[0])
            if (save_every is not None and (k + 1) % save_every == 0) or k + 1 == steps:
                frames.append(TrackFrame(k + 1, tn, x, topo.faces, dict(attrs)))
            self._call_callback(with_info, k + 1, tn, x, d)
            if callback is not None:
                callback(k + 1, TrackState(
                    step=k + 1, steps=steps, t=tn, t0=t0, t1=t1, vertices=x.detach().clone(),
                    faces=topo.faces.clone(), attributes=_detached(attrs),
                    rest_lengths=rest.detach().clone() if rest is not None else None,
                    history=[(v.clone(), xa.clone()) for v, xa in self._history],
                    info={key: list(val) for key, val in lists.items()},
                    # saved frames never change: shared (detached), not copied, so a state per step stays cheap
                    frames=[{"step": fr.step, "t": fr.t, "vertices": fr.vertices.detach(), "faces": fr.faces,
                             "attributes": {a: val.detach() for a, val in fr.attributes.items()}} for fr in frames]))
        info = self._finish_info(lists, rest, x.dtype, x.device)
        info["remesh"] = lists["remesh"]
        self.info = info
        self._warn_guard(lists["fallback"], lists["num_vertices"], stacklevel=3)
        out_attrs = attrs["attributes"] if single else attrs  # frames keep the dict form
        return TrackResult(vertices=x, faces=topo.faces, attributes=out_attrs, frames=frames, info=info)

    def extra_repr(self) -> str:
        return (f"method={self.method!r}, integrator={self.integrator!r}, projection_iterations="
                f"{self.projection_iterations}, anchor_determined={self.anchor_determined}, "
                f"max_displacement={self.max_displacement}, warm_start={self.warm_start!r}, "
                f"remesh_every={self.remesh_every if self.remesh is not None else None}, "
                f"velocity_options={self.velocity_options}")
