"""Mesh fairing on the surface (§3.4): spring–mass relaxation (the paper's) and tangential Laplacian smoothing.

Both take ``(vertices, topology, field, t)`` and end every pass with the eq-11 projection.
"""
from .laplacian import LaplacianFairing, laplacian_fairing
from .spring import SpringFairing, spring_displacement, spring_fairing, spring_rest_lengths

__all__ = ["LaplacianFairing", "laplacian_fairing", "SpringFairing", "spring_displacement", "spring_fairing",
           "spring_rest_lengths"]
