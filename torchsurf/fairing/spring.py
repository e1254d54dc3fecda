"""Spring–mass mesh fairing of §3.4 of the paper (after Stam & Schmidt 2011).

Repeat ``iterations`` times: for every vertex, project its one-ring onto the vertex's tangent plane
(normal ``∇f/|∇f|``), keep the neighbours fixed and relax the vertex inside the plane with springs whose
rest lengths are those of the *initial* mesh; after all vertices (Jacobi: every vertex sees the same old
positions), put every vertex back on the surface with eq 11.

Rest lengths are measured the way the springs measure lengths: per one-ring slot ``(i, j)``, the length of
``x_j − x_i`` projected onto the tangent plane at ``x_i`` (:func:`spring_rest_lengths`), on the initial mesh.
So the initial mesh is an exact fixed point (up to the rounding of the eq-11 projection), and, because
tangent-plane lengths do not change under a rigid motion of mesh and field together, so is any rigidly
moved copy of it. (3D chord lengths as rest lengths, the older default, made an undistorted mesh drift over
10 passes: a chord is longer than its tangent-plane shadow. ``tests/test_fairing.py`` checks the fixed point.)
"""
from __future__ import annotations

from typing import Optional, Union

import torch
from torch import Tensor, nn

from .._checks import as_time, check_count, safe_norm, strict_options
from ..fields.base import Field
from ..mesh.topology import MeshTopology
from ._common import prepare, reproject, tangent_one_rings, unit_normals

__all__ = ["spring_fairing", "SpringFairing", "spring_displacement", "spring_rest_lengths"]


@strict_options
def spring_rest_lengths(vertices: Tensor, topology: Union[MeshTopology, Tensor], field: Field,
                        t: Tensor | float) -> Tensor:
    r"""Rest lengths of spring fairing, measured as the springs measure lengths: ``(V, K)`` per one-ring slot.

    Slot ``(i, k)`` holds ``|P_i (x_j − x_i)|`` for the ``k``-th neighbour ``j`` of ``i``, with
    ``P_i = I − n_i n_iᵀ`` and ``n_i = ∇f/|∇f|`` of ``field`` at ``(x_i, t)`` (0 at padding slots). The two
    ends of an edge generally get different lengths. Invariant under a rigid motion of ``vertices`` and
    ``field`` together. Differentiable with respect to ``vertices`` and the field's parameters (detach the
    result to freeze it).

    Args:
        vertices: ``(V, D)`` the configuration to measure (the initial mesh). topology: a
            :class:`~torchsurf.mesh.MeshTopology` or a faces tensor. field, t: the surface the mesh lies on.

    Returns:
        ``(V, K)``, ``K = topology.max_valence``.

    Example:
        >>> import torch
        >>> from torchsurf import MeshTopology, spring_fairing, BlobField, icosphere
        >>> from torchsurf.fairing import spring_rest_lengths
        >>> field = BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0)
        >>> v, f = icosphere(1, radius=0.4542, dtype=torch.float64)
        >>> topo = MeshTopology(f, vertices=v)
        >>> rest = spring_rest_lengths(v, topo, field, 0.0)
        >>> torch.equal(spring_fairing(v, topo, field, 0.0, rest_lengths=rest), spring_fairing(v, topo, field, 0.0))
        True
    """
    topo = topology if isinstance(topology, MeshTopology) else MeshTopology(topology, vertices=vertices)
    if topo.num_vertices != vertices.shape[0]:
        raise ValueError(f"topology has {topo.num_vertices} vertices but vertices has {vertices.shape[0]}")
    t = as_time(t, vertices, check=False)
    n = unit_normals(field, vertices, t)
    L, _ = safe_norm(tangent_one_rings(vertices, n, topo))
    return torch.where(topo.neighbor_mask, L, torch.zeros_like(L))


@strict_options
def spring_displacement(offsets: Tensor, rest: Tensor, mask: Tensor, step: float, inner_steps: int = 1) -> Tensor:
    r"""Tangential move of each vertex toward its spring equilibrium with the neighbours held.

    Each inner step is ``u ← u + step · mean_j (|e_j| − L_j) e_j/|e_j|`` with ``e_j = d_j − u`` (``d_j`` the
    tangent-plane offset of neighbour ``j``, ``L_j`` its rest length): a gradient step on
    ``½ Σ_j (|e_j| − L_j)²`` scaled by the valence. ``step = 1`` puts a vertex with one neighbour exactly at
    the rest distance.

    Args:
        offsets: ``(V, K, D)`` tangent-plane offsets (0 at padding). rest: ``(V, K)``. mask: ``(V, K)`` bool.

    Returns:
        ``u`` ``(V, D)``, in the tangent plane.
    """
    m = mask.to(offsets.dtype)
    val = m.sum(-1, keepdim=True).clamp_min(1.0)
    u = torch.zeros_like(offsets[:, 0])
    for _ in range(inner_steps):
        e = offsets - u.unsqueeze(1)
        L, ok = safe_norm(e)
        coef = torch.where(ok & mask, (L - rest) / torch.where(ok, L, torch.ones_like(L)), torch.zeros_like(L))
        u = u + step * (coef.unsqueeze(-1) * e).sum(1) / val
    return u


def _check_step(step, inner_steps):
    if isinstance(step, bool) or not isinstance(step, (int, float)) or not (0.0 < float(step) <= 2.0):
        raise ValueError(f"step must be a float in (0, 2], got {step!r}")
    check_count(inner_steps, "inner_steps", 1)


@strict_options
def spring_fairing(vertices: Tensor, topology: Union[MeshTopology, Tensor], field: Field, t: Tensor | float,
                   iterations: int = 10, step: float = 0.5, rest_lengths: Optional[Tensor] = None,
                   anchors: Optional[Tensor] = None, inner_steps: int = 1, projection_iterations: int = 3,
                   check: bool = True) -> Tensor:
    r"""Fair a mesh on the surface ``f(·, t) = 0`` with tangent-plane springs and eq-11 projection (§3.4).

    Args:
        vertices: ``(V, D)`` positions on (or near) the surface.
        topology: a :class:`~torchsurf.mesh.MeshTopology`, or a faces tensor ``(F, 3)`` / ``(E, 2)`` (then the
            topology is built here, and its initial lengths are those of ``vertices``).
        field: the field ``f(x, t)``; its gradient gives the vertex normals.
        t: time.
        iterations: outer iterations (one Jacobi spring pass + one projection pass each); 0 returns the
            input.
        step: spring relaxation rate in ``(0, 2]`` (see :func:`spring_displacement`).
        rest_lengths: ``(V, K)`` rest lengths per one-ring slot (see :func:`spring_rest_lengths`), or ``(E,)``
            one per ``topology.edges`` row (both ends of an edge alike, e.g. a uniform target length).
            Default: ``spring_rest_lengths(topology.initial_vertices, topology, field, t)`` (the input
            ``vertices`` when the topology has no initial vertices), so the initial mesh is a fixed point.
            The default measures the initial mesh with the normals of ``field`` at ``t``: when the initial
            mesh lies on the surface of another time ``t0`` (tracking), pass
            ``spring_rest_lengths(v0, topology, field, t0)`` instead (as
            :class:`~torchsurf.tracking.SurfaceTracker` does).
        anchors: optional ``(V,)`` bool, True for vertices held in place (constraints).
        inner_steps: relaxation steps per vertex per iteration with the neighbours held.
        projection_iterations: eq-11 steps after each spring pass.
        check: validate inputs.

    Returns:
        Faired vertices ``(V, D)``, differentiable with respect to ``vertices``, ``rest_lengths`` and the field's
        parameters.

    Shape:
        - vertices ``(V, D)`` → ``(V, D)``; rest_lengths ``(E,)``; anchors ``(V,)``.

    Raises:
        ValueError: invalid mesh (see :class:`~torchsurf.mesh.MeshTopology`), bad ``rest_lengths``/``anchors``
            shape, ``step`` outside ``(0, 2]``, negative iteration counts.

    Example:
        >>> import torch
        >>> from torchsurf import MeshTopology, spring_fairing, BlobField, icosphere
        >>> field = BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0)
        >>> v, f = icosphere(1, radius=0.4542, dtype=torch.float64)
        >>> topo = MeshTopology(f, vertices=v)
        >>> spring_fairing(v, topo, field, 0.0, iterations=2).shape
        torch.Size([42, 3])
    """
    vertices, topo, t, free = prepare(vertices, topology, field, t, anchors, iterations, projection_iterations, check)
    if check:
        _check_step(step, inner_steps)
    if rest_lengths is not None:
        rest = topo.one_ring_rest_lengths(rest_lengths.to(vertices.dtype))  # validates the shape
    if iterations == 0:
        return vertices
    if rest_lengths is None:
        ref = topo.initial_vertices if topo.initial_vertices is not None else vertices.detach()
        rest = spring_rest_lengths(ref.to(vertices), topo, field, t)
    x = vertices
    for _ in range(iterations):
        n = unit_normals(field, x, t)
        u = spring_displacement(tangent_one_rings(x, n, topo), rest, topo.neighbor_mask, float(step), inner_steps)
        x = reproject(field, x + u, x, t, free, projection_iterations)
    return x


@strict_options
class SpringFairing(nn.Module):
    r"""Module form of :func:`spring_fairing`; the rest lengths are captured at the first call.

    ``fairing(vertices, topology, field, t, anchors=None, rest_lengths=None)``. Rest lengths: an explicit
    ``rest_lengths`` argument wins; otherwise the per-slot lengths stored at the first call are reused:
    :func:`spring_rest_lengths` of the topology's ``initial_vertices`` (else of the first call's vertices)
    with the field and time of the first call (detached). :meth:`reset` forgets them.

    Args:
        iterations, step, inner_steps, projection_iterations: as :func:`spring_fairing`.

    Example:
        >>> import torch
        >>> from torchsurf import MeshTopology, SpringFairing, BlobField, icosphere
        >>> fair = SpringFairing(iterations=2)
        >>> field = BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0)
        >>> v, f = icosphere(1, radius=0.4542, dtype=torch.float64)
        >>> fair(v, MeshTopology(f, vertices=v), field, 0.0).shape
        torch.Size([42, 3])
    """

    def __init__(self, iterations: int = 10, step: float = 0.5, inner_steps: int = 1, projection_iterations: int = 3) -> None:
        super().__init__()
        check_count(iterations, "iterations")
        check_count(projection_iterations, "projection_iterations")
        _check_step(step, inner_steps)
        self.iterations, self.step, self.inner_steps, self.projection_iterations = iterations, step, inner_steps, projection_iterations
        self.register_buffer("rest_lengths", None)

    def reset(self) -> None:
        """Forget the captured rest lengths."""
        self.rest_lengths = None

    def forward(self, vertices: Tensor, topology: Union[MeshTopology, Tensor], field: Field, t: Tensor | float,
                anchors: Optional[Tensor] = None, rest_lengths: Optional[Tensor] = None) -> Tensor:
        topo = topology if isinstance(topology, MeshTopology) else MeshTopology(topology, vertices=vertices)
        if rest_lengths is None:
            if self.rest_lengths is None:
                ref = topo.initial_vertices if topo.initial_vertices is not None else vertices
                self.rest_lengths = spring_rest_lengths(ref.detach().to(vertices), topo, field, t).detach().clone()
            elif self.rest_lengths.shape != tuple(topo.neighbors.shape):
                raise ValueError(f"stored rest_lengths have shape {tuple(self.rest_lengths.shape)} but the mesh's "
                                 f"one-rings are {tuple(topo.neighbors.shape)}; call reset() for a new mesh")
            rest_lengths = self.rest_lengths
        return spring_fairing(vertices, topo, field, t, iterations=self.iterations, step=self.step,
                              rest_lengths=rest_lengths, anchors=anchors, inner_steps=self.inner_steps,
                              projection_iterations=self.projection_iterations)

    def extra_repr(self) -> str:
        return (f"iterations={self.iterations}, step={self.step}, inner_steps={self.inner_steps}, "
                f"projection_iterations={self.projection_iterations}")
