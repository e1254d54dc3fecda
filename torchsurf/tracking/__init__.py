"""Tracking a mesh on a moving surface: time integrators and :class:`SurfaceTracker`."""
from .integrators import INTEGRATORS, euler_step, register_integrator, rk2_step, rk4_step
from .tracker import SurfaceTracker

__all__ = ["INTEGRATORS", "euler_step", "register_integrator", "rk2_step", "rk4_step", "SurfaceTracker"]
