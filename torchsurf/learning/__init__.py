"""Learning on top of the velocity estimators: a differentiable ``total_weight`` and a learned tangential
correction (:mod:`torchsurf.learning.correction`)."""
from .weighted import CurvatureSystem, curvature_system, weighted_curvature_velocity

__all__ = ["CurvatureSystem", "curvature_system", "weighted_curvature_velocity"]
