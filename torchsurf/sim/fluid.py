r"""Fluids with many particles: a neighbour-grid blob field and the SPH velocity of the fluid at any point.

:class:`GridKeyframedBlobField` is :class:`~torchsurf.fields.KeyframedBlobField` whose value and gradient
(``forward``, ``value_and_grad``: what marching cubes, eq-11 projection and fairing call) meet only the
particles whose support holds the point, found on the uniform grid of
:class:`~torchsurf.geometry.neighbors.UniformGrid` (the jets already do so through the ``"blob"`` backend).
The dense eq-12 sum of :class:`~torchsurf.fields.BlobField` forms an ``(N, P)`` array: 65,536 marching-cubes
points against 20k particles would be 10 GB per chunk.

:func:`sph_interpolate` is the SPH interpolation ``A(x) = Σ_j A_j W(|x − x_j|, h) / Σ_j W(|x − x_j|, h)``
(Shepard-normalised, so it is exact for a constant field and needs no particle densities; at a free
surface, where the plain sum ``Σ_j V_j A_j W`` lacks the missing neighbours, it does not shrink towards 0)
with SPlisHSPlasH's default cubic spline kernel of support ``h`` (its ``supportRadius`` is ``4 r``).
:func:`fluid_velocity` applies it to the particle velocities of a keyframed field: the fluid's own velocity
at the mesh vertices, the reference of the ``sph_stairs`` experiments.
"""
from __future__ import annotations

import math
from typing import Optional, Tuple

import torch
from torch import Tensor

from .._checks import as_time, check_finite, check_points, check_tensor
from ..fields.keyframes import KeyframedBlobField
from ..geometry.neighbors import UniformGrid

__all__ = ["GridKeyframedBlobField", "grid_blob_value_and_grad", "cubic_spline_kernel", "sph_interpolate",
           "fluid_velocity", "SPH_SUPPORT_FACTOR"]

#: SPlisHSPlasH's kernel support radius in particle radii (``supportRadius = 4 · particleRadius``).
SPH_SUPPORT_FACTOR = 4.0

#: Query points per neighbour-grid call (the query's temporaries are O(points · candidates)).
_CHUNK = 4096


def _chunks(n: int, chunk: int):
    return range(0, max(n, 0), max(1, chunk))


def grid_blob_value_and_grad(x: Tensor, centers: Tensor, radii: Tensor, weights: Tensor, threshold: float,
                             grid: Optional[UniformGrid] = None, need_grad: bool = True,
                             chunk: int = _CHUNK) -> Tuple[Tensor, Optional[Tensor]]:
    r"""Eq 12, ``f(x) = Σ w (1 − |x − c|²/σ²)³₊ − T``, and ``∇f``, over the grid neighbours of each point.

    Args:
        x: ``(N, D)`` points. centers: ``(P, D)``. radii: ``(P,)`` σ. weights: ``(P,)``. threshold: T.
        grid: a :class:`~torchsurf.geometry.neighbors.UniformGrid` of ``centers`` and ``radii`` (built here
            when ``None``).
        need_grad: also return ``∇f`` (else ``None``).
        chunk: points per neighbour query.

    Returns:
        ``f (N,)`` and ``∇f (N, D)`` (or ``None``), differentiable in ``x`` and the particle tensors (the
        neighbour lists themselves carry no gradient; the kernel is C² at the support's edge).

    Example:
        >>> import torch
        >>> from torchsurf.sim.fluid import grid_blob_value_and_grad
        >>> c = torch.zeros(1, 3, dtype=torch.float64)
        >>> f, g = grid_blob_value_and_grad(torch.zeros(2, 3, dtype=torch.float64), c, torch.ones(1, dtype=torch.float64),
        ...                                 torch.ones(1, dtype=torch.float64), 0.5)
        >>> f.tolist(), g.abs().max().item()
        ([0.5, 0.5], 0.0)
    """
    if grid is None:
        grid = UniformGrid(centers, radii)
    N, D = x.shape
    a_all = 1.0 / (radii * radii)
    vals, grads = [], []
    for i in _chunks(N, chunk):
        xs = x[i:i + chunk]
        idx, mask = grid.query(xs)  # (n, K)
        flat = idx.reshape(-1)
        # 1-D gathers per axis (not centers[idx]: (n, K, D) advanced indexing), and |u|² summed axis by
        # axis: the same arithmetic as (u * u).sum(-1), at a fraction of its cost on a last axis of D.
        us = [xs[:, d, None] - centers[:, d].index_select(0, flat).view(idx.shape) for d in range(D)]
        r2 = us[0] * us[0]
        for ud in us[1:]:
            r2 = r2 + ud * ud
        a = a_all.index_select(0, flat).view(idx.shape)
        s = torch.where(mask, 1.0 - a * r2, torch.zeros_like(a)).clamp_min(0.0)
        w = weights.index_select(0, flat).view(idx.shape) * mask.to(x.dtype)
        vals.append((w * s * s * s).sum(-1))
        if need_grad:
            grads.append(((-6.0 * w * a * s * s)[..., None] * torch.stack(us, -1)).sum(-2))
    if N == 0:
        vals, grads = [x.new_zeros(0)], [x.new_zeros(0, D)]
    f = torch.cat(vals) - torch.as_tensor(threshold, dtype=x.dtype, device=x.device)
    return f, (torch.cat(grads) if need_grad else None)


class GridKeyframedBlobField(KeyframedBlobField):
    r""":class:`~torchsurf.fields.KeyframedBlobField` whose ``forward`` and ``value_and_grad`` use a neighbour grid.

    Same arguments, the same field (to rounding: the sum runs over the particles within reach, in index
    order). Costs ``O(N · K + P log P)`` per call, ``K`` the neighbours per point, instead of ``O(N · P)``.
    The grid of the particle positions at the last time asked for is kept and reused while that time is
    asked for again (projection passes, fairing, the metrics of a frame).

    ``forward`` uses data-dependent neighbour lists, so it cannot run under ``torch.func.vmap``; the library
    calls ``value_and_grad`` instead where it needs ``∇f`` (eq-11 projection, fairing), and the jets go
    through the ``"blob"`` backend. The remesher's ``adaptive=True`` (``vmap`` of the field) is not supported.

    Example:
        >>> import torch
        >>> from torchsurf.sim.fluid import GridKeyframedBlobField
        >>> c = torch.rand(2, 50, 3, dtype=torch.float64)
        >>> field = GridKeyframedBlobField(torch.tensor([0.0, 1.0], dtype=torch.float64), c, radii=0.3)
        >>> x = torch.rand(7, 3, dtype=torch.float64)
        >>> dense = torch.nn.Module.__call__(field.as_dense(), x, 0.4)
        >>> bool(torch.allclose(field(x, 0.4), dense))
        True
    """

    def _grid(self, t: Tensor) -> Tuple[Tensor, UniformGrid]:
        centers, _ = self.particles(t)
        # The neighbour lists depend only on the particle positions: key them by time and keyframe version.
        key = (float(t), self.key_centers.data_ptr(), self.key_centers._version, self.radii._version)
        cache = self.__dict__.get("_grid_cache")
        if cache is not None and cache[0] == key:
            return centers, cache[1]
        grid = UniformGrid(centers.detach(), self.radii.detach())
        self.__dict__["_grid_cache"] = (key, grid)
        return centers, grid

    def forward(self, x: Tensor, t: Tensor | float = 0.0) -> Tensor:
        if x.shape[-1] != self.dim:
            raise ValueError(f"x must have shape (..., {self.dim}), got {tuple(x.shape)}")
        t = as_time(t, self.key_times, check=False)
        centers, grid = self._grid(t)
        flat = x.reshape(-1, self.dim)
        f, _ = grid_blob_value_and_grad(flat, centers.to(flat.dtype), self.radii.to(flat.dtype),
                                        self.weights.to(flat.dtype), self.threshold, grid=grid, need_grad=False)
        return f.reshape(x.shape[:-1])

    def value_and_grad(self, x: Tensor, t: Tensor | float) -> Tuple[Tensor, Tensor]:
        """``f (N,)`` and ``∇f (N, D)`` at ``x`` ``(N, D)`` (closed form, on the grid)."""
        t = as_time(t, self.key_times, check=False)
        centers, grid = self._grid(t)
        return grid_blob_value_and_grad(x, centers.to(x.dtype), self.radii.to(x.dtype), self.weights.to(x.dtype),
                                        self.threshold, grid=grid)

    def as_dense(self) -> KeyframedBlobField:
        """The same field as a plain (dense) :class:`~torchsurf.fields.KeyframedBlobField` (for checks)."""
        return KeyframedBlobField(self.key_times, self.key_centers, self.key_velocities, radii=self.radii,
                                  weights=self.weights, threshold=self.threshold)

    @classmethod
    def from_field(cls, field: KeyframedBlobField) -> "GridKeyframedBlobField":
        """The grid version of a :class:`~torchsurf.fields.KeyframedBlobField` (shares no state with it)."""
        if not isinstance(field, KeyframedBlobField):
            raise TypeError(f"field must be a KeyframedBlobField, got {type(field).__name__}")
        return cls(field.key_times, field.key_centers, field.key_velocities, radii=field.radii,
                   weights=field.weights, threshold=field.threshold)


def cubic_spline_kernel(r: Tensor, h: float | Tensor) -> Tensor:
    r"""The 3D cubic spline kernel of SPlisHSPlasH (``CubicKernel``) with support radius ``h``.

    ``W(q) = k (6q³ − 6q² + 1)`` for ``q = r/h ≤ 1/2``, ``2k (1 − q)³`` for ``1/2 < q ≤ 1``, 0 beyond, with
    ``k = 8 / (π h³)`` (unit integral over R³).

    Args:
        r: distances ``(...)`` (>= 0). h: support radius (> 0).

    Returns:
        ``(...)`` kernel values, of ``r``'s dtype and device.

    Example:
        >>> import torch
        >>> from torchsurf.sim.fluid import cubic_spline_kernel
        >>> cubic_spline_kernel(torch.tensor([0.0, 0.5, 1.0, 2.0], dtype=torch.float64), 1.0).mul(torch.pi / 8).tolist()
        [1.0, 0.25, 0.0, 0.0]
    """
    q = r / h
    k = 8.0 / (math.pi * h ** 3)
    inner = 6.0 * q * q * q - 6.0 * q * q + 1.0
    outer = 2.0 * (1.0 - q).clamp_min(0.0) ** 3
    return k * torch.where(q <= 0.5, inner, torch.where(q <= 1.0, outer, torch.zeros_like(q)))


def sph_interpolate(points: Tensor, centers: Tensor, values: Tensor, support: float,
                    chunk: int = _CHUNK) -> Tuple[Tensor, Tensor]:
    r"""Shepard-normalised SPH interpolation of per-particle ``values`` at ``points`` (cubic spline kernel).

    ``A(x) = Σ_j A_j W(|x − x_j|, h) / Σ_j W(|x − x_j|, h)`` over the particles within ``h = support`` of
    ``x`` (found on a :class:`~torchsurf.geometry.neighbors.UniformGrid`, points in chunks: memory
    ``O(chunk · K)``, never ``O(N · P)``).

    Args:
        points: ``(N, D)`` query points. centers: ``(P, D)`` particle positions. values: ``(P, C)``.
        support: kernel support radius ``h`` (> 0); SPlisHSPlasH uses ``4 r`` (:data:`SPH_SUPPORT_FACTOR`).
        chunk: points per neighbour query (int >= 1).

    Returns:
        ``(A (N, C), weight (N,))``: the interpolant and ``Σ_j W`` (its denominator). Points with no particle
        within ``h`` get ``A = NaN`` (no silent zero) and ``weight = 0``.

    Raises:
        ValueError / TypeError: bad shapes, non-finite inputs, a non-positive ``support`` or ``chunk``.

    Shape:
        points ``(N, D)``, centers ``(P, D)``, values ``(P, C)`` → ``(N, C)``, ``(N,)``.

    Example:
        >>> import torch
        >>> from torchsurf.sim.fluid import sph_interpolate
        >>> c = torch.tensor([[0.0, 0, 0], [1.0, 0, 0]], dtype=torch.float64)
        >>> vel = torch.tensor([[1.0, 0, 0], [3.0, 0, 0]], dtype=torch.float64)
        >>> a, w = sph_interpolate(torch.tensor([[0.5, 0, 0]], dtype=torch.float64), c, vel, support=1.0)
        >>> a[0, 0].item()
        2.0
    """
    points = check_points(check_tensor(points, "points"), "points")
    centers = check_points(check_tensor(centers, "centers"), "centers")
    values = check_tensor(values, "values")
    if centers.shape[-1] != points.shape[-1]:
        raise ValueError(f"centers must have shape (P, {points.shape[-1]}), got {tuple(centers.shape)}")
    if values.dim() != 2 or values.shape[0] != centers.shape[0]:
        raise ValueError(f"values must have shape (P, C) with P = {centers.shape[0]}, got {tuple(values.shape)}")
    for name, a in (("points", points), ("centers", centers), ("values", values)):
        check_finite(a, name)
    support = float(support)
    if not (support > 0 and math.isfinite(support)):
        raise ValueError(f"support must be positive, got {support!r}")
    if isinstance(chunk, bool) or not isinstance(chunk, int) or chunk < 1:
        raise ValueError(f"chunk must be an int >= 1, got {chunk!r}")
    like = dict(dtype=points.dtype, device=points.device)
    centers, values = centers.to(**like), values.to(**like)
    N, C = points.shape[0], values.shape[1]
    if N == 0:
        return points.new_zeros(0, C), points.new_zeros(0)
    grid = UniformGrid(centers, support)
    outs, ws = [], []
    for i in _chunks(N, chunk):
        xs = points[i:i + chunk]
        idx, mask = grid.query(xs)
        if idx.shape[1] == 0:
            outs.append(torch.full((xs.shape[0], C), float("nan"), **like))
            ws.append(xs.new_zeros(xs.shape[0]))
            continue
        r = torch.linalg.vector_norm(xs[:, None, :] - centers[idx], dim=-1)
        W = cubic_spline_kernel(r, support) * mask.to(points.dtype)  # (n, K)
        wsum = W.sum(-1)
        num = (W[..., None] * values[idx]).sum(-2)
        safe = torch.where(wsum > 0, wsum, torch.ones_like(wsum))
        outs.append(torch.where((wsum > 0)[:, None], num / safe[:, None], torch.full_like(num, float("nan"))))
        ws.append(wsum)
    return torch.cat(outs), torch.cat(ws)


def fluid_velocity(field: KeyframedBlobField, points: Tensor, t: Tensor | float, support: float) -> Tensor:
    r"""The fluid's own velocity at ``points``: the particle velocities of ``field`` at ``t`` (keyframes,
    Hermite-interpolated between them), SPH-interpolated with :func:`sph_interpolate`.

    Args:
        field: a :class:`~torchsurf.fields.KeyframedBlobField` (e.g. :meth:`ParticleKeyframes.to_field`).
        points: ``(N, 3)``. t: time within the keyframes. support: kernel support (``4 r`` in SPlisHSPlasH).

    Returns:
        ``(N, 3)`` velocities (NaN where no particle is within ``support``).

    Example:
        >>> import torch
        >>> from torchsurf.fields import KeyframedBlobField
        >>> from torchsurf.sim.fluid import fluid_velocity
        >>> _ = torch.manual_seed(0)
        >>> c = torch.rand(1, 40, 3, dtype=torch.float64).expand(2, 40, 3)
        >>> v = torch.tensor([1.0, 0.0, 0.0], dtype=torch.float64).expand(2, 40, 3)
        >>> field = KeyframedBlobField(torch.tensor([0.0, 1.0], dtype=torch.float64), c + v * torch.tensor([0.0, 1.0], dtype=torch.float64)[:, None, None], v, radii=0.5)
        >>> fluid_velocity(field, torch.full((2, 3), 0.5, dtype=torch.float64), 0.0, support=0.5)[:, 0].round(decimals=12).tolist()
        [1.0, 1.0]
    """
    if not isinstance(field, KeyframedBlobField):
        raise TypeError(f"field must be a KeyframedBlobField, got {type(field).__name__}")
    centers, vel = field.particles(as_time(t, field.key_times, check=False))
    return sph_interpolate(points, centers.detach(), vel.detach(), support)[0]
