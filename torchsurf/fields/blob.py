"""Particle (blob) fields, eq 12 of the paper: ``f(x) = Σᵢ wᵢ (1 − rᵢ²)³₊ − T``, ``rᵢ = |x − cᵢ| / σᵢ``."""
from __future__ import annotations

from typing import Optional, Tuple

import torch
from torch import Tensor, nn

from .._checks import as_time, check_finite, check_tensor
from .base import ImplicitField

__all__ = ["BlobField", "blob_value"]


def blob_value(x: Tensor, centers: Tensor, radii: Tensor, weights: Tensor, threshold: float | Tensor) -> Tensor:
    """Evaluate eq 12 densely over all particles.

    Args:
        x: points ``(..., D)``.
        centers: particle centres ``(P, D)``.
        radii: support radii σ ``(P,)``.
        weights: weights w ``(P,)``.
        threshold: iso value T.

    Returns:
        ``(...)`` field values, positive inside.
    """
    d = x.unsqueeze(-2) - centers  # (..., P, D)
    s = torch.relu(1.0 - (d * d).sum(-1) / (radii * radii))
    value = (weights * s * s * s).sum(-1)
    # Subtract T as a tensor of the value's dtype: under torch.func.jvp/jacfwd, a 0-dim tensor minus a
    # Python float gets a float64 tangent (torch 2.13), which made f_t float64 for float32 fields.
    return value - torch.as_tensor(threshold, dtype=value.dtype, device=value.device)


def _as_param(value: Tensor, learnable: bool) -> Tensor:
    return nn.Parameter(value) if learnable else value


class BlobField(ImplicitField):
    r"""Sum of compactly supported blobs (eq 12), optionally with particles in uniform linear motion.

    The particle centre at time ``t`` is ``centers + velocities * t`` (static particles when ``velocities``
    is ``None``). Moving particles give ``f_t`` through the particle velocities. Particles that follow
    keyframes: ``BlobField.from_keyframes`` (:func:`torchsurf.fields.from_keyframes`).

    Args:
        centers: particle centres at ``t = 0``, ``(P, D)``, D = 2 or 3.
        radii: support radii σᵢ ``(P,)`` (or a scalar), all positive.
        weights: weights wᵢ ``(P,)`` (or a scalar); default 1.
        threshold: iso value T; default 0.5 (a lone unit-weight blob of radius σ then has its surface at
            ``r = σ·sqrt(1 − 0.5^(1/3)) ≈ 0.454 σ``).
        velocities: particle velocities ``(P, D)`` or ``None``.
        learnable: store ``centers``, ``radii``, ``weights`` and ``velocities`` as ``nn.Parameter`` (True) so
            optimisers see them, or as buffers (False, default). Either way the field's dtype and device are
            those of ``centers``.

    Shape:
        - x: ``(..., D)``; output ``(...)``.

    Example:
        >>> import torch
        >>> from torchsurf import BlobField
        >>> field = BlobField(torch.zeros(1, 3), radii=torch.ones(1))
        >>> field(torch.zeros(2, 3), 0.0)
        tensor([0.5000, 0.5000])
    """

    jet_backend = "blob"  # closed-form jet (torchsurf.geometry.blob_jet) used by jet(..., backend="auto")

    def __init__(
        self,
        centers: Tensor,
        radii: Tensor | float,
        weights: Tensor | float | None = None,
        threshold: float = 0.5,
        velocities: Optional[Tensor] = None,
        learnable: bool = False,
    ) -> None:
        super().__init__()
        centers = check_tensor(centers, "centers")
        if centers.dim() != 2 or centers.shape[-1] not in (2, 3) or centers.shape[0] < 1:
            raise ValueError(f"centers must have shape (P, D) with P >= 1 and D in (2, 3), got {tuple(centers.shape)}")
        if not centers.is_floating_point():
            raise TypeError(f"centers must be a floating point tensor, got {centers.dtype}")
        check_finite(centers, "centers")
        P, D = centers.shape
        like = dict(dtype=centers.dtype, device=centers.device)
        radii = self._per_particle(radii, "radii", P, like)
        if bool((radii <= 0).any()):
            raise ValueError("radii must be positive")
        weights = self._per_particle(1.0 if weights is None else weights, "weights", P, like)
        if velocities is not None:
            velocities = check_tensor(velocities, "velocities").to(**like)
            if velocities.shape != (P, D):
                raise ValueError(f"velocities must have shape (P, D) = {(P, D)}, got {tuple(velocities.shape)}")
            check_finite(velocities, "velocities")
        if not isinstance(threshold, (int, float)) or not torch.isfinite(torch.tensor(float(threshold))):
            raise ValueError(f"threshold must be a finite float, got {threshold!r}")
        self.dim = D
        self.threshold = float(threshold)
        self.learnable = bool(learnable)
        for name, value in (("centers", centers), ("radii", radii), ("weights", weights), ("velocities", velocities)):
            if value is None:
                self.register_buffer(name, None)
            elif learnable:
                self.register_parameter(name, nn.Parameter(value))
            else:
                self.register_buffer(name, value)

    @staticmethod
    def _per_particle(value, name: str, P: int, like: dict) -> Tensor:
        if isinstance(value, (int, float)):
            value = torch.full((P,), float(value), **like)
        value = check_tensor(value, name).to(**like)
        if value.dim() == 0:
            value = value.expand(P).clone()
        if value.shape != (P,):
            raise ValueError(f"{name} must have shape (P,) = ({P},), got {tuple(value.shape)}")
        check_finite(value, name)
        return value

    @property
    def num_particles(self) -> int:
        return int(self.centers.shape[0])

    def particles(self, t: Tensor | float) -> Tuple[Tensor, Tensor]:
        """Particle centres and velocities at time ``t``: ``((P, D), (P, D))``."""
        t = as_time(t, self.centers, check=False)
        if self.velocities is None:
            return self.centers, torch.zeros_like(self.centers)
        return self.centers + self.velocities * t, self.velocities

    def forward(self, x: Tensor, t: Tensor | float = 0.0) -> Tensor:
        if x.shape[-1] != self.dim:
            raise ValueError(f"x must have shape (..., {self.dim}), got {tuple(x.shape)}")
        centers, _ = self.particles(t)
        return blob_value(x, centers, self.radii, self.weights, self.threshold)

    def bounds(self, t: Tensor | float = 0.0) -> Tuple[Tensor, Tensor]:
        """The box of the particles' supports at ``t``: ``(lo (D,), hi (D,))`` = min / max of centre ∓ radius
        (eq 12's kernels vanish outside their radius, so the zero set lies inside). Detached.

        Example:
            >>> import torch, torchsurf as ts
            >>> ts.BlobField(torch.tensor([[0.0, 0.0], [1.0, 0.5]]), radii=torch.tensor([1.0, 0.5])).bounds(0.0)
            (tensor([-1., -1.]), tensor([1.5000, 1.0000]))
        """
        with torch.no_grad():
            c, _ = self.particles(t)
            r = self.radii.unsqueeze(-1)
            return (c - r).min(0).values.detach(), (c + r).max(0).values.detach()

    def extra_repr(self) -> str:
        return f"num_particles={self.num_particles}, dim={self.dim}, threshold={self.threshold}"
