"""``method="curvature"`` with a *tensor* ``total_weight``, so the weight can be fitted by gradient descent.

:func:`torchsurf.surface_velocity` takes ``total_weight`` as a Python float (it picks the row groups); here
the curvature and Total-Velocity rows are assembled once (they do not depend on the weight) and the
per-row weights ``(1, …, 1, w, …, w)`` are a tensor, solved by the same rank-aware closed form
(``solver="lstsq"``). For a float weight the result equals ``surface_velocity(..., method="curvature",
total_weight=w)`` (tested in ``tests/test_inverse.py``).
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Optional, Union

import torch
from torch import Tensor

from .._checks import as_time, check_finite, check_points, checks_enabled
from ..geometry.jet import SurfaceJet, jet as compute_jet
from ..velocity.frame import SurfaceFrame, surface_frame
from ..velocity.solvers import SOLVERS
from ..velocity.system import LinearSystem, assemble

__all__ = ["CurvatureSystem", "curvature_system", "weighted_curvature_velocity"]


@dataclass
class CurvatureSystem:
    """The weight-independent part of ``method="curvature"`` at points: jet, frame and the stacked
    (unit-weight) curvature and Total-Velocity rows."""

    jet: SurfaceJet
    frame: SurfaceFrame
    system: LinearSystem


def curvature_system(field, x: Tensor, t: Union[float, Tensor], backend: str = "auto") -> CurvatureSystem:
    x = check_points(x, "x")
    check_finite(x, "x")
    t = as_time(t, x)
    j = compute_jet(field, x, t, backend=backend)
    frame = surface_frame(j)
    return CurvatureSystem(j, frame, assemble(j, frame, {"curvature": 1.0, "total": 1.0}))


def _row_weights(system: LinearSystem, total_weight: Tensor) -> Tensor:
    tw = torch.as_tensor(total_weight, dtype=system.b.dtype, device=system.b.device).reshape(())
    w = torch.ones_like(system.w)
    mask = torch.zeros_like(system.w, dtype=torch.bool)
    if "total" in system.groups:
        mask[system.groups["total"]] = True
    return torch.where(mask, tw * w, w)


def weighted_curvature_velocity(field, x: Optional[Tensor], t: Union[float, Tensor], total_weight,
                                system: Optional[CurvatureSystem] = None, tol: Optional[float] = None,
                                return_info: bool = False):
    """Velocities ``(N, D)`` of ``method="curvature"`` with a differentiable ``total_weight`` (0-dim tensor).

    Pass a precomputed :func:`curvature_system` as ``system`` to re-solve cheaply for many weights
    (``x`` and ``field`` are then unused). ``return_info`` adds ``{"determined", "valid", "a"}``. ``tol``:
    ``None`` (default) for the rank rule of :func:`torchsurf.linalg.rank_threshold` (from the dtype, as
    :func:`~torchsurf.surface_velocity`), or an absolute eigenvalue threshold.
    """
    cs = system if system is not None else curvature_system(field, x, t)
    tw = torch.as_tensor(total_weight)
    if checks_enabled() and (not bool(torch.isfinite(tw.detach()).all()) or bool((tw.detach() < 0).any())):
        raise ValueError(f"total_weight must be finite and >= 0, got {total_weight!r}")
    s = cs.system
    sys_w = LinearSystem(s.A, s.b, _row_weights(s, tw), s.groups)
    a, sinfo = SOLVERS["lstsq"](sys_w, None, tol=tol)
    frame = cs.frame
    v = frame.normal_velocity + (frame.tangents @ a.unsqueeze(-1)).squeeze(-1)
    v = torch.where(frame.valid[:, None], v, torch.zeros_like(v))
    if not return_info:
        return v
    return v, {"a": a, "valid": frame.valid, "determined": sinfo["determined"] & frame.valid}
