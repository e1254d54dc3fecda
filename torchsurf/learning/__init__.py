"""Learning on top of the velocity estimators: a differentiable ``total_weight`` and a learned tangential
correction (:mod:`torchsurf.learning.correction`), and training over batches of scenes
(:mod:`torchsurf.learning.batched`)."""
from .batched import batched_velocity_loss, fit_particle_velocities
from .weighted import CurvatureSystem, curvature_system, weighted_curvature_velocity

__all__ = ["CurvatureSystem", "curvature_system", "weighted_curvature_velocity", "batched_velocity_loss",
           "fit_particle_velocities"]
