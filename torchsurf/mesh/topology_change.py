r"""Topology change: detect that a tracked mesh no longer matches its zero set, repair it, carry attributes.

A tracked mesh keeps its connectivity, so it cannot follow a surface that merges, splits or gains or loses a
handle (the paper's §5 names this as future work). This module

- **detects** such events (:func:`detect_topology_events`) in two independent ways:

  (a) *geometry*: non-neighbouring parts of the mesh that intersect or come closer than
      ``contact_tolerance`` mean edge lengths. Broad phase: every triangle's bounding sphere is hashed into
      the project's uniform grid (:class:`torchsurf.geometry.neighbors.UniformGrid`; the few faces larger
      than 4 median sizes, e.g. stretched across a tearing neck, are tested against all faces); narrow phase:
      the exact triangle–triangle distance (6 vertex–triangle and 9 edge–edge distances) and an exact
      intersection test (6 edge–triangle piercings), batched over all candidate pairs. Pairs of faces within
      ``rings`` rings of each other are neighbours, never events; a near contact (not an intersection) must
      also face the other way (``n_i · n_j < 0``): on a consistently oriented closed surface two sheets that
      approach across a thin gap or a thin neck always do, while the sliver triangles of a marching-cubes
      mesh that are close along the surface do not;

  (b) *the field*: the number of connected components and the Euler characteristic of the mesh against
      those of the field's own marching-cubes mesh (:func:`~torchsurf.mesh.from_field`) of the region, at a
      resolution matching the mesh's median edge length.

- **repairs** the whole mesh (:func:`repair_topology`, :class:`TopologyRepair`), as Müller (2009) does:
  the field is re-extracted with :func:`~torchsurf.mesh.from_field` on cubic cells of side
  ``median edge length / 1.02`` (a marching-cubes mesh on cubic cells has a median edge of 1.01–1.06 cell
  sides, measured on one, two and three blobs at 12–32 cells; the median, unlike the mean, is not raised by
  the stretched triangles of a tearing neck, so repeated repairs keep the resolution) and every attribute
  is transferred;

- or **repairs locally** (``mode="local"``), after Wojtan et al. (2009): only the field-mesh faces in the
  cells around the events replace the old ones, and each boundary loop left in the old mesh is zipped to the
  matching loop of the inserted patch, so every vertex away from the events keeps its position and its
  attributes (the whole mesh is repaired instead where that stitching fails its checks);

- **transfers attributes** (:func:`transfer_attributes`): each new vertex takes the barycentric
  interpolation of the old attributes at its closest point on the old mesh
  (:func:`torchsurf.losses.closest_point_on_mesh` with ``return_weights=True``). A linear attribute
  (e.g. material coordinates of a rigid motion) is then transferred with the error of the closest point
  itself, ``O(h² κ)``: from icospheres to points on the unit sphere the largest error was 0.19–0.20 ``L²``
  (``L`` the mean edge length, 80–5120 faces, order 1.97–2.01), between marching-cubes meshes of the blob
  cluster 1.25–1.52 ``L²`` (12–32 cells onto 40); tests/test_topology.py checks the bound and the order.

Components and clusters are counted with :func:`scipy.sparse.csgraph.connected_components` (the routine
that ``trimesh.graph`` uses) on the CPU: these are integers reported to the caller, with no gradient.
Only triangle meshes in 3D are supported.
"""
from __future__ import annotations

import math
from typing import Dict, NamedTuple, Optional, Tuple, Union

import numpy as np
import torch
from torch import Tensor, nn

from .._checks import as_time, check_tensor
from ..fields.base import Field, field_dim
from .extraction import field_bounds, from_field
from .topology import validate_faces, validate_vertices

__all__ = ["TopologyReport", "detect_topology_events", "TopologyEventDetector", "repair_topology",
           "TopologyRepair", "transfer_attributes", "AttributeTransfer", "triangle_distance",
           "triangles_intersect", "connected_components", "euler_characteristic"]

#: Median edge length of a :func:`from_field` mesh per (cubic) cell side, measured 1.011–1.064 on one blob,
#: two blobs and the blob cluster at 12, 20 and 32 cells; picks the resolution that keeps the edge length.
_EDGE_PER_CELL = 1.02

Attributes = Union[None, Tensor, Dict[str, Tensor]]


class TopologyReport(NamedTuple):
    """What :func:`detect_topology_events` found.

    Attributes:
        intersecting_pairs: ``(P, 2)`` long, face index pairs ``i < j`` whose triangles intersect.
        contact_pairs: ``(Q, 2)`` long, non-intersecting, opposite-facing pairs closer than the contact
            distance.
        contact_distances: ``(Q,)`` their distances (the vertices' dtype).
        event_faces: ``(F,)`` bool, faces in any of those pairs.
        mesh_components, mesh_euler: connected components and Euler characteristic ``V − E + F`` of the mesh.
        field_components, field_euler: the same for the field's marching-cubes mesh (``None`` without a
            field or with ``check_field=False``; 0 and 0 where the zero set is empty).
        events: an estimate of the number of topology events: ``max(clusters, |ΔC|, ⌈|Δχ|/2⌉)``, where
            ``clusters`` are the groups of event faces (linked by a pair or closer than ``cluster_radius``
            mean edge lengths) and ``ΔC``, ``Δχ`` the field-minus-mesh differences (a merge or split changes
            ``C`` by one and ``χ`` by two, a handle ``χ`` by two).
        changed: ``events > 0``.
    """

    intersecting_pairs: Tensor
    contact_pairs: Tensor
    contact_distances: Tensor
    event_faces: Tensor
    mesh_components: int
    mesh_euler: int
    field_components: Optional[int]
    field_euler: Optional[int]
    events: int
    changed: bool


# ------------------------------------------------------------------------------------------- checks
def _check_mesh(vertices: object, faces: object) -> Tuple[Tensor, Tensor]:
    v = validate_vertices(vertices, "vertices")
    if v.shape[-1] != 3:
        raise ValueError(f"vertices must have shape (V, 3) (triangle meshes in 3D), got {tuple(v.shape)}")
    f = check_tensor(faces, "faces")
    if f.dim() != 2 or f.shape[-1] != 3:
        raise ValueError(f"faces must have shape (F, 3) (triangles), got {tuple(f.shape)}")
    validate_faces(f, v.shape[0], "faces")
    return v, f.to(device=v.device, dtype=torch.long)


def _check_positive(value: object, name: str, allow_zero: bool = False) -> float:
    ok = isinstance(value, (int, float)) and not isinstance(value, bool) and math.isfinite(value) and (
        value >= 0 if allow_zero else value > 0)
    if not ok:
        raise ValueError(f"{name} must be a {'non-negative' if allow_zero else 'positive'} finite number, got {value!r}")
    return float(value)


def _check_int(value: object, name: str, low: int) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < low:
        raise ValueError(f"{name} must be an int >= {low}, got {value!r}")
    return value


def _unique_edges(f: Tensor) -> Tensor:
    """``(E, 2)`` unique undirected edges ``i < j`` of triangles ``f``, in lexicographic order (what
    ``unique(dim=0)`` of the sorted pairs gives, from a 1-D unique of the keys ``i · N + j``: several times
    faster)."""
    e = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).sort(dim=1).values
    if e.shape[0] == 0:
        return e
    n = int(e.max()) + 1
    key = torch.unique(e[:, 0] * n + e[:, 1])
    return torch.stack([torch.div(key, n, rounding_mode="floor"), key % n], 1)


def _edge_lengths(v: Tensor, f: Tensor) -> Tensor:
    e = _unique_edges(f)
    return torch.linalg.vector_norm(v[e[:, 1]] - v[e[:, 0]], dim=-1)


def _mean_edge_length(v: Tensor, f: Tensor) -> Tensor:
    return _edge_lengths(v, f).mean()


# ------------------------------------------------------------------------------- components, Euler
def _components_np(num_nodes: int, a: np.ndarray, b: np.ndarray) -> Tuple[int, np.ndarray]:
    from scipy.sparse import coo_matrix
    from scipy.sparse.csgraph import connected_components as cc

    g = coo_matrix((np.ones(a.shape[0], dtype=np.int8), (a, b)), shape=(num_nodes, num_nodes))
    return cc(g, directed=False)


def connected_components(faces: Tensor, num_vertices: Optional[int] = None) -> Tuple[int, Tensor]:
    r"""Connected components of a triangle mesh (vertices linked by edges); unreferenced vertices excluded.

    Args:
        faces: ``(F, 3)`` integer triangles.
        num_vertices: ``V`` (default ``faces.max() + 1``).

    Returns:
        ``(count, labels)``: the number of components and ``(V,)`` long labels in ``[0, count)``
        (``-1`` at vertices no face uses), on the faces' device.

    Example:
        >>> import torch, torchsurf as ts
        >>> faces = torch.tensor([[0, 1, 2], [3, 4, 5], [3, 5, 6]])
        >>> ts.mesh.connected_components(faces)
        (2, tensor([0, 0, 0, 1, 1, 1, 1]))
    """
    faces = check_tensor(faces, "faces")
    if faces.dim() != 2 or faces.shape[1] != 3 or faces.dtype.is_floating_point or faces.dtype == torch.bool:
        raise ValueError(f"faces must be an integer tensor of shape (F, 3), got {tuple(faces.shape)} {faces.dtype}")
    a = faces.detach().cpu().numpy().astype(np.int64)
    V = int(a.max()) + 1 if num_vertices is None else int(num_vertices)
    if a.size and (a.min() < 0 or a.max() >= V):
        raise ValueError(f"faces has indices out of range [0, {V})")
    used = np.zeros(V, dtype=bool)
    used[a.reshape(-1)] = True
    _, lab = _components_np(V, a[:, [0, 1, 2]].reshape(-1), a[:, [1, 2, 0]].reshape(-1))
    # relabel the components of used vertices 0..C-1 in order of first appearance
    uniq, first, inv = np.unique(lab[used], return_index=True, return_inverse=True)
    rank = np.empty(uniq.size, dtype=np.int64)
    rank[np.argsort(first)] = np.arange(uniq.size)
    out = np.full(V, -1, dtype=np.int64)
    out[used] = rank[inv.reshape(-1)]
    return int(uniq.size), torch.as_tensor(out, device=faces.device)


def euler_characteristic(faces: Tensor) -> int:
    r"""Euler characteristic ``χ = V − E + F`` of a triangle mesh (referenced vertices, unique edges).

    A closed orientable surface of genus ``g`` with ``C`` components has ``χ = 2C − 2g``.

    Args:
        faces: ``(F, 3)`` integer triangles.

    Example:
        >>> import torch, torchsurf as ts
        >>> v, f = ts.icosphere(1)
        >>> ts.mesh.euler_characteristic(f)
        2
    """
    faces = check_tensor(faces, "faces")
    if faces.dim() != 2 or faces.shape[1] != 3 or faces.dtype.is_floating_point or faces.dtype == torch.bool:
        raise ValueError(f"faces must be an integer tensor of shape (F, 3), got {tuple(faces.shape)} {faces.dtype}")
    f = faces.long()
    e = _unique_edges(f)
    return int(f.unique().numel()) - int(e.shape[0]) + int(f.shape[0])


# ----------------------------------------------------------------------------------- narrow phase
def _seg_seg_sq(p1: Tensor, q1: Tensor, p2: Tensor, q2: Tensor) -> Tensor:
    """Squared distance between segments ``[p1, q1]`` and ``[p2, q2]`` (Ericson §5.1.9), ``(..., 3)``."""
    d1, d2, r = q1 - p1, q2 - p2, p1 - p2
    a, e, f = (d1 * d1).sum(-1), (d2 * d2).sum(-1), (d2 * r).sum(-1)
    c, b = (d1 * r).sum(-1), (d1 * d2).sum(-1)
    one = torch.ones_like(a)
    pos_a, pos_e = a > 0, e > 0
    denom = a * e - b * b
    # s on the infinite lines (0 when parallel), clamped; then t from s, and s again from a clamped t
    s = torch.where(denom > 0, (b * f - c * e) / torch.where(denom > 0, denom, one), torch.zeros_like(a)).clamp(0, 1)
    t = torch.where(pos_e, (b * s + f) / torch.where(pos_e, e, one), torch.zeros_like(a))
    t_c = t.clamp(0, 1)
    s = torch.where(t != t_c, torch.where(pos_a, (b * t_c - c) / torch.where(pos_a, a, one), torch.zeros_like(a)).clamp(0, 1), s)
    s = torch.where(pos_a, s, torch.zeros_like(s))
    d = (p1 + s.unsqueeze(-1) * d1) - (p2 + t_c.unsqueeze(-1) * d2)
    return (d * d).sum(-1)


def _point_tri_sq(p: Tensor, a: Tensor, b: Tensor, c: Tensor) -> Tensor:
    from ..losses.surface import closest_point_on_triangles  # the project's region test (Ericson §5.1.5)

    d = p - closest_point_on_triangles(p, a, b, c)
    return (d * d).sum(-1)


def triangle_distance(A: Tensor, B: Tensor) -> Tensor:
    r"""Smallest distance between triangles ``A`` and ``B`` (0 where they intersect), batched.

    The minimum of the 6 vertex–triangle and the 9 edge–edge distances, which is the distance of two
    disjoint triangles; set to 0 where :func:`triangles_intersect`.

    Args:
        A, B: ``(P, 3, 3)`` triangles (corner, coordinate), same dtype and device.

    Returns:
        ``(P,)`` distances.

    Example:
        >>> import torch, torchsurf as ts
        >>> A = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])
        >>> ts.mesh.triangle_distance(A, A + torch.tensor([0.0, 0, 0.5]))
        tensor([0.5000])
    """
    if A.dim() != 3 or A.shape[1:] != (3, 3) or B.shape != A.shape:
        raise ValueError(f"A and B must both have shape (P, 3, 3), got {tuple(A.shape)} and {tuple(B.shape)}")
    d2 = []
    for X, Y in ((A, B), (B, A)):
        for k in range(3):
            d2.append(_point_tri_sq(X[:, k], Y[:, 0], Y[:, 1], Y[:, 2]))
    for i in range(3):
        for j in range(3):
            d2.append(_seg_seg_sq(A[:, i], A[:, (i + 1) % 3], B[:, j], B[:, (j + 1) % 3]))
    d = torch.stack(d2, -1).amin(-1).clamp_min(0).sqrt()
    return torch.where(triangles_intersect(A, B), torch.zeros_like(d), d)


def _pierces(p: Tensor, q: Tensor, T: Tensor, tol: Tensor) -> Tensor:
    """Segments ``[p, q]`` ``(P, 3)`` that cross the plane of triangles ``T`` ``(P, 3, 3)`` strictly (both
    ends farther than ``tol`` on opposite sides) at a point inside the closed triangle."""
    a, b, c = T[:, 0], T[:, 1], T[:, 2]
    n = torch.linalg.cross(b - a, c - a, dim=-1)
    nn_ = torch.linalg.vector_norm(n, dim=-1, keepdim=True)
    ok = nn_[:, 0] > 0
    n = n / torch.where(nn_ > 0, nn_, torch.ones_like(nn_))
    dp, dq = ((p - a) * n).sum(-1), ((q - a) * n).sum(-1)
    cross = ((dp > tol) & (dq < -tol)) | ((dp < -tol) & (dq > tol))
    den = torch.where(cross, dp - dq, torch.ones_like(dp))
    x = p + (dp / den).unsqueeze(-1) * (q - p)
    inside = torch.ones_like(cross)
    for u, w in ((a, b), (b, c), (c, a)):
        inside = inside & ((torch.linalg.cross(w - u, x - u, dim=-1) * n).sum(-1) >= 0)
    return ok & cross & inside


def triangles_intersect(A: Tensor, B: Tensor, tol: Optional[float] = None) -> Tensor:
    r"""Whether triangles ``A`` and ``B`` cross each other, batched.

    Two non-coplanar triangles intersect exactly when an edge of one pierces the other (the ends of their
    segment of intersection lie on edges), so the test is 6 edge–triangle piercings. An edge counts only
    when both its ends are farther than ``tol`` from the plane, so touching (a shared vertex, a vertex on
    the other triangle, coplanar overlap) is not an intersection; that is a distance-0 contact.

    Args:
        A, B: ``(P, 3, 3)`` triangles.
        tol: plane tolerance (a length); default ``64 · eps(dtype) · max |coordinate|``.

    Returns:
        ``(P,)`` bool.

    Example:
        >>> import torch, torchsurf as ts
        >>> A = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]])
        >>> B = torch.tensor([[[0.2, 0.2, -1.0], [0.2, 0.2, 1.0], [0.3, 0.6, 1.0]]])
        >>> ts.mesh.triangles_intersect(A, B), ts.mesh.triangles_intersect(A, B + 2.0)
        (tensor([True]), tensor([False]))
    """
    if A.dim() != 3 or A.shape[1:] != (3, 3) or B.shape != A.shape:
        raise ValueError(f"A and B must both have shape (P, 3, 3), got {tuple(A.shape)} and {tuple(B.shape)}")
    if tol is None:
        scale = torch.maximum(A.detach().abs().amax(), B.detach().abs().amax()) if A.numel() else A.new_ones(())
        tol_t = 64 * torch.finfo(A.dtype).eps * scale.clamp_min(1.0)
    else:
        tol_t = torch.as_tensor(float(tol), dtype=A.dtype, device=A.device)
    hit = torch.zeros(A.shape[0], dtype=torch.bool, device=A.device)
    for X, Y in ((A, B), (B, A)):
        for k in range(3):
            hit = hit | _pierces(X[:, k], X[:, (k + 1) % 3], Y, tol_t)
    return hit


# ------------------------------------------------------------------------------------ broad phase
def _near_face_pairs(v: Tensor, f: Tensor, delta: float, chunk: int = 1 << 22) -> Tensor:
    """Pairs ``(M, 2)`` ``i < j`` of faces whose bounding spheres are closer than ``delta``.

    Faces of ordinary size (bounding radius ``R <= 4 · median R``) go through the uniform grid of
    :mod:`torchsurf.geometry.neighbors`, over face centroids with per-face radius ``R_j + max R + delta`` (a
    superset), then the exact sphere test ``|c_i − c_j| < R_i + R_j + delta``. The few large faces (the
    stretched triangles of a tearing neck) would make every grid cell as large as they are, so they are tested
    against every face directly, in blocks of ``chunk`` pairs.
    """
    from ..geometry.neighbors import UniformGrid

    tri = v[f]  # (F, 3, 3)
    c = tri.mean(1)
    R = torch.linalg.vector_norm(tri - c[:, None], dim=-1).amax(1)
    F, dev = f.shape[0], v.device
    large = R > 4 * R.median()
    small = torch.nonzero(~large).flatten()
    out = []
    if small.numel():
        cs, Rs = c[small], R[small]
        idx, mask = UniformGrid(cs, Rs + Rs.max() + delta).query(cs)
        i = torch.arange(small.numel(), device=dev).unsqueeze(1).expand_as(idx)
        keep = mask & (idx > i)
        i, j = i[keep], idx[keep]
        near = torch.linalg.vector_norm(cs[i] - cs[j], dim=-1) < Rs[i] + Rs[j] + delta
        out.append(torch.stack([small[i[near]], small[j[near]]], 1))
    big = torch.nonzero(large).flatten()
    rows = max(1, chunk // max(F, 1))
    for s in range(0, big.numel(), rows):  # large faces against all faces
        bi = big[s:s + rows]
        near = torch.cdist(c[bi], c) < R[bi, None] + R[None, :] + delta  # (b, F)
        near &= ~(large[None, :] & (torch.arange(F, device=dev)[None, :] <= bi[:, None]))  # large pairs once
        near[torch.arange(bi.numel(), device=dev), bi] = False
        ii, jj = torch.nonzero(near, as_tuple=True)
        p = torch.stack([bi[ii], jj], 1)
        out.append(torch.stack([p.amin(1), p.amax(1)], 1))
    return torch.cat(out) if out else torch.zeros(0, 2, dtype=torch.long, device=dev)


def _ring_neighbours(f: Tensor, V: int, pairs: Tensor, rings: int) -> Tensor:
    """``(M,)`` bool: face pairs whose vertex sets are within ``rings − 1`` edges of each other (``rings = 1``:
    they share a vertex). The set reached from each face is a sorted list of keys ``face · V + vertex``,
    grown ``rings − 1`` times through the vertex adjacency (a CSR edge list and ``repeat_interleave``); then
    the other face's three vertices are looked up by binary search."""
    if rings == 0 or pairs.shape[0] == 0:
        return torch.zeros(pairs.shape[0], dtype=torch.bool, device=f.device)
    F, dev = f.shape[0], f.device
    keys = torch.unique(torch.arange(F, device=dev).repeat_interleave(3) * V + f.reshape(-1))
    if rings > 1:
        e = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]])
        src, dst = torch.cat([e[:, 0], e[:, 1]]), torch.cat([e[:, 1], e[:, 0]])
        order = torch.argsort(src * V + dst)
        src, dst = src[order], dst[order]
        deg = torch.bincount(src, minlength=V)
        start = deg.cumsum(0) - deg
        for _ in range(rings - 1):
            face, vert = torch.div(keys, V, rounding_mode="floor"), keys % V
            n = deg[vert]
            rep = torch.repeat_interleave(torch.arange(keys.numel(), device=dev), n)
            slot = start[vert][rep] + torch.arange(rep.numel(), device=dev) - (n.cumsum(0) - n)[rep]
            keys = torch.unique(torch.cat([keys, face[rep] * V + dst[slot]]))
    q = pairs[:, :1] * V + f[pairs[:, 1]]  # (M, 3)
    pos = torch.searchsorted(keys, q).clamp_max(keys.numel() - 1)
    return (keys[pos] == q).any(-1)


# -------------------------------------------------------------------------------------- detection
def _cluster_count(v: Tensor, f: Tensor, pairs: Tensor, radius: float) -> int:
    if pairs.shape[0] == 0:
        return 0
    from ..geometry.neighbors import radius_candidates

    faces_ev = torch.unique(pairs.reshape(-1))
    c = v[f[faces_ev]].mean(1)
    idx, mask = radius_candidates(c, c, radius)
    n = faces_ev.numel()
    ii = torch.arange(n, device=v.device).unsqueeze(1).expand_as(idx)[mask]
    jj = idx[mask]
    loc = torch.searchsorted(faces_ev, pairs)  # pairs in local indices
    a = torch.cat([ii, loc[:, 0]]).cpu().numpy()
    b = torch.cat([jj, loc[:, 1]]).cpu().numpy()
    return int(_components_np(n, a, b)[0])


def _region_bounds(v: Tensor, field: Field, t: Tensor, bounds: Optional[Tensor], h: float) -> Tensor:
    """A cube ``(2, 3)`` (isotropic cells) holding ``bounds`` (given, from the field, or the mesh's box
    enlarged by 10 % of its extent plus two cells on every side)."""
    if bounds is None:
        bounds = field_bounds(field, t)
    if bounds is None:
        lo, hi = v.detach().amin(0), v.detach().amax(0)
        pad = 0.1 * (hi - lo).max() + 2 * h
        bounds = torch.stack([lo - pad, hi + pad])
    bounds = check_tensor(bounds, "bounds")
    if bounds.shape != (2, 3):
        raise ValueError(f"bounds must have shape (2, 3), got {tuple(bounds.shape)}")
    bounds = bounds.detach().to(dtype=v.dtype, device=v.device)
    mid, side = bounds.mean(0), (bounds[1] - bounds[0]).max()
    return torch.stack([mid - side / 2, mid + side / 2])


def _field_mesh(v: Tensor, f: Tensor, field: Field, t: Tensor, bounds: Optional[Tensor], resolution: Optional[int],
                max_resolution: int, project_iterations: int) -> Tuple[Optional[Tuple[Tensor, Tensor]], Tensor, float]:
    """``(mesh, box, cell)``: the field's :func:`from_field` mesh of the cube ``box`` ``(2, 3)`` at the matching
    resolution (cells of side ``cell``), or ``None`` for the mesh when the zero set does not cross the box."""
    d = field_dim(field)
    if d is not None and d != 3:
        raise ValueError(f"field must be a 3D field for a triangle mesh, got dim={d}")
    h = float(_edge_lengths(v.detach(), f).median()) / _EDGE_PER_CELL
    box = _region_bounds(v, field, t, bounds, h)
    if resolution is None:
        resolution = int(min(max(math.ceil(float(box[1, 0] - box[0, 0]) / h), 4), max_resolution))
    cell = float(box[1, 0] - box[0, 0]) / resolution
    try:
        nv, nf = from_field(field, t, resolution=resolution, bounds=box, project_iterations=project_iterations,
                            dtype=v.dtype, device=v.device)
    except ValueError as err:
        if "no zero crossing" in str(err):
            return None, box, cell
        raise
    return (nv.detach().to(v.dtype), nf), box, cell


def _detect(vertices, faces, field, t, contact_tolerance, rings, opposing_normals, check_field, cluster_radius,
            bounds, resolution, max_resolution, project_iterations, pair_chunk):
    v, f = _check_mesh(vertices, faces)
    contact_tolerance = _check_positive(contact_tolerance, "contact_tolerance", allow_zero=True)
    rings = _check_int(rings, "rings", 0)
    cluster_radius = _check_positive(cluster_radius, "cluster_radius")
    max_resolution = _check_int(max_resolution, "max_resolution", 4)
    pair_chunk = _check_int(pair_chunk, "pair_chunk", 1)
    if resolution is not None:
        resolution = _check_int(resolution, "resolution", 2)
    project_iterations = _check_int(project_iterations, "project_iterations", 0)
    if field is not None and not callable(field):
        raise TypeError(f"field must be a callable f(x, t) or None, got {type(field).__name__}")
    if check_field and field is not None and t is None:
        raise ValueError("t is required with a field (check_field=True)")
    long = dict(dtype=torch.long, device=v.device)
    with torch.no_grad():
        v = v.detach()
        V, F = v.shape[0], f.shape[0]
        ell = float(_mean_edge_length(v, f))
        delta = contact_tolerance * ell
        pairs = _near_face_pairs(v, f, delta)
        pairs = pairs[~_ring_neighbours(f, V, pairs, rings)]
        hit_l, con_l, dist_l = [], [], []
        normals = torch.linalg.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]], dim=-1)
        for s in range(0, pairs.shape[0], pair_chunk):
            p = pairs[s:s + pair_chunk]
            A, B = v[f[p[:, 0]]], v[f[p[:, 1]]]
            hit = triangles_intersect(A, B)
            d = triangle_distance(A, B)
            con = ~hit & (d < delta)
            if opposing_normals:
                con = con & ((normals[p[:, 0]] * normals[p[:, 1]]).sum(-1) < 0)
            hit_l.append(p[hit])
            con_l.append(p[con])
            dist_l.append(d[con])
        inter = torch.cat(hit_l) if hit_l else torch.zeros(0, 2, **long)
        contact = torch.cat(con_l) if con_l else torch.zeros(0, 2, **long)
        cdist = torch.cat(dist_l) if dist_l else torch.zeros(0, dtype=v.dtype, device=v.device)
        event_faces = torch.zeros(F, dtype=torch.bool, device=v.device)
        all_pairs = torch.cat([inter, contact])
        event_faces[all_pairs.reshape(-1)] = True
        clusters = _cluster_count(v, f, all_pairs, cluster_radius * ell)
        mesh_c, _ = connected_components(f, V)
        mesh_chi = euler_characteristic(f)
        field_c = field_chi = None
        fmesh = None
        if check_field and field is not None:
            tt = as_time(t, v)
            fmesh = _field_mesh(v, f, field, tt, bounds, resolution, max_resolution, project_iterations)
            if fmesh[0] is None:
                field_c = field_chi = 0
            else:
                field_c, field_chi = connected_components(fmesh[0][1])[0], euler_characteristic(fmesh[0][1])
        events = clusters
        if field_c is not None:
            events = max(events, abs(field_c - mesh_c), (abs(field_chi - mesh_chi) + 1) // 2)
    report = TopologyReport(inter, contact, cdist, event_faces, mesh_c, mesh_chi, field_c, field_chi, int(events),
                            bool(events > 0))
    return report, fmesh


_DETECT_DOC_ARGS = """
        contact_tolerance: near-contact distance in mean edge lengths (default 0.25; 0 reports intersections
            only).
        rings: face pairs within this many rings are neighbours, never events (1: sharing a vertex;
            default 2: also one edge apart).
        opposing_normals: a near contact must face the other way, ``n_i · n_j < 0`` (default True; needs a
            consistently oriented mesh).
        check_field: compare components and Euler characteristic with the field's marching-cubes mesh
            (needs ``field`` and ``t``; default True).
        cluster_radius: event faces closer than this many mean edge lengths are one event (default 3).
        bounds: ``(2, 3)`` box holding the zero set for the field check; default the blob field's own
            (:func:`~torchsurf.mesh.field_bounds`), else the mesh's box enlarged by 10 % plus two cells. It
            is widened to a cube, so the cells are cubes.
        resolution: marching-cubes cells per axis; default ``side / (median edge / 1.02)``, at least 4.
        max_resolution: cap of the automatic resolution (default 192).
        project_iterations: eq-11 iterations applied to the field's mesh (default 5).
        pair_chunk: candidate pairs per batch of the narrow phase (memory bound, default 65536)."""


def detect_topology_events(vertices: Tensor, faces: Tensor, field: Optional[Field] = None,
                           t: Union[Tensor, float, None] = None, contact_tolerance: float = 0.25, rings: int = 2,
                           opposing_normals: bool = True, check_field: bool = True, cluster_radius: float = 3.0,
                           bounds: Optional[Tensor] = None, resolution: Optional[int] = None,
                           max_resolution: int = 192, project_iterations: int = 5,
                           pair_chunk: int = 1 << 16) -> TopologyReport:
    r"""Detect that a triangle mesh no longer matches the topology of the zero set (see the module doc).

    Args:
        vertices: ``(V, 3)`` floating, finite.
        faces: ``(F, 3)`` integer, edge-manifold (:func:`~torchsurf.mesh.validate_faces`).
        field: optional field ``f(x, t)`` for the component / Euler check (b).
        t: time of ``field`` (float or 0-dim tensor); required with a field.
    """ + _DETECT_DOC_ARGS + r"""

    Returns:
        a :class:`TopologyReport`. No gradient flows (the detection is a decision).

    Raises:
        ValueError: bad shapes, non-manifold or out-of-range faces, non-finite vertices, bad options, a
            field that is not 3D, a field without ``t``.
        TypeError: non-tensor or non-floating vertices, non-integer faces, a field that is not callable.

    Example:
        >>> import torch, torchsurf as ts
        >>> v, f = ts.icosphere(2, dtype=torch.float64)
        >>> two = torch.cat([v, v + torch.tensor([1.5, 0.0, 0.0], dtype=torch.float64)])
        >>> ff = torch.cat([f, f + v.shape[0]])
        >>> r = ts.mesh.detect_topology_events(two, ff)
        >>> r.changed, r.events, r.mesh_components, r.intersecting_pairs.shape[0] > 0
        (True, 1, 2, True)
    """
    return _detect(vertices, faces, field, t, contact_tolerance, rings, opposing_normals, check_field,
                   cluster_radius, bounds, resolution, max_resolution, project_iterations, pair_chunk)[0]


class TopologyEventDetector(nn.Module):
    r"""Module form of :func:`detect_topology_events`: ``TopologyEventDetector(...)(vertices, faces, field, t)``.

    Example:
        >>> import torch, torchsurf as ts
        >>> v, f = ts.icosphere(2)
        >>> ts.mesh.TopologyEventDetector()(v, f).changed
        False
    """

    def __init__(self, contact_tolerance: float = 0.25, rings: int = 2, opposing_normals: bool = True,
                 check_field: bool = True, cluster_radius: float = 3.0, bounds: Optional[Tensor] = None,
                 resolution: Optional[int] = None, max_resolution: int = 192, project_iterations: int = 5,
                 pair_chunk: int = 1 << 16) -> None:
        super().__init__()
        self.options = dict(contact_tolerance=contact_tolerance, rings=rings, opposing_normals=opposing_normals,
                            check_field=check_field, cluster_radius=cluster_radius, bounds=bounds,
                            resolution=resolution, max_resolution=max_resolution,
                            project_iterations=project_iterations, pair_chunk=pair_chunk)
        _check_positive(contact_tolerance, "contact_tolerance", allow_zero=True)
        _check_int(rings, "rings", 0)

    def forward(self, vertices: Tensor, faces: Tensor, field: Optional[Field] = None,
                t: Union[Tensor, float, None] = None) -> TopologyReport:
        return detect_topology_events(vertices, faces, field, t, **self.options)

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v!r}" for k, v in self.options.items() if k != "bounds")


# ----------------------------------------------------------------------------- attribute transfer
def _as_dict(attributes: Attributes, V: int) -> Tuple[Dict[str, Tensor], str]:
    if attributes is None:
        return {}, "none"
    if isinstance(attributes, Tensor):
        attributes = {"": attributes}
        kind = "tensor"
    elif isinstance(attributes, dict):
        kind = "dict"
    else:
        raise TypeError(f"attributes must be a dict of tensors, a tensor or None, got {type(attributes).__name__}")
    for k, a in attributes.items():
        name = "attributes" if kind == "tensor" else f"attributes[{k!r}]"
        if not isinstance(a, Tensor):
            raise TypeError(f"{name} must be a torch.Tensor, got {type(a).__name__}")
        if a.dim() < 1 or a.shape[0] != V:
            raise ValueError(f"{name} must have shape (V, ...) with V = {V}, got {tuple(a.shape)}")
    return dict(attributes), kind


def _from_dict(out: Dict[str, Tensor], kind: str) -> Attributes:
    return None if kind == "none" else out[""] if kind == "tensor" else out


def transfer_attributes(old_vertices: Tensor, old_faces: Tensor, attributes: Attributes, new_vertices: Tensor,
                        chunk_size: int = 512, search: str = "auto") -> Attributes:
    r"""Per-vertex attributes of an old mesh at new vertices: barycentric interpolation at the closest point.

    Each new vertex ``x'`` takes ``Σ_j w_j a[faces[k, j]]``, where face ``k`` holds the closest point of the old
    mesh to ``x'`` and ``w`` are its barycentric weights (:func:`torchsurf.losses.closest_point_on_mesh`:
    exact point-to-triangle distances, with a uniform-grid broad phase by default, so the work is about
    ``O((V' + F) · K)`` for new vertices near the old surface instead of ``O(V' · F)``).
    Floating attributes are interpolated (differentiable with respect to the attributes and the old
    vertices); integer or bool attributes (labels) take the value of the corner with the largest weight.

    Args:
        old_vertices: ``(V, 3)`` floating.
        old_faces: ``(F, 3)`` integer triangles.
        attributes: ``dict[str, (V, ...)]``, one ``(V, ...)`` tensor, or ``None``.
        new_vertices: ``(V', 3)``, same dtype and device as ``old_vertices``.
        chunk_size: block side of the closest-point search.
        search: ``"auto"`` (default), ``"grid"`` or ``"brute"``, as :func:`~torchsurf.losses.closest_point_on_mesh`
            (the same closest faces, so the same output).

    Returns:
        the same kind as ``attributes``: ``dict[str, (V', ...)]``, a ``(V', ...)`` tensor, or ``None``. Each
        output keeps its input's dtype.

    Raises:
        ValueError: bad shapes, attributes whose first dimension is not ``V``, mismatched dtype/device.
        TypeError: non-tensor inputs, attributes that are not a dict/tensor/None.

    Example:
        >>> import torch, torchsurf as ts
        >>> v, f = ts.icosphere(1, dtype=torch.float64)
        >>> w, _ = ts.icosphere(2, dtype=torch.float64)
        >>> out = ts.mesh.transfer_attributes(v, f, {"X": 2 * v + 1}, w)
        >>> q, _, _ = ts.losses.closest_point_on_mesh(w, v, f)
        >>> bool(torch.allclose(out["X"], 2 * q + 1))  # a linear attribute: exact at the closest point
        True
    """
    from ..losses.surface import _check_search, closest_point_on_mesh

    _check_search(search)
    v, f = _check_mesh(old_vertices, old_faces)
    nv = validate_vertices(new_vertices, "new_vertices")
    if nv.shape[-1] != 3:
        raise ValueError(f"new_vertices must have shape (V', 3), got {tuple(nv.shape)}")
    if nv.dtype != v.dtype or nv.device != v.device:
        raise ValueError(f"new_vertices must have the dtype and device of old_vertices ({v.dtype}/{v.device}), "
                         f"got {nv.dtype}/{nv.device}")
    attrs, kind = _as_dict(attributes, v.shape[0])
    if not attrs:
        return _from_dict({}, kind)
    _, _, idx, w = closest_point_on_mesh(nv.detach(), v, f, chunk_size=chunk_size, return_weights=True,
                                        search=search)
    corners = f[idx]  # (V', 3)
    best = corners.gather(1, w.detach().argmax(-1, keepdim=True))[:, 0]
    out = {}
    for k, a in attrs.items():
        a = a.to(device=v.device)
        if a.is_floating_point() or a.is_complex():
            ww = w.to(a.dtype).reshape(w.shape + (1,) * (a.dim() - 1))
            out[k] = (ww * a[corners]).sum(1)
        else:
            out[k] = a[best]
    return _from_dict(out, kind)


class AttributeTransfer(nn.Module):
    r"""Module form of :func:`transfer_attributes`: ``AttributeTransfer()(old_vertices, old_faces, attributes,
    new_vertices)``.

    Example:
        >>> import torch, torchsurf as ts
        >>> v, f = ts.icosphere(1)
        >>> ts.mesh.AttributeTransfer()(v, f, v[:, :1], v[:5]).shape
        torch.Size([5, 1])
    """

    def __init__(self, chunk_size: int = 512, search: str = "auto") -> None:
        from ..losses.surface import _check_search

        super().__init__()
        if isinstance(chunk_size, bool) or not isinstance(chunk_size, int) or chunk_size < 1:
            raise ValueError(f"chunk_size must be a positive int, got {chunk_size!r}")
        self.chunk_size = chunk_size
        self.search = _check_search(search)

    def forward(self, old_vertices: Tensor, old_faces: Tensor, attributes: Attributes, new_vertices: Tensor) -> Attributes:
        return transfer_attributes(old_vertices, old_faces, attributes, new_vertices, self.chunk_size, self.search)

    def extra_repr(self) -> str:
        return f"chunk_size={self.chunk_size}, search={self.search!r}"


# -------------------------------------------------------------------------------------------- repair
REPAIR_MODES = ("global", "local")


def _boundary_loops(faces: np.ndarray) -> Optional[list]:
    """Boundary loops of an oriented triangle mesh, each a vertex sequence along its faces' directed boundary
    edges; ``None`` when a boundary vertex starts two boundary edges (the loops are ambiguous)."""
    if faces.shape[0] == 0:
        return []
    e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
    N = int(faces.max()) + 1
    b = e[~np.isin(e[:, 1] * N + e[:, 0], e[:, 0] * N + e[:, 1])]
    if b.shape[0] == 0:
        return []
    if np.unique(b[:, 0]).size != b.shape[0]:
        return None
    nxt = dict(zip(b[:, 0].tolist(), b[:, 1].tolist()))
    loops, seen = [], set()
    for start in b[:, 0].tolist():  # O(boundary length), once per repair
        if start in seen:
            continue
        loop, x = [], start
        while x not in seen:
            seen.add(x)
            loop.append(x)
            x = nxt.get(x)
            if x is None:
                return None
        if x != start:
            return None
        loops.append(np.asarray(loop, dtype=np.int64))
    return loops


def _without_bowties(faces: Tensor, rounds: int = 4) -> Optional[Tensor]:
    """``faces`` less the faces around vertices where the boundary touches itself (a vertex that starts two
    boundary edges), repeated until there is none; ``None`` if some remain after ``rounds``."""
    for _ in range(rounds + 1):
        if faces.shape[0] == 0:
            return faces
        e = faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2)
        N = int(faces.max()) + 1
        b = e[~torch.isin(e[:, 1] * N + e[:, 0], e[:, 0] * N + e[:, 1])]
        starts = torch.bincount(b[:, 0], minlength=N)
        bad = starts > 1
        if not bool(bad.any()):
            return faces
        faces = faces[~bad[faces].any(1)]
    return None


def _zipper(A: np.ndarray, B: np.ndarray, pos: np.ndarray) -> np.ndarray:
    """Triangles ``(m + n, 3)`` bridging loop ``A`` (the kept mesh's boundary, in its faces' direction) and
    loop ``B`` (the patch's, same direction): ``B`` is walked backwards from its vertex nearest ``A[0]`` and
    each step adds the triangle whose new edge is shorter, so every bridge edge is used by two faces in
    opposite directions (a consistently oriented strip)."""
    m, n = A.shape[0], B.shape[0]
    k = int(np.argmin(((pos[B] - pos[A[0]]) ** 2).sum(1)))
    B = B[(k - np.arange(n)) % n]
    tris, i, j = [], 0, 0
    while i < m or j < n:  # O(m + n) per loop
        a0, a1, b0, b1 = A[i % m], A[(i + 1) % m], B[j % n], B[(j + 1) % n]
        if j == n or (i < m and ((pos[a1] - pos[b0]) ** 2).sum() <= ((pos[a0] - pos[b1]) ** 2).sum()):
            tris.append((a1, a0, b0))
            i += 1
        else:
            tris.append((b0, b1, a0))
            j += 1
    return np.asarray(tris, dtype=np.int64).reshape(-1, 3)


def _local_repair(v: Tensor, f: Tensor, attributes: Attributes, report: TopologyReport,
                  fmesh: Tuple[Tensor, Tensor], box: Tensor, cell: float, margin: int, chunk_size: int):
    """Replace the mesh only around the events (after Wojtan et al. 2009): ``(vertices, faces, attributes)``,
    or ``None`` when the events cannot be localised or the stitched mesh fails its checks (then the caller
    repairs the whole mesh).

    The events are where the two meshes disagree: event faces of the detection (a), and old or field-mesh
    points (vertices and face centroids) farther than half a cell from the other mesh. Their cells, dilated by
    ``margin`` cells, are the region. Old faces touching the region are removed; field-mesh faces inside the
    region eroded by one cell are inserted; faces around a vertex where either boundary touches itself are
    dropped; each boundary loop of the kept old mesh is zipped to the nearest loop of the inserted patch. The
    result must be edge-manifold and have the field mesh's components and Euler characteristic; otherwise the
    region is dilated by one more cell, up to ``margin + 3``. Kept vertices and their attributes are unchanged;
    the patch's attributes are transferred.
    """
    from ..losses.surface import point_to_mesh_distance

    nv_f, nf_f = fmesh
    vd = v.detach()
    with torch.no_grad():
        tau = 0.5 * cell
        old_pts = torch.cat([vd, vd[f].mean(1)])
        new_pts = torch.cat([nv_f, nv_f[nf_f].mean(1)])
        d_old = point_to_mesh_distance(old_pts, nv_f, nf_f, reduction="none", chunk_size=chunk_size)
        d_new = point_to_mesh_distance(new_pts, vd, f, reduction="none", chunk_size=chunk_size)
        pts = torch.cat([old_pts[d_old > tau], new_pts[d_new > tau], vd[f[report.event_faces]].reshape(-1, 3)])
        if pts.shape[0] == 0:
            return None
        origin = box[0] - 2 * cell
        n = int(math.ceil(float(box[1, 0] - box[0, 0]) / cell)) + 5

        def cells(x):
            i = torch.floor((x - origin) / cell).long()
            return i, ((i >= 0) & (i < n)).all(1)

        def lookup(x, grid):
            i, ok = cells(x)
            out = torch.zeros(x.shape[0], dtype=torch.bool, device=x.device)
            i = i.clamp(0, n - 1)
            out[ok] = grid[i[ok, 0], i[ok, 1], i[ok, 2]]
            return out

        occ = torch.zeros(n, n, n, dtype=vd.dtype, device=vd.device)
        i, ok = cells(pts)
        occ[i[ok, 0], i[ok, 1], i[ok, 2]] = 1
        target = (connected_components(nf_f)[0], euler_characteristic(nf_f))
        pool = torch.nn.functional.max_pool3d
        for m in range(margin, margin + 4):  # a wider region where the loops do not pair up
            region = pool(occ[None, None], 2 * m + 1, stride=1, padding=m)[0, 0] > 0
            inner = ~(pool((~region).to(vd.dtype)[None, None], 3, stride=1, padding=1)[0, 0] > 0)
            fo = _without_bowties(f[~lookup(vd, region)[f].any(1)])
            fp = _without_bowties(nf_f[lookup(nv_f, inner)[nf_f].all(1)])
            if fo is None or fp is None:
                continue
            used_o, fo = torch.unique(fo, return_inverse=True)
            used_p, fp = torch.unique(fp, return_inverse=True)
            fp = fp + used_o.numel()
            pos = torch.cat([vd[used_o], nv_f[used_p]])
            pos_np = pos.cpu().numpy()
            lo, lp = _boundary_loops(fo.cpu().numpy()), _boundary_loops(fp.cpu().numpy())
            if lo is None or lp is None or len(lo) != len(lp):
                continue
            strips, taken = [], set()
            for A in lo:  # pair each kept loop with the patch loop closest to it (one-to-one)
                dist = [float(np.sqrt(((pos_np[B][:, None] - pos_np[A][None]) ** 2).sum(-1)).min(0).mean()) for B in lp]
                taken.add(int(np.argmin(dist)))
                strips.append(_zipper(A, lp[int(np.argmin(dist))], pos_np))
            if len(taken) != len(lp):
                continue
            strip = torch.as_tensor(np.concatenate(strips) if strips else np.zeros((0, 3), np.int64), device=f.device)
            faces_new = torch.cat([fo, fp, strip])
            try:
                validate_faces(faces_new, pos.shape[0], "faces")
            except ValueError:
                continue
            if (connected_components(faces_new)[0], euler_characteristic(faces_new)) == target:
                break
        else:
            return None
    attrs, kind = _as_dict(attributes, v.shape[0])
    moved = transfer_attributes(v, f, {k: a for k, a in attrs.items()}, nv_f[used_p], chunk_size) if attrs else {}
    out = {k: torch.cat([a[used_o.to(a.device)], moved[k]]) for k, a in attrs.items()}
    vert_new = torch.cat([v[used_o], nv_f[used_p].to(v.dtype)])
    return vert_new, faces_new, _from_dict(out, kind)


def repair_topology(vertices: Tensor, faces: Tensor, field: Field, t: Union[Tensor, float], attributes: Attributes = None,
                    force: bool = False, contact_tolerance: float = 0.25, rings: int = 2, opposing_normals: bool = True,
                    check_field: bool = True, cluster_radius: float = 3.0, bounds: Optional[Tensor] = None,
                    resolution: Optional[int] = None, max_resolution: int = 192, project_iterations: int = 5,
                    pair_chunk: int = 1 << 16, chunk_size: int = 512, mode: str = "global", margin: int = 2):
    r"""Detect topology events and, where there are any, replace the mesh by the field's (Müller 2009), whole
    or around the events (Wojtan et al. 2009).

    When :func:`detect_topology_events` reports an event (or ``force``), the mesh becomes the field's
    :func:`~torchsurf.mesh.from_field` mesh at the resolution matching the current (median) edge length (the
    one the detection's field check extracted, reused), and the attributes are carried over by
    :func:`transfer_attributes`. Otherwise the inputs are returned as they are (the same objects).

    Args:
        vertices: ``(V, 3)`` floating. faces: ``(F, 3)`` integer. field: the field ``f(x, t)``. t: time.
        attributes: ``dict[str, (V, ...)]``, one ``(V, ...)`` tensor, or ``None``.
        force: re-extract even without an event.
        chunk_size: block side of the attribute transfer's closest-point search.
        mode: ``"global"`` (default): the whole mesh becomes the field's. ``"local"``: only the cells around
            the events are replaced and stitched to the rest, which keeps every vertex (and its attributes)
            away from the events; where the events cannot be localised or the stitched mesh is not
            edge-manifold with the field mesh's components and Euler characteristic, it falls back to
            ``"global"``. The event region is the cells holding event faces and the points of either mesh
            farther than half a cell from the other, dilated by ``margin`` cells (up to 3 more where the
            stitching fails); it costs two exact point-to-mesh distance passes more than ``"global"``.
        margin: cells added around the event cells in ``"local"`` mode (default 2).
    """ + _DETECT_DOC_ARGS + r"""

    Returns:
        ``(vertices, faces, attributes, events)``: ``(V', 3)``, ``(F', 3)`` long, the same kind as the
        input ``attributes`` with first dimension ``V'``, and the ``int`` number of events. Re-extracted
        vertices carry no gradient (vertices kept by ``mode="local"`` keep theirs); transferred floating
        attributes are differentiable with respect to the old attributes and vertices.

    Raises:
        ValueError / TypeError: as :func:`detect_topology_events` and :func:`transfer_attributes`; a
            ``ValueError`` when a repair is needed and the zero set is empty in the region.

    Example:
        >>> import torch, torchsurf as ts
        >>> field = ts.BlobField(torch.tensor([[-0.3, 0.0, 0.0], [0.3, 0.0, 0.0]], dtype=torch.float64), radii=1.0)
        >>> a, fa = ts.icosphere(2, radius=0.45, dtype=torch.float64)  # two separate spheres: the field has one
        >>> v = torch.cat([a - torch.tensor([0.4, 0, 0], dtype=a.dtype), a + torch.tensor([0.4, 0, 0], dtype=a.dtype)])
        >>> f = torch.cat([fa, fa + a.shape[0]])
        >>> v2, f2, attrs, events = ts.mesh.repair_topology(v, f, field, 0.0, {"X": v})
        >>> events >= 1, ts.mesh.connected_components(f2)[0], attrs["X"].shape == v2.shape
        (True, 1, True)
    """
    return _repair(vertices, faces, field, t, attributes, force, contact_tolerance, rings, opposing_normals,
                   check_field, cluster_radius, bounds, resolution, max_resolution, project_iterations, pair_chunk,
                   chunk_size, mode, margin)[:4]


def _repair(vertices, faces, field, t, attributes, force, contact_tolerance, rings, opposing_normals, check_field,
            cluster_radius, bounds, resolution, max_resolution, project_iterations, pair_chunk, chunk_size, mode,
            margin):
    """:func:`repair_topology` plus the repair done: ``"none"``, ``"global"`` or ``"local"``."""
    if field is None or not callable(field):
        raise TypeError(f"field must be a callable f(x, t), got {type(field).__name__}")
    if mode not in REPAIR_MODES:
        raise ValueError(f"mode must be one of {REPAIR_MODES}, got {mode!r}")
    margin = _check_int(margin, "margin", 1)
    _as_dict(attributes, validate_vertices(vertices, "vertices").shape[0])  # check before the expensive part
    report, fmesh = _detect(vertices, faces, field, t, contact_tolerance, rings, opposing_normals, check_field,
                            cluster_radius, bounds, resolution, max_resolution, project_iterations, pair_chunk)
    if not (report.changed or force):
        return vertices, faces, attributes, report.events, "none"
    if fmesh is None:  # check_field=False: extract now
        fmesh = _field_mesh(vertices.detach(), faces.long(), field, as_time(t, vertices), bounds, resolution,
                            max_resolution, project_iterations)
    if fmesh[0] is None:
        raise ValueError(f"the zero set of the field does not cross the region at t={float(t)}: nothing to "
                         "re-extract (pass bounds holding the zero set)")
    if mode == "local":
        out = _local_repair(vertices, faces.to(vertices.device).long(), attributes, report, *fmesh, margin,
                            chunk_size)
        if out is not None:
            return out + (report.events, "local")
    nv, nf = fmesh[0]
    new_attrs = transfer_attributes(vertices, faces, attributes, nv, chunk_size)
    return nv, nf, new_attrs, report.events, "global"


class TopologyRepair(nn.Module):
    r"""Module form of :func:`repair_topology`: ``(vertices, faces, field, t, attributes) -> (vertices, faces,
    attributes, events)``, with the same options.

    After each call, :attr:`last_repair` says what was done: ``"none"`` (no event), ``"global"`` or
    ``"local"`` (``mode="local"`` falls back to ``"global"`` where the stitching fails its checks).

    Example:
        >>> import torch, torchsurf as ts
        >>> field = ts.BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0)
        >>> v, f = ts.from_field(field, 0.0, resolution=12)
        >>> v2, f2, a2, events = ts.mesh.TopologyRepair()(v, f, field, 0.0, {"X": v})
        >>> events, v2 is v
        (0, True)
    """

    def __init__(self, force: bool = False, contact_tolerance: float = 0.25, rings: int = 2,
                 opposing_normals: bool = True, check_field: bool = True, cluster_radius: float = 3.0,
                 bounds: Optional[Tensor] = None, resolution: Optional[int] = None, max_resolution: int = 192,
                 project_iterations: int = 5, pair_chunk: int = 1 << 16, chunk_size: int = 512,
                 mode: str = "global", margin: int = 2) -> None:
        super().__init__()
        _check_positive(contact_tolerance, "contact_tolerance", allow_zero=True)
        _check_int(rings, "rings", 0)
        _check_int(margin, "margin", 1)
        if mode not in REPAIR_MODES:
            raise ValueError(f"mode must be one of {REPAIR_MODES}, got {mode!r}")
        self.options = dict(force=bool(force), contact_tolerance=contact_tolerance, rings=rings,
                            opposing_normals=opposing_normals, check_field=check_field,
                            cluster_radius=cluster_radius, bounds=bounds, resolution=resolution,
                            max_resolution=max_resolution, project_iterations=project_iterations,
                            pair_chunk=pair_chunk, chunk_size=chunk_size, mode=mode, margin=margin)
        self.last_repair: Optional[str] = None

    def forward(self, vertices: Tensor, faces: Tensor, field: Field, t: Union[Tensor, float],
                attributes: Attributes = None):
        o = self.options
        *out, self.last_repair = _repair(vertices, faces, field, t, attributes, o["force"], o["contact_tolerance"],
                                         o["rings"], o["opposing_normals"], o["check_field"], o["cluster_radius"],
                                         o["bounds"], o["resolution"], o["max_resolution"],
                                         o["project_iterations"], o["pair_chunk"], o["chunk_size"], o["mode"],
                                         o["margin"])
        return tuple(out)

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v!r}" for k, v in self.options.items() if k != "bounds")
