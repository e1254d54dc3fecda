"""Differential geometry of level sets: jets, normals, curvatures and their space-time gradients."""
from .curvature import CURVATURE_NAMES, curvatures, curve_curvature, gaussian_curvature, mean_curvature
from .jet import JET_BACKENDS, SurfaceJet, autodiff_derivatives, jet, register_jet_backend, surface_jet_from_derivatives
from .neighbors import UniformGrid, radius_candidates
from . import blob_jet  # noqa: F401  (registers the "blob" jet backend)
from . import flow_map_jet  # noqa: F401  (registers the "flow_map" jet backend)

__all__ = ["CURVATURE_NAMES", "curvatures", "curve_curvature", "gaussian_curvature", "mean_curvature",
           "JET_BACKENDS", "SurfaceJet", "autodiff_derivatives", "jet", "register_jet_backend",
           "surface_jet_from_derivatives", "UniformGrid", "radius_candidates"]
