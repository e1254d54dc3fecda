"""Per-point frame shared by every method: normal, tangent basis, eq-4 normal speed and a length scale."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..geometry.jet import SurfaceJet

__all__ = ["SurfaceFrame", "surface_frame", "tangent_basis"]


def tangent_basis(n: Tensor) -> Tensor:
    """Orthonormal basis of the plane (line) orthogonal to unit vectors ``n``: ``(N, D) -> (N, D, D-1)``.

    3D uses the branch-free construction of Duff et al. (2017), which is differentiable and finite for
    every input (a zero ``n`` gives the x and y axes). The least-squares minimisers below do not depend
    on the choice of basis.
    """
    if n.shape[-1] == 2:
        return torch.stack([-n[:, 1], n[:, 0]], dim=-1).unsqueeze(-1)
    nx, ny, nz = n.unbind(-1)
    sign = torch.where(nz >= 0, torch.ones_like(nz), -torch.ones_like(nz))
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    b1 = torch.stack([1.0 + sign * nx * nx * a, sign * b, -sign * nx], dim=-1)
    b2 = torch.stack([b, sign + ny * ny * a, -ny], dim=-1)
    return torch.stack([b1, b2], dim=-1)


@dataclass
class SurfaceFrame:
    """Attributes: normal ``(N, D)``, tangents ``(N, D, D-1)``, normal_speed ``v_n = −f_t/|∇f|`` ``(N,)``,
    length ``ℓ = |∇f| / ‖∇²f‖_F`` ``(N,)`` (zero where undefined), valid ``(N,)``."""

    normal: Tensor
    tangents: Tensor
    normal_speed: Tensor
    length: Tensor
    valid: Tensor

    @property
    def normal_velocity(self) -> Tensor:
        """Eq 4: ``v = −f_t ∇f/|∇f|² = v_n n``, ``(N, D)``."""
        return self.normal_speed.unsqueeze(-1) * self.normal


def surface_frame(j: SurfaceJet) -> SurfaceFrame:
    """Build the frame from a jet. The length ``ℓ`` makes every row dimensionless (same units as a velocity)
    and invariant to scaling space or multiplying ``f`` by a constant."""
    ok = j.valid & torch.isfinite(j.f_t)
    one = torch.ones_like(j.grad_norm)
    qn = torch.where(ok, j.grad_norm, one)
    v_n = torch.where(ok, -j.f_t / qn, torch.zeros_like(qn))
    hn = torch.linalg.matrix_norm(j.hess)
    ok_l = ok & (hn > 0) & torch.isfinite(hn)
    length = torch.where(ok_l, qn / torch.where(ok_l, hn, one), torch.zeros_like(qn))
    return SurfaceFrame(normal=j.normal, tangents=tangent_basis(j.normal), normal_speed=v_n, length=length, valid=ok)
