"""Training over batches of scenes: one batched :func:`~torchsurf.surface_velocity` call per step.

:func:`fit_particle_velocities` is the inverse problem "which particle motion explains the observed
surface motion", solved for ``B`` scenes at once: a batched :class:`~torchsurf.BlobField` (centres
``(B, P, D)``, a padding ``mask`` for scenes with fewer particles) with learnable particle velocities,
the surface velocity of ``method`` at observed points ``(B, N, D)``, and Adam on the mean over scenes of the
normalised velocity error. The batch runs as one ``torch.func.vmap`` (the sync-free path), not a Python
loop over scenes, and the scenes do not interact (each one's gradient is its own loss's).
"""
from __future__ import annotations

from typing import List, Optional, Tuple

import torch
from torch import Tensor

from .._checks import check_tensor
from ..fields.blob import BlobField
from ..velocity.estimator import surface_velocity

__all__ = ["batched_velocity_loss", "fit_particle_velocities"]


def batched_velocity_loss(field: BlobField, x: Tensor, target: Tensor, t: float = 0.0, method: str = "curvature",
                          point_mask: Optional[Tensor] = None) -> Tensor:
    """Mean over the ``B`` scenes of ``Σ|v − v*|² / Σ|v*|²`` (0-dim), ``v`` the surface velocity of ``method``.

    Args:
        field: a batched :class:`~torchsurf.BlobField` (``batch_size == B``).
        x: points ``(B, N, D)``; target: observed velocities ``(B, N, D)``.
        t: time. method: a per-point method (``"normal"``, ``"total"``, ``"curvature"``).
        point_mask: optional ``(B, N)`` bool, False for padding points (scenes with fewer points).

    Example:
        >>> import torch, torchsurf as ts
        >>> from torchsurf.learning import batched_velocity_loss
        >>> c = torch.zeros(2, 1, 3, dtype=torch.float64)
        >>> field = ts.BlobField(c, radii=1.0, velocities=torch.zeros(2, 1, 3, dtype=torch.float64))
        >>> x = torch.tensor([[[0.4542, 0.0, 0.0]], [[0.0, 0.4542, 0.0]]], dtype=torch.float64)
        >>> float(batched_velocity_loss(field, x, torch.ones_like(x), method="total"))
        1.0
    """
    target = check_tensor(target, "target")
    if target.shape != x.shape:
        raise ValueError(f"target must have the shape of x {tuple(x.shape)}, got {tuple(target.shape)}")
    v = surface_velocity(field, x, t, method=method)
    w = torch.ones_like(v[..., 0]) if point_mask is None else point_mask.to(v.dtype)
    err = ((v - target) ** 2).sum(-1) * w
    den = ((target ** 2).sum(-1) * w).sum(-1)
    return (err.sum(-1) / den.clamp_min(torch.finfo(v.dtype).tiny)).mean()


def fit_particle_velocities(field: BlobField, x: Tensor, target: Tensor, t: float = 0.0, method: str = "curvature",
                            steps: int = 100, lr: float = 0.05, point_mask: Optional[Tensor] = None
                            ) -> Tuple[Tensor, List[float]]:
    """Fit the particle velocities of a batch of scenes to observed surface velocities with Adam.

    Args:
        field: a batched :class:`~torchsurf.BlobField` (centres ``(B, P, D)``, optional ``mask``); its
            velocities (zero when it has none) are the starting point; the field is not modified.
        x: observed points ``(B, N, D)`` on the surfaces at ``t``; target: their velocities ``(B, N, D)``.
        t, method, point_mask: as :func:`batched_velocity_loss`.
        steps, lr: Adam steps and learning rate.

    Returns:
        ``(velocities (B, P, D), loss per step)``; padding particles keep their starting velocity (they get
        no gradient).

    Example:
        >>> import torch, torchsurf as ts
        >>> from torchsurf.learning import fit_particle_velocities
        >>> c = torch.zeros(2, 1, 3, dtype=torch.float64)
        >>> field = ts.BlobField(c, radii=1.0)
        >>> x = torch.tensor([[[0.4542, 0.0, 0.0]], [[0.0, 0.4542, 0.0]]], dtype=torch.float64)
        >>> vel, hist = fit_particle_velocities(field, x, torch.ones_like(x), method="total", steps=50, lr=0.1)
        >>> hist[-1] < 1e-3 * hist[0]
        True
    """
    if getattr(field, "batch_size", None) is None:
        raise ValueError("fit_particle_velocities needs a batched BlobField (centers (B, P, D))")
    vel0 = field.velocities if field.velocities is not None else torch.zeros_like(field.centers)
    vel = vel0.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([vel], lr=lr)
    history: List[float] = []
    for _ in range(int(steps)):
        opt.zero_grad()
        scene = BlobField(field.centers.detach(), field.radii.detach(), field.weights.detach(), threshold=field.threshold,
                          velocities=vel, mask=field.mask)
        loss = batched_velocity_loss(scene, x, target, t, method, point_mask)
        loss.backward()
        opt.step()
        history.append(float(loss.detach()))
    return vel.detach(), history
