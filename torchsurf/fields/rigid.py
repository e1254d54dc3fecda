"""Any field carried by a rigid motion, with the exact material motion that tests and experiments need."""
from __future__ import annotations

from typing import Optional, Tuple

import torch
from torch import Tensor, nn
from kornia.geometry.conversions import axis_angle_to_rotation_matrix

from .._checks import as_time, check_finite, check_points, strict_options
from .base import Field, ImplicitField, check_field_time, field_dim

__all__ = ["RigidMotion", "rotation_matrix"]


def rotation_matrix(angle: Tensor, dim: int) -> Tensor:
    """``exp([θ]×)`` by kornia: 3D from an axis-angle vector ``(3,)``, 2D from an angle ``()``.

    2D is the upper-left block of the 3D rotation about z. (kornia's ``So2`` is not used: it goes through
    complex numbers and a parameter, and its forward-mode derivative in ``t`` under ``torch.func`` came out
    wrong — ``f_t`` disagreed with finite differences.)
    """
    # A batch of one, not a 0-dim batch: forward-mode AD of ``0-dim tensor / python float`` (inside kornia's
    # small-angle branch) returns float64 tangents for float32 inputs in torch 2.13, which breaks float32 jets.
    if dim == 3:
        return axis_angle_to_rotation_matrix(angle.reshape(1, 3))[0]
    z = torch.zeros_like(angle)
    return axis_angle_to_rotation_matrix(torch.stack([z, z, angle]).reshape(1, 3))[0, :2, :2]


@strict_options
class RigidMotion(ImplicitField):
    r"""A field carried by a rigid motion.

    A material point ``X`` is at ``x(t) = p + R(t)(X − p) + u t`` with ``R(t) = exp(t [ω]×)``, so
    ``f(x, t) = g(p + R(t)ᵀ(x − u t − p), t)``.

    Args:
        field: the carried field ``g(x, t)``.
        angular_velocity: ω: a 3-vector (rad per unit time) in 3D, a scalar in 2D.
        linear_velocity: u, ``(D,)`` or a scalar broadcast to it; default 0.
        pivot: p, ``(D,)`` or a scalar; default 0.

    The three motion tensors are used as given (not copied), so gradients reach the tensors the caller
    passed; ``nn.Parameter`` arguments are registered as parameters. Plain floats become tensors of the
    points' dtype and device at call time.

    Example:
        >>> import torch
        >>> from torchsurf import RigidMotion, BlobField
        >>> blob = BlobField(torch.tensor([[1.0, 0.0, 0.0]]), radii=1.0)
        >>> field = RigidMotion(blob, angular_velocity=torch.tensor([0.0, 0.0, 1.0]))
        >>> x = torch.tensor([[0.0, 1.0, 0.0]])
        >>> bool(torch.isclose(field(x, torch.pi / 2), blob(torch.tensor([[1.0, 0.0, 0.0]]))).all())
        True
    """

    def __init__(self, field: Field, angular_velocity, linear_velocity=0.0, pivot=0.0) -> None:
        super().__init__()
        if not callable(field):
            raise TypeError(f"field must be callable f(x, t), got {type(field).__name__}")
        self.field = field
        dim = field_dim(field)
        w = angular_velocity
        if isinstance(w, Tensor):
            wdim = 2 if w.numel() == 1 and w.dim() <= 1 and dim != 3 else 3
            if wdim == 3 and w.shape != (3,):
                raise ValueError(f"angular_velocity must be a 3-vector in 3D or a scalar in 2D, got shape {tuple(w.shape)}")
        elif isinstance(w, (int, float)):
            wdim = 2
        else:
            wdim = 3
            w = torch.as_tensor(w, dtype=torch.get_default_dtype())
            if w.shape != (3,):
                raise ValueError(f"angular_velocity must be a 3-vector in 3D or a scalar in 2D, got {angular_velocity!r}")
        if dim is not None and dim != wdim:
            raise ValueError(f"angular_velocity is for D={wdim} but the field has D={dim}")
        self.dim = wdim
        for name, value in (("angular_velocity", w), ("linear_velocity", linear_velocity), ("pivot", pivot)):
            if isinstance(value, (list, tuple)):
                value = torch.as_tensor(value, dtype=torch.get_default_dtype())
            if not isinstance(value, (Tensor, int, float)):
                raise TypeError(f"{name} must be a float or a torch.Tensor, got {type(value).__name__}")
            check_finite(torch.as_tensor(value).detach(), name)
            if isinstance(value, nn.Parameter):
                self.register_parameter(name, value)
            else:
                if isinstance(value, Tensor) and name != "angular_velocity" and value.numel() not in (1, self.dim):
                    raise ValueError(f"{name} must have shape ({self.dim},) or be a scalar, got {tuple(value.shape)}")
                setattr(self, name, value)  # kept as given: no copy, so gradients reach the caller's tensor

    def _motion(self, like: Tensor):
        def t_(v, shape):
            v = torch.as_tensor(v, dtype=like.dtype, device=like.device)
            return v.expand(shape) if v.numel() == 1 else v.reshape(shape)

        D = self.dim
        w = t_(self.angular_velocity, (3,) if D == 3 else ())
        return w, t_(self.linear_velocity, (D,)), t_(self.pivot, (D,))

    def rotation(self, t: Tensor | float, like: Optional[Tensor] = None) -> Tensor:
        """``R(t)``, ``(D, D)``."""
        like = like if like is not None else torch.zeros((), dtype=torch.get_default_dtype())
        w, _, _ = self._motion(like)
        t = as_time(t, like, check=False)
        return rotation_matrix(w * t, self.dim)

    def check_time(self, t: Tensor) -> None:
        check_field_time(self.field, t)

    # A rigid motion of a blob field is itself a blob field: every kernel is radially symmetric, so rotating
    # it about its own centre changes nothing, and the field is the same kernels centred at the moved
    # particle positions. Exposing them lets jet() use the closed-form "blob" backend (exact, not an
    # approximation; the tests hold it equal to the torch.func jet of ``forward``).
    def _carries_blobs(self) -> bool:
        g = self.field
        return callable(getattr(g, "particles", None)) and hasattr(g, "radii") and hasattr(g, "weights") \
            and getattr(g, "jet_backend", None) == "blob"

    @property
    def jet_backend(self) -> Optional[str]:
        """``"blob"`` when the carried field is a blob field (see :meth:`particles`), else ``None``."""
        return "blob" if self._carries_blobs() else None

    @property
    def radii(self) -> Tensor:
        if not self._carries_blobs():
            raise AttributeError("radii: the carried field is not a blob field")
        return self.field.radii

    @property
    def weights(self) -> Tensor:
        if not self._carries_blobs():
            raise AttributeError("weights: the carried field is not a blob field")
        return self.field.weights

    @property
    def threshold(self) -> float:
        if not self._carries_blobs():
            raise AttributeError("threshold: the carried field is not a blob field")
        return self.field.threshold

    def particles(self, t: Tensor | float):
        """For a carried blob field: particle centres ``p + R(t)(c(t) − p) + u t`` and their velocities
        ``ω × (C − p − u t) + u + R(t) ċ(t)``, both ``(P, D)``."""
        if not self._carries_blobs():
            raise AttributeError("particles: the carried field is not a blob field")
        c, cdot = self.field.particles(t)
        C = self.material_position(c, t)
        R = self.rotation(t, like=c)
        return C, self.material_velocity(C, t) + cdot @ R.transpose(-1, -2)

    def bounds(self, t: Tensor | float = 0.0) -> Tuple[Tensor, Tensor]:
        """A box ``(lo (D,), hi (D,))`` holding the moved zero set at ``t``, from the carried field's
        ``bounds(t)``: the box of its ``2^D`` corners moved by the rigid motion. For a carried blob field the
        tighter box of the moved particle supports (centres ∓ radii: a ball is rotation invariant). Detached.

        Raises:
            NotImplementedError: the carried field has no ``bounds``.

        Example:
            >>> import torch, torchsurf as ts
            >>> blob = ts.BlobField(torch.tensor([[1.0, 0.0, 0.0]]), radii=0.5)
            >>> lo, hi = ts.RigidMotion(blob, torch.tensor([0.0, 0.0, 1.0])).bounds(torch.pi / 2)
            >>> torch.allclose(lo, torch.tensor([-0.5, 0.5, -0.5]), atol=1e-6)
            True
        """
        with torch.no_grad():
            if self._carries_blobs():
                c, _ = self.particles(t)
                r = self.radii.unsqueeze(-1)
                return (c - r).min(0).values.detach(), (c + r).max(0).values.detach()
            inner = getattr(self.field, "bounds", None)
            if not callable(inner):
                raise NotImplementedError(f"the carried field ({type(self.field).__name__}) has no bounds(t): "
                                          "pass bounds to from_field")
            lo, hi = inner(t)
            D = self.dim
            corners = torch.tensor([[(k >> i) & 1 for i in range(D)] for k in range(2 ** D)], dtype=torch.bool,
                                   device=lo.device)
            box = torch.where(corners, hi, lo)  # (2^D, D)
            moved = self.material_position(box, t)
            return moved.min(0).values.detach(), moved.max(0).values.detach()

    def forward(self, x: Tensor, t: Tensor | float = 0.0) -> Tensor:
        if x.shape[-1] != self.dim:
            raise ValueError(f"x must have shape (..., {self.dim}), got {tuple(x.shape)}")
        w, u, p = self._motion(x)
        t = as_time(t, x, check=False)
        R = rotation_matrix(w * t, self.dim)
        X = p + (x - u * t - p) @ R  # row-vector form of p + Rᵀ(x − u t − p)
        return self.field(X, t)

    def material_position(self, X0: Tensor, t: Tensor | float) -> Tensor:
        """Where the material points ``X0`` (at t = 0), ``(..., D)``, are at time ``t``: ``(..., D)``."""
        X0 = check_points(X0, "X0", dims=(self.dim,), batched=False)
        w, u, p = self._motion(X0)
        t = as_time(t, X0, check=False)
        R = rotation_matrix(w * t, self.dim)
        return p + (X0 - p) @ R.transpose(-1, -2) + u * t

    def material_velocity(self, x: Tensor, t: Tensor | float) -> Tensor:
        """Exact velocity of the material point at ``x`` at time ``t``: ``ω × (x − p − u t) + u``, ``(..., D)``."""
        x = check_points(x, "x", dims=(self.dim,), batched=False)
        w, u, p = self._motion(x)
        t = as_time(t, x, check=False)
        r = x - p - u * t
        if self.dim == 3:
            rot = torch.linalg.cross(w.expand_as(r), r, dim=-1)
        else:
            rot = w * torch.stack([-r[..., 1], r[..., 0]], dim=-1)
        return rot + u

    def extra_repr(self) -> str:
        return f"dim={self.dim}"
