r"""Closed-form jet backend ``"blob"`` for blob fields (eq 12): no autodiff over the kernel.

For a particle with centre ``c``, velocity ``ċ``, radius σ and weight w, with ``u = x − c``,
``a = 1/σ²`` and ``s = 1 − a|u|²`` (the kernel is zero where ``s <= 0``)::

    k      = w s³
    k_i    = −6 a w s² u_i
    k_ij   = 24 a² w s u_i u_j − 6 a w s² δ_ij
    k_ijl  = −48 a³ w u_i u_j u_l + 24 a² w s (δ_ij u_l + δ_il u_j + δ_jl u_i)

and, because the kernel depends on ``x − c(t)``, ``∂t`` of the m-th spatial derivative is minus the
(m+1)-th contracted with ``ċ`` (DESIGN.md, eq 12 notes)::

    f_t = −Σ k_l ċ_l,   ∂t k_i = −Σ k_il ċ_l,   ∂t k_ij = −Σ k_ijl ċ_l.

Those are exact first time derivatives for any particle path (the Hermite-keyframed particles of
:class:`~torchsurf.fields.KeyframedBlobField` included): only the current position and velocity enter.
The per-particle third-order tensors are never formed: the sums over particles are contracted directly
(``(N, D, D, D)`` per point, not per pair).

Each point only meets the particles whose support contains it: a uniform-grid neighbour search
(:class:`~torchsurf.geometry.neighbors.UniformGrid`) gives a padded ``(N, K)`` candidate list, points are
processed in chunks, so memory grows with ``N · K``, never ``N · P``. Small problems (``N · P`` below
``OPTIONS["dense_max_pairs"]``, or at most ``OPTIONS["dense_max_particles"]`` particles) skip the search and use every particle.

Everything is plain torch arithmetic, so gradients flow to ``x``, ``t`` and to the centres, radii,
weights and velocities (or keyframes) of the field.

Options (module dict :data:`OPTIONS`):
    dense_max_particles, dense_max_pairs: use the dense all-particles path (no neighbour search) when
        ``P`` or ``N · P`` is at most these (32 and 2**16: measured crossover on CPU).
    chunk_pairs: points per chunk are chosen so a chunk holds about this many (point, particle) pairs
        (2**16: keeps the per-pair temporaries in cache; memory is O(chunk_pairs), not O(N · P)).

``torch.compile`` of :func:`blob_kernel_jet` was tried (torch 2.13, CPU inductor): ~50 s of first-call
compilation for at best ~1.2x on the dense 3-particle path and no gain on the grid path (where the
gathers and the neighbour query dominate), so it is not used.
"""
from __future__ import annotations

from typing import Dict, Optional

import torch
from torch import Tensor

from .jet import register_jet_backend
from .neighbors import UniformGrid

__all__ = ["blob_derivatives", "blob_kernel_jet", "OPTIONS"]

OPTIONS = {
    "dense_max_particles": 32,
    "dense_max_pairs": 1 << 16,
    "chunk_pairs": 1 << 16,
}


def blob_kernel_jet(u: Tensor, vel: Tensor, a: Tensor, w: Tensor, valid: Optional[Tensor] = None) -> Dict[str, Tensor]:
    """Sums over candidate particles of the kernel derivatives (the raw jet, without the threshold).

    Args:
        u: ``(N, K, D)`` offsets ``x − c`` from each point to its candidate particles.
        vel: ``(N, K, D)`` or broadcastable: the candidates' velocities.
        a: ``(N, K)`` or broadcastable: ``1/σ²``.
        w: ``(N, K)`` or broadcastable: weights.
        valid: ``(N, K)`` bool or ``None``: candidates to use (padding is False).

    Returns:
        dict with f (the kernel sum, no threshold), grad, hess, third, f_t, grad_t, hess_t.
    """
    D = u.shape[-1]
    s = 1.0 - a * (u * u).sum(-1)  # (N, K)
    inside = s > 0
    if valid is not None:
        inside = inside & valid
    s = torch.where(inside, s, torch.zeros_like(s))
    w = torch.where(inside, w, torch.zeros_like(s))
    ws = w * s
    ws2 = ws * s
    c1 = -6.0 * a * ws2  # k_i = c1 u_i
    c2 = 24.0 * a * a * ws  # k_ij = c2 u_i u_j + c1 δ_ij
    c3 = -48.0 * a * a * a * w  # k_ijl = c3 u_i u_j u_l + c2 (δ u)_sym
    uv = (u * vel).sum(-1)  # (N, K)
    vel = vel.expand_as(u)
    eye = torch.eye(D, dtype=u.dtype, device=u.device)

    f = (ws2 * s).sum(-1)
    grad = torch.einsum("nk,nki->ni", c1, u)
    c2u = c2.unsqueeze(-1) * u  # (N, K, D)
    g2 = c2u.sum(1)  # Σ c2 u, (N, D)
    hess = torch.einsum("nki,nkj->nij", c2u, u) + c1.sum(-1)[:, None, None] * eye
    uu = (u.unsqueeze(-1) * u.unsqueeze(-2)).flatten(-2)  # (N, K, D²)
    c3uu = c3.unsqueeze(-1) * uu
    third = torch.bmm(c3uu.transpose(1, 2), u).reshape(-1, D, D, D)
    sym = eye[:, :, None] * g2[:, None, None, :]  # δ_ij g_l
    third = third + sym + sym.permute(0, 1, 3, 2) + sym.permute(0, 3, 1, 2)  # + δ_il g_j + δ_jl g_i

    f_t = -(c1 * uv).sum(-1)
    grad_t = -(torch.einsum("nk,nki->ni", c2 * uv, u) + torch.einsum("nk,nki->ni", c1, vel))
    c2uv = torch.einsum("nki,nkj->nij", c2u, vel)
    hess_t = -(torch.einsum("nk,nkd->nd", c3 * uv, uu).reshape(-1, D, D)
               + (c2 * uv).sum(-1)[:, None, None] * eye + c2uv + c2uv.transpose(1, 2))
    return dict(f=f, grad=grad, hess=hess, third=third, f_t=f_t, grad_t=grad_t, hess_t=hess_t)


@register_jet_backend("blob")
def blob_derivatives(field, x: Tensor, t: Tensor) -> Dict[str, Tensor]:
    """Raw jet of a :class:`~torchsurf.fields.BlobField` (or subclass) in closed form.

    Args:
        field: a blob field: ``particles(t) -> (centers (P, D), velocities (P, D))``, ``radii (P,)``,
            ``weights (P,)``, ``threshold``.
        x: ``(N, D)`` points; outputs take its dtype and device.
        t: 0-dim time.

    Returns:
        dict of :data:`~torchsurf.geometry.jet.RAW_KEYS` tensors.

    Raises:
        TypeError: ``field`` is not a blob field.
    """
    if not (callable(getattr(field, "particles", None)) and hasattr(field, "radii") and hasattr(field, "weights")):
        raise TypeError(f"the 'blob' jet backend needs a BlobField, got {type(field).__name__}")
    like = dict(dtype=x.dtype, device=x.device)
    centers, vel = field.particles(t)
    centers, vel = centers.to(**like), vel.to(**like)
    radii, weights = field.radii.to(**like), field.weights.to(**like)
    a = 1.0 / (radii * radii)
    N, D = x.shape
    P = centers.shape[0]
    chunk_pairs = int(OPTIONS["chunk_pairs"])
    parts = []
    if P <= int(OPTIONS["dense_max_particles"]) or N * P <= int(OPTIONS["dense_max_pairs"]):
        step = max(1, chunk_pairs // max(P, 1))
        for i in range(0, N, step):
            xs = x[i:i + step]
            parts.append(blob_kernel_jet(xs[:, None, :] - centers, vel[None], a[None], weights[None], None))
    else:
        grid = UniformGrid(centers, radii)
        table = torch.cat([centers, vel, a[:, None], weights[:, None]], dim=1)  # (P, 2D + 2), differentiable
        outer = max(1, chunk_pairs // 8)  # points per neighbour query (the query's own memory is O(points · 27 K))
        for i in range(0, N, outer):
            xs = x[i:i + outer]
            idx, mask = grid.query(xs)
            # Points sorted by neighbour count and cut into buckets of counts within a factor ~√2, so
            # each sub-chunk pads only to its own largest count (≤ 41 % padding, ~2·log2(K) buckets).
            count_sorted, perm = torch.sort(mask.sum(1))
            bucket = torch.floor(2.0 * torch.log2(count_sorted.to(torch.float64) + 1.0)).long()
            sizes = torch.unique_consecutive(bucket, return_counts=True)[1].tolist()
            sub_parts, start = [], 0
            for size in sizes:
                end = start + size
                K = int(count_sorted[end - 1])
                step = max(1, chunk_pairs // max(K, 1))
                for j in range(start, end, step):
                    sel = perm[j:min(j + step, end)]
                    ii, mm = idx[sel, :K], mask[sel, :K]
                    g = table[ii]  # one gather of [centre, velocity, a, w] per candidate
                    sub_parts.append(blob_kernel_jet(xs[sel][:, None, :] - g[..., :D], g[..., D:2 * D], g[..., 2 * D],
                                                 g[..., 2 * D + 1], mm))
                start = end
            inv = torch.argsort(perm)
            parts.append({k: torch.cat([p[k] for p in sub_parts])[inv] for k in sub_parts[0]})
    if not parts:  # N == 0
        parts.append(blob_kernel_jet(x[:, None, :] - centers[:0], vel[:0][None], a[:0][None], weights[:0][None]))
    out = {k: torch.cat([p[k] for p in parts]) if len(parts) > 1 else parts[0][k] for k in parts[0]}
    out["f"] = out["f"] - field.threshold
    return out
