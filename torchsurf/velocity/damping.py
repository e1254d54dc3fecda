"""Damping rows (beyond the paper): ``a = 0``, the tangential velocity pulled toward zero, i.e. toward the
normal velocity of eq 4.

Added with weight ``μ`` to a method's first level (``surface_velocity(..., damping=μ)`` for ``"total"`` and
``"curvature"``), they turn its per-point least squares into a damped (Tikhonov, Levenberg–Marquardt) one:

    ``a = argmin ‖A a − b‖² + μ ‖a‖² = Σᵢ uᵢ (uᵢ·Aᵀb) / (λᵢ + μ)``

with ``λᵢ, uᵢ`` the eigenpairs of the rows' normal matrix ``AᵀA`` (``info["eigenvalues"]``). A direction the
rows determine well (``λᵢ ≫ μ``) keeps the method's answer; one they hardly see (``λᵢ ≪ μ``) gets about
zero. Unlike the rank rule, which keeps or drops a direction whole, this is continuous in the rows, so
neighbouring points on either side of a near-singular region get nearby velocities. The rows are
dimensionless (scaled to speeds by ``ℓ``, :mod:`torchsurf.velocity.system`), so ``μ`` is too: for
``"total"``, whose rows are ``Tᵀ∇²f T / ‖∇²f‖`` (eigenvalues at most 1), ``μ`` compares with
``(κᵢ |∇f| / ‖∇²f‖)²``.

Why: on a surface that deforms, Total Velocity's rows become singular wherever a principal curvature
passes through zero (the unit normal cannot be kept there), and its tangential speed grows like ``1/κ``.
On the Enright deformation that folds the mesh within its first steps (docs/deforming.md). A rigid motion
has no such points, but damping biases even well-determined directions by ``λ/(λ+μ)``, so it is off
(``μ = 0``) by default and the methods stay exact where the theory says so.
"""
from __future__ import annotations

from typing import Tuple

import torch
from torch import Tensor

from ..geometry.jet import SurfaceJet
from .frame import SurfaceFrame

__all__ = ["damping_rows"]


def damping_rows(j: SurfaceJet, frame: SurfaceFrame) -> Tuple[Tensor, Tensor]:
    """Rows ``I a = 0`` in the tangential unknowns (speeds, like every row group).

    Returns:
        ``A`` ``(N, D-1, D-1)`` (the identity, a view of point-last storage as the other row builders return)
        and ``b`` ``(N, D-1)`` (zeros), in the dtype and on the device of the frame.
    """
    N, k = frame.normal.shape[0], j.dim - 1
    eye = torch.eye(k, dtype=frame.normal.dtype, device=frame.normal.device)
    A = eye[:, :, None].expand(k, k, N).movedim(-1, 0)
    return A, frame.normal.new_zeros(k, N).t()
