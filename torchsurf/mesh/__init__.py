"""Meshes as plain tensors: extraction from a field, eq-11 projection, topology, quality and I/O.

A mesh is ``vertices`` ``(V, D)`` with ``faces`` ``(F, 3)`` (3D triangles) or ``(E, 2)`` (2D segments).
"""
from .extraction import field_bounds, from_field, icosphere
from .io import load_mesh, save_mesh, to_trimesh
from .projection import field_value_and_grad, project
from .remesh import (COLLAPSE_MODES, CURVATURES, FLIP_CRITERIA, INTERPOLATIONS, RELAX_MODES, SPLIT_ATTRIBUTES,
                     RemeshResult, Remesher, remesh)
from .quality import min_triangle_angle, triangle_angles
from .topology import MeshTopology, edge_lengths, validate_faces, validate_vertices
from .topology_change import (AttributeTransfer, TopologyEventDetector, TopologyRepair, TopologyReport,
                              connected_components, detect_topology_events, euler_characteristic, repair_topology,
                              transfer_attributes, triangle_distance, triangles_intersect)

__all__ = ["field_bounds", "from_field", "icosphere", "load_mesh", "save_mesh", "to_trimesh",
           "field_value_and_grad", "project", "min_triangle_angle", "triangle_angles", "MeshTopology",
           "edge_lengths", "validate_faces", "validate_vertices",
           "AttributeTransfer", "TopologyEventDetector", "TopologyRepair", "TopologyReport", "connected_components",
           "detect_topology_events", "euler_characteristic", "repair_topology", "transfer_attributes",
           "triangle_distance", "triangles_intersect",
           "remesh", "Remesher", "RemeshResult", "FLIP_CRITERIA", "RELAX_MODES",
           "COLLAPSE_MODES", "SPLIT_ATTRIBUTES", "INTERPOLATIONS", "CURVATURES"]
