"""The tracker: integrate the surface velocity, project (eq 11), fair (§3.4), step after step."""
from __future__ import annotations

import inspect
import warnings
from typing import Callable, Dict, List, Optional, Tuple, Union

import torch
from torch import Tensor, nn
from tqdm.auto import tqdm

from .._checks import check_tensor
from ..fairing.spring import SpringFairing, spring_rest_lengths
from ..fields.base import Field, field_dim
from ..geometry.jet import jet as compute_jet
from ..mesh.projection import field_value_and_grad, project
from ..mesh.topology import MeshTopology, validate_vertices
from ..velocity.estimator import METHOD_OPTIONS, METHODS, surface_velocity
from ..velocity.frame import surface_frame
from .integrators import INTEGRATORS
from .warm_start import frame_transport, vertex_corners

__all__ = ["SurfaceTracker", "WARM_STARTS"]

#: Warm starts of a global velocity solve by name: ``fn(history, x, corners) -> v0`` (``(V, D)``, a stack
#: ``(c, V, D)`` of candidates the solver combines, or None), with ``history`` the last
#: :data:`WARM_START_HISTORY` velocity results, newest first, as ``(v, x_at)`` pairs, ``x`` where the
#: next solve is, and ``corners`` from :func:`vertex_corners`.
WARM_STARTS: Dict[str, Callable[[List[Tuple[Tensor, Tensor]], Tensor, Tensor], Optional[Tensor]]] = {
    "carried": lambda hist, x, corners: torch.stack([frame_transport(v, xa, x, corners) for v, xa in hist]
                                                    + [v for v, _ in hist]),
    "previous": lambda hist, x, corners: hist[0][0],
    "none": lambda hist, x, corners: None,
}
#: How many previous velocity results the tracker keeps for its warm starts.
WARM_START_HISTORY = 2


def _takes_info(callback) -> bool:
    """Whether ``callback`` accepts a fourth positional argument (the step's info dict)."""
    try:
        inspect.signature(callback).bind(0, 0.0, None, None)
        return True
    except (TypeError, ValueError):
        return False


class SurfaceTracker(nn.Module):
    r"""Carry a mesh along the moving surface ``f(x, t) = 0`` as material points.

    Every step from ``t`` to ``t + dt``: (1) integrate the surface velocity of ``method``
    (:func:`~torchsurf.velocity.surface_velocity`) with ``integrator``, with the speed guard below;
    (2) project every vertex onto ``f(·, t + dt) = 0`` with eq 11; (3) fair the mesh (default:
    :class:`~torchsurf.fairing.SpringFairing` with ``fairing_iterations`` passes whose rest lengths are the
    tangent-plane one-ring lengths of the *input* mesh at ``t0``, :func:`~torchsurf.fairing.spring_rest_lengths`,
    so an undistorted mesh under a rigid motion is not moved by the fairing); (4) check that no vertex sits
    where ``∇f = 0`` (outside every blob's support, where eq 11 cannot bring it back): such vertices are
    counted and a :class:`RuntimeWarning` is issued.

    Speed guard: Total Velocity (and, less often, the curvature rows) can give absurd speeds where its
    system is nearly rank-deficient (parabolic points; measured: a speed of 173 where the exact maximum
    is 2.2), and one such step can throw a vertex out of the field's support. At every velocity evaluation
    of the integrator, a vertex whose speed would carry it further than ``max_displacement`` mean edge
    lengths (of the mesh at the start of the step) in one step, ``|v| |dt| > max_displacement · h̄``, or
    whose velocity is not finite, gets the eq-4 normal velocity (method ``"normal"``) instead. The count of
    such vertices per step is reported (see *Diagnostics*). ``max_displacement=None`` turns the guard off;
    with ``method="normal"`` it does nothing.

    Args:
        field: the field ``f(x, t)``; registered as a submodule when it is an ``nn.Module``.
        method: velocity method, a name in :data:`~torchsurf.velocity.METHODS` (``"normal"``, ``"total"``,
            ``"curvature"``, ``"isometric"`` — which gets the mesh edges and a warm start, see ``warm_start``).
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
        max_displacement: speed guard threshold, in mean edge lengths per step (default 4.0); ``None``
            disables it.
        suspect_rcond: a vertex is *suspect* when the speed guard caught it, or when its velocity counts as
            determined but the conditioning of its solve (``info['rcond']``, smallest over largest
            eigenvalue) is below this (default 1e-3): its tangential velocity then swings with tiny changes
            of the jet. This is our analogue of the paper's vertices that reached a wrong local solution
            (Powell stalls on exactly such points; the closed form has no local minima). Suspect vertices
            are never anchors, and ``info['suspect']`` counts them per step.
        progress: show a tqdm progress bar.
        warm_start: what a global solve (``"isometric"``) starts from, a name in :data:`WARM_STARTS`:
            ``"carried"`` (default) the best combination (in the solve's energy norm) of the last two
            velocity results, as they stand and carried to the new positions with each vertex's frame
            (:func:`~torchsurf.tracking.frame_transport`, exact for rigid motions); ``"previous"`` the last
            result as it stands; ``"none"`` a cold start. Measured on rotation3 (10.5k vertices, RK4, 40
            steps per revolution, 8 steps): 15.4 CG iterations per solve carried, 36.6
            with the previous result, 41.7 cold (``python benchmarks/isometric.py --tracker``).
        **velocity_options: passed to :func:`~torchsurf.velocity.surface_velocity` (``solver``,
            ``total_weight``, ``tol``, ``backend``, ...).

    Call:
        ``tracker(vertices, faces, t0, t1, steps, attributes=None, rest_lengths=None)``.

        - vertices: ``(V, D)`` on ``f(·, t0) = 0``; faces: ``(F, 3)``/``(E, 2)`` or a
          :class:`~torchsurf.mesh.MeshTopology`; ``steps >= 1`` uniform steps of ``dt = (t1 − t0)/steps``.
        - attributes: optional per-vertex tensor ``(V, ...)`` (colours, UVs) that rides along unchanged.
        - rest_lengths: spring rest lengths ``(V, K)`` per one-ring slot or ``(E,)`` per edge; default
          ``spring_rest_lengths(vertices, faces, field, t0)`` (not detached: gradients reach the input
          vertices and the field's parameters through them too). To continue a run with the first run's
          rest lengths, pass ``tracker.info["rest_lengths"]``.

    Returns:
        trajectory ``(steps + 1, V, D)`` (``trajectory[0]`` is the input), or ``(trajectory, attributes)``
        when ``attributes`` is given. Differentiable: gradients flow back to the field's parameters and to
        the input vertices.

    Diagnostics:
        after a call, ``tracker.info`` holds ``fallback`` ``(steps,)`` long (vertices the speed guard gave
        the normal velocity, in any stage of the step), ``suspect`` ``(steps,)`` long (see
        ``suspect_rcond``), ``zero_gradient`` ``(steps,)`` long (vertices
        where ``∇f = 0`` after the step), ``max_speed`` ``(steps,)`` (largest speed used), and
        ``rest_lengths`` (detached). The per-step dict given to a four-argument callback has ``step``, ``t``,
        ``fallback`` (count), ``fallback_mask`` ``(V,)`` bool, ``suspect``, ``suspect_mask``, ``zero_gradient`` (count),
        ``zero_gradient_mask`` ``(V,)`` bool and ``max_speed``.

    Raises:
        ValueError: unknown method or integrator, ``steps < 1``, invalid mesh, attributes whose first
            dimension is not ``V``, non-finite times, ``max_displacement`` not positive.

    Example:
        >>> blob = BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0,
        ...                  velocities=torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64))
        >>> v, f = from_field(blob, 0.0, resolution=12)
        >>> tracker = SurfaceTracker(blob, method="total", fairing_iterations=0, progress=False)
        >>> traj = tracker(v, f, 0.0, 0.1, 2)
        >>> traj.shape[0], tracker.info["fallback"].tolist()
        (3, [0, 0])
    """

    def __init__(self, field: Field, method: str = "curvature", fairing_iterations: int = 10, integrator: str = "rk4",
                 fairing: Optional[nn.Module] = None, projection_iterations: int = 3,
                 callback: Optional[Callable[..., None]] = None, anchor_determined: bool = False,
                 max_displacement: Optional[float] = 4.0, suspect_rcond: float = 1e-3, progress: bool = True,
                 warm_start: str = "carried", **velocity_options) -> None:
        super().__init__()
        if not callable(field):
            raise TypeError(f"field must be callable f(x, t), got {type(field).__name__}")
        if method not in METHODS:
            raise ValueError(f"method must be one of {sorted(METHODS)}, got {method!r}")
        if integrator not in INTEGRATORS:
            raise ValueError(f"integrator must be one of {sorted(INTEGRATORS)}, got {integrator!r}")
        if not isinstance(fairing_iterations, int) or fairing_iterations < 0:
            raise ValueError(f"fairing_iterations must be a non-negative int, got {fairing_iterations!r}")
        if not isinstance(projection_iterations, int) or projection_iterations < 0:
            raise ValueError(f"projection_iterations must be a non-negative int, got {projection_iterations!r}")
        if fairing is not None and not callable(fairing):
            raise TypeError(f"fairing must be a callable module, got {type(fairing).__name__}")
        if max_displacement is not None:
            if isinstance(max_displacement, bool) or not isinstance(max_displacement, (int, float)) \
                    or not (0.0 < float(max_displacement) < float("inf")):
                raise ValueError(f"max_displacement must be a positive finite number or None, got {max_displacement!r}")
            max_displacement = float(max_displacement)
        if warm_start not in WARM_STARTS:
            raise ValueError(f"warm_start must be one of {sorted(WARM_STARTS)}, got {warm_start!r}")
        if callback is not None and not callable(callback):
            raise TypeError(f"callback must be callable, got {type(callback).__name__}")
        self.field = field
        self.method, self.integrator = method, integrator
        self.fairing = fairing if fairing is not None else (SpringFairing(fairing_iterations) if fairing_iterations > 0 else None)
        self.projection_iterations = projection_iterations
        self.callback = callback
        self.anchor_determined = bool(anchor_determined)
        if not float(suspect_rcond) >= 0:
            raise ValueError(f"suspect_rcond must be >= 0, got {suspect_rcond!r}")
        self.suspect_rcond = float(suspect_rcond)
        self.max_displacement = max_displacement
        self.progress = bool(progress)
        self.warm_start = warm_start
        self.velocity_options = dict(velocity_options)
        self.info: Dict[str, Tensor] = {}
        self._edges: Optional[Tensor] = None  # set per call, for methods that solve over the whole mesh
        self._corners: Optional[Tensor] = None  # each vertex's frame corners (warm_start.vertex_corners)
        self._history: List[Tuple[Tensor, Tensor]] = []  # the last velocity results and where, newest first

    def _options(self, x: Tensor) -> Dict:
        """Velocity options plus what a global method needs from the mesh: the edges and, as warm start,
        the previous velocity call's result, brought to ``x`` by ``warm_start`` (:data:`WARM_STARTS`)."""
        opts = dict(self.velocity_options)
        if METHODS[self.method](**{k: opts[k] for k in METHOD_OPTIONS if k in opts}).solver == "isometric":
            if self._edges is None:
                raise ValueError(f"method {self.method!r} needs the mesh: call the tracker on (vertices, faces)")
            opts.setdefault("edges", self._edges)
            hist = [(v, xa) for v, xa in self._history if v.shape == x.shape]
            if hist:
                with torch.no_grad():
                    v0 = WARM_STARTS[self.warm_start](hist, x.detach(), self._corners)
                if v0 is not None:
                    opts.setdefault("v0", v0)
        return opts

    def _remember(self, v: Tensor, x: Tensor) -> None:
        self._history = [(v.detach(), x.detach())] + self._history[:WARM_START_HISTORY - 1]

    def velocity(self, x: Tensor, t: float, return_info: bool = False):
        """The surface velocity ``(N, D)`` of ``method`` (no speed guard), optionally with its info dict."""
        out = surface_velocity(self.field, x, t, method=self.method, return_info=return_info, **self._options(x))
        self._remember(out[0] if return_info else out, x)
        return out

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
        j = compute_jet(self.field, x, t, backend=self.velocity_options.get("backend", "auto"))
        opts = {k: val for k, val in self._options(x).items() if k != "backend"}
        out = surface_velocity(self.field, x, t, method=self.method, return_info=return_info, jet=j, **opts)
        v = out[0] if return_info else out
        self._remember(v, x)
        with torch.no_grad():
            bad = ~torch.isfinite(v).all(-1) | (torch.linalg.vector_norm(v, dim=-1) > max_speed)
        if bool(bad.any()):
            frame = surface_frame(j)
            vn = torch.where(frame.valid.unsqueeze(-1), frame.normal_velocity, torch.zeros_like(v))
            v = torch.where(bad.unsqueeze(-1), vn, v)
        return (v, bad, out[1]) if return_info else (v, bad)

    def forward(self, vertices: Tensor, faces: Union[Tensor, MeshTopology], t0: float, t1: float, steps: int,
                attributes: Optional[Tensor] = None,
                rest_lengths: Optional[Tensor] = None) -> Union[Tensor, Tuple[Tensor, Tensor]]:
        vertices = validate_vertices(vertices)
        d = field_dim(self.field)
        if d is not None and d != vertices.shape[-1]:
            raise ValueError(f"vertices must have shape (V, {d}) for this field, got {tuple(vertices.shape)}")
        if not isinstance(steps, int) or steps < 1:
            raise ValueError(f"steps must be an int >= 1, got {steps!r}")
        t0, t1 = float(t0), float(t1)
        if not (torch.isfinite(torch.tensor(t0)) and torch.isfinite(torch.tensor(t1))):
            raise ValueError(f"t0 and t1 must be finite, got {t0}, {t1}")
        topo = faces if isinstance(faces, MeshTopology) else MeshTopology(check_tensor(faces, "faces"), vertices=vertices)
        if topo.num_vertices != vertices.shape[0]:
            raise ValueError(f"faces are for {topo.num_vertices} vertices but vertices has {vertices.shape[0]}")
        if attributes is not None:
            attributes = check_tensor(attributes, "attributes")
            if attributes.dim() < 1 or attributes.shape[0] != vertices.shape[0]:
                raise ValueError(f"attributes must have shape (V, ...) with V = {vertices.shape[0]}, "
                                 f"got {tuple(attributes.shape)}")
        if rest_lengths is not None:
            rest = topo.one_ring_rest_lengths(check_tensor(rest_lengths, "rest_lengths").to(vertices.dtype))
        elif self.fairing is not None:
            rest = spring_rest_lengths(vertices, topo, self.field, t0)
        else:
            rest = None
        self._edges, self._corners, self._history = topo.edges, vertex_corners(topo), []
        step_fn = INTEGRATORS[self.integrator]
        dt = (t1 - t0) / steps
        with_info = self.callback is not None and _takes_info(self.callback)
        x = vertices
        out = [x]
        hist: Dict[str, List] = {"fallback": [], "suspect": [], "zero_gradient": [], "max_speed": []}
        warned = False
        self.info = {}
        for k in tqdm(range(steps), disable=not self.progress, desc="tracking", leave=False):
            t = t0 + k * dt
            tn = t0 + (k + 1) * dt
            record: Dict[str, Tensor] = {}
            if self.max_displacement is not None:
                with torch.no_grad():
                    h = float(topo.edge_lengths(x).mean()) if topo.edges.shape[0] else 0.0
                max_speed = self.max_displacement * h / abs(dt) if dt != 0 and h > 0 else None
            else:
                max_speed = None

            def velocity(y: Tensor, s: float) -> Tensor:
                first = "fallback" not in record  # every integrator's first stage is at (x, t)
                if first:  # the diagnostics of the step's first stage decide anchors and suspects
                    v, bad, info = self.guarded_velocity(y, s, max_speed, return_info=True)
                    record["determined"] = info["determined"]
                    record["ill_conditioned"] = info["determined"] & (info["rcond"] < self.suspect_rcond)
                else:
                    v, bad = self.guarded_velocity(y, s, max_speed)
                record["fallback"] = bad if first else record["fallback"] | bad
                with torch.no_grad():
                    sp = torch.linalg.vector_norm(v, dim=-1).max() if v.shape[0] else v.new_zeros(())
                record["max_speed"] = sp if first else torch.maximum(record["max_speed"], sp)
                return v

            x = step_fn(velocity, x, t, dt)
            fallback = record.get("fallback", torch.zeros(x.shape[0], dtype=torch.bool, device=x.device))
            suspect = fallback | record.get("ill_conditioned", torch.zeros_like(fallback))
            anchors = record.get("determined") if self.anchor_determined else None
            if anchors is not None:
                anchors = anchors & ~suspect
            if self.projection_iterations:
                x = project(self.field, x, tn, iterations=self.projection_iterations, check=False)
            if self.fairing is not None:
                x = self.fairing(x, topo, self.field, tn, anchors=anchors, rest_lengths=rest)
            out.append(x)
            with torch.no_grad():
                _, g = field_value_and_grad(self.field, x.detach(), torch.as_tensor(tn, dtype=x.dtype, device=x.device))
                g2 = (g * g).sum(-1)
                zero = ~(g2 > torch.finfo(g.dtype).tiny ** 0.5) | ~torch.isfinite(g2)
            n_fb, n_zero = int(fallback.sum()), int(zero.sum())
            if n_zero and not warned:
                warnings.warn(f"SurfaceTracker: {n_zero} vertices are where ∇f = 0 after step {k + 1} (t = {tn:.6g}); "
                              f"eq 11 cannot bring them back to the surface. Smaller steps or a smaller "
                              f"max_displacement may help; see tracker.info['zero_gradient'].", RuntimeWarning,
                              stacklevel=2)
                warned = True
            ms = record.get("max_speed")
            ms = float(ms) if ms is not None else 0.0
            hist["fallback"].append(n_fb)
            hist["suspect"].append(int(suspect.sum()))
            hist["zero_gradient"].append(n_zero)
            hist["max_speed"].append(ms)
            if self.callback is not None:
                if with_info:
                    self.callback(k + 1, tn, x, {"step": k + 1, "t": tn, "fallback": n_fb, "fallback_mask": fallback,
                                                 "suspect": int(suspect.sum()), "suspect_mask": suspect,
                                                 "zero_gradient": n_zero, "zero_gradient_mask": zero, "max_speed": ms})
                else:
                    self.callback(k + 1, tn, x)
        self.info = {"fallback": torch.tensor(hist["fallback"], dtype=torch.long),
                     "suspect": torch.tensor(hist["suspect"], dtype=torch.long),
                     "zero_gradient": torch.tensor(hist["zero_gradient"], dtype=torch.long),
                     "max_speed": torch.tensor(hist["max_speed"], dtype=torch.float64),
                     "rest_lengths": rest.detach() if rest is not None else None}
        traj = torch.stack(out)
        return traj if attributes is None else (traj, attributes)

    def extra_repr(self) -> str:
        return (f"method={self.method!r}, integrator={self.integrator!r}, projection_iterations="
                f"{self.projection_iterations}, anchor_determined={self.anchor_determined}, "
                f"max_displacement={self.max_displacement}, warm_start={self.warm_start!r}, "
                f"velocity_options={self.velocity_options}")
