r"""Reference deformation tests: LeVeque's 3D deformation field (the Enright test) and the 2D single vortex.

Both velocities are ``u_a(x, t) = g(t) c_a Π_c φ_ac(x_c)`` with each ``φ`` either ``sin²(πs)`` or
``sin(2πs)``, so every spatial derivative is a product of 1D derivatives (:class:`SeparableVelocity`
gives them in closed form, for the ``"flow_map"`` jet backend). The time profile ``g`` reverses the flow:

- ``"cos"`` (default, the one used here): ``g(t) = cos(πt/T)`` (LeVeque 1996; Enright et al. 2002).
- ``"sin"``: ``g(t) = sin(2πt/T)`` (El Topo's Enright driver).

Because ``u = g(t) U(x)``, the flow map from 0 to t only depends on ``∫₀ᵗ g``; both profiles give ``T/π``
at ``T/2`` and ``0`` at ``T``, so the shapes at ``T/2`` (most stretched) and at ``T`` (back to the start)
are the same for both.
"""
from __future__ import annotations

import itertools
import math
from typing import Optional, Sequence, Tuple

import torch
from torch import Tensor, nn

from .._checks import as_time, check_tensor
from .base import ImplicitField
from .flow_map import FlowMapField

__all__ = ["SphereField", "SeparableVelocity", "enright", "single_vortex"]


class SphereField(ImplicitField):
    r"""A sphere (3D) or disc (2D) as a signed distance, positive inside: ``f(x) = r − |x − c|``.

    Args:
        center: ``(D,)``, D = 2 or 3.
        radius: positive float.

    Shape:
        - x: ``(..., D)``; output ``(...)``. The field does not depend on ``t``.

    :meth:`spatial_jet` gives its spatial derivatives in closed form (used by the ``"flow_map"`` jet backend
    for an advected sphere); they are not finite at the centre.

    Example:
        >>> import torch, torchsurf as ts
        >>> ball = ts.fields.SphereField(torch.tensor([0.35, 0.35, 0.35]), 0.15)
        >>> ball(torch.tensor([[0.35, 0.35, 0.5]]), 0.0)
        tensor([0.])
    """

    def __init__(self, center: Tensor, radius: float) -> None:
        super().__init__()
        center = check_tensor(center, "center")
        if center.dim() != 1 or center.shape[0] not in (2, 3) or not center.is_floating_point():
            raise ValueError(f"center must be a floating tensor of shape (D,) with D in (2, 3), got {tuple(center.shape)} {center.dtype}")
        if not isinstance(radius, (int, float)) or not (radius > 0 and math.isfinite(radius)):
            raise ValueError(f"radius must be a positive float, got {radius!r}")
        self.center = center
        self.radius = float(radius)
        self.dim = int(center.shape[0])

    def forward(self, x: Tensor, t: Tensor | float = 0.0) -> Tensor:
        if x.shape[-1] != self.dim:
            raise ValueError(f"x must have shape (..., {self.dim}), got {tuple(x.shape)}")
        c = self.center.to(dtype=x.dtype, device=x.device)
        return self.radius - torch.linalg.vector_norm(x - c, dim=-1)

    def spatial_jet(self, x: Tensor, t: Tensor | float = 0.0) -> Tuple[Tensor, Tensor, Tensor, Tensor]:
        r"""``f (N,)``, ``∇f (N, D)``, ``∇²f (N, D, D)``, ``∇³f (N, D, D, D)`` at ``x (N, D)``.

        With ``ρ = |x − c|``, ``n = (x − c)/ρ`` and ``P = I − n nᵀ``: ``∇f = −n``, ``∇²f = −P/ρ``,
        ``∇³f_ijk = (P_ij n_k + P_ik n_j + P_jk n_i)/ρ²``.
        """
        d = x - self.center.to(dtype=x.dtype, device=x.device)
        rho = torch.linalg.vector_norm(d, dim=-1)
        n = d / rho[:, None]
        eye = torch.eye(self.dim, dtype=x.dtype, device=x.device)
        P = eye - n[:, :, None] * n[:, None, :]
        Pn = P[:, :, :, None] * n[:, None, None, :]  # P_ij n_k
        third = (Pn + Pn.transpose(-1, -2) + Pn.permute(0, 3, 2, 1)) / (rho * rho)[:, None, None, None]
        return self.radius - rho, -n, -P / rho[:, None, None], third

    def extra_repr(self) -> str:
        return f"dim={self.dim}, radius={self.radius}"


_PROFILES = ("cos", "sin")


class SeparableVelocity(nn.Module):
    r"""``u_a(x, t) = g(t) c_a Π_c φ_ac(x_c)``, ``φ`` ∈ {``"sq"``: ``sin²(πs)``, ``"s"``: ``sin(2πs)``}.

    Args:
        kinds: ``D × D`` nested sequence of ``"sq"`` / ``"s"``: ``kinds[a][c]`` is ``φ_ac``.
        coefs: ``(D,)`` floats ``c_a``.
        period: T of the time profile.
        profile: ``"cos"`` (``g = cos(πt/T)``) or ``"sin"`` (``g = sin(2πt/T)``).

    Calling it gives ``u (..., D)``; :meth:`jet` gives ``u`` and its spatial derivatives in closed form
    (a :data:`~torchsurf.fields.flow_map.VelocityJet`).

    Example:
        >>> import torch, torchsurf as ts
        >>> u = ts.fields.SeparableVelocity([["sq", "s"], ["s", "sq"]], [-1.0, 1.0], period=8.0)
        >>> [round(float(v), 4) for v in u(torch.tensor([[0.5, 0.125]], dtype=torch.float64), 0.0)[0]]
        [-0.7071, 0.0]
    """

    def __init__(self, kinds: Sequence[Sequence[str]], coefs: Sequence[float], period: float, profile: str = "cos") -> None:
        super().__init__()
        D = len(kinds)
        if D not in (2, 3) or any(len(k) != D for k in kinds) or any(k not in ("sq", "s") for r in kinds for k in r):
            raise ValueError(f"kinds must be a D x D table (D in 2, 3) of 'sq'/'s', got {kinds!r}")
        if len(coefs) != D:
            raise ValueError(f"coefs must have {D} entries, got {len(coefs)}")
        if profile not in _PROFILES:
            raise ValueError(f"profile must be one of {_PROFILES}, got {profile!r}")
        if not isinstance(period, (int, float)) or not (period > 0 and math.isfinite(period)):
            raise ValueError(f"period must be a positive float, got {period!r}")
        self.dim = D
        self.kinds = [list(k) for k in kinds]
        self.coefs = [float(c) for c in coefs]
        self.period = float(period)
        self.profile = profile
        # For each derivative order m, the count of each coordinate in every multi-index (b_1 … b_m), (D^m, D).
        # Gather plan of jet(): all derivatives up to order m are products over the coordinates c of one entry
        # each of the table (kind, k, c) -> φ^{(k)}(x_c), flattened as kind·K·D + k·D + c, where the table of
        # order m holds k ≤ m only (K = m + 1 derivatives per kind: no rows of zeros to stack). For every
        # order m ≤ 3, _plan[m][c] lists those entries for every (a, b_1 … b_m) of orders 0..m, (Σ A·D^j,).
        kind = [[0 if k == "sq" else 1 for k in r] for r in self.kinds]

        def entries(j, K):  # (A·D^j, C) table indices of order j, in a table of K derivatives per kind
            return torch.tensor([[kind[a][c] * K * D + idx.count(c) * D + c for c in range(D)]
                                 for a in range(D) for idx in itertools.product(range(D), repeat=j)],
                                dtype=torch.long)

        self._plan = [torch.cat([entries(j, m + 1) for j in range(m + 1)]).t().contiguous()
                      for m in range(4)]  # (C, Σ A·D^j)
        self._sizes = [D * D ** j for j in range(4)]
        self._coef_rows = [torch.tensor([c for j in range(m + 1) for c in self.coefs for _ in range(D ** j)],
                                        dtype=torch.float64)[:, None] for m in range(4)]

    def g(self, t: Tensor) -> Tensor:
        """The time profile ``g(t)``."""
        if self.profile == "cos":
            return torch.cos(math.pi / self.period * t)
        return torch.sin(2.0 * math.pi / self.period * t)

    def _table(self, xc: Tensor, order: int) -> Tensor:
        """``φ^{(k)}(x_c)`` for both kinds, ``k ≤ order``, at channels-first ``xc (C, N)``, flattened to
        ``(2·(order + 1)·C, N)`` (the gather plan's layout)."""
        w = (2.0 * math.pi) * xc  # (C, N)
        S, C = torch.sin(w), torch.cos(w)
        pi = math.pi
        # only the derivatives asked for (the flow map's RK4 stages take order 1: 4 products fewer per stage)
        K = order + 1
        sq = (lambda: (1.0 - C) * 0.5, lambda: pi * S, lambda: (2 * pi ** 2) * C, lambda: (-4 * pi ** 3) * S)  # d^k sin²(πs)
        s = (lambda: S, lambda: (2 * pi) * C, lambda: (-4 * pi ** 2) * S, lambda: (-8 * pi ** 3) * C)  # d^k sin(2πs)
        rows = [d() for d in sq[:K]] + [d() for d in s[:K]]
        return torch.stack(rows).reshape(2 * K * S.shape[0], S.shape[-1])  # explicit: N may be 0

    def time_integral(self, t: Tensor) -> Tensor:
        """``G(t) = ∫₀ᵗ g``: ``(T/π) sin(πt/T)`` (``"cos"``) or ``(T/2π)(1 − cos(2πt/T))`` (``"sin"``)."""
        if self.profile == "cos":
            return (self.period / math.pi) * torch.sin(math.pi / self.period * t)
        return (self.period / (2.0 * math.pi)) * (1.0 - torch.cos(2.0 * math.pi / self.period * t))

    def autonomous(self, x: Tensor) -> Tensor:
        """``U(x)``, ``u = g(t) U(x)``, ``(..., D)``."""
        return self(x, None)

    def autonomous_jet(self, x: Tensor, order: int = 3) -> Tuple[Tensor, ...]:
        """:meth:`jet` of ``U`` (``g ≡ 1``)."""
        return self.jet(x, None, order)

    def autonomous_jet_cf(self, xc: Tensor, order: int = 1) -> Tuple[Tensor, ...]:
        """:meth:`autonomous_jet` channels first: ``xc (D, N)`` ->
        ``(U (D, N), DU (D, D, N), ...)[:order + 1]`` (the flow map's order-1 and order-2 fast path,
        :func:`~torchsurf.geometry.flow_map_jet.flow_map_variations`)."""
        if not 0 <= order <= 3:
            raise ValueError(f"order must be 0..3, got {order!r}")
        D, N = xc.shape
        parts = self._products_cf(xc, None, order).split(self._sizes[: order + 1], dim=0)
        return tuple(p.reshape(*([D] * (m + 1)), N) for m, p in enumerate(parts))

    def _products(self, x: Tensor, t: Optional[Tensor], order: int) -> Tensor:
        """Every ``c_a g(t) Π_c φ`` of orders 0..order (``g ≡ 1`` for ``t = None``) at ``x (N, D)``,
        ``(Σ A·D^j, N)``."""
        return self._products_cf(x.t(), t, order)

    def _products_cf(self, xc: Tensor, t: Optional[Tensor], order: int) -> Tensor:
        """:meth:`_products` at channels-first ``xc (D, N)``."""
        table = self._table(xc, order)
        plan = self._plan[order].to(xc.device)
        # one row gather for every coordinate (index_select: 2x faster than advanced indexing here)
        g = torch.index_select(table, 0, plan.reshape(-1)).reshape(plan.shape[0], plan.shape[1], table.shape[-1])
        prod = g[0]
        for c in range(1, self.dim):
            prod = prod * g[c]
        coef = self._coef_rows[order].to(dtype=xc.dtype, device=xc.device)
        return prod * (coef if t is None else coef * self.g(t))

    def forward(self, x: Tensor, t: Tensor | float) -> Tensor:
        if x.shape[-1] != self.dim:
            raise ValueError(f"x must have shape (..., {self.dim}), got {tuple(x.shape)}")
        t = None if t is None else as_time(t, x, check=False)
        lead = x.shape[:-1]
        return self._products(x.reshape(-1, self.dim), t, 0).t().reshape(*lead, self.dim)

    def jet(self, x: Tensor, t: Tensor | float, order: int = 3) -> Tuple[Tensor, ...]:
        """``(u (N, D), Du (N, D, D), D²u (N, D, D, D), D³u (N, D, D, D, D))[:order + 1]`` at ``x (N, D)``,
        ``Du[n, a, b] = ∂u_a/∂x_b``."""
        if not 0 <= order <= 3:
            raise ValueError(f"order must be 0..3, got {order!r}")
        t = None if t is None else as_time(t, x, check=False)
        N, D = x.shape
        parts = self._products(x, t, order).t().split(self._sizes[: order + 1], dim=1)
        return tuple(p.reshape(N, *([D] * (m + 1))) for m, p in enumerate(parts))


def _unit_box(dim: int, dtype, device):
    return torch.zeros(dim, dtype=dtype, device=device), torch.ones(dim, dtype=dtype, device=device)


def enright(radius: float = 0.15, center: Sequence[float] = (0.35, 0.35, 0.35), period: float = 3.0,
            profile: str = "cos", max_step: Optional[float] = 0.02, substeps: Optional[int] = None,
            dtype: torch.dtype = torch.float64, device=None, memo: bool = False) -> FlowMapField:
    r"""LeVeque's 3D deformation test on the unit cube, as used by Enright et al. 2002.

    A sphere of radius 0.15 at (0.35, 0.35, 0.35) advected by ``u = 2 sin²(πx) sin(2πy) sin(2πz) g(t)``,
    ``v = −sin(2πx) sin²(πy) sin(2πz) g(t)``, ``w = −sin(2πx) sin(2πy) sin²(πz) g(t)``, ``T = 3``. The
    default profile is ``g(t) = cos(πt/T)``; ``profile="sin"`` gives El Topo's ``sin(2πt/T)`` (same shape at
    ``T/2`` and ``T``; see the module notes). At ``t = T`` the flow map is the identity.

    Args:
        radius, center: the initial sphere.
        period: T.
        profile: ``"cos"`` or ``"sin"``.
        max_step, substeps: RK4 step rule of :class:`~torchsurf.fields.FlowMapField`.
        memo: keep the latest evaluations' ``f`` and ``∇f`` (:class:`~torchsurf.fields.FlowMapField`'s
            ``memo``).
        dtype, device: of the sphere centre (the field computes in the dtype of its inputs).

    Returns:
        :class:`~torchsurf.fields.FlowMapField` with closed-form velocity derivatives and
        ``bounds(t)`` the unit cube.

    Example:
        >>> import torch, torchsurf as ts
        >>> field = ts.fields.enright()
        >>> X = torch.tensor([[0.35, 0.35, 0.5]], dtype=torch.float64)   # on the sphere at t = 0
        >>> x = field.material_position(X, 1.5)    # forward RK4; the field integrates backward
        >>> abs(float(field(x, 1.5)[0])) < 1e-6       # so x is on its zero set up to the RK4 error
        True
    """
    vel = SeparableVelocity([["sq", "s", "s"], ["s", "sq", "s"], ["s", "s", "sq"]], [2.0, -1.0, -1.0],
                            period=period, profile=profile)
    ball = SphereField(torch.tensor(list(center), dtype=dtype, device=device), radius)
    return FlowMapField(ball, vel, t0=0.0, max_step=max_step, substeps=substeps, velocity_jet=vel.jet, memo=memo,
                        bounds=_unit_box(3, dtype, device))


def single_vortex(radius: float = 0.15, center: Sequence[float] = (0.5, 0.75), period: float = 8.0,
                  profile: str = "cos", max_step: Optional[float] = 0.02, substeps: Optional[int] = None,
                  dtype: torch.dtype = torch.float64, device=None, memo: bool = False) -> FlowMapField:
    r"""The 2D single-vortex deformation on the unit square (LeVeque 1996; Rider & Kothe 1998).

    A disc of radius 0.15 at (0.5, 0.75) advected by ``u = −sin²(πx) sin(2πy) g(t)``,
    ``v = sin(2πx) sin²(πy) g(t)``, ``g(t) = cos(πt/T)`` (default ``T = 8``; ``profile="sin"`` gives
    ``sin(2πt/T)``). The disc is wound into a spiral up to ``T/2`` and unwound back by ``T``.

    Args and Returns: as :func:`enright`, for D = 2 (``bounds(t)`` the unit square).

    Example:
        >>> import torch, torchsurf as ts
        >>> field = ts.fields.single_vortex(period=2.0)
        >>> X = torch.tensor([[0.5, 0.9]], dtype=torch.float64)   # on the disc at t = 0
        >>> x = field.material_position(X, 1.0)
        >>> abs(float(field(x, 1.0)[0])) < 1e-6       # on the zero set up to the RK4 error
        True
    """
    vel = SeparableVelocity([["sq", "s"], ["s", "sq"]], [-1.0, 1.0], period=period, profile=profile)
    disc = SphereField(torch.tensor(list(center), dtype=dtype, device=device), radius)
    return FlowMapField(disc, vel, t0=0.0, max_step=max_step, substeps=substeps, velocity_jet=vel.jet, memo=memo,
                        bounds=_unit_box(2, dtype, device))
