r"""Closed-form jet backend ``"blob"`` for blob fields (eq 12): no autodiff over the kernel.

For a particle with centre ``c``, velocity ``ċ``, radius σ and weight w, with ``u = x − c``,
``a = 1/σ²`` and ``s = 1 − a|u|²`` (the kernel is zero where ``s <= 0``)::

    k      = w s³
    k_i    = −6 a w s² u_i
    k_ij   = 24 a² w s u_i u_j − 6 a w s² δ_ij
    k_ijl  = −48 a³ w u_i u_j u_l + 24 a² w s (δ_ij u_l + δ_il u_j + δ_jl u_i)

and, because the kernel depends on ``x − c(t)``, ``∂t`` of the m-th spatial derivative is minus the
(m+1)-th contracted with ``ċ`` (docs/design.md, eq 12)::

    f_t = −Σ k_l ċ_l,   ∂t k_i = −Σ k_il ċ_l,   ∂t k_ij = −Σ k_ijl ċ_l.

Those are exact first time derivatives for any particle path (the Hermite-keyframed particles of
:class:`~torchsurf.fields.KeyframedBlobField` included): only the current position and velocity enter.
The per-particle tensors are never formed whole: each unique entry (``i ≤ j ≤ l``) is one ``(K, N)`` product
summed over the candidates, with the point index last (:func:`_kernel_sums`), and the symmetric
``(N, D, D)`` / ``(N, D, D, D)`` results are filled from the unique entries.

Each point only meets the particles whose support contains it: a uniform-grid neighbour search
(:class:`~torchsurf.geometry.neighbors.UniformGrid`) gives a padded ``(N, K)`` candidate list, points are
processed in chunks, so memory grows with ``N · K``, never ``N · P``. Small problems (``N · P`` below
``OPTIONS["dense_max_pairs"]``, or at most ``OPTIONS["dense_max_particles"]`` particles) skip the search and use every particle.
With value checks off (:func:`torchsurf.set_checks`) the dense path is always taken: it makes no host
synchronisation, works under ``torch.func.vmap`` and compiles to one graph (its cost is ``O(N · P)``).

Everything is plain torch arithmetic, so gradients flow to ``x``, ``t`` and to the centres, radii,
weights and velocities (or keyframes) of the field.

Options (module dict :data:`OPTIONS`):
    dense_max_particles, dense_max_pairs: use the dense all-particles path (no neighbour search) when
        ``P`` or ``N · P`` is at most these (32 and 2**16: the crossover measured on CPU with the earlier,
        batch-first kernel; not re-measured for the point-last one).
    chunk_pairs: points per chunk are chosen so a chunk holds about this many (point, particle) pairs
        (2**16: keeps the per-pair temporaries in cache; memory is O(chunk_pairs), not O(N · P)).

``torch.compile`` of :func:`blob_kernel_jet` alone was tried (torch 2.13, CPU inductor): ~50 s of
first-call compilation for at best ~1.2x on the dense 3-particle path and no gain on the grid path (where
the gathers and the neighbour query dominate). The library does not compile anything itself; a user may
compile the whole sync-free ``surface_velocity`` (checks off, dense path, one graph, dynamic point
counts): ``benchmarks/compile.py`` measures that against eager.
"""
from __future__ import annotations

from typing import Dict, Optional

import torch
from torch import Tensor

from ..linalg.small import fma

from .._checks import _transformed, checks_enabled
from .jet import register_jet_backend
from .neighbors import UniformGrid

__all__ = ["blob_derivatives", "blob_kernel_jet", "OPTIONS"]

OPTIONS = {
    "dense_max_particles": 32,
    "dense_max_pairs": 1 << 16,
    "chunk_pairs": 1 << 16,
}


def _kernel_sums(u: Tensor, vel: Tensor, a: Tensor, w: Tensor, valid: Optional[Tensor] = None,
                 order: int = 3) -> Dict[str, Tensor]:
    """Component-first core of :func:`blob_kernel_jet`: the point index is the last (contiguous) dimension.

    On CPU, tiny per-point tensor products (bmm/einsum over ``N`` batches of 3×3) and reductions over a
    trailing dimension of size ≤ 3 are 5–10× slower per element than plain broadcasting over a long
    contiguous last dimension, so every component here is a row of ``N`` points and every sum (over
    components or candidates) runs over a leading dimension.

    Args:
        u: ``(D, K, N)`` offsets ``x − c``.
        vel: ``(D, K, N)`` or broadcastable (``(D, K, 1)``): the candidates' velocities.
        a: ``(K, N)`` or broadcastable: ``1/σ²``.
        w: ``(K, N)`` or broadcastable: weights.
        valid: ``(K, N)`` bool or ``None``: candidates to use (padding is False).
        order: 3 for every entry; 1 for ``f, grad, f_t`` only, 2 adds ``hess, grad_t`` (the entries it
            computes are the same operations as order 3's, so they are equal bit for bit).

    Returns:
        dict with f ``(N,)`` (the kernel sum, no threshold), grad ``(D, N)``, hess ``(D, D, N)``, third
        ``(D, D, D, N)``, f_t ``(N,)``, grad_t ``(D, N)``, hess_t ``(D, D, N)``, all contiguous (those of
        :data:`~torchsurf.geometry.jet.ORDER_KEYS` ``[order]``).
    """
    D = u.shape[0]
    s = 1.0 - a * (u * u).sum(0)  # (K, N)
    inside = s > 0
    if valid is not None:
        inside = inside & valid
    # Weight 0 outside the support (and on padding) zeroes every term below and its gradient, as masking s
    # and w with torch.where would; a multiply is several times cheaper than torch.where on CPU.
    w = w * inside
    ws = w * s
    ws2 = ws * s
    c1 = (-6.0 * a) * ws2  # k_i = c1 u_i
    uv = (u * vel).sum(0)  # u·ċ, (K, N)

    f = (ws2 * s).sum(0)
    grad = (c1 * u).sum(1)
    f_t = -(c1 * uv).sum(0)
    if order == 1:  # eq 4 only: no second or third kernel derivative is formed
        return dict(f=f, grad=grad, f_t=f_t)
    c2 = (24.0 * a * a) * ws  # k_ij = c2 u_i u_j + c1 δ_ij
    c2u, c2uv = c2 * u, c2 * uv
    grad_t = -torch.addcmul(c1 * vel, c2uv, u).sum(1)
    c1s = c1.sum(0)  # Σ c1
    full = order >= 3
    if full:
        c3 = (-48.0 * a * a * a) * w  # k_ijl = c3 u_i u_j u_l + c2 (δ u)_sym
        # ∂t k_ij = −(c3 (u·ċ) u_i u_j + c2 (u_i ċ_j + ċ_i u_j)) = −(y_i u_j + c2 u_i ċ_j), y = c3 (u·ċ) u + c2 ċ
        y = torch.addcmul(c2 * vel, c3 * uv, u)  # (D, K, N)
        g2, c2uvs = c2u.sum(1), c2uv.sum(0)  # Σ c2 u, Σ c2 u·ċ
        C3U, Y, V, G2 = (c3 * u).unbind(0), y.unbind(0), vel.unbind(0), g2.unbind(0)
    # The symmetric tensors entry by entry, only i ≤ j (≤ l): (K, N) products summed over the candidates,
    # about a third of the work of full broadcast products (and no (D, D, D, K, N) temporary).
    U, C2U = u.unbind(0), c2u.unbind(0)
    hess_u, hess_t_u, third_u = {}, {}, {}
    for i in range(D):
        for j in range(i, D):
            h = (C2U[i] * U[j]).sum(0)
            if i == j:  # δ_ij Σ c1
                h.add_(c1s)
            hess_u[i, j] = h
            if not full:
                continue
            c3uu = C3U[i] * U[j]
            ht = fma(Y[i] * U[j], C2U[i], V[j]).sum(0)
            if i == j:  # δ_ij Σ c2 u·ċ
                ht.add_(c2uvs)
            hess_t_u[i, j] = ht.neg_()
            for l in range(j, D):
                t3 = (c3uu * U[l]).sum(0)
                # (δ_ij g_l + δ_il g_j + δ_jl g_i) with g = Σ c2 u
                for cond, m in ((i == j, l), (i == l, j), (j == l, i)):
                    if cond:
                        t3.add_(G2[m])
                third_u[i, j, l] = t3
    idx = lambda *ix: tuple(sorted(ix))  # noqa: E731
    hess = torch.stack([hess_u[idx(i, j)] for i in range(D) for j in range(D)]).view(D, D, -1)
    if not full:
        return dict(f=f, grad=grad, hess=hess, f_t=f_t, grad_t=grad_t)
    hess_t = torch.stack([hess_t_u[idx(i, j)] for i in range(D) for j in range(D)]).view(D, D, -1)
    third = torch.stack([third_u[idx(i, j, l)] for i in range(D) for j in range(D) for l in range(D)]).view(D, D, D, -1)
    return dict(f=f, grad=grad, hess=hess, third=third, f_t=f_t, grad_t=grad_t, hess_t=hess_t)


def blob_kernel_jet(u: Tensor, vel: Tensor, a: Tensor, w: Tensor, valid: Optional[Tensor] = None,
                    order: int = 3) -> Dict[str, Tensor]:
    """Sums over candidate particles of the kernel derivatives (the raw jet, without the threshold).

    Args:
        u: ``(N, K, D)`` offsets ``x − c`` from each point to its candidate particles.
        vel: ``(N, K, D)`` or broadcastable: the candidates' velocities.
        a: ``(N, K)`` or broadcastable: ``1/σ²``.
        w: ``(N, K)`` or broadcastable: weights.
        valid: ``(N, K)`` bool or ``None``: candidates to use (padding is False).
        order: 1, 2 or 3 (default): only the entries of :data:`~torchsurf.geometry.jet.ORDER_KEYS` ``[order]``.

    Returns:
        dict with f (the kernel sum, no threshold), grad, hess, third, f_t, grad_t, hess_t (at ``order``
        3), shaped ``(N, ...)`` (views of component-first storage, see :func:`_kernel_sums`).
    """
    if order not in (1, 2, 3):
        raise ValueError(f"order must be 1, 2 or 3, got {order!r}")
    N, K, D = u.shape
    out = _kernel_sums(u.permute(2, 1, 0).contiguous(), vel.expand(N, K, D).permute(2, 1, 0), a.expand(N, K).t(),
                       w.expand(N, K).t(), None if valid is None else valid.t(), order)
    return {k: v.movedim(-1, 0) for k, v in out.items()}


@register_jet_backend("blob")
def blob_derivatives(field, x: Tensor, t: Tensor, order: int = 3) -> Dict[str, Tensor]:
    """Raw jet of a :class:`~torchsurf.fields.BlobField` (or subclass) in closed form.

    Args:
        field: a blob field: ``particles(t) -> (centers (P, D), velocities (P, D))``, ``radii (P,)``,
            ``weights (P,)``, ``threshold``.
        x: ``(N, D)`` points; outputs take its dtype and device.
        t: 0-dim time.
        order: 3 (default) for every raw derivative; 1 or 2 for those of
            :data:`~torchsurf.geometry.jet.ORDER_KEYS` ``[order]`` only (``jet(..., order=)``), equal bit for
            bit to the full jet's.

    Returns:
        dict of :data:`~torchsurf.geometry.jet.RAW_KEYS` tensors (:data:`~torchsurf.geometry.jet.ORDER_KEYS`
        ``[order]``).

    Raises:
        TypeError: ``field`` is not a blob field. ValueError: ``order`` not 1, 2 or 3.
    """
    if order not in (1, 2, 3):
        raise ValueError(f"order must be 1, 2 or 3, got {order!r}")
    if not (callable(getattr(field, "particles", None)) and hasattr(field, "radii") and hasattr(field, "weights")):
        raise TypeError(f"the 'blob' jet backend needs a BlobField, got {type(field).__name__}")
    like = dict(dtype=x.dtype, device=x.device)
    centers, vel = field.particles(t)
    centers, vel = centers.to(**like), vel.to(**like)
    weights = field.kernel_weights() if callable(getattr(field, "kernel_weights", None)) else field.weights
    radii, weights = field.radii.to(**like), weights.to(**like)
    if centers.dim() != 2:
        raise ValueError(f"the 'blob' jet backend takes one scene (centers (P, D)); for a batch of scenes "
                         f"(centers {tuple(centers.shape)}) call surface_velocity with points (B, N, D)")
    a = 1.0 / (radii * radii)
    N, D = x.shape
    P = centers.shape[0]
    chunk_pairs = int(OPTIONS["chunk_pairs"])
    # Component-first (points last, contiguous) for _kernel_sums; the outputs are (N, ...) views of it.
    x_cf = torch.stack(x.unbind(1))  # (D, N) (several times faster than x.t().contiguous() on CPU)
    parts = []
    # Dense when small, and always when checks are off: the neighbour search's candidate lists have
    # data-dependent sizes (host synchronisations, graph breaks under torch.compile, no vmap); and under
    # a torch.func transform (vmap over scenes), where those sizes cannot be read at all.
    if (not checks_enabled() or _transformed(x) or _transformed(centers) or P <= int(OPTIONS["dense_max_particles"])
            or N * P <= int(OPTIONS["dense_max_pairs"])):
        c_cf, v_cf = centers.t()[:, :, None], vel.t()[:, :, None]  # (D, P, 1)
        step = max(1, chunk_pairs // max(P, 1))
        if N <= step or torch.compiler.is_compiling():
            # One chunk, no loop over N: under torch.compile a loop bound by N would specialise the graph
            # on the point count (one recompilation per size); the compiled kernel fuses the temporaries.
            parts.append(_kernel_sums((x_cf[:, None, :] - c_cf).contiguous(), v_cf, a[:, None], weights[:, None], None,
                                      order))
        else:
            for i in range(0, N, step):
                u = (x_cf[:, None, i:i + step] - c_cf).contiguous()  # (D, P, n)
                parts.append(_kernel_sums(u, v_cf, a[:, None], weights[:, None], None, order))
    else:
        grid = UniformGrid(centers, radii)
        # (2D + 2, P), differentiable: [centre, velocity, a, w] per particle, gathered once per candidate.
        table = torch.cat([centers, vel, a[:, None], weights[:, None]], dim=1).t().contiguous()
        outer = max(1, chunk_pairs // 8)  # points per neighbour query (the query's own memory is O(points · 27 K))
        for i in range(0, N, outer):
            xs = x_cf[:, i:i + outer]
            idx, mask = grid.query(x[i:i + outer])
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
                    ii, mm = idx[sel, :K].t(), mask[sel, :K].t()  # (K, n)
                    g = table.index_select(1, ii.reshape(-1)).view(table.shape[0], *ii.shape)  # (2D + 2, K, n)
                    sub_parts.append(_kernel_sums(xs[:, None, sel] - g[:D], g[D:2 * D], g[2 * D], g[2 * D + 1], mm,
                                                  order))
                start = end
            inv = torch.argsort(perm)
            parts.append({k: torch.cat([p[k] for p in sub_parts], dim=-1).index_select(-1, inv) for k in sub_parts[0]})
    if not parts:  # N == 0 on the grid path
        parts.append(_kernel_sums(x_cf[:, None, :] - centers.t()[:, :0, None], vel.t()[:, :0, None], a[:0, None],
                                  weights[:0, None], None, order))
    out = {k: (torch.cat([p[k] for p in parts], dim=-1) if len(parts) > 1 else parts[0][k]).movedim(-1, 0)
           for k in parts[0]}
    out["f"] = out["f"] - field.threshold
    return out
