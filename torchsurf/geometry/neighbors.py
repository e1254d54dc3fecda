"""Fixed-radius neighbour search on a uniform grid, in torch (no Python loop over points or particles).

:func:`radius_candidates` answers "which particles can touch each point": it hashes the particle centres
into cubic cells of side ``max(radius)``, looks up the ``3**D`` cells around every point with a sorted
key array (``torch.searchsorted``, so empty space costs nothing), filters the candidates by the exact
distance test and returns them as a padded ``(N, K)`` index list, ``K`` = the largest neighbour count of
any point. Memory is ``O(N · K_cells + P)`` (``K_cells`` = the most particles in any point's ``3**D``
cells), never ``O(N · P)``.
"""
from __future__ import annotations

from typing import Tuple

import torch
from torch import Tensor

from .._checks import check_finite, check_points, check_tensor

__all__ = ["radius_candidates", "UniformGrid"]

#: Most cells per axis; the cell side grows beyond ``max(radius)`` rather than overflow the int64 keys.
_MAX_CELLS_PER_AXIS = 1 << 20


class UniformGrid:
    r"""Particle centres hashed into cubic cells of side ``h >= max(radius)``; query with :meth:`query`.

    Build once per particle configuration, query any number of point batches (that is how the blob jet
    backend bounds its memory: it queries chunks of points against one grid). Holds no gradients.

    Args:
        centers: ``(P, D)`` particle centres, D = 2 or 3, finite, floating.
        radius: ``(P,)`` per-particle radius, or one radius (float or 0-dim tensor); positive.
        subdivisions: cells per ``max(radius)`` (int >= 1, default 1): the cell side is ``max(radius) / s``
            and a query looks at the ``(2s + 1)**D`` cells around the point. ``s = 2`` tests
            ``(5/2)³ ≈ 15.6 σ³`` of space per point instead of ``3³ = 27 σ³`` (fewer candidates for the
            exact test, more but cheaper key ranges); the neighbour lists are the same for every ``s``.
    """

    @torch.no_grad()
    def __init__(self, centers: Tensor, radius: Tensor | float, subdivisions: int = 1) -> None:
        if isinstance(subdivisions, bool) or not isinstance(subdivisions, int) or subdivisions < 1:
            raise ValueError(f"subdivisions must be an int >= 1, got {subdivisions!r}")
        centers = check_points(check_tensor(centers, "centers"), "centers")
        check_finite(centers, "centers")
        centers = centers.detach()
        P, D = centers.shape
        if isinstance(radius, Tensor):
            radius = radius.detach().to(dtype=centers.dtype, device=centers.device)
        else:
            radius = torch.tensor(float(radius), dtype=centers.dtype, device=centers.device)
        if radius.dim() == 0:
            radius = radius.expand(P)
        if radius.shape != (P,):
            raise ValueError(f"radius must be a scalar or have shape (P,) = ({P},), got {tuple(radius.shape)}")
        check_finite(radius, "radius")
        if P and not bool((radius > 0).all()):
            raise ValueError("radius must be positive")
        self.centers, self.radius, self.num_particles, self.dim = centers, radius, P, D
        long = dict(dtype=torch.long, device=centers.device)
        if P == 0:
            return
        # Cells: side h >= max radius / s, so every neighbour lies in the (2s+1)**D cells around the point's.
        self.lo = centers.amin(0)
        extent = float((centers.amax(0) - self.lo).max())
        self.s = subdivisions
        self.h = max(float(radius.max()) / subdivisions, extent / (_MAX_CELLS_PER_AXIS - 2 * subdivisions))
        cc = torch.floor((centers - self.lo) / self.h).long()  # (P, D), in [0, G)
        self.G = cc.amax(0) + 1  # (D,)
        strides = torch.ones(D, **long)
        for d in range(D - 2, -1, -1):
            strides[d] = strides[d + 1] * self.G[d + 1]
        self.strides = strides
        self.keys_sorted, self.order = torch.sort((cc * strides).sum(-1), stable=True)
        # Per-axis coordinates and squared radii in cell order: the candidate test gathers 1-D tensors by
        # slot and only the survivors are mapped back to particle indices (a gather of (M, D) rows and a
        # sum over a last axis of 3 were most of a query's time).
        self._coords_sorted = [centers[self.order, d].contiguous() for d in range(D)]
        self._r2_sorted = (radius ** 2)[self.order]
        # A dense cell -> first-particle table when the grid is not much larger than the particle count
        # (plain indexing instead of binary search); otherwise binary search in the sorted keys.
        n_cells = int(torch.prod(self.G.to(torch.float64)))
        self.cell_start = None
        if n_cells <= max(16 * P, 1 << 16):
            counts = torch.bincount(self.keys_sorted, minlength=n_cells)
            self.cell_start = torch.cat([torch.zeros(1, **long), counts.cumsum(0)])
        # Offsets over the first D-1 axes; along the last axis the 2s+1 cells are one contiguous key range.
        k = subdivisions
        off = torch.cartesian_prod(*([torch.arange(-k, k + 1, **long)] * (D - 1))).reshape(-1, D - 1)
        self.offsets = torch.cat([off, torch.zeros(off.shape[0], 1, **long)], dim=1)  # ((2s+1)**(D-1), D)

    @torch.no_grad()
    def query(self, points: Tensor) -> Tuple[Tensor, Tensor]:
        """``(idx, mask)`` for ``points`` ``(N, D)``; see :func:`radius_candidates`."""
        points = check_points(points, "points")
        if points.shape[-1] != self.dim:
            raise ValueError(f"points must have shape (N, {self.dim}), got {tuple(points.shape)}")
        check_finite(points, "points")
        points = points.detach().to(dtype=self.centers.dtype, device=self.centers.device)
        N, P = points.shape[0], self.num_particles
        long = dict(dtype=torch.long, device=points.device)
        if N == 0 or P == 0:
            return torch.zeros(N, 0, **long), torch.zeros(N, 0, dtype=torch.bool, device=points.device)
        G = self.G
        # Point cells, clamped so far-away points stay out of range (their 3**D cells are all empty).
        k = self.s
        pc = torch.floor((points - self.lo) / self.h).clamp(-1.0 - k, float(_MAX_CELLS_PER_AXIS) + 1.0 + k).long()
        pc = torch.minimum(pc, G + k)
        nc = pc[:, None, :] + self.offsets  # (N, R, D), R = (2s+1)**(D-1) rows of 2s+1 cells on the last axis
        last = nc[..., -1]
        first_last, end_last = last.sub(k).clamp_min(0), last.add(k).clamp_max(G[-1] - 1)
        inside = ((nc[..., :-1] >= 0) & (nc[..., :-1] < G[:-1])).all(-1) & (first_last <= end_last)  # (N, R)
        base = (nc[..., :-1] * self.strides[:-1]).sum(-1)
        lo_key = torch.where(inside, base + first_last, torch.zeros_like(base))
        hi_key = torch.where(inside, base + end_last, torch.zeros_like(base))
        if self.cell_start is not None:
            start, stop = self.cell_start[lo_key], self.cell_start[hi_key + 1]
        else:
            start = torch.searchsorted(self.keys_sorted, lo_key, right=False)
            stop = torch.searchsorted(self.keys_sorted, hi_key, right=True)
        count = torch.where(inside, stop - start, torch.zeros_like(start))  # (N, R)

        # Flatten the key ranges into one list of (point, particle) candidates, without padding.
        flat = count.flatten()
        M = int(flat.sum())
        if M == 0:
            return torch.zeros(N, 0, **long), torch.zeros(N, 0, dtype=torch.bool, device=points.device)
        rng = torch.repeat_interleave(torch.arange(flat.numel(), **long), flat, output_size=M)
        first = flat.cumsum(0) - flat  # flat position of each range's first candidate
        slot = torch.arange(M, **long) + (start.flatten() - first)[rng]  # position in cell order
        pid = torch.repeat_interleave(torch.arange(N, **long), count.sum(1), output_size=M)

        # Exact distance test (the same arithmetic as ((x - c)²).sum(-1), axis by axis), then scatter the
        # neighbours into padded rows sorted by particle index.
        d2 = None
        for d in range(self.dim):
            u = points[:, d].index_select(0, pid) - self._coords_sorted[d].index_select(0, slot)
            d2 = u * u if d2 is None else d2 + u * u
        near = d2 < self._r2_sorted.index_select(0, slot)
        pid, cand = pid[near], self.order[slot[near]]
        per_point = torch.bincount(pid, minlength=N)
        K = int(per_point.max()) if pid.numel() else 0
        pos = torch.arange(pid.numel(), **long) - (per_point.cumsum(0) - per_point)[pid]
        sort_key = torch.full((N, K), P, **long)
        sort_key[pid, pos] = cand
        sort_key = torch.sort(sort_key, dim=-1)[0]
        mask = sort_key < P  # padding (P) sorted last
        return torch.where(mask, sort_key, torch.zeros_like(sort_key)), mask


def radius_candidates(points: Tensor, centers: Tensor, radius: Tensor | float) -> Tuple[Tensor, Tensor]:
    r"""Particles within ``radius`` of each point, as a padded candidate list built on a uniform grid.

    Particle ``p`` is a neighbour of point ``n`` when ``|points[n] − centers[p]| < radius[p]`` (strict, so
    a particle whose compact support ends exactly at the point is not listed). Equivalent to
    ``UniformGrid(centers, radius).query(points)``.

    Args:
        points: ``(N, D)`` query points, D = 2 or 3, finite.
        centers: ``(P, D)`` particle centres, finite (cast to the points' dtype/device).
        radius: per-particle radius ``(P,)``, or one radius (float or 0-dim tensor); positive.

    Returns:
        ``(idx, mask)``: ``idx`` ``(N, K)`` int64 particle indices, ``mask`` ``(N, K)`` bool, True where
        ``idx`` is a neighbour. Each row lists its neighbours once, first, in increasing particle index,
        then pads with ``idx = 0, mask = False``; ``K`` is the largest neighbour count (0 when no point has
        a neighbour). No gradient flows through the search (gather with ``idx`` to keep gradients).

    Raises:
        ValueError / TypeError: on bad shapes, dtypes, non-finite inputs or non-positive radii.

    Example:
        >>> import torch
        >>> from torchsurf.geometry import radius_candidates
        >>> c = torch.tensor([[0.0, 0.0], [3.0, 0.0]])
        >>> idx, mask = radius_candidates(torch.tensor([[0.5, 0.0], [9.0, 9.0]]), c, 1.0)
        >>> idx[mask].tolist(), mask.sum(1).tolist()
        ([0], [1, 0])
    """
    points = check_points(points, "points")
    centers = check_points(check_tensor(centers, "centers"), "centers")
    if centers.shape[-1] != points.shape[-1]:
        raise ValueError(f"centers must have shape (P, {points.shape[-1]}), got {tuple(centers.shape)}")
    centers = centers.detach().to(dtype=points.dtype, device=points.device)
    return UniformGrid(centers, radius).query(points)
