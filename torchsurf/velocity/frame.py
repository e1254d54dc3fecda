"""Per-point frame shared by every method: normal, tangent basis, eq-4 normal speed and a length scale."""
from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from ..geometry.jet import SurfaceJet

__all__ = ["SurfaceFrame", "surface_frame", "tangent_basis", "tangent_basis_cf"]


def _tangent_components(n):
    """Components ``T[i][m]`` (axis i of tangent m) of the basis of :func:`tangent_basis`, from the list
    of the components of ``n`` (tensors of any one shape)."""
    if len(n) == 2:
        return [[-n[1]], [n[0]]]
    nx, ny, nz = n
    # sign(nz) with sign(±0) = +1; arithmetic on the comparison, cheaper than torch.where on CPU.
    sign = (nz >= 0).to(nz.dtype) * 2.0 - 1.0
    a = -1.0 / (sign + nz)
    b = nx * ny * a
    return [[1.0 + sign * nx * nx * a, b], [sign * b, sign + ny * ny * a], [-sign * nx, -ny]]


def tangent_basis(n: Tensor) -> Tensor:
    """Orthonormal basis of the plane (line) orthogonal to unit vectors ``n``: ``(N, D) -> (N, D, D-1)``.

    3D uses the branch-free construction of Duff et al. (2017), which is differentiable and finite for
    every input (a zero ``n`` gives the x and y axes). The least-squares minimisers below do not depend
    on the choice of basis.
    """
    T = _tangent_components(n.unbind(-1))
    return torch.stack([torch.stack(row, dim=-1) for row in T], dim=-2)


def tangent_basis_cf(n: Tensor) -> Tensor:
    """:func:`tangent_basis` with the point index last: ``(D, N) -> (D, D-1, N)``."""
    T = _tangent_components(n.unbind(0))
    return torch.stack([c for row in T for c in row]).view(len(T), len(T[0]), -1)


@dataclass
class SurfaceFrame:
    """Attributes: normal ``(N, D)``, tangents ``(N, D, D-1)``, normal_speed ``v_n = −f_t/|∇f|`` ``(N,)``,
    length ``ℓ = |∇f| / ‖∇²f‖_F`` ``(N,)`` (zero where undefined, and everywhere for an order-1 jet, which
    has no ``∇²f``: the methods whose rows read ℓ need order 2 or 3), valid ``(N,)``."""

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
    and invariant to scaling space or multiplying ``f`` by a constant.

    Computed with the point index last (see :mod:`torchsurf.geometry.jet`); ``tangents`` is an
    ``(N, D, D-1)`` view of ``(D, D-1, N)`` storage. Invalid points are always masked (``torch.where``, no value test: no host synchronisation)."""
    ok = j.valid & torch.isfinite(j.f_t)
    one = torch.ones_like(j.grad_norm)
    qn = torch.where(ok, j.grad_norm, one)
    v_n = torch.where(ok, -j.f_t / qn, 0.0)
    if j.hess is None:  # an order-1 jet (methods without rows): no length scale, ℓ = 0
        length = torch.zeros_like(v_n)
    else:
        hess = j.hess.movedim(0, -1)  # (D, D, N); contiguous for the jets of jet()
        hn2 = (hess * hess).sum(1).sum(0)  # ‖∇²f‖_F², one axis at a time (a fixed order, whatever N)
        ok_l = ok & (hn2 > 0) & torch.isfinite(hn2)
        length = torch.where(ok_l, qn / torch.where(ok_l, hn2, one).sqrt(), 0.0)  # no 0/0 in backward
    T = tangent_basis_cf(j.normal.t().contiguous())
    return SurfaceFrame(normal=j.normal, tangents=T.movedim(-1, 0), normal_speed=v_n, length=length, valid=ok)
