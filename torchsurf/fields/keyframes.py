"""Blob particles that move between keyframes (simulation output): C¹ cubic Hermite interpolation."""
from __future__ import annotations

from typing import Optional, Tuple

import torch
from torch import Tensor

from .._checks import as_time, check_finite, check_tensor, strict_options
from .blob import BlobField

__all__ = ["KeyframedBlobField", "finite_difference_velocities", "from_keyframes"]


def finite_difference_velocities(times: Tensor, centers: Tensor) -> Tensor:
    """Velocities at keyframes by second-order finite differences on a non-uniform grid.

    Interior keyframes use the three-point non-uniform central formula, the ends one-sided differences
    (first order with two keyframes, second order otherwise).

    Args:
        times: ``(K,)`` increasing, K >= 2.
        centers: ``(K, P, D)``.

    Returns:
        ``(K, P, D)`` velocities.
    """
    K = times.shape[0]
    h = (times[1:] - times[:-1]).reshape(-1, 1, 1)  # (K-1, 1, 1)
    d = (centers[1:] - centers[:-1]) / h  # forward slopes (K-1, P, D)
    if K == 2:
        return torch.stack([d[0], d[0]])
    h0, h1 = h[:-1], h[1:]
    interior = (h1 * d[:-1] + h0 * d[1:]) / (h0 + h1)
    first = d[0] + (d[0] - d[1]) * h[0] / (h[0] + h[1])
    last = d[-1] + (d[-1] - d[-2]) * h[-1] / (h[-1] + h[-2])
    return torch.cat([first[None], interior, last[None]])


@strict_options
class KeyframedBlobField(BlobField):
    r"""A :class:`BlobField` whose particle centres follow keyframes.

    Between keyframes ``k`` and ``k+1`` the centre is the cubic Hermite interpolant of the keyframe
    positions and velocities (C¹ in time); ``f_t`` is consistent with it because the centre is a
    differentiable function of ``t``. Velocities default to finite differences of the positions.

    Args:
        times: keyframe times ``(K,)``, strictly increasing, K >= 2.
        centers: keyframe centres ``(K, P, D)``.
        velocities: keyframe velocities ``(K, P, D)`` or ``None``.
        radii, weights, threshold, learnable: as for :class:`BlobField`.

    Raises:
        ValueError: on bad shapes, non-increasing times, or (when evaluated through the library's entry
            points) a time outside ``[times[0], times[-1]]``.

    Example:
        >>> import torch
        >>> from torchsurf.fields import KeyframedBlobField
        >>> times = torch.tensor([0.0, 1.0])
        >>> centers = torch.tensor([[[0.0, 0.0, 0.0]], [[1.0, 0.0, 0.0]]])
        >>> field = KeyframedBlobField(times, centers, radii=1.0)
        >>> field.particles(0.5)[0]
        tensor([[0.5000, 0.0000, 0.0000]])
    """

    def __init__(self, times: Tensor, centers: Tensor, velocities: Optional[Tensor] = None, radii=1.0,
                 weights=None, threshold: float = 0.5, learnable: bool = False) -> None:
        centers = check_tensor(centers, "centers")
        if centers.dim() != 3 or centers.shape[-1] not in (2, 3) or centers.shape[0] < 2:
            raise ValueError(f"centers must have shape (K, P, D) with K >= 2 and D in (2, 3), got {tuple(centers.shape)}")
        times = check_tensor(times, "times").to(dtype=centers.dtype, device=centers.device)
        if times.shape != (centers.shape[0],):
            raise ValueError(f"times must have shape (K,) = ({centers.shape[0]},), got {tuple(times.shape)}")
        check_finite(times, "times")
        if not bool((times[1:] > times[:-1]).all()):
            raise ValueError("times must be strictly increasing")
        check_finite(centers, "centers")
        if velocities is None:
            velocities = finite_difference_velocities(times, centers)
        else:
            velocities = check_tensor(velocities, "velocities").to(dtype=centers.dtype, device=centers.device)
            if velocities.shape != centers.shape:
                raise ValueError(f"velocities must have shape (K, P, D) = {tuple(centers.shape)}, got {tuple(velocities.shape)}")
            check_finite(velocities, "velocities")
        super().__init__(centers[0], radii=radii, weights=weights, threshold=threshold, learnable=learnable)
        # The keyframe tensors replace the static centres.
        del self.centers
        self.register_buffer("velocities", None)
        for name, value in (("key_times", times), ("key_centers", centers), ("key_velocities", velocities)):
            if learnable and name != "key_times":
                self.register_parameter(name, torch.nn.Parameter(value))
            else:
                self.register_buffer(name, value)

    @property
    def centers(self) -> Tensor:  # the first keyframe, for code that asks a BlobField for its dtype/device
        return self.key_centers[0]

    @property
    def num_particles(self) -> int:
        return int(self.key_centers.shape[1])

    def check_time(self, t: Tensor) -> None:
        t0, t1 = float(self.key_times[0]), float(self.key_times[-1])
        tv = float(t)
        if not (t0 <= tv <= t1):
            raise ValueError(f"t must lie in the keyframe range [{t0}, {t1}], got {tv}")

    def particles(self, t: Tensor | float) -> Tuple[Tensor, Tensor]:
        """Hermite-interpolated centres and their time derivatives at ``t``: ``((P, D), (P, D))``."""
        times = self.key_times
        t = as_time(t, times, check=False)
        # Segment index from comparisons (they work on the dual tensors of torch.func transforms).
        k = ((times <= t).sum() - 1).clamp(0, times.shape[0] - 2).reshape(1)
        # index_select with the (1,) index tensor, not times[k]: indexing by a 0-dim tensor reads it on the
        # host (a sync); this keeps the keyframed field on the sync-free path.
        pick = lambda a, i: a.index_select(0, i).squeeze(0)  # noqa: E731
        t0, t1 = pick(times, k), pick(times, k + 1)
        h = t1 - t0
        s = (t - t0) / h
        c0, c1 = pick(self.key_centers, k), pick(self.key_centers, k + 1)
        v0, v1 = pick(self.key_velocities, k) * h, pick(self.key_velocities, k + 1) * h
        s2, s3 = s * s, s * s * s
        pos = (2 * s3 - 3 * s2 + 1) * c0 + (s3 - 2 * s2 + s) * v0 + (-2 * s3 + 3 * s2) * c1 + (s3 - s2) * v1
        vel = ((6 * s2 - 6 * s) * c0 + (3 * s2 - 4 * s + 1) * v0 + (-6 * s2 + 6 * s) * c1 + (3 * s2 - 2 * s) * v1) / h
        return pos, vel

    def extra_repr(self) -> str:
        return f"num_particles={self.num_particles}, dim={self.dim}, keyframes={self.key_times.shape[0]}, threshold={self.threshold}"


def from_keyframes(times: Tensor, centers: Tensor, velocities: Optional[Tensor] = None, radii=1.0, weights=None,
                   threshold: float = 0.5, learnable: bool = False) -> KeyframedBlobField:
    """Blob particles that move between keyframes: a :class:`KeyframedBlobField` (arguments as there).

    Also reachable as ``BlobField.from_keyframes`` (the alias is attached here, so that ``blob.py`` does
    not import this module).

    Example:
        >>> import torch, torchsurf as ts
        >>> field = ts.BlobField.from_keyframes(torch.tensor([0.0, 2.0]), torch.zeros(2, 1, 3), radii=1.0)
        >>> type(field).__name__, field.particles(1.0)[0].shape
        ('KeyframedBlobField', torch.Size([1, 3]))
    """
    return KeyframedBlobField(times, centers, velocities=velocities, radii=radii, weights=weights,
                              threshold=threshold, learnable=learnable)


# The alternative constructor documented on BlobField, defined in this one module (a staticmethod: it
# always builds a KeyframedBlobField).
BlobField.from_keyframes = staticmethod(from_keyframes)
