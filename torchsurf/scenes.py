"""Reference scenes for tests, benchmarks and examples (like ``torch.testing``): an asymmetric cluster of
heavily overlapping blobs, random rigid motions of it, and points on a zero set (radial bisection from a
point inside, so every point is on f = 0 to rounding)."""
from __future__ import annotations

import torch

from .fields import BlobField, RigidMotion

__all__ = ["blob_cluster", "random_rigid_motion", "zero_set_points", "cluster_inside", "dense_cluster", "particle_block",
           "keyframed_rigid"]


def blob_cluster(dim: int = 3, dtype=torch.float64) -> BlobField:
    """Three heavily overlapping blobs with different radii and weights (no symmetry axis), ``D = dim``."""
    c = [[0.0, 0.0, 0.0], [0.45, 0.1, 0.0], [0.1, 0.5, 0.2]]
    c = torch.tensor([p[:dim] for p in c], dtype=dtype)
    return BlobField(c, torch.tensor([0.6, 0.5, 0.55], dtype=dtype), torch.tensor([1.0, 0.8, 1.2], dtype=dtype),
                     threshold=0.3)


def random_rigid_motion(field, seed: int, dim: int = 3, scale: float = 1.0) -> RigidMotion:
    """``field`` under a random rigid motion: ω, u, pivot normally distributed (seeded; u and pivot × 0.3)."""
    g = torch.Generator().manual_seed(seed)
    dt = field.centers.dtype
    w = scale * torch.randn(3 if dim == 3 else (), generator=g, dtype=dt)
    u = 0.3 * torch.randn(dim, generator=g, dtype=dt)
    pivot = 0.3 * torch.randn(dim, generator=g, dtype=dt)
    return RigidMotion(field, w, u, pivot)


def zero_set_points(field, t: float, n: int, inside, seed: int = 0, rmax: float = 2.0) -> torch.Tensor:
    """``n`` points on ``f(·, t) = 0`` along random rays from ``inside`` (a point with f > 0), ``(n, D)``."""
    inside = torch.as_tensor(inside)
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(n, inside.shape[-1], generator=g, dtype=inside.dtype).to(inside.device)
    d = d / d.norm(dim=-1, keepdim=True)
    lo, hi = torch.zeros_like(d[:, 0]), torch.full_like(d[:, 0], rmax)
    with torch.no_grad():
        for _ in range(80):
            mid = 0.5 * (lo + hi)
            inn = field(inside + mid[:, None] * d, t) > 0
            lo, hi = torch.where(inn, mid, lo), torch.where(inn, hi, mid)
    return inside + lo[:, None] * d


def cluster_inside(field: RigidMotion, t: float = 0.0) -> torch.Tensor:
    """A point inside the moved cluster at time t (the material image of the first blob's centre)."""
    c0 = field.field.centers[0]
    return field.material_position(c0[None], t)[0]


def dense_cluster(dim: int = 3, n_blobs: int = 6, seed: int = 0, dtype=torch.float64) -> BlobField:
    """``n_blobs`` strongly overlapping blobs of comparable radii (0.8–1.2), centres uniform in a box of edge
    0.6, weights 0.8–1.2, threshold 0.45: a bumpy surface with no exactly spherical region."""
    g = torch.Generator().manual_seed(seed)
    c = (torch.rand(n_blobs, dim, generator=g, dtype=dtype) - 0.5) * 0.6
    r = 0.8 + 0.4 * torch.rand(n_blobs, generator=g, dtype=dtype)
    w = 0.8 + 0.4 * torch.rand(n_blobs, generator=g, dtype=dtype)
    return BlobField(c, r, w, threshold=0.45)


def particle_block(n_particles: int = 1000, dim: int = 3, radius_spacings: float = 4.0, jitter: float = 0.3,
                   seed: int = 0, dtype=torch.float64) -> BlobField:
    """An SPH-like block: about ``n_particles`` particles on a jittered cubic (square) lattice of spacing
    ``h = 1/side``, unit-weight blobs of radius ``radius_spacings · h``, threshold half the field's value at
    the block's centre (so the zero set lies near the block's boundary, as for a fluid)."""
    side = max(2, round(n_particles ** (1.0 / dim)))
    h = 1.0 / side
    g = torch.Generator().manual_seed(seed)
    axes = [torch.arange(side, dtype=dtype) * h for _ in range(dim)]
    grid = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1).reshape(-1, dim)
    grid = grid - grid.mean(0) + jitter * h * (torch.rand(grid.shape, generator=g, dtype=dtype) - 0.5) * 2
    radius = radius_spacings * h
    from .fields.blob import blob_value  # a local import: scenes depend on fields, not the reverse

    ones = torch.ones(grid.shape[0], dtype=dtype)
    interior = blob_value(torch.zeros(1, dim, dtype=dtype), grid, ones * radius, ones, 0.0)[0]
    return BlobField(grid, radius, 1.0, threshold=0.5 * float(interior))


def keyframed_rigid(field: BlobField, motion: RigidMotion, times) -> "BlobField":
    """The particles of ``field`` moved by ``motion`` (positions and exact velocities at the keyframe
    ``times``), as a :meth:`BlobField.from_keyframes` field. Between keyframes the particles follow cubic
    Hermite curves, so the motion is rigid only up to the interpolation error."""
    times = torch.as_tensor(times, dtype=field.centers.dtype)
    centers = torch.stack([motion.material_position(field.centers, float(t)) for t in times])
    velocities = torch.stack([motion.material_velocity(c, float(t)) for c, t in zip(centers, times)])
    return BlobField.from_keyframes(times, centers, velocities, radii=field.radii, weights=field.weights,
                                    threshold=field.threshold)
