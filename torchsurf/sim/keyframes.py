r"""Particle keyframes of a simulation: a compressed ``.npz`` cache and the blob field built from it.

The cache holds ``times (K,)``, ``positions (K, P, 3)``, ``velocities (K, P, 3)``, the simulation's
``particle_radius`` and a JSON ``meta`` string, so tracking reruns without simulating again.

Blob radii and threshold (the choice :func:`keyframe_field` makes by default)
---------------------------------------------------------------------------
The engine samples the fluid on a lattice of spacing ``h = 2 r`` (``r`` the particle radius) and keeps
the density near rest, so particles stay roughly ``h`` apart. Every particle gets the support radius
``σ = radius_factor · r`` with ``radius_factor = 4`` (``σ = 2 h``): a ball of radius ``σ`` holds about
``(4π/3)·8 ≈ 33`` particles, enough for the eq-12 sum to be a smooth function whose zero set has no
per-particle bumps, while features smaller than about two particle spacings are smoothed away (a
smaller σ gives a bumpy surface, a larger one blurs the rolling and costs ∝ σ³ per evaluation).

Deep inside the fluid the sum approaches its continuum value
``ρ̄ = (σ/h)³ ∫_{|u|<1} (1 − |u|²)³ du = (σ/h)³ · 64π/315`` (≈ 5.11 for σ = 2h). At a flat free
surface the half-space covered by the fluid gives half of it, so the default threshold is
``T = ρ̄ / 2``: the zero set then lies on the fluid's boundary (one particle radius beyond the outer
particle centres), not inside it.
"""
from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Optional, Union

import numpy as np

__all__ = ["ParticleKeyframes", "save_keyframes", "load_keyframes", "keyframe_field", "interior_density",
           "DEFAULT_RADIUS_FACTOR"]

DEFAULT_RADIUS_FACTOR = 4.0
_KERNEL_INTEGRAL = 64.0 * math.pi / 315.0  # ∫ over the unit ball of (1 - |u|²)³


def interior_density(radius_factor: float) -> float:
    """Continuum value of the eq-12 sum (unit weights) inside a fluid sampled at spacing ``2 r``."""
    return (radius_factor / 2.0) ** 3 * _KERNEL_INTEGRAL


@dataclass
class ParticleKeyframes:
    """Particle states at keyframe times.

    Attributes:
        times: ``(K,)`` strictly increasing, K >= 2.
        positions: ``(K, P, 3)``.
        velocities: ``(K, P, 3)``.
        particle_radius: the simulation's particle radius ``r`` (> 0).
        meta: JSON-serialisable notes (engine, version, scene parameters, timings).
    """

    times: np.ndarray
    positions: np.ndarray
    velocities: np.ndarray
    particle_radius: float
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.times = np.asarray(self.times, dtype=np.float64)
        self.positions = np.asarray(self.positions, dtype=np.float64)
        self.velocities = np.asarray(self.velocities, dtype=np.float64)
        self.particle_radius = float(self.particle_radius)
        K = self.times.shape[0] if self.times.ndim == 1 else -1
        if K < 2:
            raise ValueError(f"times must have shape (K,) with K >= 2, got {self.times.shape}")
        if self.positions.ndim != 3 or self.positions.shape[0] != K or self.positions.shape[2] != 3:
            raise ValueError(f"positions must have shape (K={K}, P, 3), got {self.positions.shape}")
        if self.velocities.shape != self.positions.shape:
            raise ValueError(f"velocities must have shape {self.positions.shape}, got {self.velocities.shape}")
        for name in ("times", "positions", "velocities"):
            if not np.isfinite(getattr(self, name)).all():
                raise ValueError(f"{name} must be finite")
        if not (np.diff(self.times) > 0).all():
            raise ValueError("times must be strictly increasing")
        if not (self.particle_radius > 0 and math.isfinite(self.particle_radius)):
            raise ValueError(f"particle_radius must be positive, got {self.particle_radius}")

    @property
    def num_particles(self) -> int:
        return int(self.positions.shape[1])

    def save(self, path) -> Path:
        """Write a compressed ``.npz`` (the suffix is added if missing); returns the path written."""
        path = Path(path)
        if path.suffix != ".npz":
            path = path.with_name(path.name + ".npz")
        path.parent.mkdir(parents=True, exist_ok=True)
        np.savez_compressed(path, times=self.times, positions=self.positions, velocities=self.velocities,
                            particle_radius=np.float64(self.particle_radius),
                            meta=np.array(json.dumps(self.meta, sort_keys=True)))
        return path

    @classmethod
    def load(cls, path) -> "ParticleKeyframes":
        """Read a cache written by :meth:`save`. Raises ``FileNotFoundError`` / ``ValueError``."""
        with np.load(Path(path), allow_pickle=False) as data:
            missing = {"times", "positions", "velocities", "particle_radius"} - set(data.files)
            if missing:
                raise ValueError(f"{path} is not a keyframe cache: missing {sorted(missing)}")
            meta = json.loads(str(data["meta"])) if "meta" in data.files else {}
            return cls(times=data["times"], positions=data["positions"], velocities=data["velocities"],
                       particle_radius=float(data["particle_radius"]), meta=meta)

    def to_field(self, radius_factor: float = DEFAULT_RADIUS_FACTOR, threshold: Optional[float] = None,
                 dtype=None, device=None, learnable: bool = False):
        """The eq-12 field of the keyframes: :meth:`torchsurf.BlobField.from_keyframes`.

        Args:
            radius_factor: support radius σ in particle radii (default 4, see the module notes).
            threshold: iso value; default half the interior value, :func:`interior_density` ``/ 2``.
            dtype, device: of the field's tensors (default float64: curvature rows need third derivatives).

        Returns:
            A :class:`~torchsurf.fields.KeyframedBlobField` whose particle velocities are the simulation's.
        """
        import torch

        from ..fields import BlobField

        if not (radius_factor > 0 and math.isfinite(radius_factor)):
            raise ValueError(f"radius_factor must be positive, got {radius_factor!r}")
        if threshold is None:
            threshold = 0.5 * interior_density(radius_factor)
        dtype = dtype or torch.float64
        as_t = lambda a: torch.as_tensor(a, dtype=dtype, device=device)  # noqa: E731
        return BlobField.from_keyframes(as_t(self.times), as_t(self.positions), as_t(self.velocities),
                                        radii=float(radius_factor * self.particle_radius),
                                        threshold=float(threshold), learnable=learnable)


def save_keyframes(path, times, positions, velocities, particle_radius: float, meta: Optional[dict] = None) -> Path:
    """Validate and write a keyframe cache; see :class:`ParticleKeyframes`."""
    return ParticleKeyframes(times, positions, velocities, particle_radius, dict(meta or {})).save(path)


def load_keyframes(path) -> ParticleKeyframes:
    """Read a keyframe cache written by :func:`save_keyframes` / :func:`~torchsurf.sim.simulate`."""
    return ParticleKeyframes.load(path)


def keyframe_field(source: Union[str, Path, ParticleKeyframes], radius_factor: float = DEFAULT_RADIUS_FACTOR,
                   threshold: Optional[float] = None, dtype=None, device=None):
    """A :class:`~torchsurf.fields.KeyframedBlobField` from a cache file or :class:`ParticleKeyframes`."""
    keyframes = source if isinstance(source, ParticleKeyframes) else ParticleKeyframes.load(source)
    return keyframes.to_field(radius_factor=radius_factor, threshold=threshold, dtype=dtype, device=device)
