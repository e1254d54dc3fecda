"""Surface-velocity estimators: normal (eq 4), Total Velocity (eq 5), curvature invariance (eq 8/10)."""
from .curvature_invariance import curvature_rows
from .estimator import (DEFAULT_TOTAL_WEIGHT, METHODS, ROW_GROUP_JET_ORDERS, SOLVER_JET_ORDERS, MethodRows,
                        VelocityEstimator, jet_order, register_method, surface_velocity, valid_options)
from .frame import SurfaceFrame, surface_frame, tangent_basis
from .normal import level_set_residual, normal_velocity
from .solvers import SOLVERS, SolveContext, batched_lbfgs, register_solver
from .system import ROW_GROUPS, LinearSystem, assemble, register_row_group
from .total_velocity import total_velocity_rows
from . import finite_step, isometric, material  # noqa: F401  (register the "finite_step", "isometric", "material" solvers)

__all__ = ["curvature_rows", "DEFAULT_TOTAL_WEIGHT", "METHODS", "MethodRows", "VelocityEstimator", "register_method",
           "surface_velocity", "SurfaceFrame", "surface_frame", "tangent_basis", "level_set_residual",
           "normal_velocity", "SOLVERS", "SolveContext", "batched_lbfgs", "register_solver", "ROW_GROUPS",
           "LinearSystem", "assemble", "register_row_group", "total_velocity_rows", "valid_options",
           "jet_order", "ROW_GROUP_JET_ORDERS", "SOLVER_JET_ORDERS"]
