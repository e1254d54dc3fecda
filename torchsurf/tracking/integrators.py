"""Explicit time integrators over a velocity function ``v(x, t) -> (N, D)``: a registry by name."""
from __future__ import annotations

from typing import Callable

from torch import Tensor

from .._registry import Registry

__all__ = ["INTEGRATORS", "register_integrator", "euler_step", "rk2_step", "rk4_step"]

VelocityFn = Callable[[Tensor, float], Tensor]
Integrator = Callable[[VelocityFn, Tensor, float, float], Tensor]
#: name → ``step(velocity, x, t, dt) -> x(t + dt)`` (a :class:`~torchsurf._registry.Registry`).
INTEGRATORS: Registry[Integrator] = Registry("integrator")


def register_integrator(name: str):
    """Register ``step(velocity, x, t, dt) -> x_next`` under ``name`` (a decorator)."""
    return INTEGRATORS.register(name)


@register_integrator("euler")
def euler_step(velocity: VelocityFn, x: Tensor, t: float, dt: float) -> Tensor:
    """Forward Euler, first order: ``x + dt v(x, t)``."""
    return x + dt * velocity(x, t)


@register_integrator("rk2")
def rk2_step(velocity: VelocityFn, x: Tensor, t: float, dt: float) -> Tensor:
    """Explicit midpoint rule, second order."""
    k1 = velocity(x, t)
    return x + dt * velocity(x + 0.5 * dt * k1, t + 0.5 * dt)


@register_integrator("rk4")
def rk4_step(velocity: VelocityFn, x: Tensor, t: float, dt: float) -> Tensor:
    """Classical Runge–Kutta, fourth order.

    Example:
        >>> import torch
        >>> from torchsurf.tracking import rk4_step
        >>> rk4_step(lambda x, t: -x, torch.ones(1, 2), 0.0, 0.1)
        tensor([[0.9048, 0.9048]])
    """
    k1 = velocity(x, t)
    k2 = velocity(x + 0.5 * dt * k1, t + 0.5 * dt)
    k3 = velocity(x + 0.5 * dt * k2, t + 0.5 * dt)
    k4 = velocity(x + dt * k3, t + dt)
    return x + (dt / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
