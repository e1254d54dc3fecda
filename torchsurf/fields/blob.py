"""Particle (blob) fields, eq 12 of the paper: ``f(x) = Σᵢ wᵢ (1 − rᵢ²)³₊ − T``, ``rᵢ = |x − cᵢ| / σᵢ``."""
from __future__ import annotations

import math
from typing import Optional, Sequence, Tuple

import torch
from torch import Tensor, nn

from .._checks import as_time, check_finite, check_tensor, strict_options
from .base import ImplicitField

__all__ = ["BlobField", "blob_value"]


def blob_value(x: Tensor, centers: Tensor, radii: Tensor, weights: Tensor, threshold: float | Tensor) -> Tensor:
    """Evaluate eq 12 densely over all particles.

    Args:
        x: points ``(..., D)``.
        centers: particle centres ``(P, D)``.
        radii: support radii σ ``(P,)``.
        weights: weights w ``(P,)``.
        threshold: iso value T.

    Returns:
        ``(...)`` field values, positive inside.
    """
    d = x.unsqueeze(-2) - centers  # (..., P, D)
    s = torch.relu(1.0 - (d * d).sum(-1) / (radii * radii))
    value = (weights * s * s * s).sum(-1)
    # Subtract T as a tensor of the value's dtype: under torch.func.jvp/jacfwd, a 0-dim tensor minus a
    # Python float gets a float64 tangent (torch 2.13), which made f_t float64 for float32 fields.
    return value - torch.as_tensor(threshold, dtype=value.dtype, device=value.device)


def _as_param(value: Tensor, learnable: bool) -> Tensor:
    return nn.Parameter(value) if learnable else value


@strict_options
class BlobField(ImplicitField):
    r"""Sum of compactly supported blobs (eq 12), optionally with particles in uniform linear motion.

    The particle centre at time ``t`` is ``centers + velocities * t`` (static particles when ``velocities``
    is ``None``). Moving particles give ``f_t`` through the particle velocities. Particles that follow
    keyframes: ``BlobField.from_keyframes`` (:func:`torchsurf.fields.from_keyframes`).

    Args:
        centers: particle centres at ``t = 0``, ``(P, D)``, D = 2 or 3.
        radii: support radii σᵢ ``(P,)`` (or a scalar), all positive.
        weights: weights wᵢ ``(P,)`` (or a scalar); default 1.
        threshold: iso value T; default 0.5 (a lone unit-weight blob of radius σ then has its surface at
            ``r = σ·sqrt(1 − 0.5^(1/3)) ≈ 0.454 σ``).
        velocities: particle velocities ``(P, D)`` or ``None``.
        learnable: store ``centers``, ``radii``, ``weights`` and ``velocities`` as ``nn.Parameter`` (True) so
            optimisers see them, or as buffers (False, default). Either way the field's dtype and device are
            those of ``centers``.
        mask: optional ``(P,)`` (or ``(B, P)`` for a batch) bool, False for padding particles. A padding
            particle contributes nothing: its weight is multiplied by 0 wherever the kernel is evaluated
            (:meth:`kernel_weights`), so neither the field nor its jet nor any gradient depends on it.

    Batches: ``centers`` ``(B, P, D)`` (with ``radii``, ``weights`` ``(B, P)`` or scalars and ``velocities``
    ``(B, P, D)``) is a batch of ``B`` scenes with ``P`` particles each; scenes with fewer particles are
    padded and marked by ``mask``. :func:`~torchsurf.surface_velocity` then takes points ``(B, N, D)`` and
    returns ``(B, N, D)``; calling the field takes ``x`` ``(B, ..., D)`` and returns ``(B, ...)``.
    ``batch_size`` is ``B`` (``None`` for one scene).

    Shape:
        - x: ``(..., D)``; output ``(...)`` (batched: ``(B, ..., D)`` → ``(B, ...)``).

    Example:
        >>> import torch
        >>> from torchsurf import BlobField
        >>> field = BlobField(torch.zeros(1, 3), radii=torch.ones(1))
        >>> field(torch.zeros(2, 3), 0.0)
        tensor([0.5000, 0.5000])
    """

    jet_backend = "blob"  # closed-form jet (torchsurf.geometry.blob_jet) used by jet(..., backend="auto")

    def __init__(
        self,
        centers: Tensor,
        radii: Tensor | float,
        weights: Tensor | float | None = None,
        threshold: float = 0.5,
        velocities: Optional[Tensor] = None,
        learnable: bool = False,
        mask: Optional[Tensor] = None,
    ) -> None:
        super().__init__()
        centers = check_tensor(centers, "centers")
        if centers.dim() not in (2, 3) or centers.shape[-1] not in (2, 3) or centers.shape[-2] < 1 \
                or centers.shape[0] < 1:
            raise ValueError(f"centers must have shape (P, D) or (B, P, D) with P >= 1 and D in (2, 3), "
                             f"got {tuple(centers.shape)}")
        if not centers.is_floating_point():
            raise TypeError(f"centers must be a floating point tensor, got {centers.dtype}")
        check_finite(centers, "centers")
        lead = tuple(centers.shape[:-1])  # (P,) or (B, P)
        P, D = centers.shape[-2:]
        like = dict(dtype=centers.dtype, device=centers.device)
        radii = self._per_particle(radii, "radii", lead, like)
        if mask is not None:
            mask = check_tensor(mask, "mask")
            if mask.dtype != torch.bool or tuple(mask.shape) != lead:
                raise ValueError(f"mask must be a bool tensor of shape {lead}, got {mask.dtype} {tuple(mask.shape)}")
            mask = mask.to(device=centers.device)
        if bool((radii <= 0).any()):
            raise ValueError("radii must be positive")
        weights = self._per_particle(1.0 if weights is None else weights, "weights", lead, like)
        if velocities is not None:
            velocities = check_tensor(velocities, "velocities").to(**like)
            if tuple(velocities.shape) != lead + (D,):
                raise ValueError(f"velocities must have shape {lead + (D,)}, got {tuple(velocities.shape)}")
            check_finite(velocities, "velocities")
        if not isinstance(threshold, (int, float)) or not torch.isfinite(torch.tensor(float(threshold))):
            raise ValueError(f"threshold must be a finite float, got {threshold!r}")
        self.dim = D
        self.threshold = float(threshold)
        self.learnable = bool(learnable)
        self.register_buffer("mask", mask)
        for name, value in (("centers", centers), ("radii", radii), ("weights", weights), ("velocities", velocities)):
            if value is None:
                self.register_buffer(name, None)
            elif learnable:
                self.register_parameter(name, nn.Parameter(value))
            else:
                self.register_buffer(name, value)

    @staticmethod
    def _per_particle(value, name: str, lead, like: dict) -> Tensor:
        lead = (lead,) if isinstance(lead, int) else tuple(lead)
        if isinstance(value, (int, float)):
            value = torch.full(lead, float(value), **like)
        value = check_tensor(value, name).to(**like)
        if value.dim() == 0:
            value = value.expand(lead).clone()
        if tuple(value.shape) != lead:
            want = "(P,)" if len(lead) == 1 else "(B, P)"
            raise ValueError(f"{name} must have shape {want} = {lead}, got {tuple(value.shape)}")
        check_finite(value, name)
        return value

    @property
    def num_particles(self) -> int:
        return int(self.centers.shape[-2])

    @property
    def batch_size(self) -> Optional[int]:
        """``B`` for a batch of scenes (``centers`` ``(B, P, D)``), ``None`` for one scene."""
        return int(self.centers.shape[0]) if self.centers.dim() == 3 else None

    def kernel_weights(self) -> Tensor:
        """The weights the kernel uses: ``weights`` with padding particles (``mask`` False) set to 0, ``(P,)``
        (``(B, P)``). Multiplied, not indexed: no data-dependent shape, and the padding gets no gradient."""
        if self.mask is None:
            return self.weights
        return self.weights * self.mask.to(self.weights.dtype)

    def particles(self, t: Tensor | float) -> Tuple[Tensor, Tensor]:
        """Particle centres and velocities at time ``t``: ``((P, D), (P, D))``."""
        t = as_time(t, self.centers, check=False)
        if self.velocities is None:
            return self.centers, torch.zeros_like(self.centers)
        return self.centers + self.velocities * t, self.velocities

    def forward(self, x: Tensor, t: Tensor | float = 0.0) -> Tensor:
        if x.shape[-1] != self.dim:
            raise ValueError(f"x must have shape (..., {self.dim}), got {tuple(x.shape)}")
        centers, _ = self.particles(t)
        if centers.dim() == 3:  # a batch of scenes: x (B, ..., D)
            B = centers.shape[0]
            if x.dim() < 2 or x.shape[0] != B:
                raise ValueError(f"x must have shape (B, ..., D) = ({B}, ..., {self.dim}) for a batch of {B} "
                                 f"scenes, got {tuple(x.shape)}")
            xb = x.reshape(B, -1, self.dim)
            val = blob_value(xb, centers[:, None], self.radii[:, None], self.kernel_weights()[:, None], self.threshold)
            return val.reshape(x.shape[:-1])
        return blob_value(x, centers, self.radii, self.kernel_weights(), self.threshold)

    def grid_values(self, axes: Sequence[Tensor], t: Tensor | float = 0.0, max_pairs: int = 1 << 22) -> Tensor:
        r"""The field at the nodes of a regular grid, each particle scattered onto the nodes in its support.

        Equals ``self(torch.stack(torch.meshgrid(*axes, indexing="ij"), -1), t)`` to round-off (the same
        kernel terms, summed per node in another order), at ``O(P · (2σ/Δ + 1)^D)`` instead of one field
        evaluation per node: the nodes outside every support, most of a marching-cubes box around a thin
        sheet of fluid, cost nothing. What :func:`~torchsurf.mesh.from_field` calls (a subclass whose
        ``forward`` is not eq 12 of its particles must override this). No gradient (a sampling for
        extraction).

        Args:
            axes: ``D`` uniformly spaced increasing 1-D tensors (the grid's node coordinates per axis, at
                least 2 nodes each; dtype and device of the output).
            t: time.
            max_pairs: most (particle, node) pairs per batch of particles (memory bound).

        Returns:
            ``(n_0, ..., n_{D-1})`` field values.

        Raises:
            ValueError: a batch of scenes, ``len(axes) != dim``, an axis with fewer than 2 nodes.

        Example:
            >>> import torch, torchsurf as ts
            >>> field = ts.BlobField(torch.tensor([[0.0, 0, 0], [0.3, 0.1, 0]], dtype=torch.float64), radii=0.5)
            >>> ax = [torch.linspace(-0.6, 0.9, 16, dtype=torch.float64)] * 3
            >>> x = torch.stack(torch.meshgrid(*ax, indexing="ij"), -1)
            >>> bool(torch.allclose(field.grid_values(ax, 0.0), field(x, 0.0), rtol=0, atol=1e-14))
            True
        """
        if self.batch_size is not None:
            raise ValueError("grid_values takes one scene, not a batch (centers (B, P, D))")
        if len(axes) != self.dim or any(a.dim() != 1 or a.shape[0] < 2 for a in axes):
            raise ValueError(f"axes must be {self.dim} 1-D tensors of >= 2 nodes, got shapes "
                             f"{[tuple(a.shape) for a in axes]}")
        dtype, device = axes[0].dtype, axes[0].device
        long = dict(dtype=torch.long, device=device)
        with torch.no_grad():
            c, _ = self.particles(t)
            c = c.detach().to(dtype=dtype, device=device)
            r = self.radii.detach().to(dtype=dtype, device=device)
            w = self.kernel_weights().detach().to(dtype=dtype, device=device)
            shape = tuple(int(a.shape[0]) for a in axes)
            lo = torch.stack([a[0] for a in axes])
            step = torch.stack([a[1] - a[0] for a in axes])
            n = torch.tensor(shape, **long)
            # Node index box of each particle's support: nodes with |x_d - c_d| <= σ on every axis (a node
            # that rounding leaves out is at distance ~σ, where the kernel is (1 - r²/σ²)³ ≈ 0).
            first = torch.ceil((c - r[:, None] - lo) / step).long().clamp(0)
            last = torch.floor((c + r[:, None] - lo) / step).long().minimum(n - 1)
            width = (last - first + 1).clamp_min(0)
            live = (width > 0).all(1) & (w != 0)
            vol = torch.zeros(math.prod(shape), dtype=dtype, device=device)
            if bool(live.any()):
                c, r, w, first, width = c[live], r[live], w[live], first[live], width[live]
                m = [int(k) for k in width.amax(0)]  # common box size per axis
                strides = [math.prod(shape[d + 1:]) for d in range(self.dim)]
                per = max(1, int(max_pairs) // math.prod(m))
                for s0 in range(0, c.shape[0], per):  # batches of particles, (b, m_0, ..., m_{D-1}) pairs
                    sl = slice(s0, s0 + per)
                    b = c[sl].shape[0]
                    r2 = key = ok = None
                    for d in range(self.dim):  # per-axis (b, m_d) terms, broadcast to the box
                        view = [b] + [1] * self.dim
                        view[d + 1] = m[d]
                        k = torch.arange(m[d], **long)
                        idx = first[sl, d, None] + k  # (b, m_d)
                        okd = k < width[sl, d, None]
                        u = axes[d].index_select(0, idx.clamp_max(shape[d] - 1).reshape(-1)).view(b, m[d]) - c[sl, d, None]
                        u2, kd, okd = (u * u).view(view), (idx * strides[d]).view(view), okd.view(view)
                        r2 = u2 if r2 is None else r2 + u2
                        key = kd if key is None else key + kd
                        ok = okd if ok is None else ok & okd
                    rr = (r[sl] * r[sl]).view([b] + [1] * self.dim)
                    ok = ok & (r2 < rr)
                    sk = torch.relu(1.0 - r2 / rr)
                    term = w[sl].view([b] + [1] * self.dim) * sk * sk * sk
                    vol.index_add_(0, key.expand_as(ok)[ok], term[ok])
            return vol.view(shape) - torch.as_tensor(self.threshold, dtype=dtype, device=device)

    def bounds(self, t: Tensor | float = 0.0) -> Tuple[Tensor, Tensor]:
        """The box of the particles' supports at ``t``: ``(lo (D,), hi (D,))`` = min / max of centre ∓ radius
        (eq 12's kernels vanish outside their radius, so the zero set lies inside). Detached.

        Example:
            >>> import torch, torchsurf as ts
            >>> ts.BlobField(torch.tensor([[0.0, 0.0], [1.0, 0.5]]), radii=torch.tensor([1.0, 0.5])).bounds(0.0)
            (tensor([-1., -1.]), tensor([1.5000, 1.0000]))
        """
        with torch.no_grad():
            c, _ = self.particles(t)
            r = self.radii.unsqueeze(-1)
            lo, hi = c - r, c + r
            if self.mask is not None:  # padding particles do not count
                m = self.mask.unsqueeze(-1)
                lo = torch.where(m, lo, torch.full_like(lo, float("inf")))
                hi = torch.where(m, hi, torch.full_like(hi, float("-inf")))
            dims = tuple(range(c.dim() - 1))  # over the particles (and the scenes of a batch)
            return lo.amin(dims).detach(), hi.amax(dims).detach()

    def extra_repr(self) -> str:
        b = "" if self.batch_size is None else f"batch_size={self.batch_size}, "
        return f"{b}num_particles={self.num_particles}, dim={self.dim}, threshold={self.threshold}"
