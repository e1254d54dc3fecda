"""Mesh connectivity built once per faces tensor: unique edges, padded one-rings, initial edge lengths.

A mesh is plain tensors: ``vertices`` ``(V, D)`` and ``faces`` ``(F, 3)`` (triangles, 3D) or ``(E, 2)``
(segments of a polyline, 2D). :class:`MeshTopology` validates the faces and precomputes, with numpy and
no Python loop over vertices, everything the fairing and the tracker need on their hot path.
"""
from __future__ import annotations

from typing import Optional

import numpy as np
import torch
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components
from torch import Tensor

from .._checks import check_finite, check_tensor

__all__ = ["MeshTopology", "validate_faces", "validate_vertices", "edge_lengths"]


def validate_vertices(vertices: object, name: str = "vertices") -> Tensor:
    """Check ``vertices`` is a finite floating ``(V, D)`` tensor with ``V >= 1`` and D in (2, 3).

    Raises:
        TypeError: not a tensor, or not floating. ValueError: wrong shape, empty, or non-finite entries.
    """
    v = check_tensor(vertices, name)
    if v.dim() != 2 or v.shape[-1] not in (2, 3):
        raise ValueError(f"{name} must have shape (V, D) with D in (2, 3), got {tuple(v.shape)}")
    if v.shape[0] == 0:
        raise ValueError(f"{name} is empty: the mesh must have at least one vertex")
    if not v.is_floating_point():
        raise TypeError(f"{name} must be a floating point tensor, got {v.dtype}")
    check_finite(v, name)
    return v


def validate_faces(faces: object, num_vertices: int, name: str = "faces", dim: Optional[int] = None) -> np.ndarray:
    """Check a faces tensor and return it as an ``int64`` numpy array.

    Triangles ``(F, 3)`` must form a manifold mesh: no edge shared by more than two faces, and the faces
    around every vertex form one fan (no bow-tie vertex, where two fans touch at a single vertex). Segments
    ``(E, 2)`` must form a manifold polyline (no vertex used by more than two segments).

    Args:
        faces: ``(F, 3)`` triangles or ``(E, 2)`` segments, integer.
        num_vertices: ``V``.
        name: the argument's name in error messages.
        dim: the vertices' ``D`` when known: triangles need ``D = 3``, segments ``D = 2``.

    Raises:
        TypeError: not an integer tensor. ValueError: wrong shape (or a column count that does not match
            ``dim``); empty; an index out of ``[0, V)``; a degenerate face (repeated index); duplicate
            faces; a non-manifold edge or vertex.

    Example:
        >>> import torch
        >>> from torchsurf.mesh import validate_faces
        >>> validate_faces(torch.tensor([[0, 1, 2], [0, 3, 4]]), 5)  # two triangles meeting at vertex 0
        Traceback (most recent call last):
            ...
        ValueError: faces has 1 non-manifold (bow-tie) vertices, where separate fans of faces meet, e.g. vertex 0 in 2 fans
    """
    f = check_tensor(faces, name)
    if f.dim() != 2 or f.shape[-1] not in (2, 3):
        raise ValueError(f"{name} must have shape (F, 3) (triangles) or (E, 2) (segments), got {tuple(f.shape)}")
    if dim == 3 and f.shape[-1] == 2:
        raise ValueError(f"{name} has 2 columns (polyline segments (E, 2)) but the vertices are 3D: a 3D mesh needs "
                         f"triangles (F, 3), got {tuple(f.shape)}")
    if dim == 2 and f.shape[-1] == 3:
        raise ValueError(f"{name} has 3 columns (triangles (F, 3)), which need 3D vertices, but the vertices are 2D: "
                         f"a 2D curve needs segments (E, 2), got {tuple(f.shape)}")
    if f.dtype.is_floating_point or f.dtype.is_complex or f.dtype == torch.bool:
        raise TypeError(f"{name} must be an integer tensor, got {f.dtype}")
    if f.shape[0] == 0:
        raise ValueError(f"{name} is empty: the mesh must have at least one face")
    a = f.detach().cpu().numpy().astype(np.int64)
    bad = (a < 0) | (a >= num_vertices)
    if bad.any():
        raise ValueError(f"{name} has {int(bad.sum())} indices out of range [0, {num_vertices}) "
                         f"(min {int(a.min())}, max {int(a.max())})")
    s = np.sort(a, axis=1)
    degenerate = (s[:, 1:] == s[:, :-1]).any(axis=1)
    if degenerate.any():
        i = int(np.flatnonzero(degenerate)[0])
        raise ValueError(f"{name} has {int(degenerate.sum())} degenerate faces (repeated index), e.g. row {i}: {a[i].tolist()}")
    counts = _unique_rows(s, num_vertices, return_counts=True)[1]
    if (counts > 1).any():
        raise ValueError(f"{name} has {int((counts > 1).sum())} duplicate faces (same vertices)")
    if a.shape[1] == 3:
        e = np.sort(a[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), axis=1)
        ue, ec = _unique_rows(e, num_vertices, return_counts=True)
        if (ec > 2).any():
            k = int(np.flatnonzero(ec > 2)[0])
            raise ValueError(f"{name} has {int((ec > 2).sum())} non-manifold edges (shared by more than two faces), "
                             f"e.g. edge {ue[k].tolist()} in {int(ec[k])} faces")
        fans = _fans_per_vertex(a, num_vertices)
        if (fans > 1).any():
            k = int(np.flatnonzero(fans > 1)[0])
            raise ValueError(f"{name} has {int((fans > 1).sum())} non-manifold (bow-tie) vertices, where separate fans "
                             f"of faces meet, e.g. vertex {k} in {int(fans[k])} fans")
    else:
        deg = np.bincount(a.reshape(-1), minlength=num_vertices)
        if (deg > 2).any():
            k = int(np.flatnonzero(deg > 2)[0])
            raise ValueError(f"{name} has {int((deg > 2).sum())} non-manifold vertices (used by more than two "
                             f"segments), e.g. vertex {k} in {int(deg[k])} segments")
    return a


def _unique_rows(rows: np.ndarray, n: int, return_inverse: bool = False, return_counts: bool = False):
    """``np.unique(rows, axis=0, ...)`` for ``(M, k)`` non-negative integers below ``n``: the same rows, order,
    inverse and counts, from a 1-D unique of the keys ``Σ rows[:, j] · n^(k-1-j)`` (several times faster than
    the row-wise unique); the row-wise unique where the keys would overflow int64."""
    k = rows.shape[1]
    if rows.shape[0] == 0 or float(n) ** k >= 2.0 ** 62:
        return np.unique(rows, axis=0, return_inverse=return_inverse, return_counts=return_counts)
    key = np.zeros(rows.shape[0], dtype=np.int64)
    for j in range(k):
        key = key * n + rows[:, j]
    out = np.unique(key, return_inverse=return_inverse, return_counts=return_counts)
    uk = out[0]
    u = np.empty((uk.shape[0], k), dtype=rows.dtype)
    for j in range(k - 1, -1, -1):
        uk, u[:, j] = np.divmod(uk, n)
    return (u,) + tuple(out[1:])


def _fans_per_vertex(a: np.ndarray, num_vertices: int) -> np.ndarray:
    """Number of fans (edge-connected groups of incident faces) at every vertex of an edge-manifold triangle
    mesh ``a`` ``(F, 3)``: ``(V,)``, 1 at a manifold vertex, 0 at an unused one.

    The face corners ``3 f + k`` are the nodes; the two corners at each end of an edge shared by two faces are
    joined; the components are scipy's ``connected_components`` of that graph (its C labelling is ~10x faster
    than the min-label propagation with ``np.minimum.at`` used before, 0.15 s on 48,000 faces).
    """
    F = a.shape[0]
    he = a[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)  # half-edge 3f + k runs from corner k to corner k + 1
    _, inv, counts = _unique_rows(np.sort(he, axis=1), num_vertices, return_inverse=True, return_counts=True)
    inv = inv.reshape(-1)
    order = np.argsort(inv, kind="stable")
    start = np.concatenate([[0], np.cumsum(counts)[:-1]])[counts == 2]
    h1, h2 = order[start], order[start + 1]  # the two half-edges of every interior edge
    nxt = lambda h: 3 * (h // 3) + (h % 3 + 1) % 3  # noqa: E731  (the corner at the half-edge's end)
    flat = a.reshape(-1)
    same = flat[h1] == flat[h2]  # same direction (inconsistent orientation) or opposite
    p = np.concatenate([h1, nxt(h1)])
    q = np.concatenate([np.where(same, h2, nxt(h2)), np.where(same, nxt(h2), h2)])
    graph = coo_matrix((np.ones(p.shape[0], dtype=np.int8), (p, q)), shape=(3 * F, 3 * F))
    label = connected_components(graph, directed=False)[1].astype(np.int64)
    pairs = np.unique(flat.astype(np.int64) * (3 * F) + label)  # the distinct (vertex, fan) pairs
    return np.bincount(pairs // (3 * F), minlength=num_vertices)


def edge_lengths(vertices: Tensor, edges: Tensor) -> Tensor:
    """Lengths ``|x_b − x_a|`` of edges ``(E, 2)``: ``(E,)``, differentiable."""
    d = vertices.index_select(0, edges[:, 1]) - vertices.index_select(0, edges[:, 0])
    return torch.linalg.vector_norm(d, dim=-1)


class MeshTopology:
    r"""Connectivity of a triangle mesh or polyline, computed once per faces tensor.

    Args:
        faces: ``(F, 3)`` triangles or ``(E, 2)`` segments, an integer tensor (validated, see
            :func:`validate_faces`).
        num_vertices: ``V``; defaults to ``vertices.shape[0]`` (then ``vertices`` is required).
        vertices: optional ``(V, D)`` positions; when given they are validated and kept (detached) as
            :attr:`initial_vertices`, the initial configuration whose tangent-plane one-ring lengths are the
            default rest lengths of spring fairing, and their edge lengths are stored as
            :attr:`initial_edge_lengths`.

    Attributes:
        faces: ``(F, k)`` long. edges: unique undirected edges ``(E, 2)`` long, ``edges[:, 0] < edges[:, 1]``.
        neighbors: one-rings as a padded index tensor ``(V, K)`` long, ``K`` = max valence; padding slots hold
            the vertex's own index. neighbor_mask: ``(V, K)`` bool, True at real neighbours.
        neighbor_edges: ``(V, K)`` long, the index in :attr:`edges` of the edge to each neighbour (0 at padding).
        valence: ``(V,)`` long. initial_vertices: ``(V, D)`` (detached) or ``None``.
        initial_edge_lengths: ``(E,)`` 3D chord lengths of ``initial_vertices`` (detached) or ``None``.
        boundary_edges: ``(E,)`` bool, True for triangle edges used by one face (always False for segments).

    Shape:
        - faces: ``(F, 3)`` or ``(E, 2)``; vertices ``(V, D)``.

    Raises:
        ValueError / TypeError: as :func:`validate_faces` and :func:`validate_vertices`.

    Example:
        >>> import torch
        >>> from torchsurf import MeshTopology
        >>> faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
        >>> topo = MeshTopology(faces, num_vertices=4)
        >>> topo.edges.shape, topo.neighbors.shape
        (torch.Size([5, 2]), torch.Size([4, 3]))
    """

    def __init__(self, faces: Tensor, num_vertices: Optional[int] = None, vertices: Optional[Tensor] = None) -> None:
        if vertices is not None:
            vertices = validate_vertices(vertices)
            if num_vertices is not None and num_vertices != vertices.shape[0]:
                raise ValueError(f"num_vertices={num_vertices} does not match vertices.shape[0]={vertices.shape[0]}")
            num_vertices = int(vertices.shape[0])
        if num_vertices is None:
            raise ValueError("MeshTopology needs num_vertices or vertices")
        if int(num_vertices) < 1:
            raise ValueError(f"num_vertices must be >= 1, got {num_vertices}")
        V = int(num_vertices)
        a = validate_faces(faces, V, dim=None if vertices is None else int(vertices.shape[-1]))
        device = faces.device
        k = a.shape[1]
        if k == 3:
            half = a[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        else:
            half = a
        und = np.sort(half, axis=1)
        edges, counts = _unique_rows(und, V, return_counts=True)
        E = edges.shape[0]
        # One-rings: both directions of every unique edge, grouped by source vertex (stable sort).
        src = np.concatenate([edges[:, 0], edges[:, 1]])
        dst = np.concatenate([edges[:, 1], edges[:, 0]])
        eid = np.concatenate([np.arange(E), np.arange(E)])
        order = np.argsort(src, kind="stable")
        src, dst, eid = src[order], dst[order], eid[order]
        valence = np.bincount(src, minlength=V)
        K = max(int(valence.max()), 1)
        start = np.concatenate([[0], np.cumsum(valence)[:-1]])
        slot = np.arange(src.shape[0]) - start[src]
        neighbors = np.repeat(np.arange(V)[:, None], K, axis=1)
        neighbor_edges = np.zeros((V, K), dtype=np.int64)
        mask = np.zeros((V, K), dtype=bool)
        neighbors[src, slot] = dst
        neighbor_edges[src, slot] = eid
        mask[src, slot] = True

        as_long = lambda x: torch.as_tensor(x, dtype=torch.long, device=device)  # noqa: E731
        self.num_vertices = V
        self.faces = as_long(a)
        self.edges = as_long(edges)
        self.neighbors = as_long(neighbors)
        self.neighbor_edges = as_long(neighbor_edges)
        self.neighbor_mask = torch.as_tensor(mask, device=device)
        self.valence = as_long(valence)
        self.boundary_edges = torch.as_tensor(counts == 1, device=device) if k == 3 else torch.zeros(E, dtype=torch.bool, device=device)
        self.initial_vertices = vertices.detach() if vertices is not None else None
        self.initial_edge_lengths = edge_lengths(vertices, self.edges.to(vertices.device)).detach() if vertices is not None else None

    @property
    def is_polyline(self) -> bool:
        """True for segments ``(E, 2)``, False for triangles."""
        return self.faces.shape[1] == 2

    @property
    def max_valence(self) -> int:
        return int(self.neighbors.shape[1])

    def edge_lengths(self, vertices: Tensor) -> Tensor:
        """Current edge lengths ``(E,)`` of ``vertices`` ``(V, D)``, differentiable."""
        return edge_lengths(vertices, self.edges)

    def one_ring_rest_lengths(self, rest_lengths: Tensor) -> Tensor:
        """Per-slot rest lengths ``(V, K)`` (0 at padding) from per-edge lengths ``(E,)`` (gathered: both ends
        of an edge get the same length) or from per-slot lengths ``(V, K)`` (masked)."""
        V, K = self.neighbors.shape
        if rest_lengths.shape == (V, K):
            return torch.where(self.neighbor_mask, rest_lengths, torch.zeros((), dtype=rest_lengths.dtype,
                                                                              device=rest_lengths.device))
        if rest_lengths.shape != (self.edges.shape[0],):
            raise ValueError(f"rest_lengths must have shape (E,) = ({self.edges.shape[0]},) (per edge) or (V, K) = "
                             f"({V}, {K}) (per one-ring slot), got {tuple(rest_lengths.shape)}")
        return torch.where(self.neighbor_mask, rest_lengths[self.neighbor_edges], torch.zeros((), dtype=rest_lengths.dtype,
                                                                                             device=rest_lengths.device))

    def to(self, device) -> "MeshTopology":
        """Move the index tensors (and initial lengths) to ``device``; returns ``self``."""
        for name in ("faces", "edges", "neighbors", "neighbor_edges", "neighbor_mask", "valence", "boundary_edges"):
            setattr(self, name, getattr(self, name).to(device))
        if self.initial_edge_lengths is not None:
            self.initial_edge_lengths = self.initial_edge_lengths.to(device)
        if self.initial_vertices is not None:
            self.initial_vertices = self.initial_vertices.to(device)
        return self

    def __repr__(self) -> str:
        kind = "segments" if self.is_polyline else "triangles"
        return (f"MeshTopology(V={self.num_vertices}, {kind}={self.faces.shape[0]}, edges={self.edges.shape[0]}, "
                f"max_valence={self.max_valence})")
