"""Tracking a mesh on a moving surface: time integrators and :class:`SurfaceTracker`."""
from .integrators import INTEGRATORS, euler_step, register_integrator, rk2_step, rk4_step
from .tracker import (DEFAULT_MAX_DISPLACEMENT, PROGRESS_MIN_STEPS, SpeedGuardWarning, SurfaceTracker, TrackFrame,
                      TrackResult, TrackState)
from .warm_start import WARM_START_HISTORY, WARM_STARTS
from .warm_start import corner_frames, frame_transport, vertex_corners

__all__ = ["INTEGRATORS", "euler_step", "register_integrator", "rk2_step", "rk4_step", "SurfaceTracker", "WARM_STARTS",
           "WARM_START_HISTORY", "TrackResult", "TrackFrame", "TrackState", "SpeedGuardWarning", "DEFAULT_MAX_DISPLACEMENT",
           "PROGRESS_MIN_STEPS",
           "corner_frames", "frame_transport", "vertex_corners"]
