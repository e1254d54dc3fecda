"""Reference scenes for tests, benchmarks and examples (like ``torch.testing``): an asymmetric cluster of
heavily overlapping blobs, random rigid motions of it, and points on a zero set (radial bisection from a
point inside, so every point is on f = 0 to rounding)."""
from __future__ import annotations

import torch

from .fields import BlobField, RigidMotion

__all__ = ["blob_cluster", "random_rigid_motion", "zero_set_points", "cluster_inside"]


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
