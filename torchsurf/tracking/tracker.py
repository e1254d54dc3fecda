"""The tracker: integrate the surface velocity, project (eq 11), fair (§3.4), step after step."""
from __future__ import annotations

from typing import Callable, Optional, Tuple, Union

import torch
from torch import Tensor, nn
from tqdm.auto import tqdm

from .._checks import check_tensor
from ..fairing.spring import SpringFairing
from ..fields.base import Field, field_dim
from ..mesh.projection import project
from ..mesh.topology import MeshTopology, validate_vertices
from ..velocity.estimator import METHODS, surface_velocity
from .integrators import INTEGRATORS

__all__ = ["SurfaceTracker"]


class SurfaceTracker(nn.Module):
    r"""Carry a mesh along the moving surface ``f(x, t) = 0`` as material points.

    Every step from ``t`` to ``t + dt``: (1) integrate the surface velocity of ``method``
    (:func:`~torchsurf.velocity.surface_velocity`) with ``integrator``; (2) project every vertex onto
    ``f(·, t + dt) = 0`` with eq 11; (3) fair the mesh (default: :class:`~torchsurf.fairing.SpringFairing`
    with ``fairing_iterations`` passes and the *initial* mesh's edge lengths as rest lengths).

    Args:
        field: the field ``f(x, t)``; registered as a submodule when it is an ``nn.Module``.
        method: velocity method, a name in :data:`~torchsurf.velocity.METHODS` (``"normal"``, ``"total"``,
            ``"curvature"``).
        fairing_iterations: spring-fairing passes per step; 0 turns fairing off. Ignored when ``fairing``
            is given.
        integrator: a name in :data:`~torchsurf.tracking.INTEGRATORS` (``"euler"``, ``"rk2"``, ``"rk4"``).
        fairing: a fairing module called as ``fairing(vertices, topology, field, t, anchors=...,
            rest_lengths=...)`` (e.g. :class:`~torchsurf.fairing.LaplacianFairing`), instead of the count.
        projection_iterations: eq-11 iterations after each integration step (0: none).
        callback: called after every step as ``callback(step, t, vertices)`` (``step`` from 1).
        anchor_determined: hold the vertices whose velocity is determined (``info['determined']`` at the
            start of the step) during fairing, the constraint points of §3.4.
        progress: show a tqdm progress bar.
        **velocity_options: passed to :func:`~torchsurf.velocity.surface_velocity` (``solver``,
            ``total_weight``, ``tol``, ...).

    Call:
        ``tracker(vertices, faces, t0, t1, steps, attributes=None)``.

        - vertices: ``(V, D)`` on ``f(·, t0) = 0``; faces: ``(F, 3)``/``(E, 2)`` or a
          :class:`~torchsurf.mesh.MeshTopology`; ``steps >= 1`` uniform steps of ``dt = (t1 − t0)/steps``.
        - attributes: optional per-vertex tensor ``(V, ...)`` (colours, UVs) that rides along unchanged.

    Returns:
        trajectory ``(steps + 1, V, D)`` (``trajectory[0]`` is the input), or ``(trajectory, attributes)``
        when ``attributes`` is given. Differentiable: gradients flow back to the field's parameters and to
        the input vertices.

    Raises:
        ValueError: unknown method or integrator, ``steps < 1``, invalid mesh, attributes whose first
            dimension is not ``V``, non-finite times.

    Example:
        >>> blob = BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0,
        ...                  velocities=torch.tensor([[1.0, 0.0, 0.0]], dtype=torch.float64))
        >>> v, f = from_field(blob, 0.0, resolution=12)
        >>> traj = SurfaceTracker(blob, method="total", fairing_iterations=0, progress=False)(v, f, 0.0, 0.1, 2)
        >>> traj.shape[0]
        3
    """

    def __init__(self, field: Field, method: str = "curvature", fairing_iterations: int = 10, integrator: str = "rk4",
                 fairing: Optional[nn.Module] = None, projection_iterations: int = 3,
                 callback: Optional[Callable[[int, float, Tensor], None]] = None, anchor_determined: bool = False,
                 progress: bool = True, **velocity_options) -> None:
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
        self.field = field
        self.method, self.integrator = method, integrator
        self.fairing = fairing if fairing is not None else (SpringFairing(fairing_iterations) if fairing_iterations > 0 else None)
        self.projection_iterations = projection_iterations
        self.callback = callback
        self.anchor_determined = bool(anchor_determined)
        self.progress = bool(progress)
        self.velocity_options = dict(velocity_options)

    def velocity(self, x: Tensor, t: float, return_info: bool = False):
        """The surface velocity ``(N, D)`` used by the integrator (and optionally its info dict)."""
        return surface_velocity(self.field, x, t, method=self.method, return_info=return_info, **self.velocity_options)

    def forward(self, vertices: Tensor, faces: Union[Tensor, MeshTopology], t0: float, t1: float, steps: int,
                attributes: Optional[Tensor] = None) -> Union[Tensor, Tuple[Tensor, Tensor]]:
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
        rest = topo.initial_edge_lengths if topo.initial_edge_lengths is not None else topo.edge_lengths(vertices).detach()
        step_fn = INTEGRATORS[self.integrator]
        dt = (t1 - t0) / steps
        x = vertices
        out = [x]
        for k in tqdm(range(steps), disable=not self.progress, desc="tracking", leave=False):
            t = t0 + k * dt
            tn = t0 + (k + 1) * dt
            record = {}

            def velocity(y: Tensor, s: float) -> Tensor:
                if self.anchor_determined and not record:  # every integrator's first stage is at (x, t)
                    v, info = self.velocity(y, s, return_info=True)
                    record["determined"] = info["determined"]
                    return v
                return self.velocity(y, s)

            x = step_fn(velocity, x, t, dt)
            anchors = record.get("determined")
            if self.projection_iterations:
                x = project(self.field, x, tn, iterations=self.projection_iterations, check=False)
            if self.fairing is not None:
                x = self.fairing(x, topo, self.field, tn, anchors=anchors, rest_lengths=rest)
            out.append(x)
            if self.callback is not None:
                self.callback(k + 1, tn, x)
        traj = torch.stack(out)
        return traj if attributes is None else (traj, attributes)

    def extra_repr(self) -> str:
        return (f"method={self.method!r}, integrator={self.integrator!r}, projection_iterations="
                f"{self.projection_iterations}, anchor_determined={self.anchor_determined}, "
                f"velocity_options={self.velocity_options}")
