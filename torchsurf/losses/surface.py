r"""Distances to a surface: exact point-to-mesh distance and the implicit residual ``|f(x, t)|``.

:func:`closest_point_on_mesh` finds, for every point, the nearest point on a triangle mesh (or polyline)
with the standard closest-point-on-triangle region test (Ericson, *Real-Time Collision Detection*, §5.1.5)
evaluated under ``torch.no_grad`` for the candidate faces of a uniform-grid broad phase over the faces'
bounding balls (``search="grid"``, the default for large inputs) or for blocks of ``chunk_size`` points ×
``chunk_size`` faces (``search="brute"``), which select the same face; then the
closest point on the selected face is recomputed with autograd, so the result is differentiable with
respect to the points and the mesh vertices (piecewise: the formula of the Voronoi region the point is in).
"""
from __future__ import annotations

from typing import Sequence, Tuple, Union

import torch
from torch import Tensor, nn

from .._checks import as_time, check_finite, check_tensor, strict_options
from ..fields.base import Field, check_field_time, field_dim
from ..mesh.projection import field_value_and_grad
from ._common import check_chunk_size, check_point_batch, chunked_argmin, check_reduction, is_list, reduce, safe_sqrt
from .sampling import _check_mesh

__all__ = ["closest_point_on_triangles", "closest_point_on_segments", "closest_point_on_mesh",
           "point_to_mesh_distance", "implicit_residual", "PointToMeshDistance", "ImplicitResidual"]


def _dot(a: Tensor, b: Tensor) -> Tensor:
    """``Σ_d a_d b_d`` over the last dimension (broadcasting), summed in a fixed order: the same bits for a
    pair whatever the layout of the batch it is computed in (the grid and the blocked search must agree to
    the last bit, ties included), and several times faster than ``(a * b).sum(-1)`` over 3 elements on CPU."""
    out = a[..., 0] * b[..., 0]
    for d in range(1, a.shape[-1]):
        out = out + a[..., d] * b[..., d]
    return out


def _safe_div(a: Tensor, b: Tensor) -> Tensor:
    ok = b > 0
    return torch.where(ok, a / torch.where(ok, b, torch.ones_like(b)), torch.zeros_like(a))


def _triangle_coeffs(ap: Tensor, ab: Tensor, ac: Tensor) -> Tuple[Tensor, Tensor]:
    """Coefficients ``(v, w)`` of the closest point ``a + v·ab + w·ac`` of triangle ``(a, b, c)`` to ``p``.

    ``ap = p − a``, ``ab = b − a``, ``ac = c − a``, broadcasting ``(..., 3)``. Ericson's region test with
    the vertex/edge regions in his order of precedence; every division is guarded, so no branch produces a
    NaN that ``torch.where`` would pass on to the gradient. Degenerate (zero-area) triangles fall into an
    edge or vertex region, or get clamped interior coefficients, i.e. a point on the triangle.
    """
    d1 = _dot(ab, ap)
    d2 = _dot(ac, ap)
    aa = _dot(ab, ab)
    bc = _dot(ab, ac)
    cc = _dot(ac, ac)
    d3, d4 = d1 - aa, d2 - bc  # ab·bp, ac·bp
    d5, d6 = d1 - bc, d2 - cc  # ab·cp, ac·cp
    vc = d1 * d4 - d3 * d2
    vb = d5 * d2 - d1 * d6
    va = d3 * d6 - d5 * d4
    zero, one = torch.zeros_like(d1), torch.ones_like(d1)
    # interior (lowest precedence), clamped onto the triangle (only matters for degenerate triangles)
    det = va + vb + vc
    v = _safe_div(vb, det).clamp(0, 1)
    w = torch.minimum(_safe_div(vc, det).clamp(0, 1), 1 - v)
    # edge BC
    e43, e56 = d4 - d3, d5 - d6
    sel = (va <= 0) & (e43 >= 0) & (e56 >= 0)
    wbc = _safe_div(e43, e43 + e56)
    v, w = torch.where(sel, 1 - wbc, v), torch.where(sel, wbc, w)
    # edge AC
    sel = (vb <= 0) & (d2 >= 0) & (d6 <= 0)
    v, w = torch.where(sel, zero, v), torch.where(sel, _safe_div(d2, d2 - d6), w)
    # vertex C
    sel = (d6 >= 0) & (d5 <= d6)
    v, w = torch.where(sel, zero, v), torch.where(sel, one, w)
    # edge AB
    sel = (vc <= 0) & (d1 >= 0) & (d3 <= 0)
    v, w = torch.where(sel, _safe_div(d1, d1 - d3), v), torch.where(sel, zero, w)
    # vertex B
    sel = (d3 >= 0) & (d4 <= d3)
    v, w = torch.where(sel, one, v), torch.where(sel, zero, w)
    # vertex A (highest precedence)
    sel = (d1 <= 0) & (d2 <= 0)
    v, w = torch.where(sel, zero, v), torch.where(sel, zero, w)
    return v, w


@strict_options
def closest_point_on_triangles(p: Tensor, a: Tensor, b: Tensor, c: Tensor) -> Tensor:
    r"""Closest point to ``p`` on the triangle ``(a, b, c)``, elementwise with broadcasting.

    Differentiable (piecewise) with respect to all four arguments. No input checks: shapes ``(..., 3)``
    that broadcast together.

    Example:
        >>> import torch
        >>> from torchsurf.losses import closest_point_on_triangles
        >>> a, b, c = torch.tensor([0.0, 0, 0]), torch.tensor([1.0, 0, 0]), torch.tensor([0.0, 1, 0])
        >>> closest_point_on_triangles(torch.tensor([[0.2, 0.2, 1.0], [2.0, -1.0, 0.0]]), a, b, c)
        tensor([[0.2000, 0.2000, 0.0000],
                [1.0000, 0.0000, 0.0000]])
    """
    ab, ac = b - a, c - a
    v, w = _triangle_coeffs(p - a, ab, ac)
    return a + v.unsqueeze(-1) * ab + w.unsqueeze(-1) * ac


def _segment_coeff(ap: Tensor, ab: Tensor) -> Tensor:
    return _safe_div(_dot(ap, ab), _dot(ab, ab)).clamp(0, 1)


@strict_options
def closest_point_on_segments(p: Tensor, a: Tensor, b: Tensor) -> Tensor:
    """Closest point to ``p`` on the segment ``[a, b]``, elementwise with broadcasting, any dimension.

    Example:
        >>> import torch
        >>> from torchsurf.losses import closest_point_on_segments
        >>> closest_point_on_segments(torch.tensor([3.0, 1.0]), torch.tensor([0.0, 0.0]), torch.tensor([2.0, 0.0]))
        tensor([2., 0.])
    """
    ab = b - a
    return a + _segment_coeff(p - a, ab).unsqueeze(-1) * ab


def _residual(p: Tensor, corners: Tensor) -> Tensor:
    """``p − closest`` for points ``p`` ``(..., D)`` and face corners ``(..., k, D)`` (broadcasting)."""
    a = corners[..., 0, :]
    ap = p - a
    ab = corners[..., 1, :] - a
    if corners.shape[-2] == 2:
        return ap - _segment_coeff(ap, ab).unsqueeze(-1) * ab
    ac = corners[..., 2, :] - a
    v, w = _triangle_coeffs(ap, ab, ac)
    return ap - v.unsqueeze(-1) * ab - w.unsqueeze(-1) * ac


#: Searches of :func:`closest_point_on_mesh`: ``"brute"`` (every point against every face, in blocks),
#: ``"grid"`` (uniform-grid broad phase, the same answer) and ``"auto"`` (the grid from
#: :data:`_GRID_MIN_PAIRS` point–face pairs on).
SEARCHES = ("auto", "grid", "brute")
#: Point–face pairs from which ``search="auto"`` takes the grid. Below it the blocked search, which has no
#: set-up, is as fast or faster. Measured (``benchmarks/closest_point.py``, float64, one thread of a shared
#: 2-core CPU, vertices of a re-extraction of a blob field against the old mesh's faces): brute/grid time
#: 0.61 at 1.8·10^4 pairs, 1.16 at 9.2·10^4, 2.4 at 3.0·10^5, 5.9 at 1.4·10^6.
_GRID_MIN_PAIRS = 1 << 16
#: Points per neighbour query of the grid search (its temporaries are O(points · candidates)).
_GRID_CHUNK = 2048


def _check_search(search: object) -> str:
    if not isinstance(search, str) or search not in SEARCHES:
        raise ValueError(f"search must be one of {SEARCHES}, got {search!r}")
    return search


def _nearest_face_brute(p: Tensor, tri: Tensor, chunk_size: int) -> Tensor:
    """Index ``(B, N)`` of the nearest face for points ``(B, N, D)`` and face corners ``(B, F, k, D)``: every
    pair, in blocks of ``chunk_size²`` (ties go to the lowest face index)."""
    p, tri = p.detach(), tri.detach()

    def sq_distance(i0, i1, j0, j1):  # (B, c, cf)
        r = _residual(p[:, i0:i1, None, :], tri[:, None, j0:j1])
        return _dot(r, r)

    return chunked_argmin(sq_distance, p.shape[1], tri.shape[1], chunk_size, p)


def _nearest_face_grid(p: Tensor, tri: Tensor, chunk_size: int) -> Tensor:
    r"""Index ``(N,)`` of the nearest face for points ``(N, D)`` (D = 2 or 3) and face corners ``(F, k, D)``,
    with a uniform-grid broad phase; the same index as :func:`_nearest_face_brute`.

    Every face lies in the ball of radius ``R_j`` about its centroid ``c_j``. A face that is not a candidate,
    ``|p − c_j| >= R_j + r`` (the exact test of :class:`~torchsurf.geometry.neighbors.UniformGrid`), is at
    distance ``>= |p − c_j| − R_j >= r`` from ``p``; so when the nearest candidate is closer than ``r`` no
    other face is as close, and the candidate with the smallest squared distance (the lowest index among
    equal ones) is the blocked search's answer. The comparison is made against ``r − δ_p``, ``δ_p`` a bound
    on the rounding of the centroids, radii, distance test and residuals (a few ulps of the coordinates), so
    the argument holds for the computed distances too; the candidates' squared distances are the blocked
    search's expressions (:func:`_dot`, fixed summation order), so equal pairs give equal bits. Points not
    settled (farther than about ``r`` from the mesh) try a radius 4 times larger, then the blocked search
    over all faces. The few faces larger than 4 median sizes (they would make every cell as large as they
    are) are searched against every point directly.
    """
    from ..geometry.neighbors import UniformGrid

    p, tri = p.detach(), tri.detach()
    N, D = p.shape
    dev = p.device
    c = tri.mean(1)  # (F, D)
    R = torch.linalg.vector_norm(tri - c[:, None], dim=-1).amax(1)
    # Rounding bound per point: 64 D ulps of the largest coordinate involved (the mesh's or the point's).
    eps = torch.finfo(p.dtype).eps
    delta = 64 * D * eps * (p.abs().amax(-1) + tri.abs().amax())  # (N,)
    large = R > 4 * R.median()
    small, big = torch.nonzero(~large).flatten(), torch.nonzero(large).flatten()
    best = torch.full((N,), float("inf"), dtype=p.dtype, device=dev)
    idx = torch.zeros(N, dtype=torch.long, device=dev)
    if big.numel():  # the large faces against every point
        j = _nearest_face_brute(p[None], tri[big][None], chunk_size)[0]
        r = _residual(p, tri[big[j]])
        best, idx = _dot(r, r), big[j]
    todo = torch.arange(N, device=dev)
    radius = 2 * float(R[small].median()) if small.numel() else 0.0
    if radius > 0:
        c_s, R_s, tri_s = c[small], R[small], tri[small]
        for rnd in range(2):  # radius, then 4 · radius
            grid = UniformGrid(c_s, R_s + radius)
            step = _GRID_CHUNK if rnd == 0 else max(1, _GRID_CHUNK // 16)  # 4x the radius: ~16x the candidates
            left = []
            for s in range(0, todo.numel(), step):  # chunks of points bound the (n, K) temporaries
                ids = todo[s:s + step]
                cand, mask = grid.query(p[ids])  # (n, K), each row sorted by face index, padding last
                b, bi = best[ids], idx[ids]
                if cand.shape[1]:
                    r = _residual(p[ids, None, :], tri_s[cand])
                    d2 = torch.where(mask, _dot(r, r), torch.full_like(b[:, None], float("inf")))
                    k = d2.argmin(-1, keepdim=True)  # the first of equal minima: the lowest face index
                    dk, jk = d2.gather(-1, k)[:, 0], small[cand.gather(-1, k)[:, 0]]
                    better = (dk < b) | ((dk == b) & (jk < bi))
                    b, bi = torch.where(better, dk, b), torch.where(better, jk, bi)
                    best[ids], idx[ids] = b, bi
                margin = (radius - delta[ids]).clamp_min(0)
                left.append(ids[~(b < margin * margin)])
            todo = torch.cat(left)
            if todo.numel() == 0:
                break
            radius *= 4.0
    if todo.numel():  # far from the mesh (or no usable grid): every face
        idx[todo] = _nearest_face_brute(p[todo][None], tri[None], chunk_size)[0]
    return idx


def _nearest_face(p: Tensor, tri: Tensor, chunk_size: int, search: str = "auto") -> Tensor:
    """Index ``(B, N)`` of the nearest face for points ``(B, N, D)`` and face corners ``(B, F, k, D)`` (ties
    go to the lowest face index); ``search`` as :func:`closest_point_on_mesh`."""
    B, N, D = p.shape
    F = tri.shape[1]
    grid = search == "grid" or (search == "auto" and N * F >= _GRID_MIN_PAIRS)
    if not grid or D not in (2, 3) or N == 0 or F == 0:
        return _nearest_face_brute(p, tri, chunk_size)
    with torch.no_grad():
        return torch.stack([_nearest_face_grid(p[b], tri[b], chunk_size) for b in range(B)])  # loop over the batch


def _prepare(points, vertices, faces) -> Tuple[Tensor, Tensor, Tensor, bool]:
    p3, bp = check_point_batch(points, "points")
    v3, bv, f = _check_mesh(vertices, faces, "vertices", "faces")
    if p3.shape[-1] != v3.shape[-1]:
        raise ValueError(f"points and vertices must have the same dimension D, got {p3.shape[-1]} and {v3.shape[-1]}")
    if p3.dtype != v3.dtype or p3.device != v3.device:
        raise ValueError(f"points and vertices must have the same dtype and device, got {p3.dtype}/{p3.device} "
                         f"and {v3.dtype}/{v3.device}")
    if bv and not bp:
        raise ValueError(f"batched vertices (B, V, D) need batched points (B, N, D), got points {tuple(points.shape)}")
    if bv and v3.shape[0] != p3.shape[0]:
        raise ValueError(f"points and vertices must have the same batch size, got {p3.shape[0]} and {v3.shape[0]}")
    if bp and not bv:
        v3 = v3.expand(p3.shape[0], -1, -1)
    return p3, v3, f, bp


def _closest(p3: Tensor, v3: Tensor, f: Tensor, chunk_size: int, search: str = "auto") -> Tuple[Tensor, Tensor]:
    tri = v3[:, f]  # (B, F, k, D)
    idx = _nearest_face(p3, tri, chunk_size, search)
    sel = tri.gather(1, idx[:, :, None, None].expand(-1, -1, tri.shape[2], tri.shape[3]))  # (B, N, k, D)
    return _residual(p3, sel), idx


def _barycentric_weights(p3: Tensor, v3: Tensor, f: Tensor, idx: Tensor) -> Tensor:
    """Weights ``(B, N, k)`` of the closest point of face ``idx`` ``(B, N)`` to ``p3`` ``(B, N, D)`` in its
    corners: ``(1 − v − w, v, w)`` for triangles (the region test's own coefficients), ``(1 − s, s)`` for
    segments. They sum to one and are non-negative."""
    tri = v3[:, f]
    sel = tri.gather(1, idx[:, :, None, None].expand(-1, -1, tri.shape[2], tri.shape[3]))  # (B, N, k, D)
    a = sel[..., 0, :]
    if f.shape[1] == 2:
        s = _segment_coeff(p3 - a, sel[..., 1, :] - a)
        return torch.stack([1 - s, s], dim=-1)
    v, w = _triangle_coeffs(p3 - a, sel[..., 1, :] - a, sel[..., 2, :] - a)
    return torch.stack([(1 - v - w).clamp_min(0), v, w], dim=-1)  # clamp: -1e-17 from rounding


@strict_options
def closest_point_on_mesh(points: Tensor, vertices: Tensor, faces: Tensor,
                          chunk_size: int = 512, return_weights: bool = False, search: str = "auto"):
    r"""Nearest point on a triangle mesh (or polyline) for every point.

    Args:
        points: ``(N, D)`` or ``(B, N, D)``, floating, finite.
        vertices: ``(V, D)`` (one mesh, shared by a batch of points) or ``(B, V, D)`` (one per batch entry,
            sharing ``faces``); same dtype and device as ``points``.
        faces: ``(F, 3)`` triangles (D = 3) or ``(F, 2)`` segments; need not be manifold.
        chunk_size: block side of the search (``chunk_size²`` point–face pairs per block).
        return_weights: also return the barycentric weights of the closest point in its face's corners.
        search: ``"brute"``: every point against every face, ``O(N · F)``; ``"grid"``: a uniform-grid broad
            phase over the faces' bounding balls (:class:`~torchsurf.geometry.neighbors.UniformGrid`), about
            ``O((N + F) · K)`` for points near the mesh, ``K`` the faces within reach; points farther than
            about 8 median face radii from the mesh fall back to every face. Both give the same nearest face
            (ties to the lowest index) and so the same outputs, to the bit. ``"auto"`` (default): the grid
            from 2^16 point–face pairs on, where D is 2 or 3 (other D: the blocked search).

    Returns:
        ``(closest, sq_dist, face_index)``: ``(N, D)``, ``(N,)``, ``(N,)`` (batched: leading ``B``).
        ``closest`` and ``sq_dist`` are differentiable with respect to ``points`` and ``vertices``.
        With ``return_weights``, a fourth output ``(N, k)`` (``k`` = 3 triangles, 2 segments): non-negative
        weights summing to one, ``closest = Σ_j weights[:, j] · vertices[faces[face_index, j]]``.

    Example:
        >>> import torch
        >>> from torchsurf.losses import closest_point_on_mesh
        >>> v = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]])
        >>> q, d2, i = closest_point_on_mesh(torch.tensor([[0.2, 0.2, 0.5]]), v, torch.tensor([[0, 1, 2]]))
        >>> q, d2
        (tensor([[0.2000, 0.2000, 0.0000]]), tensor([0.2500]))
    """
    p3, v3, f, bp = _prepare(points, vertices, faces)
    chunk_size = check_chunk_size(chunk_size)
    r, idx = _closest(p3, v3, f, chunk_size, _check_search(search))
    q, d2 = p3 - r, _dot(r, r)
    out = (q, d2, idx) + ((_barycentric_weights(p3, v3, f, idx),) if return_weights else ())
    return out if bp else tuple(o[0] for o in out)


@strict_options
def point_to_mesh_distance(points: Union[Tensor, Sequence[Tensor]], vertices: Union[Tensor, Sequence[Tensor]],
                           faces: Union[Tensor, Sequence[Tensor]], squared: bool = False, reduction: str = "mean",
                           chunk_size: int = 512, search: str = "auto"):
    r"""Exact distance from every point to a target triangle mesh (or polyline), reduced.

    ``d_i = min_f |x_i − Π_f(x_i)|`` with ``Π_f`` the closest point on face ``f`` (see
    :func:`closest_point_on_mesh`). Differentiable with respect to ``points`` and ``vertices`` (a zero
    distance has a zero gradient when ``squared=False``).

    Args:
        points: ``(N, D)``, ``(B, N, D)`` or a list of ``(N_b, D)``.
        vertices: ``(V, D)``, ``(B, V, D)`` or a list (one mesh per list entry of ``points``).
        faces: ``(F, 3)`` / ``(F, 2)``, or a list for list inputs (a single tensor is shared).
        squared: squared distances instead of distances (default ``False``).
        reduction: ``"mean"`` (over points, then over the batch), ``"sum"`` or ``"none"``.
        chunk_size: block side of the search.
        search: ``"auto"``, ``"grid"`` or ``"brute"``, as :func:`closest_point_on_mesh` (same result).

    Returns:
        0-dim tensor, or per-point distances ``(N,)`` / ``(B, N)`` / a list for ``reduction="none"``.

    Raises:
        ValueError: bad shapes, indices or options, non-finite inputs, mismatched dtype/device/batch.
        TypeError: non-tensor inputs, non-floating points, non-integer faces.

    Example:
        >>> import torch
        >>> from torchsurf.losses import point_to_mesh_distance
        >>> from torchsurf import icosphere
        >>> v, f = icosphere(2, dtype=torch.float64)
        >>> x = torch.tensor([[0.0, 0.0, 2.0]], dtype=torch.float64)
        >>> round(float(point_to_mesh_distance(x, v, f)), 6)
        1.0
    """
    reduction = check_reduction(reduction)
    chunk_size = check_chunk_size(chunk_size)
    search = _check_search(search)
    if is_list(points) or is_list(vertices):
        if not (is_list(points) and is_list(vertices)) or len(points) != len(vertices) or len(points) == 0:
            raise ValueError("points and vertices must both be non-empty lists of the same length, or both tensors")
        fs = list(faces) if is_list(faces) else [faces] * len(points)
        if len(fs) != len(points):
            raise ValueError(f"faces must be a tensor or a list of length {len(points)}, got {len(fs)}")
        out = [point_to_mesh_distance(p, v, fb, squared, "none", chunk_size, search) for p, v, fb in zip(points, vertices, fs)]
        if reduction == "none":
            return out
        return torch.stack([reduce(d, reduction) for d in out]).mean() if reduction == "mean" else \
            torch.stack([d.sum() for d in out]).sum()
    p3, v3, f, bp = _prepare(points, vertices, faces)
    r, _ = _closest(p3, v3, f, chunk_size, search)
    d = _dot(r, r)
    if not squared:
        d = safe_sqrt(d)
    if not bp:
        d = d[0]
    if reduction == "mean" and bp:
        return d.mean(-1).mean()
    return reduce(d, reduction)


@strict_options
def implicit_residual(field: Field, x: Tensor, t: Union[Tensor, float], normalize: bool = False,
                      squared: bool = False, reduction: str = "mean", eps: float = 1e-12) -> Tensor:
    r"""Residual of the implicit surface equation at points: ``|f(x, t)|`` (or ``|f| / |∇f|``).

    With ``normalize=True`` the residual is the first-order distance estimate ``|f| / max(|∇f|, eps)`` of
    a point to the zero set (the length of one eq-11 Newton step), with ``∇f`` by ``torch.func``
    (:func:`torchsurf.mesh.field_value_and_grad`), so the result stays differentiable with respect to
    ``x``, ``t`` and the field's parameters. Where ``|∇f| <= eps`` (e.g. outside a blob field's support,
    where ``f`` is constant) the estimate is ``|f| / eps``, a very large value with a zero gradient in ``x``:
    keep such points out of the loss, or use ``normalize=False``.

    Args:
        field: any field ``f(x, t)``.
        x: points ``(..., D)``, floating, finite; D must match ``field.dim`` when the field declares one.
        t: time, float or 0-dim tensor.
        normalize: divide by ``|∇f|``.
        squared: return the square of the residual.
        reduction: ``"mean"``, ``"sum"`` or ``"none"`` (shape ``(...)``).
        eps: floor of ``|∇f|`` when normalising, positive.

    Returns:
        0-dim tensor, or ``(...)`` for ``reduction="none"``.

    Example:
        >>> import torch
        >>> from torchsurf.losses import implicit_residual
        >>> field = lambda x, t: 1.0 - (x * x).sum(-1)  # unit sphere, positive inside
        >>> x = torch.tensor([[0.0, 0.0, 2.0]])
        >>> implicit_residual(field, x, 0.0), implicit_residual(field, x, 0.0, normalize=True)
        (tensor(3.), tensor(0.7500))
    """
    x = check_tensor(x, "x")
    if x.dim() < 1 or x.shape[-1] not in (2, 3):
        raise ValueError(f"x must have shape (..., D) with D in (2, 3), got {tuple(x.shape)}")
    if not x.is_floating_point():
        raise TypeError(f"x must be a floating point tensor, got {x.dtype}")
    check_finite(x, "x")
    d = field_dim(field)
    if d is not None and d != x.shape[-1]:
        raise ValueError(f"x must have shape (..., {d}) for this field, got {tuple(x.shape)}")
    reduction = check_reduction(reduction)
    if not (isinstance(eps, (int, float)) and eps > 0):
        raise ValueError(f"eps must be a positive float, got {eps!r}")
    t = as_time(t, x)
    check_field_time(field, t)
    lead = x.shape[:-1]
    xf = x.reshape(-1, x.shape[-1])
    if normalize:
        f, g = field_value_and_grad(field, xf, t)
        r = f.abs() / torch.linalg.vector_norm(g, dim=-1).clamp_min(eps)
    else:
        r = field(xf, t).abs()
    if squared:
        r = r * r
    return reduce(r.reshape(lead), reduction)


@strict_options
class PointToMeshDistance(nn.Module):
    r"""Module form of :func:`point_to_mesh_distance`: ``PointToMeshDistance(...)(points, vertices, faces)``.

    Args:
        squared, reduction, chunk_size, search: as :func:`point_to_mesh_distance`.

    Example:
        >>> import torch
        >>> from torchsurf.losses import PointToMeshDistance
        >>> from torchsurf import icosphere
        >>> v, f = icosphere(2, dtype=torch.float64)
        >>> PointToMeshDistance(reduction="none")(torch.zeros(1, 3, dtype=torch.float64), v, f).shape
        torch.Size([1])
    """

    def __init__(self, squared: bool = False, reduction: str = "mean", chunk_size: int = 512,
                 search: str = "auto") -> None:
        super().__init__()
        self.squared = bool(squared)
        self.reduction = check_reduction(reduction)
        self.chunk_size = check_chunk_size(chunk_size)
        self.search = _check_search(search)

    def forward(self, points, vertices, faces):
        return point_to_mesh_distance(points, vertices, faces, self.squared, self.reduction, self.chunk_size,
                                      self.search)

    def extra_repr(self) -> str:
        return (f"squared={self.squared}, reduction={self.reduction!r}, chunk_size={self.chunk_size}, "
                f"search={self.search!r}")


@strict_options
class ImplicitResidual(nn.Module):
    r"""Module form of :func:`implicit_residual`: ``ImplicitResidual(...)(field, x, t)``.

    Args:
        normalize, squared, reduction, eps: as :func:`implicit_residual`.

    Example:
        >>> import torch
        >>> from torchsurf.losses import ImplicitResidual
        >>> field = lambda x, t: 1.0 - (x * x).sum(-1)
        >>> ImplicitResidual(normalize=True)(field, torch.tensor([[0.0, 0.0, 2.0]]), 0.0)
        tensor(0.7500)
    """

    def __init__(self, normalize: bool = False, squared: bool = False, reduction: str = "mean",
                 eps: float = 1e-12) -> None:
        super().__init__()
        if not (isinstance(eps, (int, float)) and eps > 0):
            raise ValueError(f"eps must be a positive float, got {eps!r}")
        self.normalize, self.squared, self.eps = bool(normalize), bool(squared), float(eps)
        self.reduction = check_reduction(reduction)

    def forward(self, field: Field, x: Tensor, t: Union[Tensor, float]) -> Tensor:
        return implicit_residual(field, x, t, self.normalize, self.squared, self.reduction, self.eps)

    def extra_repr(self) -> str:
        return f"normalize={self.normalize}, squared={self.squared}, reduction={self.reduction!r}, eps={self.eps}"
