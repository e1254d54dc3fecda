"""Plain helper functions shared by the test modules (imported by ``conftest.py`` and by tests directly).

Everything here is generic: it works for any field ``f(x, t)`` (a callable on ``(N, D)`` tensors) unless
the name says ``blob``. Relative errors are ``|a - b| / max(|b|, floor)``, elementwise, maximum taken.
"""
from __future__ import annotations

import contextlib
from typing import Callable, Dict, Optional

import numpy as np
import torch
from torch import Tensor

from torchsurf import BlobField, scenes

__all__ = [
    "DTYPE", "float64_default", "tensor64", "to_numpy", "rel_err", "max_rel_err",
    "random_unit_vectors", "random_blob_cluster", "blob_oracle_arrays", "oracle_jet",
    "zero_set_points", "near_zero_set_points", "inside_point",
    "fd_spatial", "fd_time", "fd_spatial_np",
]

#: The dtype of the precise tests.
DTYPE = torch.float64


# ----------------------------------------------------------------------------------------------- dtype
@contextlib.contextmanager
def float64_default():
    """Context manager: ``torch.get_default_dtype()`` is float64 inside, restored afterwards."""
    old = torch.get_default_dtype()
    torch.set_default_dtype(torch.float64)
    try:
        yield
    finally:
        torch.set_default_dtype(old)


def tensor64(x, requires_grad: bool = False) -> Tensor:
    """``torch.tensor(x, dtype=float64)`` (copies arrays, keeps tensors' values)."""
    if isinstance(x, Tensor):
        out = x.detach().to(torch.float64).clone()
    else:
        out = torch.tensor(np.asarray(x, dtype=np.float64))
    return out.requires_grad_(requires_grad)


def to_numpy(x) -> np.ndarray:
    if isinstance(x, Tensor):
        return x.detach().cpu().double().numpy()
    return np.asarray(x, dtype=np.float64)


# ------------------------------------------------------------------------------------- error measures
def rel_err(a, b, floor: float) -> np.ndarray:
    """Elementwise ``|a - b| / max(|b|, floor)`` (``b`` is the reference)."""
    a, b = to_numpy(a), to_numpy(b)
    assert a.shape == b.shape, (a.shape, b.shape)
    return np.abs(a - b) / np.maximum(np.abs(b), floor)


def max_rel_err(a, b, floor: float) -> float:
    e = rel_err(a, b, floor)
    return float(e.max()) if e.size else 0.0


# --------------------------------------------------------------------------------------------- fields
def random_unit_vectors(n: int, dim: int, rng: np.random.Generator) -> np.ndarray:
    v = rng.standard_normal((n, dim))
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def random_blob_cluster(
    dim: int = 3,
    num: int = 4,
    seed: int = 0,
    moving: bool = True,
    spread: float = 0.35,
    speed: float = 0.5,
    dtype: torch.dtype = DTYPE,
    learnable: bool = False,
    threshold: float = 0.5,
) -> BlobField:
    """A random *asymmetric* cluster of overlapping blobs: one connected blobby surface around the origin.

    Centres are the origin (particle 0) plus ``num - 1`` points at distance ≤ ``spread`` from it, radii in
    [0.8, 1.3], weights in [0.7, 1.3], velocities (if ``moving``) uniform in ``[-speed, speed]^D``. The
    origin is inside the surface at ``t = 0`` (f(0, 0) > 0) for the defaults.
    """
    rng = np.random.default_rng(seed)
    centers = np.zeros((num, dim))
    if num > 1:
        centers[1:] = random_unit_vectors(num - 1, dim, rng) * rng.uniform(0.3, 1.0, (num - 1, 1)) * spread
    radii = rng.uniform(0.8, 1.3, num)
    weights = rng.uniform(0.7, 1.3, num)
    vel = rng.uniform(-speed, speed, (num, dim)) if moving else None
    as_t = lambda a: None if a is None else torch.tensor(a, dtype=dtype)  # noqa: E731
    return BlobField(as_t(centers), radii=as_t(radii), weights=as_t(weights), threshold=threshold,
                     velocities=as_t(vel), learnable=learnable)


def blob_oracle_arrays(field: BlobField, t: float) -> Dict[str, np.ndarray]:
    """The keyword arguments of ``oracle.blob_jet`` (except ``x``) for a BlobField at time ``t``."""
    with torch.no_grad():
        c, v = field.particles(torch.tensor(float(t), dtype=field.centers.dtype))
    return dict(centers=to_numpy(c), velocities=to_numpy(v), radii=to_numpy(field.radii),
                weights=to_numpy(field.weights), threshold=float(field.threshold))


def oracle_jet(field: BlobField, x, t: float) -> Dict[str, np.ndarray]:
    """``oracle.blob_jet`` and ``oracle.curvature_derivatives`` merged into one dict (NumPy, float64)."""
    from oracle import blob_jet, curvature_derivatives

    d = blob_jet(to_numpy(x), **blob_oracle_arrays(field, t))
    d.update(curvature_derivatives(d))
    return d


# ------------------------------------------------------------------------------------ surface samples
def inside_point(field, t: float = 0.0) -> Tensor:
    """A point with ``f > 0`` if one is easy to find: for a BlobField the best (largest f) of its particle
    centres at ``t`` and their weighted centroid; for other fields the origin of ``field.dim`` (default 3)."""
    if hasattr(field, "particles"):
        with torch.no_grad():
            c, _ = field.particles(float(t))
            w = field.weights.detach()
            cand = torch.cat([c.detach(), ((w[:, None] * c).sum(0) / w.sum())[None].detach()])
            vals = field(cand, float(t))
        return cand[int(vals.argmax())].clone()
    D = int(getattr(field, "dim", None) or 3)
    return torch.zeros(D, dtype=DTYPE)


@torch.no_grad()
def zero_set_points(field: Callable, t: float = 0.0, n: int = 64, seed: int = 0,
                    center: Optional[Tensor] = None, r_max: float = 4.0) -> Tensor:
    """``n`` points on ``f(·, t) = 0``: :func:`torchsurf.scenes.zero_set_points` (bisection along random rays)
    from ``center`` (default :func:`inside_point`), with the checks a test wants.

    Raises if ``f(center) <= 0`` or a ray never leaves the surface within ``r_max``. Returns ``(n, D)`` in
    ``center``'s dtype (float64 by default).
    """
    if center is None:
        center = inside_point(field, t)
    center = center.to(DTYPE) if not center.is_floating_point() else center
    if not float(field(center[None], torch.tensor(float(t), dtype=center.dtype))[0]) > 0:
        raise ValueError("center must be inside the surface (f > 0)")
    x = scenes.zero_set_points(field, float(t), n, center, seed=seed, rmax=r_max)
    # the bisection ends at r_max on a ray that stays inside
    if bool(((x - center).norm(dim=-1) >= r_max * (1.0 - 1e-9)).any()):
        raise ValueError(f"r_max={r_max} does not leave the surface along some ray")
    return x


def near_zero_set_points(field: Callable, t: float = 0.0, n: int = 64, seed: int = 0, offset: float = 0.05,
                         **kw) -> Tensor:
    """Zero-set points plus a random displacement uniform in ``[-offset, offset]^D``: points *near* (not
    on) the surface."""
    x = zero_set_points(field, t, n, seed, **kw)
    rng = np.random.default_rng(seed + 1_000_003)
    d = torch.tensor(rng.uniform(-offset, offset, x.shape), dtype=x.dtype)
    return x + d


# ---------------------------------------------------------------------------------- finite differences
def fd_spatial(fn: Callable[[Tensor], Tensor], x: Tensor, h: float) -> Tensor:
    """Central differences of ``fn`` (``(N, D) -> (N, ...)``) in each coordinate: ``(N, ..., D)``."""
    D = x.shape[-1]
    cols = []
    for i in range(D):
        e = torch.zeros_like(x)
        e[..., i] = h
        cols.append((fn(x + e) - fn(x - e)) / (2 * h))
    return torch.stack(cols, dim=-1)


def fd_spatial_np(fn: Callable[[np.ndarray], np.ndarray], x: np.ndarray, h: float) -> np.ndarray:
    """NumPy :func:`fd_spatial`."""
    D = x.shape[-1]
    cols = []
    for i in range(D):
        e = np.zeros_like(x)
        e[..., i] = h
        cols.append((fn(x + e) - fn(x - e)) / (2 * h))
    return np.stack(cols, axis=-1)


def fd_time(fn: Callable[[float], object], t: float, h: float):
    """Central difference ``(fn(t + h) - fn(t - h)) / (2 h)`` (tensors or arrays)."""
    return (fn(t + h) - fn(t - h)) / (2 * h)
