"""Shared pieces of the fairing methods: input handling, tangent-plane one-rings, the projection pass."""
from __future__ import annotations

from typing import Optional

import torch
from torch import Tensor

from .._checks import as_time, check_count, check_tensor, safe_norm
from ..fields.base import Field, check_field_time, field_dim
from ..mesh.projection import field_value_and_grad, project
from ..mesh.topology import MeshTopology, validate_vertices


def unit_normals(field: Field, x: Tensor, t: Tensor) -> Tensor:
    """``∇f/|∇f|`` at ``x`` ``(V, D)``; zero where ``∇f`` vanishes."""
    _, g = field_value_and_grad(field, x, t)
    n, ok = safe_norm(g)
    return torch.where(ok.unsqueeze(-1), g / torch.where(ok, n, torch.ones_like(n)).unsqueeze(-1), torch.zeros_like(g))


def tangent_one_rings(x: Tensor, normals: Tensor, topo: MeshTopology) -> Tensor:
    """One-ring offsets ``x_j − x_i`` projected onto each vertex's tangent plane: ``(V, K, D)``, 0 at padding."""
    # index_select, not x[topo.neighbors]: advanced indexing with a 2-D index was orders of magnitude slower
    # on a busy 2-thread CPU (its parallel path), and this runs several times per fairing pass (the fairing's
    # cost is measured by `benchmarks/tracker.py`)
    nb = x.index_select(0, topo.neighbors.reshape(-1)).reshape(*topo.neighbors.shape, x.shape[-1])
    d = nb - x.unsqueeze(1)  # (V, K, D)
    d = d - (d * normals.unsqueeze(1)).sum(-1, keepdim=True) * normals.unsqueeze(1)
    return d * topo.neighbor_mask.unsqueeze(-1).to(d.dtype)


def prepare(vertices: Tensor, topology, field: Field, t, anchors: Optional[Tensor], iterations: int,
            projection_iterations: int, check: bool):
    """Validate the common arguments; return ``(vertices, topo, t, free (V,) bool)``."""
    if check:
        vertices = validate_vertices(vertices)
        check_count(iterations, "iterations")
        check_count(projection_iterations, "projection_iterations")
        d = field_dim(field)
        if d is not None and d != vertices.shape[-1]:
            raise ValueError(f"vertices must have shape (V, {d}) for this field, got {tuple(vertices.shape)}")
    if isinstance(topology, MeshTopology):
        topo = topology
        if topo.num_vertices != vertices.shape[0]:
            raise ValueError(f"topology has {topo.num_vertices} vertices but vertices has {vertices.shape[0]}")
    else:
        topo = MeshTopology(check_tensor(topology, "topology"), vertices=vertices)
    t = as_time(t, vertices, check=check)
    if check:
        check_field_time(field, t)
    free = topo.valence > 0
    if anchors is not None:
        anchors = check_tensor(anchors, "anchors")
        if anchors.shape != (vertices.shape[0],) or anchors.dtype != torch.bool:
            raise ValueError(f"anchors must be a bool tensor of shape (V,) = ({vertices.shape[0]},), "
                             f"got {anchors.dtype} {tuple(anchors.shape)}")
        free = free & ~anchors.to(free.device)
    return vertices, topo, t, free


def reproject(field: Field, x_new: Tensor, x_old: Tensor, t: Tensor, free: Tensor, iterations: int) -> Tensor:
    """Eq 11 on the free vertices; held vertices keep ``x_old``."""
    y = project(field, x_new, t, iterations=iterations, check=False)
    return torch.where(free.unsqueeze(-1), y, x_old)
