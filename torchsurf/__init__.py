"""torchsurf: differentiable tracking of meshes on moving implicit surfaces.

The pipeline, one subpackage per stage: :mod:`~torchsurf.fields` → :mod:`~torchsurf.geometry` (jets) →
:mod:`~torchsurf.velocity` (estimators) → integration and fairing → tracker.
"""
from .fields import BlobField, Field, ImplicitField, KeyframedBlobField, RigidMotion
from .geometry import SurfaceJet, jet
from .velocity import METHODS, SOLVERS, VelocityEstimator, surface_velocity

__version__ = "0.1.0"

__all__ = ["BlobField", "Field", "ImplicitField", "KeyframedBlobField", "RigidMotion", "SurfaceJet", "jet",
           "METHODS", "SOLVERS", "VelocityEstimator", "surface_velocity"]
