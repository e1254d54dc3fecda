"""Losses: Chamfer distances, point-to-surface distances, the implicit residual and mesh regularisers.

Every loss is a function and an ``nn.Module`` with the same options (kornia style); all are batched
(optional leading batch dimension, or lists for ragged sizes where noted), chunked where a dense pairwise
matrix would be needed, and differentiable.

- Point sets: :func:`chamfer_distance` / :class:`ChamferDistance`, :func:`nearest_neighbors`.
- Meshes: :func:`sample_points_on_mesh` (area-weighted), :func:`mesh_chamfer_distance` /
  :class:`MeshChamferDistance`, :func:`point_to_mesh_distance` / :class:`PointToMeshDistance`,
  :func:`closest_point_on_mesh`.
- Fields: :func:`implicit_residual` / :class:`ImplicitResidual` (``|f|`` or ``|f| / |∇f|``).
- Regularisers: :func:`edge_length_spread` / :class:`EdgeLengthSpread`, :func:`laplacian_regularizer` /
  :class:`LaplacianRegularizer`, :func:`normal_consistency` / :class:`NormalConsistency`.
"""
from .chamfer import ChamferDistance, MeshChamferDistance, chamfer_distance, mesh_chamfer_distance, nearest_neighbors
from .regularizers import (EdgeLengthSpread, LaplacianRegularizer, NormalConsistency, edge_length_spread,
                           face_adjacency, laplacian_regularizer, normal_consistency)
from .sampling import face_areas, sample_points_on_mesh
from .surface import (ImplicitResidual, PointToMeshDistance, closest_point_on_mesh, closest_point_on_segments,
                      closest_point_on_triangles, implicit_residual, point_to_mesh_distance)

__all__ = ["ChamferDistance", "MeshChamferDistance", "chamfer_distance", "mesh_chamfer_distance", "nearest_neighbors",
           "EdgeLengthSpread", "LaplacianRegularizer", "NormalConsistency", "edge_length_spread", "face_adjacency",
           "laplacian_regularizer", "normal_consistency", "face_areas", "sample_points_on_mesh",
           "ImplicitResidual", "PointToMeshDistance", "closest_point_on_mesh", "closest_point_on_segments",
           "closest_point_on_triangles", "implicit_residual", "point_to_mesh_distance"]
