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
        mask: optional ``(P,)`` (or ``(B, P)`` for a batch) bool, False for padding particles. A padding
            particle contributes nothing: its weight is multiplied by 0 wherever the kernel is evaluated
            (:meth:`kernel_weights`), so neither the field nor its jet nor any gradient depends on it.

    Batches: ``centers`` ``(B, P, D)`` (with ``radii``, ``weights`` ``(B, P)`` or scalars and ``velocities``
    ``(B, P, D)``) is a batch of ``B`` scenes with ``P`` particles each; scenes with fewer particles are
    padded and marked by ``mask``. :func:`~torchsurf.surface_velocity` then takes points ``(B, N, D)`` and
    returns ``(B, N, D)``; calling the field takes ``x`` ``(B, ..., D)`` and returns ``(B, ...)``.
    ``batch_size`` is ``B`` (``None`` for one scene).

    Shape:
        - x: ``(..., D)``; output ``(...)`` (batched: ``(B, ..., D)`` → ``(B, ...)``).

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
        mask: Optional[Tensor] = None,
    ) -> None:
        super().__init__()
        centers = check_tensor(centers, "centers")
        if centers.dim() not in (2, 3) or centers.shape[-1] not in (2, 3) or centers.shape[-2] < 1 \
                or centers.shape[0] < 1:
            raise ValueError(f"centers must have shape (P, D) or (B, P, D) with P >= 1 and D in (2, 3), "
                             f"got {tuple(centers.shape)}")
        if not centers.is_floating_point():
            raise TypeError(f"centers must be a floating point tensor, got {centers.dtype}")
        check_finite(centers, "centers")
        lead = tuple(centers.shape[:-1])  # (P,) or (B, P)
        P, D = centers.shape[-2:]
        like = dict(dtype=centers.dtype, device=centers.device)
        radii = self._per_particle(radii, "radii", lead, like)
        if mask is not None:
            mask = check_tensor(mask, "mask")
            if mask.dtype != torch.bool or tuple(mask.shape) != lead:
                raise ValueError(f"mask must be a bool tensor of shape {lead}, got {mask.dtype} {tuple(mask.shape)}")
            mask = mask.to(device=centers.device)
        if bool((radii <= 0).any()):
            raise ValueError("radii must be positive")
        weights = self._per_particle(1.0 if weights is None else weights, "weights", lead, like)
        if velocities is not None:
            velocities = check_tensor(velocities, "velocities").to(**like)
            if tuple(velocities.shape) != lead + (D,):
                raise ValueError(f"velocities must have shape {lead + (D,)}, got {tuple(velocities.shape)}")
            check_finite(velocities, "velocities")
        if not isinstance(threshold, (int, float)) or not torch.isfinite(torch.tensor(float(threshold))):
            raise ValueError(f"threshold must be a finite float, got {threshold!r}")
        self.dim = D
        self.threshold = float(threshold)
        self.learnable = bool(learnable)
        self.register_buffer("mask", mask)
        for name, value in (("centers", centers), ("radii", radii), ("weights", weights), ("velocities", velocities)):
            if value is None:
                self.register_buffer(name, None)
            elif learnable:
                self.register_parameter(name, nn.Parameter(value))
            else:
                self.register_buffer(name, value)

    @staticmethod
    def _per_particle(value, name: str, lead, like: dict) -> Tensor:
        lead = (lead,) if isinstance(lead, int) else tuple(lead)
        if isinstance(value, (int, float)):
            value = torch.full(lead, float(value), **like)
        value = check_tensor(value, name).to(**like)
        if value.dim() == 0:
            value = value.expand(lead).clone()
        if tuple(value.shape) != lead:
            want = "(P,)" if len(lead) == 1 else "(B, P)"
            raise ValueError(f"{name} must have shape {want} = {lead}, got {tuple(value.shape)}")
        check_finite(value, name)
        return value

    @property
    def num_particles(self) -> int:
        return int(self.centers.shape[-2])

    @property
    def batch_size(self) -> Optional[int]:
        """``B`` for a batch of scenes (``centers`` ``(B, P, D)``), ``None`` for one scene."""
        return int(self.centers.shape[0]) if self.centers.dim() == 3 else None

    def kernel_weights(self) -> Tensor:
        """The weights the kernel uses: ``weights`` with padding particles (``mask`` False) set to 0, ``(P,)``
        (``(B, P)``). Multiplied, not indexed: no data-dependent shape, and the padding gets no gradient."""
        if self.mask is None:
            return self.weights
        return self.weights * self.mask.to(self.weights.dtype)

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
        if centers.dim() == 3:  # a batch of scenes: x (B, ..., D)
            B = centers.shape[0]
            if x.dim() < 2 or x.shape[0] != B:
                raise ValueError(f"x must have shape (B, ..., D) = ({B}, ..., {self.dim}) for a batch of {B} "
                                 f"scenes, got {tuple(x.shape)}")
            xb = x.reshape(B, -1, self.dim)
            val = blob_value(xb, centers[:, None], self.radii[:, None], self.kernel_weights()[:, None], self.threshold)
            return val.reshape(x.shape[:-1])
        return blob_value(x, centers, self.radii, self.kernel_weights(), self.threshold)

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
            lo, hi = c - r, c + r
            if self.mask is not None:  # padding particles do not count
                m = self.mask.unsqueeze(-1)
                lo = torch.where(m, lo, torch.full_like(lo, float("inf")))
                hi = torch.where(m, hi, torch.full_like(hi, float("-inf")))
            dims = tuple(range(c.dim() - 1))  # over the particles (and the scenes of a batch)
            return lo.amin(dims).detach(), hi.amax(dims).detach()

    def extra_repr(self) -> str:
        b = "" if self.batch_size is None else f"batch_size={self.batch_size}, "
        return f"{b}num_particles={self.num_particles}, dim={self.dim}, threshold={self.threshold}"
