"""torchsurf: differentiable tracking of meshes on moving implicit surfaces.

The pipeline, one subpackage per stage: :mod:`~torchsurf.fields` → :mod:`~torchsurf.geometry` (jets) →
:mod:`~torchsurf.velocity` (estimators) → :mod:`~torchsurf.mesh` (extraction, projection) and
:mod:`~torchsurf.fairing` → :mod:`~torchsurf.tracking` (integrators, tracker).
"""
from .fields import BlobField, Field, FlowMapField, ImplicitField, KeyframedBlobField, RigidMotion
from . import fields  # noqa: F401  (ts.fields.enright, ts.fields.single_vortex, ...)
from .geometry import SurfaceJet, jet
from .velocity import METHODS, SOLVERS, VelocityEstimator, surface_velocity
from .mesh import MeshTopology, from_field, icosphere, load_mesh, project, save_mesh
from .fairing import LaplacianFairing, SpringFairing, laplacian_fairing, spring_fairing
from .tracking import INTEGRATORS, SurfaceTracker
from ._checks import checks, checks_enabled, set_checks
from . import linalg, losses, metrics, scenes  # noqa: F401  (torchsurf.losses: Chamfer, point-to-mesh, implicit residual, regularisers)

__version__ = "0.1.0"

__all__ = ["BlobField", "Field", "FlowMapField", "ImplicitField", "KeyframedBlobField", "RigidMotion", "SurfaceJet", "jet",
           "METHODS", "SOLVERS", "VelocityEstimator", "surface_velocity",
           "MeshTopology", "from_field", "icosphere", "load_mesh", "project", "save_mesh",
           "LaplacianFairing", "SpringFairing", "laplacian_fairing", "spring_fairing",
           "INTEGRATORS", "SurfaceTracker", "set_checks", "checks_enabled", "checks"]
