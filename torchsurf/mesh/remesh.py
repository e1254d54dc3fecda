r"""Isotropic remeshing of triangle meshes (3D) and polylines (2D) that keeps the mesh on a zero set.

One iteration (Botsch & Kobbelt 2004, with guards and batched, conflict-free passes):

1. **split** every edge longer than ``hi · L`` at its midpoint;
2. **collapse** every edge shorter than ``lo · L`` into its midpoint (``collapse="midpoint"``) or into one
   endpoint, which keeps its position and attributes exactly (``"half_edge"``, ``"half_edge_first"``);
3. **flip** edges that raise the smallest angle of their two triangles (``flip="delaunay"``, Lawson's
   max-min-angle form of the Delaunay criterion) or bring valences closer to 6 (``flip="valence"``);
4. **tangential relaxation** of every vertex towards the area-weighted centroid of its one-ring;

and after every change the moved or new vertices go back onto ``field(·, t) = 0`` by the eq-11 iteration
(:func:`~torchsurf.mesh.project`) when a field is given. 2D polylines get splits and collapses only.

Every pass picks a *conflict-free* set of operations with tensor ops, no Python loop over edges, vertices
or faces: candidates are ranked by priority (longest edge first for splits, shortest first for collapses,
largest gain first for flips), every face (segment) or vertex an operation touches keeps the highest rank
that claims it (``scatter_reduce(amax)``), and an operation runs only if it holds all its claims. The
globally best candidate always runs, so each pass makes progress; a few passes per stage run in a Python
loop. Splits claim their two faces, collapses the faces around both endpoints (so the link condition and
every guard, evaluated on the current mesh, stay valid while the others run), flips the four vertices of
their quad.

Guards (a rejected operation is counted in ``info``): with a field, a split is rejected when the projected
midpoint's outward normal ``−∇f`` disagrees with a face (segment) on the edge, i.e. the chord is long enough
to be projected onto another part of the surface (the mesh's orientation relative to ``f`` is read once per
call from the vertex normals). A collapse must satisfy the link condition (the two
endpoints share exactly the two opposite vertices), keep every valence at least 3, not turn a face's
normal by more than ``max_normal_change`` from the area-weighted normal of the old star, not create a face
with a smallest angle below ``min(sliver_angle, the old star's smallest angle)``, not create an edge longer
than ``hi · L`` and not change the enclosed volume (2D: area) by more than ``max_volume_change`` times the
volume at the start of the call. A flip must not create an existing edge, must keep its endpoints'
valence at least 3 (2 on a boundary), and passes the same normal, sliver and volume guards. With
``material="X"`` (an attribute holding each vertex's material start position), a collapse or flip also may
not create an edge whose endpoints lie further apart in ``X`` than ``material_stretch · hi · L`` (``L`` the
call's target, not an adaptive one; a flip
may where the edge it replaces was longer there): where the material is compressed, joining points that
were far apart on it loses the material between them, and when it expands again no vertex is left there
(``docs/deforming.md``, the Enright sheet). Boundary
edges (open meshes) are never collapsed or flipped, and boundary vertices (also the ends of open
polylines) never move: they are not collapsed or relaxed. The volume
guard is only active on closed meshes.

Attributes (``attributes=``, e.g. the material start position ``X`` of a tracked surface) are interpolated
at every new or moved vertex: a split's at the edge midpoint (``split_attributes="midpoint"``) or in the
old face at the projected position (``"projected"``), a relaxed vertex's in the old face that holds its
tangential step, a midpoint collapse's as the average of both endpoints. ``interpolation="linear"`` uses
those weights; ``"gradient"`` adds a correction from per-vertex tangential gradients (quadratic fit over
the one-ring) that follows the projection off the chord; ``"jacobian"`` the same correction from a Jacobian
the caller carries as another attribute (``jacobians={"X": "J"}``, e.g. ``∂X/∂x`` advanced by the tracker's
``material_jacobian``), so no fit on the mesh is involved. Measurements on the Enright test:
``docs/deforming.md`` (``benchmarks/remesh_attributes.py``).

Differentiability: the connectivity decisions are made on detached values; new positions (midpoints, then
eq-11 projection; relaxation steps) and interpolated attributes are differentiable functions of the old
positions, the old attributes and the field's parameters.
"""
from __future__ import annotations

import math
from typing import Dict, NamedTuple, Optional, Tuple

import torch
from torch import Tensor, nn
from torch.func import grad, jacfwd, vmap

from .._checks import as_time, check_tensor, strict_options
from ..fields.base import Field, check_field_time, field_dim
from ..geometry.curvature import gaussian_curvature, mean_curvature, curve_curvature
from ..geometry.jet import _auto_backend, jet as surface_jet
from .projection import field_value_and_grad, project
from .topology import validate_faces, validate_vertices

__all__ = ["remesh", "Remesher", "RemeshResult", "FLIP_CRITERIA", "RELAX_MODES", "COLLAPSE_MODES", "SPLIT_ATTRIBUTES",
           "INTERPOLATIONS", "CURVATURES"]

#: Flip criteria accepted by ``flip=`` (``None`` disables flips).
FLIP_CRITERIA = ("delaunay", "valence")
#: Which vertices tangential relaxation moves (``relax=``): every one, those whose star an operation of
#: this call changed, or those and their one-ring neighbours.
RELAX_MODES = ("all", "touched", "touched_ring", "poor")
#: How a collapse places the merged vertex (``collapse=``): at the projected edge midpoint with averaged
#: attributes, at one endpoint, whose position and attributes are kept exactly (half-edge collapse), or
#: half-edge where the guards allow it and the midpoint where only the midpoint passes them.
COLLAPSE_MODES = ("midpoint", "half_edge", "half_edge_first")
#: Where a split interpolates the new vertex's attributes (``split_attributes=``): at the chord midpoint
#: (the average of the endpoints), or at the projected midpoint, barycentric in the old face that holds it.
SPLIT_ATTRIBUTES = ("midpoint", "projected")
#: How attributes are interpolated at a new or moved vertex (``interpolation=``): linearly (weights of the
#: edge or face), or with a gradient correction that follows the vertex's projection off the chord.
#: "jacobian": the correction uses a carried Jacobian attribute (``jacobians=``) instead of a one-ring fit.
INTERPOLATIONS = ("linear", "gradient", "jacobian")
_ORIENT_SAMPLE = 512  # vertices whose field gradient decides a call's orientation sign (_Ctx.orient)
_RELAX_ANGLE = math.radians(30.0)  # relax='touched': corners of triangles with a smaller angle are relaxed too


class RemeshResult(NamedTuple):
    """Output of :func:`remesh`.

    Attributes:
        vertices: ``(V', D)``, dtype and device of the input vertices, differentiable.
        faces: ``(F', 3)`` long triangles or ``(E', 2)`` long segments, consistently oriented like the input.
        attributes: ``dict[str, (V', ...)]``, every input attribute interpolated onto the new vertices.
        info: counts and measures (Python numbers): ``splits``, ``collapses``, ``flips`` (operations done),
            ``splits_rejected``, ``collapses_rejected``, ``flips_rejected`` (guard rejections summed over passes: a candidate
            rejected in several passes counts each time), ``iterations`` (rounds run: ``repair_angle`` may add
            some), ``vertices_before``,
            ``vertices_after``, ``faces_before``, ``faces_after``, ``target_length`` (the base ``L``),
            ``volume_before``, ``volume_after`` (enclosed volume, 2D area; ``nan`` for open meshes) and
            ``volume_change`` (relative).
    """

    vertices: Tensor
    faces: Tensor
    attributes: Dict[str, Tensor]
    info: Dict[str, float]


# ----------------------------------------------------------------------------------------------- helpers
def _edge_keys(a: Tensor, b: Tensor, V: int) -> Tensor:
    return torch.minimum(a, b) * V + torch.maximum(a, b)


def _expand(rowptr: Tensor, order: Tensor, rows: Tensor) -> Tuple[Tensor, Tensor]:
    """CSR expansion: for each ``rows[i]`` every item of that row. Returns ``(i, item)`` pairs."""
    start = rowptr[rows]
    count = rowptr[rows + 1] - start
    i = torch.repeat_interleave(torch.arange(rows.shape[0], device=rows.device), count)
    offset = torch.arange(i.shape[0], device=rows.device) - torch.repeat_interleave(torch.cumsum(count, 0) - count, count)
    return i, order[start[i] + offset]


def _csr(keys: Tensor, n: int) -> Tuple[Tensor, Tensor]:
    order = torch.argsort(keys, stable=True)
    counts = torch.bincount(keys, minlength=n)
    rowptr = torch.zeros(n + 1, dtype=torch.long, device=keys.device)
    rowptr[1:] = torch.cumsum(counts, 0)
    return rowptr, order


def _rank(priority: Tensor) -> Tensor:
    """Unique integer ranks, highest priority → highest rank (ties broken by index, deterministic)."""
    order = torch.argsort(priority, stable=True)
    r = torch.empty_like(order)
    r[order] = torch.arange(order.shape[0], device=order.device)
    return r


def _claim(owner_ids: Tensor, op_ids: Tensor, rank: Tensor, n_owner: int) -> Tensor:
    """True for the operations that hold every claim ``(op_ids[k] claims owner_ids[k])``."""
    best = torch.full((n_owner,), -1, dtype=torch.long, device=rank.device)
    best = best.scatter_reduce(0, owner_ids, rank[op_ids], reduce="amax", include_self=True)
    lost = best[owner_ids] != rank[op_ids]
    bad = torch.zeros(rank.shape[0], dtype=torch.bool, device=rank.device)
    bad = bad.index_put((op_ids,), lost, accumulate=True)
    return ~bad


def _tri_normal(p0: Tensor, p1: Tensor, p2: Tensor) -> Tensor:
    return torch.linalg.cross(p1 - p0, p2 - p0, dim=-1)


def _tri_min_angle(p0: Tensor, p1: Tensor, p2: Tensor) -> Tensor:
    """Smallest interior angle (radians): the one opposite the shortest side ``a``, from the two others
    ``b, c`` as ``atan2(2·area, (b² + c² − a²)/2)`` (no per-corner trigonometry)."""
    l = torch.stack([_sq(p1 - p0), _sq(p2 - p1), _sq(p0 - p2)], -1)
    a2 = l.min(-1).values
    two_area = torch.linalg.vector_norm(torch.linalg.cross(p1 - p0, p2 - p0, dim=-1), dim=-1)
    return torch.atan2(two_area, 0.5 * (l.sum(-1) - 2.0 * a2))


def _sq(v: Tensor) -> Tensor:
    return v[..., 0] * v[..., 0] + v[..., 1] * v[..., 1] + v[..., 2] * v[..., 2]


def _dot3(u: Tensor, v: Tensor) -> Tensor:
    return u[..., 0] * v[..., 0] + u[..., 1] * v[..., 1] + u[..., 2] * v[..., 2]


def _seg_normal(a: Tensor, b: Tensor) -> Tensor:
    """Normal of segments ``a → b`` ``(N, 2)``: the direction turned clockwise (the right-hand side)."""
    d = b - a
    return torch.stack([d[:, 1], -d[:, 0]], 1)


def _dot2(u: Tensor, v: Tensor) -> Tensor:
    return u[:, 0] * v[:, 0] + u[:, 1] * v[:, 1]


def _signed_volume(x: Tensor, faces: Tensor, origin: Tensor) -> Tensor:
    p = x[faces] - origin
    if faces.shape[1] == 3:
        return torch.linalg.det(p).sum() / 6.0
    return 0.5 * (p[:, 0, 0] * p[:, 1, 1] - p[:, 0, 1] * p[:, 1, 0]).sum()


def _tet(p0: Tensor, p1: Tensor, p2: Tensor) -> Tensor:
    return (p0 * torch.linalg.cross(p1, p2, dim=-1)).sum(-1) / 6.0


def _cross2(p: Tensor, q: Tensor) -> Tensor:
    return 0.5 * (p[..., 0] * q[..., 1] - p[..., 1] * q[..., 0])


class _HalfEdges:
    """Half-edges of an oriented triangle mesh: ``h = 3 f + k`` runs ``faces[f, k] → faces[f, k+1]``."""

    def __init__(self, faces: Tensor, V: int) -> None:
        F = faces.shape[0]
        self.src = faces.reshape(-1)
        self.dst = faces.roll(-1, dims=1).reshape(-1)
        self.opp = faces.roll(1, dims=1).reshape(-1)
        self.face = torch.arange(F, device=faces.device).repeat_interleave(3)
        keys = _edge_keys(self.src, self.dst, V)
        self.keys, self.eid = torch.unique(keys, sorted=True, return_inverse=True)
        E = self.keys.shape[0]
        self.edges = torch.stack([self.keys // V, self.keys % V], dim=1)
        h = torch.arange(3 * F, device=faces.device)
        fwd = self.src < self.dst
        # an edge of a manifold, consistently oriented mesh has at most one half-edge each way: the largest of
        # its half-edges' ids, -1 for the other direction, is that half-edge (a scatter instead of two
        # boolean selections and index_puts; built many times a remesh call)
        none = torch.full((E,), -1, dtype=torch.long, device=faces.device)
        self.h0 = none.scatter_reduce(0, self.eid, torch.where(fwd, h, -1), "amax")
        self.h1 = none.scatter_reduce(0, self.eid, torch.where(fwd, -1, h), "amax")
        self.interior = (self.h0 >= 0) & (self.h1 >= 0)
        self.boundary_vertex = torch.zeros(V, dtype=torch.bool, device=faces.device)
        be = self.edges[~self.interior]
        self.boundary_vertex[be.reshape(-1)] = True
        self.valence = torch.bincount(self.edges.reshape(-1), minlength=V)
        self.V = V

    def has_edge(self, a: Tensor, b: Tensor) -> Tensor:
        return _lookup(self.keys, _edge_keys(a, b, self.V))[0]


def _lookup(sorted_keys: Tensor, k: Tensor) -> Tuple[Tensor, Tensor]:
    """``(found, pos)``: whether each of ``k`` is in ``sorted_keys`` (ascending, possibly empty), and where."""
    if sorted_keys.numel() == 0:
        return torch.zeros_like(k, dtype=torch.bool), torch.zeros_like(k)
    pos = torch.searchsorted(sorted_keys, k).clamp(max=sorted_keys.shape[0] - 1)
    return sorted_keys[pos] == k, pos


def _touched(rows: Tensor) -> Tensor:
    """Internal state rows ``(N, 2)`` (target length, touched flag) or ``(N, 2 + C)`` (also the cached
    curvature input, :data:`CURVATURES`) of new or merged vertices: touched, and their cache stale (NaN)."""
    out = rows.clone()
    out[:, 1] = 1.0
    out[:, 2:] = math.nan
    return out


def _interp(attrs: Dict[str, Tensor], idx: Tensor, w: Tensor) -> Dict[str, Tensor]:
    """``Σ_k w[:, k] · A[idx[:, k]]`` for every attribute: ``idx``, ``w`` ``(N, K)``."""
    out = {}
    for name, a in attrs.items():
        ww = w.to(a.dtype).reshape(w.shape + (1,) * (a.dim() - 1))
        out[name] = (a[idx] * ww).sum(1)
    return out


def _vertex_normals(x: Tensor, faces: Tensor, ctx) -> Tensor:
    """Unit normals ``(V, 3)``: the field's gradient when there is a field, else area-weighted face normals."""
    if ctx.field is not None:
        g = field_value_and_grad(ctx.field, x, ctx.t)[1]
    else:
        p = x[faces]
        fn = _tri_normal(p[:, 0], p[:, 1], p[:, 2])
        g = torch.zeros_like(x).index_add(0, faces.reshape(-1), fn.repeat_interleave(3, 0))
    return g / torch.linalg.vector_norm(g, dim=-1, keepdim=True).clamp_min(ctx.tiny)


def _attr_gradients(x: Tensor, faces: Tensor, attrs: Dict[str, Tensor], ctx, nrm: Optional[Tensor] = None):
    """Tangential gradients ``(V, C, 3)`` of every attribute (flattened to ``C`` channels): the linear part
    of the least-squares fit ``A_j − A_i ≈ g·(u, v) + ½ (u, v) H (u, v)ᵀ`` over the one-ring, ``(u, v)`` the
    neighbour's coordinates in the tangent plane at ``i`` (so ``G_i n_i = 0``)."""
    V = x.shape[0]
    if nrm is None:
        nrm = _vertex_normals(x, faces, ctx)
    e = ctx.half_edges(faces, V).edges
    i, j = torch.cat([e[:, 0], e[:, 1]]), torch.cat([e[:, 1], e[:, 0]])
    d = x[j] - x[i]
    # a tangent frame (t1, t2) at every vertex: coordinates (u, v) of the neighbours in the tangent plane
    ref = torch.where((nrm[:, :1].abs() < 0.9), torch.tensor([1.0, 0.0, 0.0], dtype=x.dtype, device=x.device),
                      torch.tensor([0.0, 1.0, 0.0], dtype=x.dtype, device=x.device))
    t1 = torch.linalg.cross(nrm, ref, dim=-1)
    t1 = t1 / torch.linalg.vector_norm(t1, dim=-1, keepdim=True).clamp_min(ctx.tiny)
    t2 = torch.linalg.cross(nrm, t1, dim=-1)
    u, w = (d * t1[i]).sum(-1), (d * t2[i]).sum(-1)
    # least-squares fit of A_j − A_i by a quadratic in (u, v): the gradient is then O(h²), not O(h), off on
    # irregular rings; the quadratic terms get a small ridge so valence 3-4 rings fall back to linear
    r = torch.stack([u, w, 0.5 * u * u, u * w, 0.5 * w * w], 1)
    M = torch.zeros(V, 5, 5, dtype=x.dtype, device=x.device).index_add(0, i, r[:, :, None] * r[:, None, :])
    s_lin = (M[:, 0, 0] + M[:, 1, 1]).clamp_min(ctx.tiny)
    s_quad = (M[:, 2, 2] + M[:, 3, 3] + M[:, 4, 4]).clamp_min(ctx.tiny)
    ridge = torch.stack([1e-9 * s_lin, 1e-9 * s_lin, 1e-3 * s_quad, 1e-3 * s_quad, 1e-3 * s_quad], 1)
    M = M + torch.diag_embed(ridge)
    out = {}
    for name, a in attrs.items():
        a2 = a.reshape(V, -1)
        R = torch.zeros(V, 5, a2.shape[1], dtype=x.dtype, device=x.device).index_add(
            0, i, r[:, :, None] * (a2[j] - a2[i]).to(x.dtype)[:, None, :])
        c = torch.linalg.solve(M, R)  # (V, 5, C)
        G = c[:, 0, :, None] * t1[:, None, :] + c[:, 1, :, None] * t2[:, None, :]  # (V, C, 3)
        out[name] = G.to(a.dtype)
    return out


def _grads(x: Tensor, faces: Tensor, attrs: Dict[str, Tensor], ctx, nrm: Optional[Tensor] = None):
    """The gradients ``{name: (V, C, D)}`` of the interpolation correction, or ``None`` (``"linear"``): fitted
    on the one-ring (``"gradient"``) or read from the attributes ``jacobians`` names (``"jacobian"``)."""
    if not attrs or ctx.interpolation == "linear":
        return None
    if ctx.interpolation == "gradient":
        return _attr_gradients(x, faces, attrs, ctx, nrm)
    V, D = x.shape
    return _Carried({name: attrs[jac].reshape(V, -1, D) for name, jac in ctx.jacobians.items()})


class _Carried(dict):
    """Gradients read from carried Jacobian attributes (``interpolation="jacobian"``): full ``∂A/∂x``, not
    tangential fits, so :func:`_interp_at` applies them to the whole offset off the chord, unlimited."""


def _interp_at(attrs: Dict[str, Tensor], grads, idx: Tensor, w: Tensor, q: Tensor, x: Tensor) -> Dict[str, Tensor]:
    """:func:`_interp`, plus with ``grads`` (``interpolation="gradient"``) the correction
    ``½ Σ_k w_k G_k (q − x_k)``: exact for quadratic attributes in the plane (the Hermite midpoint on an
    edge) when the gradients are, so an attribute follows the projection of ``q`` off the chord.

    With carried Jacobians (``interpolation="jacobian"``, :class:`_Carried`) the correction is
    ``½ Σ_k w_k G_k (m − x_k) + Ḡ (q − m)``, ``m = Σ_k w_k x_k``, ``Ḡ = Σ_k w_k G_k``: exact for attributes
    linear in space, and for quadratic ones up to ``½ (q − m)ᵀ H (q − m)`` (Taylor at ``m``: the first term
    is the quadratic part, the second the offset of ``q`` off the chord, which for a tangential fit is
    nearly zero and is halved above, but for ``∂X/∂x`` of a material position is the larger part: per split
    on the Enright sheet at T/4, about 40x less error with it in full, ``docs/deforming.md``)."""
    out = _interp(attrs, idx, w)
    if grads is None:
        return out
    carried = isinstance(grads, _Carried)
    if carried:
        m = (x[idx] * w[..., None].to(x.dtype)).sum(1)  # (N, 3)
        dm = m[:, None, :] - x[idx]
    else:
        dq = q[:, None, :] - x[idx]  # (N, K, 3)
    for name, a in out.items():
        if name not in grads:  # interpolation="jacobian": only the attributes named in jacobians
            continue
        G = grads[name][idx]  # (N, K, C, 3)
        if carried:
            wG = w.to(G.dtype)
            corr = 0.5 * torch.einsum("nkcd,nkd,nk->nc", G, dm.to(G.dtype), wG) \
                + torch.einsum("nkcd,nd,nk->nc", G, (q - m).to(G.dtype), wG)
            out[name] = a + corr.reshape(a.shape).to(a.dtype)
            continue
        corr = 0.5 * torch.einsum("nkcd,nkd,nk->nc", G, dq.to(G.dtype), w.to(G.dtype))
        # Limiter: |correction| ≤ half the corners' spread around the linear value (norm over the channels).
        # A smooth attribute's correction is O(h²) (a sphere's sagitta: h/8R of the spread), far below; where
        # the one-ring fit extrapolates (a sheet curved at the edge length) it was measured up to 4 sphere
        # diameters off without this.
        corners = attrs[name][idx].reshape(idx.shape[0], idx.shape[1], corr.shape[-1]).to(corr.dtype)  # (N, K, C)
        spread = torch.linalg.vector_norm(corners - a.reshape(corr.shape)[:, None, :], dim=-1).amax(1)  # (N,)
        size = torch.linalg.vector_norm(corr, dim=-1)
        scale = torch.where(size > 0.5 * spread, 0.5 * spread / size.clamp_min(torch.finfo(corr.dtype).tiny),
                            torch.ones_like(size))
        out[name] = a + (corr * scale[:, None]).reshape(a.shape)
    return out


def _to_surface(attrs: Dict[str, Tensor], ctx, rows: Optional[Tensor] = None) -> Dict[str, Tensor]:
    """Project the ``surface_attributes`` among ``attrs`` (points on ``f(·, t_a) = 0``, such as a material
    start position) back onto their zero set after an interpolation (eq 11, ``project_iterations`` steps);
    ``rows``: only these rows (the others were not interpolated and stay bit for bit)."""
    if not ctx.surface or not attrs:
        return attrs
    out = dict(attrs)
    for name, ta in ctx.surface.items():
        if name not in out:
            continue
        a = out[name]
        if a.shape[0] == 0:
            continue
        if rows is None:
            out[name] = project(ctx.field, a, ta.to(a.dtype), iterations=ctx.project_iterations, check=False)
        elif rows.numel():
            out[name] = a.index_copy(0, rows, project(ctx.field, a[rows], ta.to(a.dtype),
                                                      iterations=ctx.project_iterations, check=False))
    return out


def _bary(q: Tensor, p0: Tensor, p1: Tensor, p2: Tensor, tiny: float) -> Tensor:
    """Barycentric coordinates ``(N, 3)`` of the orthogonal projection of ``q`` onto the plane of the
    triangles ``(p0, p1, p2)`` (least squares; unclamped, so negative outside)."""
    e0, e1, r = p1 - p0, p2 - p0, q - p0
    d00, d01, d11 = (e0 * e0).sum(-1), (e0 * e1).sum(-1), (e1 * e1).sum(-1)
    d20, d21 = (r * e0).sum(-1), (r * e1).sum(-1)
    den = d00 * d11 - d01 * d01
    den = torch.where(den.abs() > tiny, den, torch.ones_like(den))
    w1 = (d11 * d20 - d01 * d21) / den
    w2 = (d00 * d21 - d01 * d20) / den
    return torch.stack([1 - w1 - w2, w1, w2], 1)


def _append(x: Tensor, attrs: Dict[str, Tensor], xn: Tensor, an: Dict[str, Tensor]):
    return torch.cat([x, xn]), {k: torch.cat([v, an[k]]) for k, v in attrs.items()}


def _assign(x: Tensor, attrs: Dict[str, Tensor], idx: Tensor, xn: Tensor, an: Dict[str, Tensor]):
    return x.index_copy(0, idx, xn), {k: v.index_copy(0, idx, an[k]) for k, v in attrs.items()}


def _compact(x: Tensor, faces: Tensor, attrs: Dict[str, Tensor], alive: Tensor):
    new = torch.cumsum(alive.long(), 0) - 1
    return x[alive], new[faces], {k: v[alive] for k, v in attrs.items()}


# ------------------------------------------------------------------------------------------ the context
class _Ctx:
    """Options and the field projection shared by the passes of one call."""

    def __init__(self, field, t, lo, hi, project_iterations, sliver_angle, max_normal_change, max_volume_change,
                 volume_ref, closed, origin, dtype):
        self.field, self.t, self.lo, self.hi = field, t, lo, hi
        self.project_iterations = project_iterations
        self.sliver = math.radians(sliver_angle)
        self.cos_normal = math.cos(math.radians(max_normal_change))
        self.max_dvol = max_volume_change * abs(volume_ref) if (closed and max_volume_change is not None) else math.inf
        self.origin = origin
        self.angle_tol = 16.0 * torch.finfo(dtype).eps ** 0.5
        self.tiny = torch.finfo(dtype).tiny ** 0.5
        self.material, self.material_stretch, self.material_exempt = None, 2.0, 0.0  # remesh() sets them
        self.material_L: Optional[float] = None  # remesh() sets it: the material guard's length
        self._he = None
        self.seed = None  # remesh() sets it: the curvature cache's values from ∇f (_Curvature.from_gradient)
        self.split_memo = None  # the split stage's projected midpoints (_split_midpoints); remesh() resets it
        self.collapse_prefilter = True  # _collapse3's length pre-check (tests switch it off to compare)

    def half_edges(self, faces: Tensor, V: int) -> "_HalfEdges":
        """:class:`_HalfEdges` of ``faces``, built once per faces tensor: a pass that changes nothing returns
        its input tensor, and the next pass, the curvature and the gradation take the same connectivity
        (the passes never write into ``faces``)."""
        if self._he is None or self._he[0] is not faces or self._he[1] != V:
            self._he = (faces, V, _HalfEdges(faces, V))
        return self._he[2]

    def material_len(self, le: Tensor) -> Tensor:
        """The length the material guard scales: the call's target ``L``, not an edge's adaptive target
        (``X`` lies on the start surface, meshed at about ``L``; ``le`` ``(n,)`` the edges' targets)."""
        return le if self.material_L is None else torch.full_like(le, self.material_L)

    def outward(self, x: Tensor) -> Tensor:
        """``−∇f`` at ``x`` ``(N, D)``, times the mesh's orientation sign: the side the faces' normals
        (segments: their right-hand normals) point to. No gradient."""
        with torch.no_grad():
            g = field_value_and_grad(self.field, x.detach(), self.t)[1]  # a field's own value_and_grad if it has one
        return -self.sign * g

    def orient(self, x: Tensor, faces: Tensor, gradients: Optional[Tensor] = None) -> None:
        """Set :attr:`sign`: +1 if the face normals mostly point where ``f`` decreases (out of the positive
        inside), −1 if the mesh is oriented the other way. ``gradients`` ``(V, D)``: ``∇f`` at ``x``, if
        known (then the field is not evaluated)."""
        self.sign = 1.0
        if self.field is None:
            return
        with torch.no_grad():
            xd = x.detach()
            if faces.shape[1] == 3:
                n = _tri_normal(xd[faces[:, 0]], xd[faces[:, 1]], xd[faces[:, 2]])
            else:
                n = _seg_normal(xd[faces[:, 0]], xd[faces[:, 1]])
            nv = torch.zeros_like(xd).index_add(0, faces.reshape(-1), n.repeat_interleave(faces.shape[1], 0))
            # one sign for the whole call: the gradient at up to _ORIENT_SAMPLE vertices spread over the index
            # range decides it (on a consistently oriented mesh every vertex agrees); the field at every vertex
            # cost 0.9 s of a 2.2-3.1 s remesh call on a 12.5k-vertex Enright mesh (flow map; 512 of them: 0.1 s)
            used = torch.unique(faces)
            if used.shape[0] > _ORIENT_SAMPLE:
                used = used[torch.linspace(0, used.shape[0] - 1, _ORIENT_SAMPLE, device=used.device).long()]
            out = self.outward(xd[used]) if gradients is None else -gradients[used]  # sign is +1 here
            s = float((nv[used] * out).sum())
        self.sign = -1.0 if s < 0 else 1.0

    def needs_grad(self, x: Tensor) -> bool:
        """False when nothing can carry a gradient: then the detached projections of the guards are reused."""
        if not torch.is_grad_enabled():
            return False
        if x.requires_grad:
            return True
        if self.field is None:
            return False
        if not isinstance(self.field, nn.Module):
            return True  # a plain callable may close over tensors that require grad
        return any(p.requires_grad for p in self.field.parameters()) or any(b.requires_grad for b in self.field.buffers())

    def project(self, x: Tensor) -> Tensor:
        if self.field is None or self.project_iterations == 0 or x.shape[0] == 0:
            return x
        return project(self.field, x, self.t, iterations=self.project_iterations, check=False)


# --------------------------------------------------------------------------------------------- 3D passes
_SPLIT_BASE = 1 << 32  # edge keys of the split stage's memo: vertex ids only grow within the stage
# rows a split pass projects at least (its selected edges, then the highest-ranked other candidates): on a
# flow-map field an eq-11 step costs about as much for 20 points as for 1,000 (the RK4 steps' per-call
# overhead; docs/deforming.md, session 34), and conflicts leave candidates to the stage's next passes
_SPLIT_PROJECT_ROWS = 1024


def _split_midpoints(xd: Tensor, a: Tensor, b: Tensor, sel: Tensor, cand: Tensor, rank: Tensor, ctx) -> Tuple[Tensor, Tensor]:
    """The guard's projected midpoints ``(n, 3)`` and outward normals of the selected edges (``sel``; ``a``,
    ``b`` the edges' endpoints, ``cand`` every candidate of this pass, ``rank`` their claim ranks). A split
    stage's passes keep their vertices and ids (a split only appends), so a midpoint projected in one pass
    serves the stage's later passes (``ctx.split_memo``: sorted keys, midpoints, normals); a pass with fewer
    than ``_SPLIT_PROJECT_ROWS`` selected edges not yet projected also projects the highest-ranked other
    candidates up to that many rows. Each row is the value of its own projection, so the results are those
    of projecting the selected edges in each pass."""
    if ctx.split_memo is None:
        ctx.split_memo = (a.new_zeros(0), xd.new_zeros((0, xd.shape[1])), xd.new_zeros((0, xd.shape[1])))
    keys, xs, gs = ctx.split_memo
    ci = torch.nonzero(cand).squeeze(1)
    unknown = ~_lookup(keys, _edge_keys(a[ci], b[ci], _SPLIT_BASE))[0]
    need, other = ci[unknown & sel[ci]], ci[unknown & ~sel[ci]]
    if need.numel():
        spare = _SPLIT_PROJECT_ROWS - need.numel()
        if spare > 0 and other.numel():
            need = torch.cat([need, other[torch.argsort(rank[other], descending=True)[:spare]]])
        xn = ctx.project(0.5 * (xd[a[need]] + xd[b[need]]))
        keys, order = torch.sort(torch.cat([keys, _edge_keys(a[need], b[need], _SPLIT_BASE)]))
        xs, gs = torch.cat([xs, xn])[order], torch.cat([gs, ctx.outward(xn)])[order]
        ctx.split_memo = (keys, xs, gs)
    se = torch.nonzero(sel).squeeze(1)
    pos = _lookup(keys, _edge_keys(a[se], b[se], _SPLIT_BASE))[1]
    return xs[pos], gs[pos]


def _split3(x, faces, attrs, tgt, ctx):
    V = x.shape[0]
    he = ctx.half_edges(faces, V)
    xd = x.detach()
    a, b = he.edges[:, 0], he.edges[:, 1]
    length = torch.linalg.vector_norm(xd[b] - xd[a], dim=-1)
    le = torch.minimum(tgt[a, 0], tgt[b, 0])
    cand = length > ctx.hi * le
    if not bool(cand.any()):
        return x, faces, attrs, tgt, 0, 0
    rank = torch.full((a.shape[0],), -1, dtype=torch.long, device=x.device)
    ci = torch.nonzero(cand).squeeze(1)
    rank[ci] = _rank(length[ci] / le[ci])
    hc = cand[he.eid]  # half-edges of candidates claim their face
    ok = _claim(he.face[hc], he.eid[hc], rank, faces.shape[0])
    sel = cand & ok
    rejected = 0
    if ctx.field is not None:
        # guard: the projected midpoint's outward normal must agree with both faces of the edge (a chord
        # longer than the local feature size could otherwise be projected onto the far side of the surface)
        se = torch.nonzero(sel).squeeze(1)
        slot = torch.full_like(rank, -1)
        slot[se] = torch.arange(se.shape[0], device=x.device)
        with torch.no_grad():
            xg, g = _split_midpoints(xd, a, b, sel, cand, rank, ctx)
            hs = torch.nonzero(sel[he.eid]).squeeze(1)
            n = _tri_normal(xd[he.src[hs]], xd[he.dst[hs]], xd[he.opp[hs]])
            wrong = _dot3(n, g[slot[he.eid[hs]]]) <= 0
        bad = torch.zeros_like(sel).index_put((he.eid[hs],), wrong, accumulate=True)
        rejected = int((sel & bad).sum())
        sel = sel & ~bad
    se = torch.nonzero(sel).squeeze(1)
    ns = se.shape[0]
    newid = torch.full_like(rank, -1)
    newid[se] = V + torch.arange(ns, device=x.device)
    ea, eb = a[se], b[se]
    w = torch.full((ns, 2), 0.5, dtype=x.dtype, device=x.device)
    idx = torch.stack([ea, eb], 1)
    reuse = ctx.field is not None and not ctx.needs_grad(x)  # nothing to differentiate: the guard's values serve
    if reuse:
        xm = xg[slot[se]]  # the guard's projected midpoints (the same bits), not a second projection
    else:
        xm = ctx.project(0.5 * (x[ea] + x[eb]))
    if ctx.split == "projected" and attrs and ctx.field is not None and ctx.project_iterations:
        # attributes at the projected point: barycentric in the old face on the edge (a, b, c) or (b, a, d)
        # that holds its orthogonal projection best (clamped), instead of the chord midpoint
        h0, h1 = he.h0[se], he.h1[se]
        c, d = he.opp[h0.clamp_min(0)], he.opp[h1.clamp_min(0)]  # a boundary edge has one of the two faces
        w0 = _bary(xm, x[ea], x[eb], x[c], ctx.tiny)
        w1 = _bary(xm, x[eb], x[ea], x[d], ctx.tiny)
        s0, s1 = w0.detach().min(1).values, w1.detach().min(1).values
        use1 = ((h1 >= 0) & ((s1 > s0) | (h0 < 0)))[:, None]
        w = torch.where(use1, w1, w0).clamp_min(0)
        w = w / w.sum(1, keepdim=True).clamp_min(ctx.tiny)
        idx = torch.where(use1, torch.stack([eb, ea, d], 1), torch.stack([ea, eb, c], 1))
    grads = _grads(x, faces, attrs, ctx)
    am = _to_surface(_interp_at(attrs, grads, idx, w, xm, x), ctx)
    new = _touched(0.5 * (tgt[ea] + tgt[eb]))
    if reuse and ctx.seed is not None:  # the call caches the curvature's input (new has its columns)
        # the guard's ∇f at the new vertices (−sign · outward, the same bits): their curvature input is known
        new[:, 2:] = ctx.seed(-ctx.sign * g[slot[se]])
    tgt = torch.cat([tgt, new])
    x, attrs = _append(x, attrs, xm, am)
    # every face holds at most one selected edge: (p, q, r) with edge p→q becomes (p, m, r) and (m, q, r)
    hs = torch.nonzero(sel[he.eid]).squeeze(1)
    p, q, r, m = he.src[hs], he.dst[hs], he.opp[hs], newid[he.eid[hs]]
    faces = faces.index_copy(0, he.face[hs], torch.stack([p, m, r], 1))
    faces = torch.cat([faces, torch.stack([m, q, r], 1)])
    tgt[torch.cat([p, q, r]), 1] = 1.0  # their stars changed
    return x, faces, attrs, tgt, ns, rejected


def _collapse3(x, faces, attrs, tgt, ctx):
    V, F = x.shape[0], faces.shape[0]
    he = ctx.half_edges(faces, V)
    xd = x.detach()
    a, b = he.edges[:, 0], he.edges[:, 1]
    length = torch.linalg.vector_norm(xd[b] - xd[a], dim=-1)
    le = torch.minimum(tgt[a, 0], tgt[b, 0])
    cand = (length < ctx.lo * le) & he.interior & ~he.boundary_vertex[a] & ~he.boundary_vertex[b]
    # the previous pass's rejections (ctx.collapse_memo: their edge keys, and the vertices whose star that pass
    # changed): every input of an edge's guards lies in the faces around its endpoints, so an edge rejected
    # then whose endpoints share no face with a changed vertex is rejected again without evaluating it (on the
    # Enright sheet with chord targets ~17,000 edges a pass, nearly all too long after the collapse)
    skipped = torch.zeros_like(cand)
    memo = getattr(ctx, "collapse_memo", None)
    if memo is not None:
        keys_rej, dirty = memo
        near = torch.zeros(V, dtype=torch.bool, device=x.device)
        near[faces[dirty[faces].any(1)].reshape(-1)] = True
        skipped = cand & _lookup(keys_rej, he.keys)[0] & ~near[a] & ~near[b]
        cand = cand & ~skipped
    n_skipped = int(skipped.sum())
    ci = torch.nonzero(cand).squeeze(1)
    if ci.numel() == 0:
        return x, faces, attrs, tgt, 0, n_skipped
    a, b, le, ln = a[ci], b[ci], le[ci], length[ci]
    c, d = he.opp[he.h0[ci]], he.opp[he.h1[ci]]
    n_edges = ci.shape[0]
    half = ctx.collapse != "midpoint"
    k_ops = 1
    if half:
        # both half-edges a → b and b → a are candidates (the first endpoint is kept, the second removed);
        # every guard runs on both and each edge keeps the one allowed orientation with the smaller volume
        # change; "half_edge_first" adds the midpoint collapse as a third candidate, taken only when
        # neither half-edge passes
        k_ops = 3 if ctx.collapse == "half_edge_first" else 2
        a, b = torch.cat([a, b, a][:k_ops]), torch.cat([b, a, b][:k_ops])
        c, d, le, ln = (torch.cat([z] * k_ops) for z in (c, d, le, ln))
    n_all = a.shape[0]
    und = he.edges
    rowptr, order = _csr(torch.cat([und[:, 0], und[:, 1]]), V)
    nbr = torch.cat([und[:, 1], und[:, 0]])
    rows = None  # the orientations the guards evaluate (None: all n_all)
    if half and ctx.collapse_prefilter:
        # a half-edge collapse b → a joins a to every neighbour of b: when one of those edges is longer than
        # the largest bound, the length guard rejects it (or, failing the link condition, that guard does), so
        # it is rejected here without the star's faces (on the Enright sheet with chord targets most of the
        # ~17,000 candidates a pass); the bound has a relative slack, so a tie is left to the full guard
        nh = 2 * n_edges
        bmax = ctx.poor_hi if ctx.poor_angle > 0 else ctx.hi
        i, item = _expand(rowptr, order, b[:nh])
        nb = nbr[item]
        far = (nb != a[i]) & (_sq(xd[nb] - xd[a[i]]) > (1.0 + 1e-9) * (bmax * le[i]) ** 2)
        live = torch.ones(n_all, dtype=torch.bool, device=x.device)
        live[:nh] = ~torch.zeros(nh, dtype=torch.bool, device=x.device).index_put((i,), far, accumulate=True)
        if not bool(live.all()):
            rows = torch.nonzero(live).squeeze(1)
            a_all, b_all, le_all = a, b, le
            a, b, c, d, le = a[rows], b[rows], c[rows], d[rows], le[rows]
    n = a.shape[0]
    ok = (he.valence[c] > 3) & (he.valence[d] > 3) & (c != d)
    # link condition: the endpoints' one-rings share exactly the two opposite vertices
    i, item = _expand(rowptr, order, a)
    common = torch.zeros(n, dtype=torch.long, device=x.device).index_add(0, i, he.has_edge(nbr[item], b[i]).long())
    ok &= common == 2
    row_id = torch.arange(n, device=x.device) if rows is None else rows  # each evaluated row's orientation
    with torch.no_grad():
        if not half:
            m = ctx.project(0.5 * (xd[a] + xd[b]))
        elif k_ops == 2:
            m = xd[a]
        else:  # the midpoint rows (never rejected above) in their order: the same projection batch
            mr = row_id >= 2 * n_edges
            m = xd[a].index_put((mr,), ctx.project(0.5 * (xd[a[mr]] + xd[b[mr]])))
    # the star of the edge: faces around a and around b (the two faces on the edge appear twice)
    frow, forder = _csr(faces.reshape(-1), V)
    ia, ca = _expand(frow, forder, a)
    ib, cb = _expand(frow, forder, b)
    op = torch.cat([ia, ib])
    fc = torch.cat([ca, cb]) // 3
    fv = faces[fc]  # (S, 3)
    on_a, on_b = fv == a[op][:, None], fv == b[op][:, None]
    removed = on_a.any(1) & on_b.any(1)
    first = torch.cat([torch.ones_like(ia, dtype=torch.bool), torch.zeros_like(ib, dtype=torch.bool)])
    # per-face quantities of the current mesh, computed once and gathered per (operation, face) pair
    o = ctx.origin
    pf = xd[faces]
    fn_all = _tri_normal(pf[:, 0], pf[:, 1], pf[:, 2])
    fang_all = _tri_min_angle(pf[:, 0], pf[:, 1], pf[:, 2])
    fvol_all = _tet(pf[:, 0] - o, pf[:, 1] - o, pf[:, 2] - o)
    n_ref = torch.zeros(n, 3, dtype=x.dtype, device=x.device).index_add(0, op, fn_all[fc])
    n_ref = n_ref / torch.linalg.vector_norm(n_ref, dim=-1, keepdim=True).clamp_min(ctx.tiny)
    old_min = torch.full((n,), math.pi, dtype=x.dtype, device=x.device).scatter_reduce(0, op, fang_all[fc], "amin")
    # the faces that stay, with a or b moved to m
    keep = ~removed
    kop, kfc = op[keep], fc[keep]
    new = torch.where((on_a | on_b)[keep][..., None], m[kop][:, None, :], pf[kfc])
    n_new = _tri_normal(new[:, 0], new[:, 1], new[:, 2])
    nn_ = torch.linalg.vector_norm(n_new, dim=-1)
    cos = _dot3(n_new, n_ref[kop]) / nn_.clamp_min(ctx.tiny)
    bad_face = (cos < ctx.cos_normal) | (nn_ <= ctx.tiny)
    ang_new = _tri_min_angle(new[:, 0], new[:, 1], new[:, 2])
    new_min = torch.full((n,), math.pi, dtype=x.dtype, device=x.device).scatter_reduce(0, kop, ang_new, "amin")
    e_new = torch.stack([_sq(new[:, 1] - new[:, 0]), _sq(new[:, 2] - new[:, 1]), _sq(new[:, 0] - new[:, 2])], -1)
    e_new = e_new.max(-1).values.sqrt()
    # a collapse whose star already holds an angle below poor_collapse_angle (a needle) may make edges up to
    # poor_collapse_hi · L: a needle whose short edge no split touches is otherwise kept by this bound alone
    # (measured on the Enright sheet, docs/deforming.md); the next split pass halves the longer edges
    bound = torch.where(old_min < ctx.poor_angle, torch.full_like(old_min, ctx.poor_hi), torch.full_like(old_min, ctx.hi))
    long_new = torch.zeros(n, dtype=torch.bool, device=x.device).index_put((kop,), e_new > bound[kop] * le[kop],
                                                                           accumulate=True)
    if ctx.material is not None:
        # material guard: the new edges, measured between the endpoints' material positions (the merged
        # vertex: the kept endpoint's, or the endpoints' average for a midpoint collapse)
        XA = attrs[ctx.material].detach().flatten(1)
        mid_op = (row_id >= 2 * n_edges) if k_ops == 3 else torch.full((n,), not half, device=x.device)
        Xm = torch.where(mid_op[:, None], 0.5 * (XA[a] + XA[b]), XA[a])
        Xn = torch.where((on_a | on_b)[keep][..., None], Xm[kop][:, None, :], XA[faces[kfc]])
        m_new = torch.linalg.vector_norm(Xn - Xn.roll(1, dims=1), dim=-1).max(-1).values
        long_mat = torch.zeros(n, dtype=torch.bool, device=x.device).index_put(
            (kop,), m_new > ctx.material_stretch * ctx.hi * ctx.material_len(le[kop]), accumulate=True)
        long_new |= long_mat & ~(old_min < ctx.material_exempt)  # a star that is already poor is exempt
    dvol = torch.zeros(n, dtype=x.dtype, device=x.device).index_add(
        0, kop, _tet(new[:, 0] - o, new[:, 1] - o, new[:, 2] - o) - fvol_all[kfc])
    gone = removed & first
    dvol = dvol.index_add(0, op[gone], -fvol_all[fc[gone]])
    badn = torch.zeros(n, dtype=torch.bool, device=x.device).index_put((kop,), bad_face, accumulate=True)
    ok &= ~badn & ~long_new & (new_min >= torch.minimum(old_min, torch.full_like(old_min, ctx.sliver)))
    ok &= dvol.abs() <= ctx.max_dvol
    if rows is not None:  # back to every orientation: the ones rejected before the star are not ok
        n = n_all
        ok = torch.zeros(n, dtype=torch.bool, device=x.device).index_put((rows,), ok)
        dvol = torch.zeros(n, dtype=x.dtype, device=x.device).index_put((rows,), dvol)
        m = torch.zeros(n, 3, dtype=x.dtype, device=x.device).index_put((rows,), m)
        op = rows[op]
        a, b, le = a_all, b_all, le_all
    if half:
        # keep the endpoint whose removal changes the enclosed volume least (ties: the smaller index a of
        # the edge is kept); an edge is rejected only when neither orientation passes the guards
        o1, o2 = ok[:n_edges], ok[n_edges:2 * n_edges]
        second = o2 & (~o1 | (dvol[n_edges:2 * n_edges].abs() < dvol[:n_edges].abs()))
        parts = [o1 & ~second, second]
        if k_ops == 3:
            parts.append(ok[2 * n_edges:] & ~(o1 | o2))
        ok = torch.cat(parts)
        rej_edge = ~ok.reshape(k_ops, n_edges).any(0)
    else:
        rej_edge = ~ok
    rejected = int(rej_edge.sum()) + n_skipped
    oi = torch.nonzero(ok).squeeze(1)
    if oi.numel() == 0:
        return x, faces, attrs, tgt, 0, rejected
    rank = torch.full((n,), -1, dtype=torch.long, device=x.device)
    rank[oi] = _rank(-(ln[oi] / le[oi]))
    claim_ops = ok[op]
    sel_ok = _claim(fc[claim_ops], op[claim_ops], rank, F)
    sel = torch.nonzero(ok & sel_ok).squeeze(1)
    sa, sb = a[sel], b[sel]
    # half-edge collapses: the kept vertex a keeps its position and attributes exactly
    mid = sel >= 2 * n_edges if k_ops == 3 else torch.full_like(sel, not half, dtype=torch.bool)
    hs_, ms_ = sel[~mid], sel[mid]
    tgt = tgt.index_copy(0, a[hs_], _touched(tgt[a[hs_]]))
    if ms_.numel():
        ma, mb = a[ms_], b[ms_]
        w = torch.full((ms_.shape[0], 2), 0.5, dtype=x.dtype, device=x.device)
        xm = m[ms_] if not ctx.needs_grad(x) else ctx.project(0.5 * (x[ma] + x[mb]))
        grads = _grads(x, faces, attrs, ctx)
        am = _to_surface(_interp_at(attrs, grads, torch.stack([ma, mb], 1), w, xm, x), ctx)
        x, attrs = _assign(x, attrs, ma, xm, am)
        tgt = tgt.index_copy(0, ma, _touched(0.5 * (tgt[ma] + tgt[mb])))
    remap = torch.arange(V, device=x.device).index_copy(0, sb, sa)
    faces = remap[faces]
    s = torch.sort(faces, dim=1).values
    faces = faces[(s[:, 1:] != s[:, :-1]).all(1)]
    merged = torch.zeros(V, dtype=torch.bool, device=x.device)
    merged[sa] = True
    ring = faces[merged[faces].any(1)].reshape(-1)
    tgt[ring, 1] = 1.0  # the one-ring of a merged vertex: its star changed
    alive = torch.ones(V, dtype=torch.bool, device=x.device)
    alive[sb] = False
    x, faces, attrs = _compact(x, faces, attrs, alive)
    tgt = tgt[alive]
    if memo is not None:
        # this pass's rejections for the next one, renumbered like _compact (the merged vertices and their
        # one-ring are the changed ones: positions, targets, faces and valences change nowhere else)
        newid = torch.cumsum(alive, 0) - 1
        rk = torch.cat([he.keys[ci][rej_edge], he.keys[skipped]])
        ra, rb = rk // V, rk % V
        keep = alive[ra] & alive[rb]
        dirty = torch.zeros(V, dtype=torch.bool, device=x.device)
        dirty[ring] = True
        ctx.collapse_memo = (torch.sort(_edge_keys(newid[ra[keep]], newid[rb[keep]], x.shape[0])).values, dirty[alive])
    return x, faces, attrs, tgt, int(sel.shape[0]), rejected


def _flip3(x, faces, attrs, tgt, ctx, criterion):
    V = x.shape[0]
    he = ctx.half_edges(faces, V)
    xd = x.detach()
    ii = torch.nonzero(he.interior).squeeze(1)
    h0, h1 = he.h0[ii], he.h1[ii]
    a, b, c, d = he.src[h0], he.dst[h0], he.opp[h0], he.opp[h1]
    # the previous pass's unflipped edges (ctx.flip_memo: their keys, whether the guards rejected them, and the
    # corners of that pass's flips): a flip moves no vertex, so an edge whose four corners no flip touched has
    # the inputs it had then (positions, valences, its two faces) and is left as it was without evaluating it
    memo = getattr(ctx, "flip_memo", None)
    n_skipped_rej = 0
    skip_keys = skip_rej = None
    if memo is not None:
        keys_m, rej_m, dirty = memo
        k_ii = he.keys[ii]
        found, pos = _lookup(keys_m, k_ii)
        skip = found & ~(dirty[a] | dirty[b] | dirty[c] | dirty[d])
        skip_keys, skip_rej = k_ii[skip], rej_m[pos[skip]]
        n_skipped_rej = int(skip_rej.sum())
        live = ~skip
        ii, h0, h1, a, b, c, d = ii[live], h0[live], h1[live], a[live], b[live], c[live], d[live]
    least = torch.where(he.boundary_vertex, 2, 3)  # valence after the flip: >= 3 inside, >= 2 on a boundary
    ok = (c != d) & (he.valence[a] > least[a]) & (he.valence[b] > least[b]) & ~he.has_edge(c, d)
    pa, pb, pc, pd = xd[a], xd[b], xd[c], xd[d]
    old_min = torch.minimum(_tri_min_angle(pa, pb, pc), _tri_min_angle(pb, pa, pd))
    new_min = torch.minimum(_tri_min_angle(pa, pd, pc), _tri_min_angle(pb, pc, pd))
    if criterion == "delaunay":
        gain = new_min - old_min
        want = gain > ctx.angle_tol
    else:
        val = he.valence
        tv = torch.where(he.boundary_vertex, 4, 6)
        dev = lambda v, s: (val[v] + s - tv[v]).square()  # noqa: E731
        before = dev(a, 0) + dev(b, 0) + dev(c, 0) + dev(d, 0)
        after = dev(a, -1) + dev(b, -1) + dev(c, 1) + dev(d, 1)
        gain = (before - after).to(x.dtype) + 1e-3 * (new_min - old_min)
        want = before > after
    want &= ok
    if not bool(want.any()):
        return x, faces, attrs, tgt, 0, n_skipped_rej
    n1, n2 = _tri_normal(pa, pb, pc), _tri_normal(pb, pa, pd)
    ref = n1 + n2
    ref = ref / torch.linalg.vector_norm(ref, dim=-1, keepdim=True).clamp_min(ctx.tiny)
    m1, m2 = _tri_normal(pa, pd, pc), _tri_normal(pb, pc, pd)
    cos1 = (m1 * ref).sum(-1) / torch.linalg.vector_norm(m1, dim=-1).clamp_min(ctx.tiny)
    cos2 = (m2 * ref).sum(-1) / torch.linalg.vector_norm(m2, dim=-1).clamp_min(ctx.tiny)
    guard = (cos1 >= ctx.cos_normal) & (cos2 >= ctx.cos_normal)
    guard &= new_min >= torch.minimum(old_min, torch.full_like(old_min, ctx.sliver))
    o = ctx.origin
    qa, qb, qc, qd = pa - o, pb - o, pc - o, pd - o
    dvol = _tet(qa, qd, qc) + _tet(qb, qc, qd) - _tet(qa, qb, qc) - _tet(qb, qa, qd)
    guard &= dvol.abs() <= ctx.max_dvol
    if ctx.material is not None:
        # material guard: the new diagonal may not be long in the material unless the old one was longer
        XA = attrs[ctx.material].detach().flatten(1)
        m_cd = torch.linalg.vector_norm(XA[c] - XA[d], dim=-1)
        m_ab = torch.linalg.vector_norm(XA[a] - XA[b], dim=-1)
        guard &= ((m_cd <= ctx.material_stretch * ctx.hi * ctx.material_len(torch.minimum(tgt[c, 0], tgt[d, 0])))
                  | (m_cd <= m_ab)
                  | (old_min < ctx.material_exempt))
    rejected = int((want & ~guard).sum()) + n_skipped_rej
    go = want & guard
    gi = torch.nonzero(go).squeeze(1)
    if gi.numel() == 0:
        return x, faces, attrs, tgt, 0, rejected
    n = a.shape[0]
    rank = torch.full((n,), -1, dtype=torch.long, device=x.device)
    rank[gi] = _rank(gain[gi])
    quad = torch.stack([a, b, c, d], 1)[gi]
    ops = gi.repeat_interleave(4)
    sel_ok = _claim(quad.reshape(-1), ops, rank, V)
    sel = torch.nonzero(go & sel_ok).squeeze(1)
    sa, sb, sc, sd = a[sel], b[sel], c[sel], d[sel]
    if memo is not None:
        # for the next pass: the edges not wanted or rejected here (not those that lost a claim to a neighbour)
        keys_n, rej_n = he.keys[ii][~go], (want & ~guard)[~go]
        if skip_keys is not None:
            keys_n, rej_n = torch.cat([keys_n, skip_keys]), torch.cat([rej_n, skip_rej])
        keys_n, order = torch.sort(keys_n)
        dirty = torch.zeros(V, dtype=torch.bool, device=x.device)
        dirty[torch.cat([sa, sb, sc, sd])] = True
        ctx.flip_memo = (keys_n, rej_n[order], dirty)
    faces = faces.index_copy(0, he.face[h0[sel]], torch.stack([sa, sd, sc], 1))
    faces = faces.index_copy(0, he.face[h1[sel]], torch.stack([sb, sc, sd], 1))
    tgt = tgt.clone()
    tgt[torch.cat([sa, sb, sc, sd]), 1] = 1.0
    return x, faces, attrs, tgt, int(sel.shape[0]), rejected


def _relax3(x, faces, attrs, ctx, weight, movable: Optional[Tensor] = None):
    V = x.shape[0]
    he = ctx.half_edges(faces, V)
    p = x[faces]
    fn = _tri_normal(p[:, 0], p[:, 1], p[:, 2])
    area = 0.5 * torch.linalg.vector_norm(fn, dim=-1)
    bary = p.mean(1)
    corner_v = faces.reshape(-1)
    corner_f = torch.arange(faces.shape[0], device=x.device).repeat_interleave(3)
    wsum = torch.zeros(V, dtype=x.dtype, device=x.device).index_add(0, corner_v, area[corner_f])
    csum = torch.zeros_like(x).index_add(0, corner_v, area[corner_f, None] * bary[corner_f])
    valid = (wsum > ctx.tiny) & ~he.boundary_vertex
    if movable is not None:
        valid &= movable
    centroid = csum / torch.where(valid, wsum, torch.ones_like(wsum))[:, None]
    # the normal (field gradient, else area-weighted face normals) is part of the differentiable step
    subset = ctx.field is not None and movable is not None
    vi = torch.nonzero(valid).squeeze(1)  # the rows that step (and are projected)
    if subset:
        # only the movable rows step: with relax='poor' a few percent of the vertices, and the field's
        # gradient at every vertex was 12 % of a whole Enright run (flow map, one thread)
        g = torch.zeros_like(x).index_copy(0, vi, field_value_and_grad(ctx.field, x[vi], ctx.t)[1])
    elif ctx.field is not None:
        g = field_value_and_grad(ctx.field, x, ctx.t)[1]
    else:
        g = torch.zeros_like(x).index_add(0, corner_v, fn[corner_f])
    nrm = g / torch.linalg.vector_norm(g, dim=-1, keepdim=True).clamp_min(ctx.tiny)
    step = centroid - x
    step = step - (step * nrm).sum(-1, keepdim=True) * nrm
    step = torch.where(valid[:, None], weight * step, torch.zeros_like(step))
    y = x + step
    # attributes: barycentric interpolation in the old star face that best contains the moved point
    if attrs:
        q = y[corner_v]
        f = faces[corner_f]
        w = _bary(q, x[f[:, 0]], x[f[:, 1]], x[f[:, 2]], ctx.tiny)
        score = w.detach().min(1).values
        score = torch.where(area[corner_f].detach() > ctx.tiny, score, torch.full_like(score, -math.inf))
        o1 = torch.argsort(score, descending=True, stable=True)
        o2 = torch.argsort(corner_v[o1], stable=True)
        order = o1[o2]
        starts = torch.cumsum(torch.bincount(corner_v, minlength=V), 0) - torch.bincount(corner_v, minlength=V)
        best = order[starts]  # the best corner of every vertex (every vertex is referenced by a face)
        wb = w[best].clamp_min(0)
        wb = wb / wb.sum(1, keepdim=True).clamp_min(ctx.tiny)
        bidx = f[best]
    if ctx.field is not None and ctx.project_iterations:
        y = y.index_copy(0, vi, ctx.project(y[vi]))
    if attrs:  # interpolated at the weights of the tangential point, corrected (gradient) to the projected one
        grads = _grads(x, faces, attrs, ctx, None if subset else nrm)  # the one-ring fit needs every normal
        moved = _interp_at(attrs, grads, bidx, wb, y, x)
    # guard: a vertex does not move where that would invert a face or make it a sliver (two rounds, since
    # keeping one vertex in place changes its neighbours' faces)
    with torch.no_grad():
        old_ang = _tri_min_angle(p[:, 0], p[:, 1], p[:, 2]).detach()
        floor = torch.minimum(old_ang, torch.full_like(old_ang, ctx.sliver))
        fn_old = fn.detach()
        for _ in range(2):
            yy = torch.where(valid[:, None], y, x).detach()[faces]
            n_new = _tri_normal(yy[:, 0], yy[:, 1], yy[:, 2])
            bad = (_tri_min_angle(yy[:, 0], yy[:, 1], yy[:, 2]) < floor) | (_dot3(n_new, fn_old) <= 0)
            if not bool(bad.any()):
                break
            hold = torch.zeros(V, dtype=torch.bool, device=x.device)
            hold[faces[bad].reshape(-1)] = True
            valid = valid & ~hold
    y = torch.where(valid[:, None], y, x)
    if attrs:
        attrs = {k: torch.where(valid.reshape((-1,) + (1,) * (v.dim() - 1)), moved[k], v) for k, v in attrs.items()}
        attrs = _to_surface(attrs, ctx, torch.nonzero(valid).squeeze(1))
    return y, attrs


# --------------------------------------------------------------------------------------------- 2D passes
def _seg_links(faces: Tensor, V: int):
    out_seg = torch.full((V,), -1, dtype=torch.long, device=faces.device)
    in_seg = torch.full((V,), -1, dtype=torch.long, device=faces.device)
    s = torch.arange(faces.shape[0], device=faces.device)
    out_seg[faces[:, 0]] = s
    in_seg[faces[:, 1]] = s
    return in_seg, out_seg


def _split2(x, faces, attrs, tgt, ctx):
    V = x.shape[0]
    xd = x.detach()
    a, b = faces[:, 0], faces[:, 1]
    length = torch.linalg.vector_norm(xd[b] - xd[a], dim=-1)
    sel = torch.nonzero(length > ctx.hi * torch.minimum(tgt[a, 0], tgt[b, 0])).squeeze(1)  # segments never conflict
    rejected = 0
    if ctx.field is not None and sel.numel():
        with torch.no_grad():  # the guard of _split3, with the segment's normal
            g = ctx.outward(ctx.project(0.5 * (xd[a[sel]] + xd[b[sel]])))
            keep = _dot2(_seg_normal(xd[a[sel]], xd[b[sel]]), g) > 0
        rejected = int((~keep).sum())
        sel = sel[keep]
    ns = sel.shape[0]
    if ns == 0:
        return x, faces, attrs, tgt, 0, rejected
    ea, eb = a[sel], b[sel]
    m = V + torch.arange(ns, device=x.device)
    xm = ctx.project(0.5 * (x[ea] + x[eb]))
    grads = _grads(x, faces, attrs, ctx) if ctx.interpolation == "jacobian" else None  # no one-ring fit in 2D
    am = _to_surface(_interp_at(attrs, grads, torch.stack([ea, eb], 1),
                                torch.full((ns, 2), 0.5, dtype=x.dtype, device=x.device), xm, x), ctx)
    tgt = torch.cat([tgt, _touched(0.5 * (tgt[ea] + tgt[eb]))])
    x, attrs = _append(x, attrs, xm, am)
    faces = faces.index_copy(0, sel, torch.stack([ea, m], 1))
    faces = torch.cat([faces, torch.stack([m, eb], 1)])
    return x, faces, attrs, tgt, ns, rejected


def _collapse2(x, faces, attrs, tgt, ctx):
    V, E = x.shape[0], faces.shape[0]
    xd = x.detach()
    in_seg, out_seg = _seg_links(faces, V)
    a, b = faces[:, 0], faces[:, 1]
    length = torch.linalg.vector_norm(xd[b] - xd[a], dim=-1)
    le = torch.minimum(tgt[a, 0], tgt[b, 0])
    cand = (length < ctx.lo * le) & (in_seg[a] >= 0) & (out_seg[b] >= 0)
    ci = torch.nonzero(cand).squeeze(1)
    if ci.numel() == 0:
        return x, faces, attrs, tgt, 0, 0
    a, b, le = a[ci], b[ci], le[ci]
    sp, sq = in_seg[a], out_seg[b]
    p, q = faces[sp, 0], faces[sq, 1]
    ok = (p != b) & (q != a) & (p != q)  # loops of 2 or 3 vertices cannot lose one
    xp, xq, xa, xb = xd[p], xd[q], xd[a], xd[b]
    o = ctx.origin
    half = ctx.collapse != "midpoint"  # polylines: "half_edge_first" is "half_edge"
    if half:
        # keep the endpoint whose removal changes the enclosed area least (ties: keep a); its position and
        # attributes are copied exactly into the slot of a, b is removed
        dA_a = _cross2(xa - o, xq - o) - _cross2(xa - o, xb - o) - _cross2(xb - o, xq - o)
        dA_b = _cross2(xp - o, xb - o) - _cross2(xp - o, xa - o) - _cross2(xa - o, xb - o)
        keep_b = dA_b.abs() < dA_a.abs()
        m = torch.where(keep_b[:, None], xb, xa)
    else:
        with torch.no_grad():
            m = ctx.project(0.5 * (xd[a] + xd[b]))
    ok &= ((m - xp) * (xa - xp)).sum(-1) > 0
    ok &= ((xq - m) * (xq - xb)).sum(-1) > 0
    ok &= torch.linalg.vector_norm(m - xp, dim=-1) <= ctx.hi * le
    ok &= torch.linalg.vector_norm(xq - m, dim=-1) <= ctx.hi * le
    if ctx.material is not None:  # the material guard of _collapse3, on the two new segments
        XA = attrs[ctx.material].detach().flatten(1)
        Xm = torch.where(keep_b[:, None], XA[b], XA[a]) if half else 0.5 * (XA[a] + XA[b])
        bound = ctx.material_stretch * ctx.hi * ctx.material_len(le)
        ok &= (torch.linalg.vector_norm(Xm - XA[p], dim=-1) <= bound) & (torch.linalg.vector_norm(XA[q] - Xm, dim=-1) <= bound)
    dA = (_cross2(xp - o, m - o) + _cross2(m - o, xq - o)
          - _cross2(xp - o, xa - o) - _cross2(xa - o, xb - o) - _cross2(xb - o, xq - o))
    ok &= dA.abs() <= ctx.max_dvol
    rejected = int((~ok).sum())
    oi = torch.nonzero(ok).squeeze(1)
    if oi.numel() == 0:
        return x, faces, attrs, tgt, 0, rejected
    n = ci.shape[0]
    rank = torch.full((n,), -1, dtype=torch.long, device=x.device)
    rank[oi] = _rank(-(length[ci][oi] / le[oi]))
    segs = torch.stack([sp, ci, sq], 1)[oi].reshape(-1)
    sel_ok = _claim(segs, oi.repeat_interleave(3), rank, E)
    sel = torch.nonzero(ok & sel_ok).squeeze(1)
    sa, sb = a[sel], b[sel]
    if half:
        src = torch.where(keep_b[sel], sb, sa)  # exact copies: index_copy of the kept endpoint's rows
        x, attrs = _assign(x, attrs, sa, x[src], {k: v[src] for k, v in attrs.items()})
        tgt = tgt.index_copy(0, sa, _touched(tgt[src]))
    else:
        xm = m[sel] if not ctx.needs_grad(x) else ctx.project(0.5 * (x[sa] + x[sb]))
        grads = _grads(x, faces, attrs, ctx) if ctx.interpolation == "jacobian" else None
        am = _to_surface(_interp_at(attrs, grads, torch.stack([sa, sb], 1),
                                    torch.full((sel.shape[0], 2), 0.5, dtype=x.dtype, device=x.device), xm, x), ctx)
        x, attrs = _assign(x, attrs, sa, xm, am)
        tgt = tgt.index_copy(0, sa, _touched(0.5 * (tgt[sa] + tgt[sb])))
    faces = torch.arange(V, device=x.device).index_copy(0, sb, sa)[faces]
    faces = faces[faces[:, 0] != faces[:, 1]]
    alive = torch.ones(V, dtype=torch.bool, device=x.device)
    alive[sb] = False
    x, faces, attrs = _compact(x, faces, attrs, alive)
    return x, faces, attrs, tgt[alive], int(sel.shape[0]), rejected


# ------------------------------------------------------------------------------------ curvature targets
def _field_kappa(field, x: Tensor, t: Tensor) -> Tensor:
    """Largest principal curvature magnitude of the level set through each point ``(V,)``, from the field."""
    if _auto_backend(field) != "autodiff":
        # the field's own order-2 jet (a flow map's variational equations): torch.func through its integrator
        # cost 9x more at T/2 of the Enright flow (3000 points: 7.2 s against 0.78 s)
        j = surface_jet(field, x, t, order=2)
        q, h = j.grad, j.hess
    else:
        g_fn = grad(lambda xi: field(xi, t))
        q = vmap(g_fn)(x)
        h = vmap(jacfwd(g_fn))(x)
    if x.shape[1] == 2:
        return curve_curvature(q, h).abs()
    H, K = mean_curvature(q, h), gaussian_curvature(q, h)
    return H.abs() + (H * H - K).clamp_min(0).sqrt()


def _mesh_kappa(x: Tensor, faces: Tensor) -> Tensor:
    """Largest principal curvature magnitude estimated on the mesh ``(V,)`` (cotangent Laplacian and angle
    defect in 3D; turning angle over the mean adjacent length in 2D). Boundary vertices get 0."""
    V = x.shape[0]
    tiny = torch.finfo(x.dtype).tiny ** 0.5
    if faces.shape[1] == 2:
        in_seg, out_seg = _seg_links(faces, V)
        ok = (in_seg >= 0) & (out_seg >= 0)
        ip, iq = faces[in_seg.clamp_min(0), 0], faces[out_seg.clamp_min(0), 1]
        u, w = x - x[ip], x[iq] - x
        lu, lw = torch.linalg.vector_norm(u, dim=-1), torch.linalg.vector_norm(w, dim=-1)
        turn = torch.atan2((u[:, 0] * w[:, 1] - u[:, 1] * w[:, 0]).abs(), (u * w).sum(-1))
        return torch.where(ok, turn / (0.5 * (lu + lw)).clamp_min(tiny), torch.zeros_like(turn))
    p = x[faces]
    e = p.roll(-1, dims=1) - p  # e[:, k] = p[k+1] - p[k]
    ang = torch.atan2(torch.linalg.vector_norm(torch.linalg.cross(e, -e.roll(1, dims=1), dim=-1), dim=-1),
                      (e * -e.roll(1, dims=1)).sum(-1))  # angle at corner k
    area = 0.5 * torch.linalg.vector_norm(torch.linalg.cross(e[:, 0], -e[:, 2], dim=-1), dim=-1)
    cot = torch.cos(ang) / torch.sin(ang).clamp_min(tiny)
    # corner k is opposite the edge (k+1, k+2): Δx_{k+1} += cot_k (x_{k+2} − x_{k+1}) / 2, and back
    i1, i2 = faces[:, [1, 2, 0]].reshape(-1), faces[:, [2, 0, 1]].reshape(-1)
    ck = cot.reshape(-1, 1)
    d = x[i2] - x[i1]
    lap = torch.zeros_like(x).index_add(0, i1, 0.5 * ck * d).index_add(0, i2, -0.5 * ck * d)
    A = torch.zeros(V, dtype=x.dtype, device=x.device).index_add(0, faces.reshape(-1), (area / 3).repeat_interleave(3))
    angsum = torch.zeros(V, dtype=x.dtype, device=x.device).index_add(0, faces.reshape(-1), ang.reshape(-1))
    A = A.clamp_min(tiny)
    H = torch.linalg.vector_norm(lap, dim=-1) / (2 * A)
    K = (2 * math.pi - angsum) / A
    he = _HalfEdges(faces, V)
    kap = H + (H * H - K).clamp_min(0).sqrt()
    return torch.where(he.boundary_vertex, torch.zeros_like(kap), kap)


def _unit(g: Tensor) -> Tensor:
    return g / torch.linalg.vector_norm(g, dim=-1, keepdim=True)


def _field_normals(field, x: Tensor, t: Tensor) -> Tensor:
    """Unit normals ``∇f / |∇f|`` ``(V, D)`` of the level sets through the points (an order-1 evaluation)."""
    return _unit(field_value_and_grad(field, x, t)[1])


def _normals_kappa(x: Tensor, faces: Tensor, n: Tensor, edges: Optional[Tensor] = None) -> Tensor:
    """Largest principal curvature magnitude ``(V,)`` fitted to the change of the unit normals ``n`` ``(V, D)``
    along the mesh's edges: the shape operator ``S`` (``dn = S dx``, symmetric in the tangent plane) of each
    vertex is the least-squares solution of ``S d_t = Δn_t`` over its edges, each row weighted by ``1 / |d|``
    (``d`` the edge, ``Δn`` the normals' difference, ``_t`` their components in the vertex's tangent plane;
    the per-vertex form of Rusinkiewicz's 2004 per-face fit). In 2D the curve's ``|κ| = |Δn · d| / |d|²`` per
    segment, averaged at each vertex. Vertices without a fit (a singular system, an isolated vertex) get 0.
    ``edges`` ``(E, 2)``: the triangle mesh's unique edges, if already at hand."""
    V, D = x.shape
    zero = torch.zeros(V, dtype=x.dtype, device=x.device)
    if D == 2:
        d, dn = x[faces[:, 1]] - x[faces[:, 0]], n[faces[:, 1]] - n[faces[:, 0]]
        k = (dn * d).sum(-1).abs() / (d * d).sum(-1).clamp_min(torch.finfo(x.dtype).tiny)
        idx = faces.reshape(-1)
        cnt = zero.index_add(0, idx, torch.ones_like(idx, dtype=x.dtype))
        return zero.index_add(0, idx, k.repeat_interleave(2)) / cnt.clamp_min(1.0)
    # a tangent frame (u, v) per vertex: u ⟂ n from the axis n has least of
    axis = torch.zeros_like(n).scatter_(1, n.abs().argmin(-1, keepdim=True), 1.0)
    u = torch.linalg.cross(n, axis, dim=-1)
    u = u / torch.linalg.vector_norm(u, dim=-1, keepdim=True)
    v = torch.linalg.cross(n, u, dim=-1)
    e = _HalfEdges(faces, V).edges if edges is None else edges
    i, j = torch.cat([e[:, 0], e[:, 1]]), torch.cat([e[:, 1], e[:, 0]])  # both directions: each vertex's edges
    d, dn = x[j] - x[i], n[j] - n[i]
    w = 1.0 / (d * d).sum(-1).clamp_min(torch.finfo(x.dtype).tiny)
    a, b = (d * u[i]).sum(-1), (d * v[i]).sum(-1)
    p, q = (dn * u[i]).sum(-1), (dn * v[i]).sum(-1)
    # S = [[s0, s1], [s1, s2]]: rows [a, b, 0]·s = p and [0, a, b]·s = q; the normal equations' sums per vertex
    sums = torch.zeros(V, 7, dtype=x.dtype, device=x.device).index_add(
        0, i, torch.stack([a * a, a * b, a * a + b * b, b * b, a * p, b * p + a * q, b * q], 1) * w.unsqueeze(1))
    M = torch.stack([sums[:, 0], sums[:, 1], zero, sums[:, 1], sums[:, 2], sums[:, 1], zero, sums[:, 1], sums[:, 3]],
                    1).reshape(V, 3, 3)
    s, bad = torch.linalg.solve_ex(M, sums[:, 4:].unsqueeze(-1))
    s = s.squeeze(-1)
    # M is positive semidefinite: near-singular when the edges span one direction only
    ok = (bad == 0) & (torch.linalg.det(M) > 1e-12 * (2.0 * sums[:, 2]) ** 3)
    s0, s1, s2 = s.unbind(-1)
    kap = (0.5 * (s0 + s2)).abs() + (0.25 * (s0 - s2) ** 2 + s1 * s1).sqrt()
    return torch.where(ok & torch.isfinite(kap), kap, zero)


class _Curvature(NamedTuple):
    """How ``adaptive`` gets ``|κ|``: ``columns`` per-vertex values cached while a vertex does not move,
    ``point(field, x, t) -> (N, columns)`` evaluates them, ``combine(x, faces, cached, edges) -> (V,)`` gives
    ``|κ|`` (``edges``: the triangle mesh's unique edges, or None); ``from_gradient(g) -> (N, columns)`` the
    same values from ``∇f`` at the points, or None where ``∇f`` does not determine them."""
    columns: int
    point: object
    combine: object
    from_gradient: object = None


#: Where ``adaptive`` takes the curvature from (``curvature=``): ``"field"`` the level set's own principal
#: curvatures (an order-2 jet at every new or moved vertex); ``"normals"`` a per-vertex fit to the field's
#: unit normals along the edges (an order-1 evaluation; on an Enright T/2 mesh of 23,961 vertices ~4x
#: cheaper, the chord target within 0.86x-1.04x of "field"'s at 98 % of the vertices, docs/deforming.md);
#: ``"mesh"`` the mesh's own cotangent Laplacian and angle defect (no field evaluation; the only one without
#: a field; its error does not shrink with the edges at irregular vertices).
CURVATURES = {
    "field": lambda D: _Curvature(1, lambda field, x, t: _field_kappa(field, x, t).unsqueeze(1),
                                  lambda x, faces, c, edges: c[:, 0]),
    "normals": lambda D: _Curvature(D, _field_normals, _normals_kappa, _unit),
    "mesh": lambda D: _Curvature(0, None, lambda x, faces, c, edges: _mesh_kappa(x, faces)),
}


# ------------------------------------------------------------------------------------------ public API
def _check_unit(value, name, lo=None, hi=None, allow_none=False):
    if value is None and allow_none:
        return None
    if isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(float(value)):
        raise ValueError(f"{name} must be a finite number, got {value!r}")
    v = float(value)
    if (lo is not None and not v > lo) or (hi is not None and not v < hi):
        raise ValueError(f"{name} must be in ({lo}, {hi}), got {value!r}")
    return v


def _check_options(target_length, lo, hi, iterations, adaptive, curvature_factor, min_scale, flip, relax_weight,
                   relax, project_iterations, sliver_angle, max_normal_change, max_volume_change, max_passes,
                   collapse="midpoint", split_attributes="midpoint", interpolation="linear"):
    if target_length is not None:
        if isinstance(target_length, Tensor):
            if target_length.numel() != 1:
                raise ValueError(f"target_length must be a positive number, got a tensor of shape {tuple(target_length.shape)}")
            target_length = float(target_length)
        _check_unit(target_length, "target_length", lo=0.0)
    lo = _check_unit(lo, "lo", 0.0, 1.0)
    hi = _check_unit(hi, "hi", 1.0, None)
    for name, val, least in (("iterations", iterations, 0), ("project_iterations", project_iterations, 0),
                             ("max_passes", max_passes, 1)):
        if isinstance(val, bool) or not isinstance(val, int) or val < least:
            raise ValueError(f"{name} must be an int >= {least}, got {val!r}")
    if not isinstance(adaptive, bool):
        raise TypeError(f"adaptive must be a bool, got {type(adaptive).__name__}")
    _check_unit(curvature_factor, "curvature_factor", lo=0.0)
    _check_unit(min_scale, "min_scale", 0.0, 1.0 + 1e-12)
    if flip is not None and flip not in FLIP_CRITERIA:
        raise ValueError(f"flip must be None or one of {FLIP_CRITERIA}, got {flip!r}")
    _check_unit(relax_weight, "relax_weight", -1e-300, 1.0 + 1e-12)
    if relax not in RELAX_MODES:
        raise ValueError(f"relax must be one of {RELAX_MODES}, got {relax!r}")
    if collapse not in COLLAPSE_MODES:
        raise ValueError(f"collapse must be one of {COLLAPSE_MODES}, got {collapse!r}")
    if split_attributes not in SPLIT_ATTRIBUTES:
        raise ValueError(f"split_attributes must be one of {SPLIT_ATTRIBUTES}, got {split_attributes!r}")
    if interpolation not in INTERPOLATIONS:
        raise ValueError(f"interpolation must be one of {INTERPOLATIONS}, got {interpolation!r}")
    _check_unit(sliver_angle, "sliver_angle", -1e-300, 60.0)
    _check_unit(max_normal_change, "max_normal_change", 0.0, 180.0 + 1e-12)
    _check_unit(max_volume_change, "max_volume_change", 0.0, None, allow_none=True)
    return target_length, lo, hi


def _check_material(material, material_stretch, attrs=None, V=None) -> Optional[str]:
    """Validate ``material`` / ``material_stretch``; with ``attrs``, also that the named attribute is there and
    ``(V, k)``. Returns ``material``."""
    _check_unit(material_stretch, "material_stretch", lo=0.0)
    if material is None:
        return None
    if not isinstance(material, str):
        raise TypeError(f"material must be None or an attribute name (str), got {type(material).__name__}")
    if attrs is not None:
        if material not in attrs:
            raise ValueError(f"material names {material!r}, which is not among the attributes {sorted(attrs)}")
        if attrs[material].dim() != 2 or attrs[material].shape[0] != V:
            raise ValueError(f"attributes[{material!r}] is the material position and must have shape ({V}, k), "
                             f"got {tuple(attrs[material].shape)}")
    return material


def _check_jacobians(jacobians, interpolation, attrs=None, x=None) -> Dict[str, str]:
    """Validate ``jacobians`` against ``interpolation``; with ``attrs``, also that both names of every pair are
    passed and the Jacobian is ``(V, C, D)``. Returns the dict (empty unless ``"jacobian"``)."""
    if jacobians is None:
        if interpolation == "jacobian":
            raise ValueError('interpolation="jacobian" needs jacobians={attribute: its Jacobian attribute}, '
                             'e.g. {"X": "J"}')
        return {}
    if interpolation != "jacobian":
        raise ValueError(f'jacobians is only used with interpolation="jacobian", got interpolation={interpolation!r}')
    if not isinstance(jacobians, dict) or not jacobians:
        raise TypeError(f"jacobians must be a non-empty dict {{attribute: Jacobian attribute}}, got {jacobians!r}")
    for name, jac in jacobians.items():
        if not isinstance(name, str) or not isinstance(jac, str) or name == jac:
            raise TypeError(f"jacobians must map an attribute name to another attribute's name, got {name!r}: {jac!r}")
        if attrs is None:
            continue
        for n in (name, jac):
            if n not in attrs:
                raise ValueError(f"jacobians names {n!r}, which is not among the attributes {sorted(attrs)}")
        V, D = x.shape
        C = attrs[name][0].numel()
        if tuple(attrs[jac].shape) != (V, C, D):
            raise ValueError(f"attributes[{jac!r}] is the Jacobian of {name!r} and must have shape ({V}, {C}, {D}), "
                             f"got {tuple(attrs[jac].shape)}")
    return dict(jacobians)


def _check_poor(angle, poor_hi, hi) -> Tuple[float, float]:
    if angle is None or isinstance(angle, bool) or not isinstance(angle, (int, float)) or not 0.0 <= float(angle) < 60.0:
        raise ValueError(f"poor_collapse_angle must be a number of degrees in [0, 60), got {angle!r}")
    if isinstance(poor_hi, bool) or not isinstance(poor_hi, (int, float)) or not 1.0 < float(poor_hi) < math.inf:
        raise ValueError(f"poor_collapse_hi must be a finite number > 1, got {poor_hi!r}")
    return float(angle), max(float(hi), float(poor_hi))  # never below the bound of other collapses


def _check_repair(angle, rounds, D: int) -> Tuple[float, int]:
    """Validate ``repair_angle`` / ``repair_iterations``; ``(angle in radians or −inf when off, rounds)``."""
    if isinstance(rounds, bool) or not isinstance(rounds, int) or rounds < 0:
        raise ValueError(f"repair_iterations must be an int >= 0, got {rounds!r}")
    if angle is None:
        return -math.inf, 0
    if isinstance(angle, bool) or not isinstance(angle, (int, float)) or not 0.0 < float(angle) < 60.0:
        raise ValueError(f"repair_angle must be None or a number of degrees in (0, 60), got {angle!r}")
    if D != 3:
        raise ValueError("repair_angle needs a triangle mesh (3D): a polyline has no angles")
    return math.radians(float(angle)), rounds


def _worst_angle(x: Tensor, faces: Tensor) -> float:
    """The smallest corner angle of the triangle mesh, in radians (``inf`` without faces)."""
    if faces.shape[0] == 0:
        return math.inf
    with torch.no_grad():
        pf = x.detach()[faces]
        return float(_tri_min_angle(pf[:, 0], pf[:, 1], pf[:, 2]).min())


def _check_sizing(chord_error, gradation, adaptive) -> Tuple[Optional[float], Optional[float]]:
    """Validate ``chord_error`` / ``gradation``: positive finite numbers or None, and only with ``adaptive``."""
    out = []
    for name, val in (("chord_error", chord_error), ("gradation", gradation)):
        out.append(_check_unit(val, name, lo=0.0, allow_none=True))
        if val is not None and not adaptive:
            raise ValueError(f"{name} sets the curvature-adaptive target and needs adaptive=True")
    return out[0], out[1]


def _check_curvature(curvature, adaptive, has_field: Optional[bool] = None) -> Optional[str]:
    """Validate ``curvature`` (:data:`CURVATURES` or None, only with ``adaptive``); with ``has_field`` known,
    resolve None (``"field"`` with a field, else ``"mesh"``) and reject a field's choice without one."""
    if curvature is not None:
        if not isinstance(curvature, str) or curvature not in CURVATURES:
            raise ValueError(f"curvature must be one of {sorted(CURVATURES)}, got {curvature!r}")
        if not adaptive:
            raise ValueError("curvature sets where the curvature-adaptive target comes from and needs adaptive=True")
    if has_field is None:
        return curvature
    if curvature is None:
        return "field" if has_field else "mesh"
    if curvature != "mesh" and not has_field:
        raise ValueError(f"curvature={curvature!r} evaluates the field: pass a field, or curvature='mesh'")
    return curvature


def _adaptive_target(kap: Tensor, L: float, curvature_factor: float, min_scale: float,
                     chord_error: Optional[float]) -> Tensor:
    """Per-vertex target length ``(V,)`` from the largest principal curvature magnitude ``kap`` ``(V,)``.

    Without ``chord_error``: ``L / (1 + c·|κ|·L)``. With it: the longest chord whose sagitta on a circle of
    radius ``1/|κ|`` is ``chord_error · L``, ``sqrt(8 · chord_error · L / |κ|)`` (sagitta ``h²|κ|/8``), never
    above ``L``. Both clamped below at ``min_scale · L``."""
    if chord_error is None:
        scale = 1.0 / (1.0 + curvature_factor * kap * L)
    else:
        scale = (8.0 * chord_error / (kap * L).clamp_min(torch.finfo(kap.dtype).tiny)).sqrt().clamp_max(1.0)
    return L * scale.clamp_min(min_scale)


def _grade(h: Tensor, x: Tensor, edges: Tensor, gradation: float, sweeps: int = 64) -> Tensor:
    """Limit the growth of the target ``h`` ``(V,)`` along the mesh: ``h_v ≤ h_u + gradation · |x_v − x_u|``
    for every edge ``(u, v)`` of ``edges`` ``(E, 2)``. Jacobi sweeps of the min over neighbours (a shortest-path
    bound), stopped when nothing changes or after ``sweeps``; a target only reaches as far as
    ``(max h − min h) / gradation``, a few edges. It joins a fine rim to a coarse sheet by a graded band
    instead of a jump in the targets."""
    a, b = edges[:, 0], edges[:, 1]
    w = gradation * torch.linalg.vector_norm(x[a] - x[b], dim=-1)
    for _ in range(sweeps):
        new = h.scatter_reduce(0, a, h[b] + w, reduce="amin").scatter_reduce(0, b, h[a] + w, reduce="amin")
        if torch.equal(new, h):
            break
        h = new
    return h


def _check_exempt(angle) -> float:
    if angle is None or isinstance(angle, bool) or not isinstance(angle, (int, float)) or not 0.0 <= float(angle) < 60.0:
        raise ValueError(f"material_exempt_angle must be a number of degrees in [0, 60), got {angle!r}")
    return float(angle)


def _check_surface_attributes(surface_attributes) -> Dict[str, float]:
    if surface_attributes is None:
        return {}
    if not isinstance(surface_attributes, dict):
        raise TypeError(f"surface_attributes must be a dict {{name: time}}, got {type(surface_attributes).__name__}")
    out = {}
    for name, ta in surface_attributes.items():
        if not isinstance(name, str):
            raise TypeError(f"surface_attributes names must be str, got {name!r}")
        out[name] = _check_unit(ta, f"surface_attributes[{name!r}]")
    return out


def _check_gradients(gradients, x: Tensor, field) -> Optional[Tensor]:
    if gradients is None:
        return None
    if not isinstance(gradients, Tensor):
        raise TypeError(f"gradients must be a torch.Tensor of shape {tuple(x.shape)} or None, got {type(gradients).__name__}")
    if field is None:
        raise ValueError("gradients needs a field: it stands for the field's ∇f at the vertices")
    if tuple(gradients.shape) != tuple(x.shape) or not gradients.is_floating_point():
        raise ValueError(f"gradients must be a floating tensor of the vertices' shape {tuple(x.shape)}, "
                         f"got {tuple(gradients.shape)} {gradients.dtype}")
    return gradients.detach().to(device=x.device)


def _check_mesh(vertices, faces, attributes):
    x = validate_vertices(vertices)
    f = check_tensor(faces, "faces")
    a = validate_faces(f, x.shape[0])
    D, k = x.shape[1], a.shape[1]
    if k == 3 and D != 3:
        raise ValueError(f"triangle faces (F, 3) need vertices of shape (V, 3), got {tuple(x.shape)}")
    if k == 2 and D != 2:
        raise ValueError(f"segments (E, 2) need vertices of shape (V, 2), got {tuple(x.shape)}")
    f = torch.as_tensor(a, dtype=torch.long, device=x.device)
    # consistent orientation: every directed edge (half-edge) at most once
    if k == 3:
        h = torch.stack([f.reshape(-1), f[:, [1, 2, 0]].reshape(-1)], 1)
    else:
        h = f
    hk = h[:, 0] * x.shape[0] + h[:, 1]
    twice = k == 2 and bool(torch.bincount(f[:, 0]).max() > 1 or torch.bincount(f[:, 1]).max() > 1)
    if torch.unique(hk).shape[0] != hk.shape[0] or twice:
        raise ValueError("faces must be consistently oriented (every directed edge used once; for segments every "
                         "vertex starts and ends at most one segment)")
    attrs = {}
    if attributes is not None:
        if not isinstance(attributes, dict):
            raise TypeError(f"attributes must be a dict of per-vertex tensors, got {type(attributes).__name__}")
        for name, val in attributes.items():
            if not isinstance(name, str):
                raise TypeError(f"attribute names must be str, got {name!r}")
            if not isinstance(val, Tensor):
                raise TypeError(f"attributes[{name!r}] must be a torch.Tensor, got {type(val).__name__}")
            if val.dim() < 1 or val.shape[0] != x.shape[0]:
                raise ValueError(f"attributes[{name!r}] must have shape (V, ...) = ({x.shape[0]}, ...), got {tuple(val.shape)}")
            if not val.is_floating_point():
                raise TypeError(f"attributes[{name!r}] must be floating point (it is interpolated), got {val.dtype}")
            if val.device != x.device:
                raise ValueError(f"attributes[{name!r}] is on {val.device}, the vertices on {x.device}")
            attrs[name] = val
    return x, f, attrs


def _is_closed(faces: Tensor, V: int) -> bool:
    if faces.shape[1] == 3:
        return bool(_HalfEdges(faces, V).interior.all())
    in_seg, out_seg = _seg_links(faces, V)
    used = torch.zeros(V, dtype=torch.bool, device=faces.device)
    used[faces.reshape(-1)] = True
    return bool(((in_seg >= 0) & (out_seg >= 0))[used].all())


@strict_options
def remesh(vertices: Tensor, faces: Tensor, field: Optional[Field] = None, t: Tensor | float | None = None,
           attributes: Optional[Dict[str, Tensor]] = None, target_length: Optional[float] = None,
           lo: float = 0.8, hi: float = 4.0 / 3.0, iterations: int = 5, adaptive: bool = False,
           curvature_factor: float = 1.0, min_scale: float = 0.2, flip: Optional[str] = "delaunay",
           relax_weight: float = 0.5, relax: str = "all", project_iterations: int = 3, sliver_angle: float = 10.0,
           max_normal_change: float = 60.0, max_volume_change: Optional[float] = 1e-3,
           max_passes: int = 4, collapse: str = "midpoint", split_attributes: str = "midpoint",
           interpolation: str = "linear", surface_attributes: Optional[Dict[str, float]] = None,
           material: Optional[str] = None, material_stretch: float = 2.0,
           material_exempt_angle: float = 0.0, jacobians: Optional[Dict[str, str]] = None,
           poor_collapse_angle: float = 0.0, poor_collapse_hi: float = 1.5, chord_error: Optional[float] = None,
           gradation: Optional[float] = None, curvature: Optional[str] = None,
           repair_angle: Optional[float] = None, repair_iterations: int = 0,
           gradients: Optional[Tensor] = None) -> RemeshResult:
    r"""Remesh a triangle mesh (3D) or a polyline (2D) towards edges of length ``L``, keeping it on a zero set.

    See the module docstring (:mod:`torchsurf.mesh.remesh`) for the operations, the conflict-free batched
    passes and the guards. Defaults ``lo = 4/5`` and ``hi = 4/3`` are Botsch & Kobbelt's: with the collapse
    guard that forbids new edges above ``hi · L`` the split and collapse rules cannot undo each other.

    Args:
        vertices: ``(V, 3)`` with triangle faces or ``(V, 2)`` with segments; floating, finite.
        faces: ``(F, 3)`` triangles or ``(E, 2)`` segments (long), manifold and consistently oriented.
        field: optional field ``f(x, t)``; when given, every new or moved vertex is put back on
            ``f(·, t) = 0`` by ``project_iterations`` eq-11 steps, relaxation moves vertices in the plane
            normal to ``∇f``, and ``adaptive`` uses its curvatures.
        t: time of the field (default 0).
        attributes: optional ``dict[str, (V, ...)]`` floating per-vertex tensors (colour, texture
            coordinates, the material start position ``X``), interpolated along the edge (split: midpoint
            average; collapse: the average at the kept midpoint) or in the old face that holds a relaxed
            vertex (barycentric, at its tangential step); see ``collapse``, ``split_attributes`` and
            ``interpolation`` for the alternatives.
        target_length: the target edge length ``L``; default the input mesh's mean edge length.
        lo, hi: edges below ``lo · L`` are collapsed, above ``hi · L`` split; ``0 < lo < 1 < hi``.
        iterations: split / collapse / flip / relax rounds (``0`` returns the mesh unchanged).
        adaptive: scale the target per vertex by ``1 / (1 + curvature_factor · |κ| · L)``, clamped below at
            ``min_scale``, with ``|κ|`` the largest principal curvature magnitude from the field (``|κ|`` of
            the curve in 2D) or, without a field, estimated on the mesh; recomputed every iteration.
            An edge's target is the smaller of its endpoints'.
        curvature_factor, min_scale: see ``adaptive``.
        chord_error: with ``adaptive``, the target is instead the longest chord whose sagitta on the
            osculating circle is ``chord_error · L``: ``sqrt(8 · chord_error · L / |κ|)``, at most ``L`` and
            at least ``min_scale · L``. The chord error (and the volume an inscribed mesh lacks, which is its
            integral) is then about the same wherever the surface is curved, at fewer vertices: the target
            shrinks as ``|κ|^(-1/2)`` instead of ``|κ|^(-1)``. A sphere of radius ``r`` meshed at ``L`` has
            a sagitta of about ``L / (8r)`` in units of ``L``.
        curvature: with ``adaptive``, where ``|κ|`` comes from (:data:`CURVATURES`): ``"field"`` (the
            default with a field) the level set's principal curvatures from an order-2 jet; ``"normals"`` a
            per-vertex least-squares fit of the shape operator to the field's unit normals along the edges
            (an order-1 evaluation, a few times cheaper, first-order accurate in the edge length); ``"mesh"``
            (the default and only choice without a field) the mesh's cotangent Laplacian and angle defect.
            The field's values are cached per vertex while it does not move.
        gradients: optional ``(V, D)``: ``∇f(·, t)`` at the input vertices, when the caller has already
            evaluated it (:class:`~torchsurf.tracking.SurfaceTracker` passes the gradient it takes after
            each step). It replaces the field's evaluation at the input vertices where that is all a value
            needs: the orientation sample, and ``curvature="normals"``'s unit normals in the first iteration
            (an order-1 evaluation at every vertex: 7 % of an Enright run). It is not checked against the
            field; with it the result is bit for bit the one without, when it is the field's own output at
            the same points and time. Needs a field.
        gradation: with ``adaptive``, limit how fast the target grows along the mesh,
            ``L_v ≤ L_u + gradation · |x_v − x_u|`` on every edge, so that a finely meshed rim next to a coarse
            sheet is joined by a graded band rather than by slivers. ``None``: no limit.
        flip: ``"delaunay"`` (flip when the smallest angle of the two triangles grows, Lawson's max-min
            angle criterion), ``"valence"`` (when the valences get closer to 6, 4 on a boundary) or ``None``.
        relax_weight: fraction of the tangential step to the area-weighted one-ring centroid, in ``[0, 1]``
            (``0``: no relaxation).
        relax: which vertices relaxation moves (:data:`RELAX_MODES`): ``"all"``, ``"touched"`` (those whose
            star a split, collapse or flip of this call changed, and the corners of triangles with an angle
            below 30°), ``"touched_ring"`` (those and their neighbours) or ``"poor"`` (only the corners of
            triangles with an angle below 30°). Every relaxation re-interpolates the moved vertices' attributes, which on a curved
            surface costs up to the chord error each time: for attributes carried over many remeshes (the
            material position ``X``), ``"touched"`` leaves the untouched vertices and their values exact.
        project_iterations: eq-11 steps after each change (only with a field).
        sliver_angle: degrees; a collapse or flip may not make a face whose smallest angle is below
            ``min(sliver_angle, smallest angle of the faces it replaces)``.
        max_normal_change: degrees; a collapse or flip may not turn a face normal further than this from the
            area-weighted normal of the faces it replaces (an inversion is 180°).
        max_volume_change: largest change of the enclosed volume (2D: area) one operation may cause, as a
            fraction of the volume at the start of the call; ``None`` disables it; ignored on open meshes.
        max_passes: largest number of conflict-free passes per stage and iteration.
        collapse: :data:`COLLAPSE_MODES`. ``"midpoint"`` (default, the behaviour before this option): the
            merged vertex goes to the projected edge midpoint and gets the average of both endpoints'
            attributes. ``"half_edge"``: one endpoint is removed and the other kept with its position and
            attributes bit for bit (no averaging, no projection); every guard is evaluated for both
            orientations and the allowed one with the smaller enclosed-volume (2D: area) change is taken.
            For carried attributes such as ``X`` a collapse then adds no interpolation error. It coarsens
            less: an endpoint makes longer new edges than the midpoint, so the guard against edges above
            ``hi · L`` rejects more. ``"half_edge_first"``: the half-edge collapse where one orientation
            passes the guards, else the midpoint collapse (3D; on polylines the same as ``"half_edge"``).
        split_attributes: :data:`SPLIT_ATTRIBUTES`. ``"midpoint"`` (default): the new vertex gets the
            average of the endpoints' attributes, although its position is then projected off the chord.
            ``"projected"``: the attributes are interpolated (barycentric, clamped) at the projected
            position in whichever old face on the edge holds it best; only differs with a field.
        interpolation: :data:`INTERPOLATIONS`. ``"linear"`` (default): a split's, a midpoint collapse's
            or a relaxed vertex's attributes are the weighted average of the edge's or old face's
            vertices. ``"gradient"``: plus ``½ Σ_k w_k G_k (x' − x_k)``, with ``G_k`` the tangential
            gradient of the attribute at vertex ``k`` (linear part of a quadratic least-squares fit over
            its one-ring) and ``x'`` the vertex's final (projected) position: exact for quadratic
            attributes in the plane when the gradients are, and it follows the projection off the chord,
            which linear weights cannot (linear attributes on a plane stay exact either way). The
            correction is limited to half the corners' spread about the linear value, so a split keeps a
            scalar attribute within its corners' range; it is still not a convex combination: in a face
            an attribute with jumps (a checker colour) can overshoot its range, and over many remeshes
            of a sheet curved at the edge length the errors grow instead of damping
            (``docs/deforming.md``). Positions and connectivity do not depend on it. Triangle meshes
            only; polylines interpolate linearly. ``"jacobian"``: the same correction, with ``G_k`` read
            from a Jacobian the caller carries as another attribute (``jacobians``) instead of fitted on
            the mesh, for the attributes ``jacobians`` names (the others: linear); triangle meshes and
            polylines. It adds the whole offset of the projected point off the chord, ``Ḡ (x' − m)`` with
            ``m`` the chord point, where ``"gradient"`` adds half (harmless for a tangential fit, not for
            the full ``∂X/∂x`` of a material position); on an edge the rest is the cubic Hermite midpoint.
            Nothing of it depends on the mesh's other values, so its errors do not feed back into the next
            remesh as the one-ring fit's do.
        surface_attributes: optional ``{name: t_a}``: attributes that are points on the field's zero set
            at time ``t_a``, shape ``(V, D)`` like the vertices. The material start position ``X`` of a
            tracked surface lies on ``f(·, t₀) = 0``; an average of such points leaves it (a chord of the
            start surface). Each interpolated row is projected back onto ``f(·, t_a) = 0`` with
            ``project_iterations`` eq-11 steps; rows no operation touched stay bit for bit. Needs a field.
        material: optional name of an attribute ``(V, k)`` that holds each vertex's material (start)
            position, such as ``"X"``. Then a collapse or a flip may not create an edge whose endpoints lie
            further apart in it than ``material_stretch · hi · L`` (``L`` the call's target length, also
            with ``adaptive`` targets: the material lies on the start surface, meshed at about ``L``); a flip
            still may where the diagonal it replaces was longer there. It keeps the material sampled where
            the surface is compressed: on the Enright test, collapses and flips on the thin sheet at T/2
            otherwise join points 3-9 L apart on the start sphere, and when the sheet thickens again the
            edge between them cuts through it and no split can find the surface between
            (``docs/deforming.md``). The price is narrower triangles while the compression lasts.
        material_stretch: see ``material``; a number > 0 (default 2).
        material_exempt_angle: degrees in ``[0, 60)``; a collapse or flip whose old faces already hold an
            angle below it is exempt from the material guard (default 0: none is), so where the guard has
            left narrow triangles the remesher may still repair them. Triangle meshes only.
        poor_collapse_angle: degrees in ``[0, 60)`` (default 0: off). A collapse whose old faces already
            hold an angle below it (a needle) may create edges up to ``max(hi, poor_collapse_hi) · L``
            instead of ``hi · L``; the split pass of the next iteration halves any that exceed ``hi · L``. On the
            Enright sheet a needle (short edge 0.29 L, angle 13°) whose collapse every orientation would
            join to a neighbour 1.4-1.5 L away was otherwise kept by that bound alone
            (``docs/deforming.md``). Triangle meshes only.
        poor_collapse_hi: see ``poor_collapse_angle``; a finite number ``> 1`` (default 1.5).
        repair_angle: degrees in ``(0, 60)`` or None (the default: off). After the ``iterations`` rounds, up
            to ``repair_iterations`` more rounds run while some triangle has an angle below it, so a step
            whose mesh came out poor gets more rounds and every other step is left as it was (a fixed
            ``iterations + 1`` changes every step). Triangle meshes only.
        repair_iterations: the most rounds ``repair_angle`` adds; an int ``>= 0`` (default 0).
        jacobians: with ``interpolation="jacobian"`` (and only then), ``{name: jacobian_name}``: the
            attribute ``jacobian_name`` ``(V, C, D)`` holds the Jacobian ``∂A/∂x`` of attribute ``name``
            ``(V, ...)`` (``C`` its channels, ``D`` the vertices' dimension), e.g. ``{"X": "J"}`` with
            ``J = ∂X/∂x`` ``(V, 3, 3)``, as :class:`~torchsurf.SurfaceTracker`'s ``material_jacobian``
            advances it. The Jacobian itself is interpolated linearly.

    Returns:
        :class:`RemeshResult` ``(vertices (V', D), faces (F', 3) or (E', 2), attributes, info)``.

    Shape:
        - vertices: ``(V, D)`` → ``(V', D)``; faces ``(F, 3)`` → ``(F', 3)``; attributes ``(V, ...)`` → ``(V', ...)``.

    Raises:
        TypeError: non-tensor or non-floating inputs, non-floating attributes, ``adaptive`` not a bool.
        ValueError: bad shapes, non-manifold or inconsistently oriented faces, an attribute with the wrong
            number of rows, an option out of range, an unknown ``flip``, ``relax``, ``collapse``,
            ``split_attributes`` or ``interpolation``; ``surface_attributes`` without a field, naming an
            attribute that is not passed or not of the vertices' shape, or with a non-finite time;
            ``material`` naming an attribute that is not passed or not of shape ``(V, k)``, or
            ``material_stretch`` not a positive number, ``material_exempt_angle`` outside ``[0, 60)``;
            ``interpolation="jacobian"`` without ``jacobians``, ``jacobians`` with another interpolation,
            or naming attributes that are not passed or a Jacobian not of shape ``(V, C, D)``;
            ``poor_collapse_angle`` outside ``[0, 60)``, ``poor_collapse_hi`` not a finite number ``> 1``;
            ``repair_angle`` outside ``(0, 60)`` or on a polyline, ``repair_iterations`` not an int ``>= 0``;
            ``chord_error`` or ``gradation`` not a finite number ``> 0``, or given without ``adaptive``;
            ``curvature`` not in :data:`CURVATURES`, given without ``adaptive``, or needing a field without one.

    Example:
        >>> import torch, torchsurf as ts
        >>> v, f = ts.icosphere(2, dtype=torch.float64)
        >>> v = v * torch.tensor([3.0, 1.0, 1.0], dtype=torch.float64)   # stretched: long edges along x
        >>> out = ts.mesh.remesh(v, f, attributes={"X": v}, iterations=3)
        >>> angle = lambda v, f: round(float(ts.mesh.min_triangle_angle(v, f).rad2deg()))
        >>> angle(v, f), angle(out.vertices, out.faces), out.attributes["X"].shape == out.vertices.shape
        (20, 41, True)
    """
    target_length, lo, hi = _check_options(target_length, lo, hi, iterations, adaptive, curvature_factor, min_scale,
                                           flip, relax_weight, relax, project_iterations, sliver_angle,
                                           max_normal_change, max_volume_change, max_passes, collapse, split_attributes,
                                           interpolation)
    chord_error, gradation = _check_sizing(chord_error, gradation, adaptive)
    curvature = _check_curvature(curvature, adaptive, field is not None)
    x, faces, attrs = _check_mesh(vertices, faces, attributes)
    D = x.shape[1]
    repair_angle, repair_iterations = _check_repair(repair_angle, repair_iterations, D)
    gradients = _check_gradients(gradients, x, field)
    surface = _check_surface_attributes(surface_attributes)
    if surface and field is None:
        raise ValueError("surface_attributes needs a field: its attributes are projected onto f(·, t_a) = 0")
    for name in surface:
        if attributes is not None and name not in attrs:
            raise ValueError(f"surface_attributes names {name!r}, which is not among the attributes {sorted(attrs)}")
        if name in attrs and tuple(attrs[name].shape) != tuple(x.shape):
            raise ValueError(f"attributes[{name!r}] is a surface attribute and must have the vertices' shape "
                             f"{tuple(x.shape)}, got {tuple(attrs[name].shape)}")
    tt = None
    if field is not None:
        d = field_dim(field)
        if d is not None and d != D:
            raise ValueError(f"vertices must have shape (V, {d}) for this field, got {tuple(x.shape)}")
        tt = as_time(0.0 if t is None else t, x)
        check_field_time(field, tt)
    V0, F0 = x.shape[0], faces.shape[0]
    with torch.no_grad():
        xd = x.detach()
        he0 = None if D == 2 else _HalfEdges(faces, V0)  # the input's: also the first pass's (ctx.half_edges)
        e = faces if D == 2 else he0.edges
        L = float(torch.linalg.vector_norm(xd[e[:, 1]] - xd[e[:, 0]], dim=-1).mean()) if target_length is None else target_length
        if not L > 0:
            raise ValueError("the input mesh has zero mean edge length: pass target_length")
        origin = xd[faces.reshape(-1)].mean(0)
        closed = _is_closed(faces, V0) if D == 2 else bool(he0.interior.all())
        vol0 = float(_signed_volume(xd, faces, origin)) if closed else math.nan
    ctx = _Ctx(field, tt, lo, hi, project_iterations, sliver_angle, max_normal_change, max_volume_change,
               vol0 if closed else 0.0, closed, origin, x.dtype)
    ctx.collapse, ctx.split, ctx.interpolation = collapse, split_attributes, interpolation
    ctx.material, ctx.material_stretch = _check_material(material, material_stretch, attrs, x.shape[0]), float(material_stretch)
    ctx.material_exempt = math.radians(_check_exempt(material_exempt_angle))
    ctx.material_L = L
    pa, ctx.poor_hi = _check_poor(poor_collapse_angle, poor_collapse_hi, hi)
    ctx.poor_angle = math.radians(pa)
    ctx.jacobians = _check_jacobians(jacobians, interpolation, attrs, x)
    ctx.surface = {k: as_time(v, x) for k, v in surface.items() if k in attrs}
    for ta in ctx.surface.values():
        check_field_time(field, ta)
    ctx.orient(x, faces, gradients)
    if he0 is not None:
        ctx._he = (faces, V0, he0)
    info = {"splits": 0, "collapses": 0, "flips": 0, "splits_rejected": 0, "collapses_rejected": 0, "flips_rejected": 0,
            "iterations": iterations, "vertices_before": V0, "faces_before": F0, "target_length": L}
    # internal per-vertex state: column 0 the target length, column 1 'touched' (1 once an operation changed
    # the vertex's star in this call; with relax='touched' only those vertices are relaxed)
    tgt = torch.stack([torch.full((V0,), L, dtype=x.dtype, device=x.device), torch.zeros(V0, dtype=x.dtype, device=x.device)], 1)
    # columns 2: cache the curvature's per-vertex input (the field's |κ| or unit normal, CURVATURES) while the
    # vertex has not moved (NaN: stale), so a later iteration evaluates the field (an order-2 jet: 41 % of an
    # Enright run with chord targets) at the new, merged and relaxed vertices only
    curv = CURVATURES[curvature](D) if adaptive else None
    if curv is not None and curv.columns:
        ctx.seed = curv.from_gradient
        seed = torch.full((V0, curv.columns), math.nan, dtype=x.dtype, device=x.device)
        if gradients is not None and curv.from_gradient is not None:
            seed[:] = curv.from_gradient(gradients)  # the caller's ∇f: no evaluation at the input vertices
        tgt = torch.cat([tgt, seed], 1)
    rounds = 0
    while rounds < iterations or (iterations > 0 and rounds < iterations + repair_iterations
                                  and _worst_angle(x, faces) < repair_angle):
        rounds += 1
        if adaptive:
            with torch.no_grad():
                cache = tgt[:, 2:].clone()
                if curv.columns:
                    si = torch.nonzero(torch.isnan(cache[:, 0])).squeeze(1)
                    if si.numel():
                        cache[si] = curv.point(field, x.detach()[si], tt)
                edges = None if D == 2 else ctx.half_edges(faces, x.shape[0]).edges
                kap = curv.combine(x.detach(), faces, cache, edges)
                kap = torch.where(torch.isfinite(kap), kap, torch.zeros_like(kap))
                if curv.columns:
                    cache = torch.where(torch.isnan(cache), torch.zeros_like(cache), cache)  # cached: never stale
                h = _adaptive_target(kap, L, curvature_factor, min_scale, chord_error)
                if gradation is not None:
                    h = _grade(h, x.detach(), faces if D == 2 else edges, gradation)
                tgt = torch.cat([h.unsqueeze(1), tgt[:, 1:2], cache], 1)
        ops = [((_split3 if D == 3 else _split2), "splits"), ((_collapse3 if D == 3 else _collapse2), "collapses")]
        if D == 3 and flip is not None:
            ops.append((lambda *args: _flip3(*args, flip), "flips"))
        for op, key in ops:
            # empty memos: the collapse and flip passes of this stage pass on what they left (see _collapse3, _flip3)
            empty = torch.zeros(0, dtype=torch.long, device=x.device)
            unchanged = torch.zeros(x.shape[0], dtype=torch.bool, device=x.device)
            ctx.collapse_memo = (empty, unchanged)
            ctx.flip_memo = (empty, torch.zeros(0, dtype=torch.bool, device=x.device), unchanged)
            ctx.split_memo = None
            for _p in range(max_passes):  # passes of one operation until none applies
                x, faces, attrs, tgt, n_ok, rej = op(x, faces, attrs, tgt, ctx)
                info[key] += n_ok
                info[key + "_rejected"] += rej
                if n_ok == 0:
                    break
        if D == 3 and relax_weight > 0:
            movable = None
            if relax != "all":
                # "poor": only the corners of poor triangles, so every other vertex keeps x and its attributes
                movable = tgt[:, 1] > 0 if relax != "poor" else torch.zeros_like(tgt[:, 1], dtype=torch.bool)
                with torch.no_grad():  # and the corners of poor triangles, which only relaxation repairs
                    pf = x.detach()[faces]
                    poor = _tri_min_angle(pf[:, 0], pf[:, 1], pf[:, 2]) < _RELAX_ANGLE
                movable = movable.index_put((faces[poor].reshape(-1),), torch.ones((), dtype=torch.bool, device=x.device))
                if relax == "touched_ring":
                    e = ctx.half_edges(faces, x.shape[0]).edges
                    ring = torch.zeros_like(movable)
                    ring[e[:, 0][movable[e[:, 1]]]] = True
                    ring[e[:, 1][movable[e[:, 0]]]] = True
                    movable = movable | ring
            x_before = x
            x, attrs = _relax3(x, faces, attrs, ctx, relax_weight, movable)
            if tgt.shape[1] > 2:
                with torch.no_grad():
                    tgt = tgt.clone()
                    tgt[(x.detach() != x_before.detach()).any(-1), 2:] = math.nan  # moved: its cache is stale
    with torch.no_grad():
        vol1 = float(_signed_volume(x.detach(), faces, origin)) if closed else math.nan
    info.update(iterations=rounds, vertices_after=int(x.shape[0]), faces_after=int(faces.shape[0]), volume_before=vol0,
                volume_after=vol1, volume_change=(vol1 - vol0) / abs(vol0) if closed and vol0 != 0 else math.nan)
    return RemeshResult(x, faces, attrs, info)


@strict_options
class Remesher(nn.Module):
    r"""Module form of :func:`remesh`: the options are fixed at construction, the mesh is passed to forward.

    Args:
        field: optional default field (``forward``'s ``field`` overrides it; it is not registered as a
            submodule, so the remesher holds no parameters of its own).
        target_length, lo, hi, iterations, adaptive, curvature_factor, min_scale, flip, relax_weight, relax,
        project_iterations, sliver_angle, max_normal_change, max_volume_change, max_passes, collapse,
        split_attributes, interpolation, surface_attributes, material, material_stretch, material_exempt_angle,
        jacobians, poor_collapse_angle, poor_collapse_hi, chord_error, gradation, curvature, repair_angle,
        repair_iterations: as :func:`remesh`.

    Example:
        >>> import torch, torchsurf as ts
        >>> v, f = ts.icosphere(1, dtype=torch.float64)
        >>> out = ts.mesh.Remesher(target_length=0.3, iterations=2)(v, f)
        >>> out.faces.shape[1], out.info["splits"] > 0
        (3, True)
    """

    def __init__(self, target_length: Optional[float] = None, lo: float = 0.8, hi: float = 4.0 / 3.0,
                 iterations: int = 5, adaptive: bool = False, curvature_factor: float = 1.0, min_scale: float = 0.2,
                 flip: Optional[str] = "delaunay", relax_weight: float = 0.5, relax: str = "all", project_iterations: int = 3,
                 sliver_angle: float = 10.0, max_normal_change: float = 60.0,
                 max_volume_change: Optional[float] = 1e-3, max_passes: int = 4, collapse: str = "midpoint",
                 split_attributes: str = "midpoint", interpolation: str = "linear",
                 surface_attributes: Optional[Dict[str, float]] = None, material: Optional[str] = None,
                 material_stretch: float = 2.0, material_exempt_angle: float = 0.0,
                 jacobians: Optional[Dict[str, str]] = None, poor_collapse_angle: float = 0.0,
                 poor_collapse_hi: float = 1.5, chord_error: Optional[float] = None,
                 gradation: Optional[float] = None, curvature: Optional[str] = None,
                 repair_angle: Optional[float] = None, repair_iterations: int = 0,
                 field: Optional[Field] = None) -> None:
        super().__init__()
        target_length, lo, hi = _check_options(target_length, lo, hi, iterations, adaptive, curvature_factor,
                                               min_scale, flip, relax_weight, relax, project_iterations, sliver_angle,
                                               max_normal_change, max_volume_change, max_passes, collapse,
                                               split_attributes, interpolation)
        self.options = dict(target_length=target_length, lo=lo, hi=hi, iterations=iterations, adaptive=adaptive,
                            curvature_factor=curvature_factor, min_scale=min_scale, flip=flip,
                            relax_weight=relax_weight, relax=relax, project_iterations=project_iterations,
                            sliver_angle=sliver_angle, max_normal_change=max_normal_change,
                            max_volume_change=max_volume_change, max_passes=max_passes, collapse=collapse,
                            split_attributes=split_attributes, interpolation=interpolation,
                            surface_attributes=_check_surface_attributes(surface_attributes) or None,
                            material=_check_material(material, material_stretch), material_stretch=material_stretch,
                            material_exempt_angle=_check_exempt(material_exempt_angle),
                            jacobians=_check_jacobians(jacobians, interpolation) or None,
                            poor_collapse_angle=_check_poor(poor_collapse_angle, poor_collapse_hi, hi)[0],
                            poor_collapse_hi=poor_collapse_hi)
        self.options["chord_error"], self.options["gradation"] = _check_sizing(chord_error, gradation, adaptive)
        self.options["curvature"] = _check_curvature(curvature, adaptive)
        _check_repair(repair_angle, repair_iterations, 3)  # the dimension is checked again in forward
        self.options["repair_angle"], self.options["repair_iterations"] = repair_angle, repair_iterations
        self._field = [field]  # a list, so nn.Module does not register the field as a submodule

    def forward(self, vertices: Tensor, faces: Tensor, field: Optional[Field] = None, t: Tensor | float | None = None,
                attributes: Optional[Dict[str, Tensor]] = None, gradients: Optional[Tensor] = None) -> RemeshResult:
        return remesh(vertices, faces, field if field is not None else self._field[0], t, attributes,
                      gradients=gradients, **self.options)

    def extra_repr(self) -> str:
        return ", ".join(f"{k}={v!r}" for k, v in self.options.items())
