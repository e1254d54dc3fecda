"""Tangential Laplacian smoothing with eq-11 projection: the simple baseline to compare spring fairing with."""
from __future__ import annotations

from typing import Optional, Union

from torch import Tensor, nn

from .._checks import check_count, strict_options
from ..fields.base import Field
from ..mesh.topology import MeshTopology
from ._common import prepare, reproject, tangent_one_rings, unit_normals

__all__ = ["laplacian_fairing", "LaplacianFairing"]


def _check_step(step):
    if isinstance(step, bool) or not isinstance(step, (int, float)) or not (0.0 < float(step) <= 1.0):
        raise ValueError(f"step must be a float in (0, 1], got {step!r}")


@strict_options
def laplacian_fairing(vertices: Tensor, topology: Union[MeshTopology, Tensor], field: Field, t: Tensor | float,
                      iterations: int = 10, step: float = 0.5, anchors: Optional[Tensor] = None,
                      projection_iterations: int = 3, rest_lengths: Optional[Tensor] = None,
                      check: bool = True) -> Tensor:
    r"""Tangential umbrella smoothing: ``x_i ← x_i + step · P_i (mean_j x_j − x_i)``, then eq 11; repeated.

    ``P_i = I − n nᵀ`` with ``n = ∇f/|∇f|`` at ``x_i``; all vertices move at once (Jacobi). Unlike
    :func:`~torchsurf.fairing.spring_fairing` there is no memory of the initial mesh, so it also evens out
    an intentionally non-uniform mesh.

    Args:
        vertices: ``(V, D)``. topology: :class:`~torchsurf.mesh.MeshTopology` or faces tensor.
        field, t: the surface ``f(·, t) = 0``.
        iterations: smoothing passes; 0 returns the input.
        step: rate in ``(0, 1]``.
        anchors: optional ``(V,)`` bool, vertices held in place.
        projection_iterations: eq-11 steps per pass.
        rest_lengths: ignored (accepted so both fairings share one call signature).
        check: validate inputs.

    Returns:
        ``(V, D)``, differentiable.

    Raises:
        ValueError: as :func:`~torchsurf.fairing.spring_fairing`; ``step`` outside ``(0, 1]``.

    Example:
        >>> import torch
        >>> from torchsurf import laplacian_fairing, BlobField, icosphere
        >>> field = BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0)
        >>> v, f = icosphere(1, radius=0.4542, dtype=torch.float64)
        >>> laplacian_fairing(v, f, field, 0.0, iterations=2).shape
        torch.Size([42, 3])
    """
    vertices, topo, t, free = prepare(vertices, topology, field, t, anchors, iterations, projection_iterations, check)
    if check:
        _check_step(step)
    val = topo.valence.clamp_min(1).to(vertices.dtype).unsqueeze(-1)
    x = vertices
    for _ in range(iterations):
        n = unit_normals(field, x, t)
        u = float(step) * tangent_one_rings(x, n, topo).sum(1) / val
        x = reproject(field, x + u, x, t, free, projection_iterations)
    return x


@strict_options
class LaplacianFairing(nn.Module):
    """Module form of :func:`laplacian_fairing`: ``fairing(vertices, topology, field, t, anchors=None)``.

    Example:
        >>> import torch
        >>> from torchsurf import LaplacianFairing, BlobField, icosphere
        >>> field = BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0)
        >>> v, f = icosphere(1, radius=0.4542, dtype=torch.float64)
        >>> LaplacianFairing(iterations=2)(v, f, field, 0.0).shape
        torch.Size([42, 3])
    """

    def __init__(self, iterations: int = 10, step: float = 0.5, projection_iterations: int = 3) -> None:
        super().__init__()
        check_count(iterations, "iterations")
        check_count(projection_iterations, "projection_iterations")
        _check_step(step)
        self.iterations, self.step, self.projection_iterations = iterations, step, projection_iterations

    def forward(self, vertices: Tensor, topology: Union[MeshTopology, Tensor], field: Field, t: Tensor | float,
                anchors: Optional[Tensor] = None, rest_lengths: Optional[Tensor] = None) -> Tensor:
        return laplacian_fairing(vertices, topology, field, t, iterations=self.iterations, step=self.step,
                                 anchors=anchors, projection_iterations=self.projection_iterations)

    def extra_repr(self) -> str:
        return f"iterations={self.iterations}, step={self.step}, projection_iterations={self.projection_iterations}"
