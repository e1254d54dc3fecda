"""Independent NumPy/SciPy reference ("oracle") for torchsurf. Imports no torch.

Public API:
    blob_jet(x, centers, velocities, radii, weights, threshold) -> dict
    mean_curvature(grad, hess), gaussian_curvature(grad, hess), curvature_2d(grad, hess)
    curvature_partials(grad, hess), curvature_derivatives(jet)
    tangent_basis(n), velocity_context(jet, dim, method)
    velocity_rows(jet, dim, method, a, total_weight=1.0)
    velocity_objective(jet, dim, method, a, total_weight=1.0)
    powell_velocity(jet, dim, method, total_weight=1.0, ...)
    prioritised_velocity(jet, dim, return_info=False)   (the default "curvature": lexicographic LS)
"""
from .blob import blob_jet
from .curvature import (mean_curvature, gaussian_curvature, curvature_2d,
                        curvature_partials, curvature_derivatives)
from .velocity import (tangent_basis, velocity_context, velocity_rows,
                       velocity_objective, powell_velocity)
from .prioritised import prioritised_velocity

__all__ = [
    "blob_jet",
    "mean_curvature", "gaussian_curvature", "curvature_2d",
    "curvature_partials", "curvature_derivatives",
    "tangent_basis", "velocity_context", "velocity_rows",
    "velocity_objective", "powell_velocity", "prioritised_velocity",
]
