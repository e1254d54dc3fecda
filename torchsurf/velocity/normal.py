"""Normal velocity (eq 4): the minimal-norm solution of the level-set condition qᵀv + f_t = 0 (eq 2/3)."""
from __future__ import annotations

from torch import Tensor

from .frame import SurfaceFrame

__all__ = ["normal_velocity", "level_set_residual"]


def normal_velocity(frame: SurfaceFrame) -> Tensor:
    """``v = −f_t ∇f/|∇f|²``, ``(N, D)``; zero where the jet is invalid."""
    return frame.normal_velocity


def level_set_residual(jet, frame: SurfaceFrame, v: Tensor) -> Tensor:
    """Dimensionless residual of eq 2, ``(qᵀv + f_t)/|q|`` (a speed), ``(N,)``."""
    return (frame.normal * v).sum(-1) - frame.normal_speed
