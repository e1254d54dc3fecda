"""One weighted least-squares system per point; every method is a choice of row groups and weights.

Unknowns are the tangential velocity ``a`` (``D−1`` numbers) with ``v = v_n n + T a``: eq 2 is met exactly
by the eq-4 normal part, as in the paper (§3.3: "unknown = tangential velocity"). Row groups:

- ``"total"``: Total Velocity (eq 5), D−1 rows;
- ``"curvature"``: curvature invariance (eq 8 / eq 7), 2 rows in 3D, 1 in 2D;
- ``"damping"`` (beyond the paper): ``a = 0``, D−1 rows, the damped least squares of the methods'
  ``damping=`` option (:mod:`torchsurf.velocity.damping`).

The objective of a point is ``e(a) = Σ_g w_g ‖A_g a − b_g‖²`` (eq 10 with squared residuals). A system
may also be *prioritised*: ``levels`` lists groups of row groups, earlier ones first. The rows of a level
decide every direction of the tangent plane that they determine; a later level decides only the directions
the earlier ones leave free (lexicographic least squares, :func:`torchsurf.linalg.prioritised_solve_cf`).
One level holding every group is the weighted sum above.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable, Dict, Mapping, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor

from .._registry import Registry
from ..linalg.small import fma

from ..geometry.jet import SurfaceJet
from .curvature_invariance import curvature_rows
from .damping import damping_rows
from .frame import SurfaceFrame
from .total_velocity import total_velocity_rows

__all__ = ["ROW_GROUPS", "register_row_group", "LinearSystem", "assemble"]

RowBuilder = Callable[[SurfaceJet, SurfaceFrame], Tuple[Tensor, Tensor]]
#: Registry of row groups: ``name -> fn(jet, frame) -> (A (N, m, D-1), b (N, m))``.
ROW_GROUPS: Registry = Registry("row group", {"total": total_velocity_rows, "curvature": curvature_rows,
                                              "damping": damping_rows})


def register_row_group(name: str):
    """Register ``fn(jet, frame) -> (A (N, m, D-1), b (N, m))`` as a row group."""
    return ROW_GROUPS.register(name)


@dataclass
class LinearSystem:
    """Stacked rows: ``A`` ``(N, m, k)``, ``b`` ``(N, m)``, per-row weights ``w`` ``(m,)``; ``groups`` maps a
    group name to its row slice; ``levels``: the priority levels, tuples of group names (``None``: one level
    of every group, the weighted sum). ``k = D − 1``. (:func:`assemble` gives ``A`` and ``b`` as views of
    storage with the point index last, which :meth:`normal_equations_cf` reads without a copy.)"""

    A: Tensor
    b: Tensor
    w: Tensor
    groups: Dict[str, slice]
    levels: Optional[Tuple[Tuple[str, ...], ...]] = None

    @property
    def priority_levels(self) -> Tuple[Tuple[str, ...], ...]:
        """The levels that have rows (``()`` for a system without rows)."""
        levels = self.levels if self.levels is not None else (tuple(self.groups),)
        return tuple(lv for lv in (tuple(g for g in level if g in self.groups) for level in levels) if lv)

    @property
    def num_unknowns(self) -> int:
        return int(self.A.shape[-1])

    def normal_equations(self) -> Tuple[Tensor, Tensor]:
        """``(AᵀWA (N, k, k), AᵀWb (N, k))`` (views of :meth:`normal_equations_cf`)."""
        Nm, r = self.normal_equations_cf()
        return Nm.movedim(-1, 0), r.t()

    def normal_equations_cf(self) -> Tuple[Tensor, Tensor]:
        """:meth:`normal_equations` with the point index last: ``(k, k, N)``, ``(k, N)``. Broadcast products
        summed over the (leading) row index: per-point bmm over ``(N, m, k)`` is several times slower on CPU."""
        A, b = self.A.movedim(0, -1), self.b.t()  # (m, k, N), (m, N); free for systems from assemble()
        m, k, N = A.shape
        if m == 0:
            return A.new_zeros(k, k, N), A.new_zeros(k, N)
        Aw = A * self.w[:, None, None]
        Nm, r = Aw[0, :, None] * A[0], Aw[0] * b[0]  # multiply-add chains over the rows, a fixed order
        for i in range(1, m):
            Nm = fma(Nm, Aw[i, :, None], A[i])
            r = fma(r, Aw[i], b[i])
        return Nm, r

    def subset(self, names) -> "LinearSystem":
        """The system restricted to the row groups ``names`` (those present)."""
        keep = [g for g in self.groups if g in names]
        if not keep:
            N, k = self.A.shape[0], self.A.shape[-1]
            return LinearSystem(self.A.new_zeros(N, 0, k), self.b.new_zeros(N, 0), self.w.new_zeros(0), {})
        if len(keep) == 1:  # one group: a slice, a view
            sl = self.groups[keep[0]]
            return LinearSystem(self.A[:, sl], self.b[:, sl], self.w[sl], {keep[0]: slice(0, sl.stop - sl.start)})
        idx = torch.cat([torch.arange(self.groups[g].start, self.groups[g].stop, device=self.A.device) for g in keep])
        groups, start = {}, 0
        for g in keep:
            m = self.groups[g].stop - self.groups[g].start
            groups[g] = slice(start, start + m)
            start += m
        return LinearSystem(self.A[:, idx], self.b[:, idx], self.w[idx], groups)

    def level_normal_equations_cf(self) -> Tuple[Tuple[Tensor, Tensor], ...]:
        """:meth:`normal_equations_cf` of each priority level, ``((k, k, N), (k, N))`` each."""
        return tuple(self.subset(level).normal_equations_cf() for level in self.priority_levels)

    def residuals(self, a: Tensor) -> Tensor:
        """Unweighted row residuals ``A a − b``, ``(N, m)``."""
        return (self.A @ a.unsqueeze(-1)).squeeze(-1) - self.b

    def objective(self, a: Tensor) -> Tensor:
        """``e(a) = Σ w (A a − b)²`` per point, ``(N,)``."""
        r = self.residuals(a)
        return (self.w * r * r).sum(-1)


def assemble(j: SurfaceJet, frame: SurfaceFrame,
             weights: Union[Mapping[str, float], Sequence[Mapping[str, float]]]) -> LinearSystem:
    """Stack the row groups with non-zero weight. ``weights``: ``{group: weight}`` (one level, the weighted
    sum), or a sequence of such mappings, one per priority level, earlier levels first. Rows of invalid
    points (and non-finite rows) are zeroed, so no NaN or inf reaches a solver."""
    level_maps = [weights] if isinstance(weights, Mapping) else list(weights)
    flat: Dict[str, float] = {}
    for level in level_maps:
        for name, weight in level.items():
            if name in flat:
                raise ValueError(f"row group {name!r} appears in more than one priority level")
            flat[name] = weight
    levels = tuple(tuple(g for g, w in level.items() if w != 0) for level in level_maps)
    As, bs, ws, groups, start = [], [], [], {}, 0
    N, k = j.f.shape[0], j.dim - 1
    for name, weight in flat.items():
        ROW_GROUPS.get(name)  # an unknown name raises ValueError naming the closest one
        if weight < 0:
            raise ValueError(f"weight of row group {name!r} must be >= 0, got {weight}")
        if weight == 0:
            continue
        A, b = ROW_GROUPS[name](j, frame)
        As.append(A)
        bs.append(b)
        ws.append(torch.full((b.shape[-1],), float(weight), dtype=b.dtype, device=b.device))
        groups[name] = slice(start, start + b.shape[-1])
        start += b.shape[-1]
    like = frame.normal
    if not As:
        return LinearSystem(like.new_zeros(N, 0, k), like.new_zeros(N, 0), like.new_zeros(0), {}, ())
    # Stacked with the point index last (the row builders return views of such storage).
    A = torch.cat([a.movedim(0, -1) for a in As])  # (m, k, N)
    b = torch.cat([r.t() for r in bs])  # (m, N)
    w = torch.cat(ws)
    # Always masked (no value test: no host synchronisation, one graph for torch.compile and vmap).
    ok = frame.valid & torch.isfinite(A.sum(0).sum(0) + b.sum(0))  # (finite sums: see geometry.jet)
    A = torch.where(ok, A, 0.0)
    b = torch.where(ok, b, 0.0)
    return LinearSystem(A.movedim(-1, 0), b.t(), w, groups, levels)
