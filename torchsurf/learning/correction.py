"""A learned tangential correction on top of ``method="curvature"``.

Per vertex, a small MLP maps rotation-, translation- and scale-invariant features of the curvature system
to a tangential correction ``s·(c₁ ê₁ + c₂ ê₂)``, where ``ê₁`` is the direction of the estimator's own
tangential velocity ``T a`` (the tangential ∇H direction where that vanishes), ``ê₂ = n × ê₁`` and
``s = |v_n| + |T a|`` the estimator's speed: the output rotates and scales with the scene, so the module is
equivariant by construction. The last layer starts at zero, so an untrained module *is* the
``"curvature"`` estimator.

Features (all dimensionless via ``ℓ = |∇f|/‖∇²f‖_F``): ``Kℓ²``, ``Hℓ``, tangential ``|∇K|ℓ³``, ``|∇H|ℓ²``,
the curvature-row residuals ``/ s`` (2), the Total-Velocity-row residual norm ``/ s``, ``|T a|/s``,
``|v_n|/s``, ``1 + log10(max(rcond, ρ))/6`` of the curvature rows' reciprocal condition number ``λ_min/(λ_max + ρ)``
(regularised and clipped: rounding noise at locally spherical points must not reach the MLP; ``ρ = 1e-6``,
or the rank rule's ``RANK_FACTOR² ε`` where larger, i.e. 1.2e-3 in float32), and ``determined``.
"""
from __future__ import annotations

from typing import Dict, Iterable, List, Optional, Sequence, Tuple, Union

import torch
from torch import Tensor, nn

from ..metrics import velocity_error
from ..velocity.estimator import surface_velocity
from ..linalg.small import RANK_FACTOR
from ..velocity.solvers import sym_eigvalsh
from .weighted import curvature_system, weighted_curvature_velocity

__all__ = ["NUM_FEATURES", "correction_features", "TangentialCorrection", "train_correction", "evaluate_correction",
           "velocity_errors"]

NUM_FEATURES = 11


def _unit(v: Tensor) -> Tuple[Tensor, Tensor]:
    """``(v/|v|, |v|)``; the floor is the dtype's smallest normal number (a zero ``v`` gives a zero direction)."""
    n = torch.linalg.vector_norm(v, dim=-1, keepdim=True)
    return v / n.clamp_min(torch.finfo(v.dtype).tiny), n.squeeze(-1)


def _rcond_floor(dtype: torch.dtype) -> float:
    """The regularisation of the curvature rows' rcond feature: 1e-6, or the rank rule's relative threshold
    (``RANK_FACTOR² ε``, 1.2e-3 in float32) where that is larger — below it the eigenvalue is round-off."""
    return max(1e-6, RANK_FACTOR * RANK_FACTOR * torch.finfo(dtype).eps)


@torch.no_grad()
def correction_features(field, x: Tensor, t: Union[float, Tensor], total_weight: Optional[float] = None):
    """``(features (N, F), v (N, 3) of "curvature", basis (N, 3, 2) = [ê₁, ê₂], scale s (N,), valid (N,))``.
    3D only. No gradient (the features are inputs of the MLP, not functions of learnable fields).
    ``total_weight``: ``None`` for the default (prioritised) ``"curvature"``, a number for its weighted sum."""
    if x.shape[-1] != 3:
        raise ValueError(f"the learned correction is 3D only, got points of dimension {x.shape[-1]}")
    cs = curvature_system(field, x, t)
    if total_weight is None:
        v, info = surface_velocity(field, x, t, method="curvature", jet=cs.jet, return_info=True)
        info["a"] = (cs.frame.tangents.transpose(-1, -2) @ v.unsqueeze(-1)).squeeze(-1)
    else:
        v, info = weighted_curvature_velocity(None, None, t, torch.tensor(float(total_weight), dtype=x.dtype),
                                              system=cs, return_info=True)
    j, fr, s_ = cs.jet, cs.frame, cs.system
    n = fr.normal
    ell = fr.length
    vt = v - (v * n).sum(-1, keepdim=True) * n
    vn = fr.normal_speed.abs()
    e1, vt_norm = _unit(vt)
    scale = vn + vt_norm
    tiny = torch.finfo(x.dtype).tiny
    sc = scale.clamp_min(tiny)
    gK, gH = j.curvature_grad[:, 0], j.curvature_grad[:, 1]
    gK = gK - (gK * n).sum(-1, keepdim=True) * n
    gH = gH - (gH * n).sum(-1, keepdim=True) * n
    eH, gH_norm = _unit(gH)
    # |T a| below ~1e4 ε of the speed is round-off: its direction means nothing (2.2e-12 in float64).
    e1 = torch.where((vt_norm > 1e4 * torch.finfo(x.dtype).eps * sc)[:, None], e1, eH)
    e2 = torch.linalg.cross(n, e1, dim=-1)
    a = info["a"]
    res = s_.residuals(a)
    res_c = res[:, s_.groups["curvature"]]
    res_t = torch.linalg.vector_norm(res[:, s_.groups["total"]], dim=-1)
    cur = s_.subset(["curvature"])
    eig = sym_eigvalsh(cur.normal_equations()[0])
    # eig_min / (eig_max + 1e-6): where both are rounding noise (locally spherical) the ratio means nothing
    floor = _rcond_floor(x.dtype)
    rcond = eig[:, 0].clamp_min(0) / (eig[:, -1].clamp_min(0) + floor)
    K, H = j.curvature[:, 0], j.curvature[:, 1]
    feats = torch.stack([K * ell ** 2, H * ell, torch.linalg.vector_norm(gK, dim=-1) * ell ** 3,
                         gH_norm * ell ** 2, res_c[:, 0] / sc, res_c[:, 1] / sc, res_t / sc, vt_norm / sc, vn / sc,
                         1.0 + torch.log10(rcond.clamp_min(floor)) / 6.0, info["determined"].to(x.dtype)], dim=-1)
    valid = info["valid"] & torch.isfinite(feats).all(-1) & (scale > 0)
    feats = torch.where(valid[:, None], feats, torch.zeros_like(feats))
    return feats, v, torch.stack([e1, e2], dim=-1), scale, valid


class TangentialCorrection(nn.Module):
    """``v = v_curvature + s·(c₁ ê₁ + c₂ ê₂)``, ``(c₁, c₂) = MLP(features)`` (zero at initialisation)."""

    def __init__(self, hidden: int = 32, layers: int = 2, total_weight: Optional[float] = None,
                 dtype=torch.float64) -> None:
        super().__init__()
        mods: List[nn.Module] = []
        d = NUM_FEATURES
        for _ in range(layers):
            mods += [nn.Linear(d, hidden, dtype=dtype), nn.Tanh()]
            d = hidden
        last = nn.Linear(d, 2, dtype=dtype)
        nn.init.zeros_(last.weight)
        nn.init.zeros_(last.bias)
        self.mlp = nn.Sequential(*mods, last)
        self.total_weight = None if total_weight is None else float(total_weight)

    def apply_features(self, feats: Tensor, v: Tensor, basis: Tensor, scale: Tensor, valid: Tensor) -> Tensor:
        """The corrected velocity ``(N, 3)`` in the dtype of ``v`` (the MLP runs in its own dtype)."""
        w = self.mlp[-1].weight
        c = self.mlp(feats.to(dtype=w.dtype, device=w.device)).to(dtype=v.dtype, device=v.device)
        corr = scale[:, None] * (basis @ c.unsqueeze(-1)).squeeze(-1)
        return v + torch.where(valid[:, None], corr, torch.zeros_like(corr))

    def forward(self, field, x: Tensor, t: Union[float, Tensor]) -> Tensor:
        return self.apply_features(*correction_features(field, x, t, self.total_weight))


def velocity_errors(v: Tensor, vs: Tensor) -> Dict[str, float]:
    """``nmse`` ``Σ|v − v*|²/Σ|v*|²`` and the median and mean of :func:`torchsurf.metrics.velocity_error`
    (points where ``v*`` vanishes are left out)."""
    rel = velocity_error(v, vs)
    return {"nmse": float(((v - vs) ** 2).sum() / (vs ** 2).sum()), "median_rel": float(rel.nanmedian()),
            "mean_rel": float(rel.nanmean())}


def _scene_velocity(scene) -> Tuple[object, Tensor, Tensor]:
    """``(field, x)`` or ``(field, x, v_exact)`` -> ``(field, x, v_exact)`` (``field.material_velocity``)."""
    if not isinstance(scene, (tuple, list)) or len(scene) not in (2, 3):
        raise TypeError(f"a training scene must be (field, x) or (field, x, v_exact), got {type(scene).__name__}")
    field, x = scene[0], scene[1]
    if len(scene) == 3:
        vs = scene[2]
    else:
        if not callable(getattr(field, "material_velocity", None)):
            raise TypeError("a (field, x) training scene needs a field with material_velocity(x, t); "
                            "pass (field, x, v_exact) otherwise")
        vs = field.material_velocity(x, 0.0)
    if not isinstance(vs, Tensor) or vs.shape != x.shape:
        raise ValueError(f"v_exact must have the shape of x {tuple(x.shape)}, got {getattr(vs, 'shape', vs)}")
    return field, x, vs.detach()


def train_correction(scenes: Sequence, steps: int = 300, lr: float = 3e-3, hidden: int = 32,
                     torch_seed: int = 0) -> Tuple[TangentialCorrection, List[float]]:
    """Train a :class:`TangentialCorrection` with Adam on the normalised velocity MSE ``Σ|v − v*|²/Σ|v*|²``
    (per scene, averaged) at ``t = 0``.

    Args:
        scenes: training scenes ``(field, x (N, 3))`` with exact velocities from ``field.material_velocity``
            (e.g. random rigid motions of :func:`torchsurf.scenes.blob_cluster`), or ``(field, x, v_exact (N, 3))``.
        steps, lr: Adam steps and learning rate.
        hidden: hidden width of the MLP.
        torch_seed: seed of the initialisation.

    Returns:
        ``(model, loss per step)``.
    """
    torch.manual_seed(torch_seed)
    model = TangentialCorrection(hidden=hidden)
    data = []
    for scene in scenes:
        field, x, vs = _scene_velocity(scene)
        data.append((correction_features(field, x, 0.0, model.total_weight), vs))
    if not data:
        raise ValueError("train_correction needs at least one scene")
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    history = []
    for _ in range(int(steps)):
        opt.zero_grad()
        loss = sum(((model.apply_features(*f) - vs) ** 2).sum() / (vs ** 2).sum() for f, vs in data) / len(data)
        loss.backward()
        opt.step()
        history.append(float(loss.detach()))
    return model, history


def evaluate_correction(model: TangentialCorrection, scenes: Iterable[Tuple[str, object, Tensor]]) -> Dict:
    """``{name: {"untrained": errors of "curvature", "learned": errors with the correction}}`` for
    ``(name, field, points)`` scenes at t = 0 (fields with ``material_velocity``)."""
    out = {}
    with torch.no_grad():
        for name, field, x in scenes:
            f = correction_features(field, x, 0.0, model.total_weight)
            vs = field.material_velocity(x, 0.0)
            out[name] = {"untrained": velocity_errors(f[1], vs), "learned": velocity_errors(model.apply_features(*f), vs)}
    return out
