"""Tracking a mesh on a moving surface: time integrators and :class:`SurfaceTracker`."""
from .integrators import INTEGRATORS, euler_step, register_integrator, rk2_step, rk4_step
from .tracker import WARM_STARTS, SurfaceTracker
from .warm_start import corner_frames, frame_transport, vertex_corners

__all__ = ["INTEGRATORS", "euler_step", "register_integrator", "rk2_step", "rk4_step", "SurfaceTracker", "WARM_STARTS",
           "corner_frames", "frame_transport", "vertex_corners"]
