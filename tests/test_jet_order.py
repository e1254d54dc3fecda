"""jet(order=): a lower-order jet holds the full jet's entries, and each method computes only the order it
reads without changing its velocity (issue 18: the order-1 flow-map jet of "material" and "normal")."""
from __future__ import annotations

import pytest
import torch

import torchsurf as ts
from torchsurf.geometry.jet import ORDER_KEYS
from torchsurf.scenes import blob_cluster

F64 = torch.float64


def _enright_points(n=40, t=0.75):
    field = ts.fields.enright(max_step=0.05)
    g = torch.Generator().manual_seed(1)
    d = torch.randn(n, 3, generator=g, dtype=F64)
    X0 = field.initial.center + field.initial.radius * d / d.norm(dim=-1, keepdim=True)
    return field, field.material_position(X0, t), torch.tensor(t, dtype=F64)


def _rigid_blob_points(n=30):
    blobs = blob_cluster(3, F64)
    field = ts.RigidMotion(blobs, torch.tensor([0.3, -0.5, 0.8], dtype=F64), torch.tensor([0.2, -0.1, 0.15], dtype=F64))
    x = ts.project(field, 0.4 * torch.randn(n, 3, generator=torch.Generator().manual_seed(2), dtype=F64), 0.3)
    return field, x, torch.tensor(0.3, dtype=F64)


class _Wobble(ts.ImplicitField):
    """A field with no closed-form jet: the "autodiff" backend (x and t mixed in every term)."""
    dim = 3

    def forward(self, x, t):
        t = torch.as_tensor(t, dtype=x.dtype)
        return 0.5 + 0.1 * torch.sin(3 * x[..., 0] + t) * torch.cos(2 * x[..., 1] * t) \
            - x.norm(dim=-1) * torch.exp(0.1 * x[..., 2] * t)


def _wobble_points(n=30):
    field = _Wobble()
    x = ts.project(field, 0.4 * torch.randn(n, 3, generator=torch.Generator().manual_seed(4), dtype=F64), 0.7)
    return field, x, torch.tensor(0.7, dtype=F64)


def _swirled_blob_points(n=20):
    """A flow-map field of blobs under a velocity without analytic derivatives: the initial field's jet from
    the "blob" backend at the flow map's order, the velocity's from torch.func at each order."""
    blobs = blob_cluster(3, F64)

    def u(x, t):
        return torch.stack([-x[..., 1] * (1 + 0.3 * x[..., 2]), x[..., 0], 0.2 * torch.sin(x[..., 0] + t)], -1)

    field = ts.FlowMapField(blobs, u, max_step=0.1)
    X0 = ts.project(blobs, 0.4 * torch.randn(n, 3, generator=torch.Generator().manual_seed(5), dtype=F64), 0.0)
    return field, field.material_position(X0, 0.4), torch.tensor(0.4, dtype=F64)


CASES = {"enright-flow_map": _enright_points, "rigid-blob": _rigid_blob_points, "wobble-autodiff": _wobble_points,
         "swirl-flow_map": _swirled_blob_points}


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("order", [1, 2])
def test_lower_order_jet_equals_the_full_jets_entries(case, order):
    field, x, t = CASES[case]()
    full, low = ts.jet(field, x, t), ts.jet(field, x, t, order=order)
    assert low.order == order and full.order == 3
    for k in ORDER_KEYS[order] + ("grad_norm", "normal", "valid"):  # the same operations: bit for bit
        assert torch.equal(getattr(low, k), getattr(full, k)), k
    for k in set(ORDER_KEYS[3]) - set(ORDER_KEYS[order]):
        assert getattr(low, k) is None
    assert low.curvature is None and low.curvature_grad is None and low.curvature_t is None
    with pytest.raises(AttributeError, match=f"order 3, this jet has order {order}"):
        low.mean_curvature
    sub = low[2:5]  # indexing keeps the order and the missing entries
    assert sub.order == order and sub.third is None and torch.equal(sub.grad, full.grad[2:5])


@pytest.mark.parametrize("order", [1, 2])
def test_autodiff_backend_orders_on_a_rigid_motion(order):
    field, x, t = _rigid_blob_points(12)
    full, low = ts.jet(field, x, t, backend="autodiff"), ts.jet(field, x, t, backend="autodiff", order=order)
    for k in ORDER_KEYS[order]:
        assert torch.equal(getattr(low, k), getattr(full, k)), k


def test_blob_backend_orders():
    blobs = blob_cluster(3, F64)
    x = ts.project(blobs, 0.4 * torch.randn(20, 3, generator=torch.Generator().manual_seed(3), dtype=F64), 0.0)
    full = ts.jet(blobs, x, 0.0)
    for order in (1, 2):
        low = ts.jet(blobs, x, 0.0, order=order)
        for k in ORDER_KEYS[order]:
            assert torch.equal(getattr(low, k), getattr(full, k)), k


def test_method_orders():
    assert {m: ts.velocity.jet_order(m) for m in ("normal", "material", "total", "curvature", "paper", "isometric")} \
        == dict(normal=1, material=1, total=2, curvature=3, paper=3, isometric=3)
    assert ts.velocity.jet_order("curvature", total_weight=0.0) == 3
    assert ts.velocity.jet_order("total", solver="finite_step") == 3


@pytest.mark.parametrize("case", sorted(CASES))
@pytest.mark.parametrize("method", ["normal", "material", "total", "curvature"])
def test_velocity_identical_with_and_without_the_order(case, method):
    field, x, t = CASES[case]()
    opts = {}
    if method == "material" and not hasattr(field, "material_velocity"):  # a given velocity instead
        opts["velocity"] = lambda y, s: torch.stack([-y[..., 1], y[..., 0], 0.1 * y[..., 2]], -1)
    v_own, info = ts.surface_velocity(field, x, t, method=method, return_info=True, **opts)
    v_full, info_full = ts.surface_velocity(field, x, t, method=method, jet=ts.jet(field, x, t), return_info=True,
                                            **opts)
    assert torch.equal(v_own, v_full)
    assert torch.equal(info["valid"], info_full["valid"]) and torch.equal(info["determined"], info_full["determined"])


def test_too_low_a_jet_raises():
    field, x, t = _enright_points(5)
    with pytest.raises(ValueError, match="order 2"):
        ts.surface_velocity(field, x, t, method="total", jet=ts.jet(field, x, t, order=1))
    with pytest.raises(ValueError, match="order must be"):
        ts.jet(field, x, t, order=4)


def test_tracker_step_identical_with_the_full_jet(monkeypatch):
    """One guarded tracker step of "material" on the Enright field: the order-1 jet against the full one."""
    field = ts.fields.enright(max_step=0.05)
    v, f = ts.from_field(field, 0.0, resolution=8, bounds=torch.tensor([[0.17] * 3, [0.53] * 3], dtype=F64))
    tr = ts.SurfaceTracker(field, method="material", fairing_iterations=0)
    assert tr.jet_order == 1
    a = tr.track(v, f, 0.0, 0.02, 1).vertices
    monkeypatch.setattr(ts.SurfaceTracker, "jet_order", property(lambda self: 3))
    monkeypatch.setattr("torchsurf.velocity.estimator._rows_jet_order", lambda rows, solver: 3)
    b = ts.SurfaceTracker(field, method="material", fairing_iterations=0).track(v, f, 0.0, 0.02, 1).vertices
    assert torch.equal(a, b)


@pytest.mark.parametrize("method, order", [("normal", 1), ("material", 1), ("total", 2), ("curvature", 3)])
def test_surface_velocity_computes_the_methods_order(monkeypatch, method, order):
    import torchsurf.velocity.estimator as est
    seen = []
    real = est.compute_jet

    def spy(*args, **kwargs):
        seen.append(kwargs.get("order", 3))
        return real(*args, **kwargs)

    monkeypatch.setattr(est, "compute_jet", spy)
    field, x, t = _enright_points(5)
    ts.surface_velocity(field, x, t, method=method)
    assert seen == [order]
