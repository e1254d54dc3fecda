"""FlowMapField, the Enright / single-vortex fields and the "flow_map" jet backend."""
from __future__ import annotations

import math

import pytest
import torch

import torchsurf as ts
from torchsurf.fields.flow_map import flow_map, velocity_jet_autodiff
from torchsurf.geometry.flow_map_jet import flow_map_derivatives
from torchsurf.geometry.jet import JET_BACKENDS, RAW_KEYS
from torchsurf.scenes import blob_cluster

F64 = torch.float64
EPS = torch.finfo(F64).eps


def _rigid(dim, dtype=F64):
    """A rigid motion (ω, translation c, pivot p) of the blob cluster, as RigidMotion and as a flow."""
    w = torch.tensor([0.3, -0.5, 0.8], dtype=dtype) if dim == 3 else torch.tensor(0.9, dtype=dtype)
    c = torch.tensor([0.2, -0.1, 0.15][:dim], dtype=dtype)
    p = torch.tensor([0.1, 0.2, -0.1][:dim], dtype=dtype)
    blobs = blob_cluster(dim, dtype)
    rigid = ts.RigidMotion(blobs, w, c, p)

    def velocity(x, t):  # RigidMotion's material velocity ω × (x − p − c t) + c
        r = x - p - c * t
        if dim == 3:
            return torch.linalg.cross(w.expand_as(r), r, dim=-1) + c
        return w * torch.stack([-r[..., 1], r[..., 0]], -1) + c

    if dim == 3:
        W = torch.zeros(3, 3, dtype=dtype)
        W[0, 1], W[0, 2], W[1, 2] = -w[2], w[1], -w[0]
        W = W - W.T  # [ω]×
    else:
        W = torch.stack([torch.stack([0 * w, -w]), torch.stack([w, 0 * w])])

    def velocity_jet(x, t, order):  # analytic: Du = [ω]×, higher derivatives vanish
        N = x.shape[0]
        out = (velocity(x, t), W.expand(N, dim, dim), x.new_zeros(N, dim, dim, dim), x.new_zeros(N, dim, dim, dim, dim))
        return out[: order + 1]

    return blobs, rigid, velocity, velocity_jet


def _points(dim, n=12, dtype=F64, seed=0):
    g = torch.Generator().manual_seed(seed)
    return (0.25 + 0.5 * torch.rand(n, dim, generator=g, dtype=F64)).to(dtype)


def _rel(a, b):
    return float((a - b).abs().max() / b.abs().max().clamp_min(1e-300))


# --------------------------------------------------------------------------------------------- rigid flows
@pytest.mark.parametrize("dim", [2, 3])
def test_translation_equals_rigid_motion_to_rounding(dim):
    # RK4 integrates a constant velocity exactly, so the flow-map field is RigidMotion's up to rounding.
    blobs, _, _, _ = _rigid(dim)
    c = torch.tensor([0.3, -0.2, 0.1][:dim], dtype=F64)
    rigid = ts.RigidMotion(blobs, torch.zeros(3, dtype=F64) if dim == 3 else 0.0, c)
    field = ts.FlowMapField(blobs, lambda x, t: c.expand_as(x), substeps=3)
    x, t = ts.scenes.cluster_inside(rigid, 0.7) + 0.3 * (_points(dim) - 0.5), 0.7
    torch.testing.assert_close(field(x, t), rigid(x, t), rtol=0, atol=100 * EPS)
    a, b = ts.jet(field, x, t), ts.jet(rigid, x, t)
    for k in RAW_KEYS:
        assert _rel(getattr(a, k), getattr(b, k)) < 1e3 * EPS, k


@pytest.mark.parametrize("dim", [2, 3])
def test_rotation_equals_rigid_motion(dim):
    blobs, rigid, velocity, velocity_jet = _rigid(dim)
    t = 0.6
    x = ts.scenes.zero_set_points(rigid, t, 16, ts.scenes.cluster_inside(rigid, t))
    field = ts.FlowMapField(blobs, velocity, max_step=0.01, velocity_jet=velocity_jet)
    a, b = ts.jet(field, x, t), ts.jet(rigid, x, t)
    assert a.f.abs().max() < 1e-10 and field(x, t).abs().max() < 1e-10  # on the zero set: RK4 error (ω h)⁴-small
    for k in RAW_KEYS[1:] + ("curvature", "curvature_grad", "curvature_t"):
        assert _rel(getattr(a, k), getattr(b, k)) < 1e-9, k
    torch.testing.assert_close(field.material_velocity(x, t), rigid.material_velocity(x, t), rtol=0, atol=10 * EPS)
    X0 = _points(dim)
    torch.testing.assert_close(field.material_position(X0, t), rigid.material_position(X0, t), rtol=0, atol=1e-10)


# ------------------------------------------------------------------------------------- fast vs generic jet
@pytest.mark.parametrize("make", [ts.fields.single_vortex, ts.fields.enright], ids=["2d", "3d"])
def test_fast_jet_equals_generic_spatially_to_rounding(make):
    field = make(substeps=3)
    x = _points(field.dim, n=3)
    t = torch.tensor(0.4, dtype=F64)
    a = JET_BACKENDS["flow_map"](field, x, t)
    b = JET_BACKENDS["autodiff"](field, x, t)
    # RK4 on the variational equations is the forward-mode derivative of RK4: equal up to rounding.
    for k in ("f", "grad", "hess", "third"):
        assert _rel(a[k], b[k]) < 1e3 * EPS, k


def test_fast_time_derivatives_converge_to_generic_at_fourth_order():
    # f_t = −u·∇f holds for the exact flow; the generic backend differentiates the discrete map in t.
    # They differ by the RK4 error: halving h divides the difference by ~2⁴.
    x = _points(2, n=3)
    t = torch.tensor(0.4, dtype=F64)
    errs = []
    for n in (4, 8):
        field = ts.fields.single_vortex(substeps=n)
        a, b = JET_BACKENDS["flow_map"](field, x, t), JET_BACKENDS["autodiff"](field, x, t)
        errs.append([_rel(a[k], b[k]) for k in ("f_t", "grad_t", "hess_t")])
    for e4, e8 in zip(*errs):
        assert e8 < 1e-3 and 12 < e4 / e8 < 20, (e4, e8)


def test_analytic_and_autodiff_velocity_jets_agree_on_rigid_flow():
    blobs, _, velocity, velocity_jet = _rigid(3)
    x, t = _points(3, n=5), torch.tensor(0.3, dtype=F64)
    for p, q in zip(velocity_jet(x, t, 3), velocity_jet_autodiff(velocity)(x, t, 3)):
        assert (p - q).abs().max() < 10 * EPS


def test_fast_jet_with_autodiff_velocity_derivatives():
    # No analytic velocity derivatives: torch.func of one velocity evaluation; same jet.
    ref = ts.fields.single_vortex(substeps=2)
    plain = ts.FlowMapField(ref.initial, ref.velocity, substeps=2)
    x, t = _points(2, n=5), 0.3
    a, b = ts.jet(plain, x, t), ts.jet(ref, x, t)
    for k in RAW_KEYS:
        assert _rel(getattr(a, k), getattr(b, k)) < 1e3 * EPS, k


@pytest.mark.parametrize("make", [ts.fields.single_vortex, ts.fields.enright], ids=["2d", "3d"])
def test_analytic_velocity_jet_equals_autodiff(make):
    field = make()
    x, t = _points(field.dim, n=7), torch.tensor(0.9, dtype=F64)
    for p, q in zip(field.velocity_jet(x, t, 3), velocity_jet_autodiff(field.velocity)(x, t, 3)):
        assert _rel(p, q) < 1e2 * EPS


def test_lower_orders_match_full_jet():
    field = ts.fields.enright(substeps=6)
    x, t = _points(3, n=5), torch.tensor(0.5, dtype=F64)
    full = flow_map_derivatives(field, x, t, order=3)
    for order, keys in ((1, ("f", "grad", "f_t")), (2, ("f", "grad", "f_t", "hess", "grad_t"))):
        d = flow_map_derivatives(field, x, t, order=order)
        assert set(d) == set(keys)
        for k in keys:
            torch.testing.assert_close(d[k], full[k], rtol=1e3 * EPS, atol=0)


def test_auto_backend_is_flow_map():
    field = ts.fields.single_vortex(substeps=4)
    x, t = _points(2, n=4), 0.5
    a, b = ts.jet(field, x, t), ts.jet(field, x, t, backend="flow_map")
    assert field.jet_backend == "flow_map"
    for k in RAW_KEYS:
        assert torch.equal(getattr(a, k), getattr(b, k))


# ------------------------------------------------------------------------------------------- material motion
@pytest.mark.parametrize("make", [ts.fields.single_vortex, ts.fields.enright], ids=["2d", "3d"])
def test_material_position_moves_with_velocity_and_stays_on_zero_set(make):
    dim = make().dim
    d = torch.randn(8, dim, generator=torch.Generator().manual_seed(1), dtype=F64)
    X0 = make().initial.center + make().initial.radius * d / d.norm(dim=-1, keepdim=True)
    t = torch.tensor(0.7, dtype=F64)
    errs = []
    for n in (20, 40):
        field = make(substeps=n)
        x = field.material_position(X0, t)
        # d/dt of the discrete forward flow is u(x(t), t) up to the RK4 error: 4th order in h.
        dxdt = torch.func.jacfwd(lambda s: field.material_position(X0, s))(t)
        errs.append(float((dxdt - field.material_velocity(x, t)).abs().max()))
        assert field(x, t).abs().max() < 1e-5  # on the zero set up to the RK4 error of two integrations
    assert errs[1] < 3e-5 and 10 < errs[0] / errs[1] < 22, errs
    assert field.material_position(X0, 0.0).sub(X0).abs().max() == 0


def test_enright_flow_returns_at_period_and_profiles_agree_at_half():
    x = _points(3, n=6)
    cos_, sin_ = ts.fields.enright(max_step=0.02), ts.fields.enright(max_step=0.02, profile="sin")
    # ∫₀ᵀ g = 0: Φ(x; T → 0) = x; both profiles have ∫₀^{T/2} g = T/π: the same flow map at T/2.
    assert (cos_.back_to_start(x, 3.0) - x).abs().max() < 1e-6
    assert (cos_.back_to_start(x, 1.5) - sin_.back_to_start(x, 1.5)).abs().max() < 1e-5
    assert (cos_.back_to_start(x, 1.5) - x).abs().max() > 0.1  # and the flow did something
    lo, hi = cos_.bounds(1.5)
    assert torch.equal(lo, torch.zeros(3, dtype=F64)) and torch.equal(hi, torch.ones(3, dtype=F64))


# ------------------------------------------------------------------------------------------- dtypes, grads
@pytest.mark.parametrize("make", [ts.fields.single_vortex, ts.fields.enright], ids=["2d", "3d"])
def test_float32_jet(make):
    field = make(substeps=6)
    x64 = _points(field.dim, n=5)
    j32, j64 = ts.jet(field, x64.float(), 0.5), ts.jet(field, x64, 0.5)
    for k in RAW_KEYS:
        v = getattr(j32, k)
        assert v.dtype == torch.float32 and torch.isfinite(v).all(), k
        assert _rel(v.double(), getattr(j64, k)) < 1e3 * torch.finfo(torch.float32).eps, k
    assert field(x64.float(), 0.5).dtype == torch.float32


@pytest.mark.parametrize("make", [ts.fields.single_vortex, ts.fields.enright], ids=["2d", "3d"])
def test_gradcheck_field_and_fast_jet_wrt_x(make):
    field = make(substeps=3)
    x = _points(field.dim, n=3).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: field(p, 0.4), (x,))
    assert torch.autograd.gradcheck(lambda p: ts.jet(field, p, 0.4).grad, (x,))


def test_gradient_reaches_velocity_parameters():
    # A learnable velocity: gradients of the field flow to its parameters through the integrator.
    c = torch.tensor([0.2, -0.1], dtype=F64, requires_grad=True)
    disc = ts.fields.SphereField(torch.tensor([0.5, 0.5], dtype=F64), 0.2)
    field = ts.FlowMapField(disc, lambda x, t: c * torch.ones_like(x), substeps=2)
    x = _points(2, n=3)
    ts.jet(field, x, 0.5).f_t.sum().backward()
    assert c.grad is not None and torch.isfinite(c.grad).all() and c.grad.abs().max() > 0


# ----------------------------------------------------------------------------------------------- bad input
def test_bad_input_raises():
    disc = ts.fields.SphereField(torch.tensor([0.5, 0.5], dtype=F64), 0.2)
    u = lambda x, t: torch.zeros_like(x)  # noqa: E731
    with pytest.raises(TypeError, match="initial"):
        ts.FlowMapField(3.0, u)
    with pytest.raises(TypeError, match="velocity"):
        ts.FlowMapField(disc, "u")
    with pytest.raises(ValueError, match="dim"):
        ts.FlowMapField(disc, u, dim=3)
    with pytest.raises(ValueError, match="dim"):
        ts.FlowMapField(lambda x, t: x[..., 0], u)
    with pytest.raises(ValueError, match="substeps"):
        ts.FlowMapField(disc, u, substeps=0)
    with pytest.raises(ValueError, match="max_step"):
        ts.FlowMapField(disc, u, max_step=-1.0)
    with pytest.raises(ValueError, match="bounds"):
        ts.FlowMapField(disc, u, bounds=(torch.zeros(3), torch.ones(3)))
    with pytest.raises(ValueError, match="lo < hi"):
        ts.FlowMapField(disc, u, bounds=([0.0, 1.0], [1.0, 0.0]))
    field = ts.FlowMapField(disc, u)
    with pytest.raises(NotImplementedError, match="bounds"):
        field.bounds(0.0)
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        field(torch.zeros(4, 3, dtype=F64), 0.0)
    with pytest.raises(TypeError, match="floating"):
        field.material_position(torch.zeros(4, 2, dtype=torch.long), 0.0)
    with pytest.raises(ValueError, match="steps"):
        flow_map(u, torch.zeros(2, 2), 0.0, 1.0, 0)
    with pytest.raises(ValueError, match="order"):
        flow_map_derivatives(field, torch.zeros(2, 2, dtype=F64), torch.tensor(0.0, dtype=F64), order=4)
    with pytest.raises(ValueError, match="profile"):
        ts.fields.enright(profile="tan")
    with pytest.raises(ValueError, match="radius"):
        ts.fields.SphereField(torch.zeros(3), -1.0)


# --------------------------------------------------------------------------------------------- the tracker
def test_tracker_step_on_single_vortex_stays_on_surface():
    field = ts.fields.single_vortex()
    v, e = ts.from_field(field, 0.0, resolution=24, bounds=torch.tensor([[0.3, 0.55], [0.7, 0.95]], dtype=F64))
    tracker = ts.SurfaceTracker(field, method="normal", fairing_iterations=0, integrator="rk2", progress=False)
    traj = tracker(v, e, 0.0, 0.1, steps=2)
    assert torch.isfinite(traj).all()
    assert field(traj[-1], 0.1).abs().max() < 1e-8
    # the material points moved by about |u| t (≈ 0.1 near the top of the disc), the mesh followed
    assert (traj[-1] - traj[0]).norm(dim=-1).max() > 0.02
    assert math.isfinite(float(traj[-1].sum()))


@pytest.mark.parametrize("make", [ts.fields.single_vortex, ts.fields.enright], ids=["2d", "3d"])
def test_value_and_grad_equals_autograd_through_integrator(make):
    field = make(substeps=4)
    x = _points(field.dim, n=5)
    f, g = ts.mesh.field_value_and_grad(field, x, torch.tensor(0.6, dtype=F64))  # takes the field's own
    g_ref, f_ref = torch.func.vmap(torch.func.grad_and_value(lambda xi: field(xi, 0.6)))(x)
    torch.testing.assert_close(f, f_ref, rtol=0, atol=10 * EPS)
    assert _rel(g, g_ref) < 1e3 * EPS
    xr = x.clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda p: field.value_and_grad(p, 0.6)[1], (xr,))


def test_module_equals_function():
    ref = ts.fields.single_vortex()
    field = ts.FlowMapField(ref.initial, ref.velocity, max_step=0.05, reparametrize=False)
    x, t = _points(2, n=4), torch.tensor(0.33, dtype=F64)
    assert field.steps(t) == 7  # ceil(0.33 / 0.05)
    X = flow_map(field.velocity, x, t, 0.0, 7)
    assert torch.equal(field.back_to_start(x, t), X)
    assert torch.equal(field(x, t), field.initial(X, 0.0))


@pytest.mark.parametrize("profile", ["cos", "sin"])
def test_reparametrized_time_gives_the_same_flow(profile):
    # u = g(t) U(x): integrating U over s = G(t) is the same flow map (to the RK4 error of both), with
    # G(T) = 0 the identity exactly, and the jets agree (spatial and time derivatives).
    new = ts.fields.enright(max_step=0.01, profile=profile)
    old = ts.FlowMapField(new.initial, new.velocity, max_step=0.01, velocity_jet=new.velocity_jet, reparametrize=False)
    assert new._separable and not old._separable
    x = _points(3, n=5)
    for t in (0.4, 1.5):
        assert (new.back_to_start(x, t) - old.back_to_start(x, t)).abs().max() < 1e-7
        a, b = ts.jet(new, x, t), ts.jet(old, x, t)
        for k in RAW_KEYS:
            assert _rel(getattr(a, k), getattr(b, k)) < 1e-5, k
    assert new.steps(torch.tensor(1.5, dtype=F64)) < old.steps(torch.tensor(1.5, dtype=F64))
    # G(T) = 0 up to the rounding of sin(π): one RK4 step of length ~1e-16
    torch.testing.assert_close(new.back_to_start(x, 3.0), x, rtol=0, atol=100 * EPS)
    assert new.steps(torch.tensor(3.0, dtype=F64)) == 1


def test_enright_field_and_its_jet_take_zero_points():
    # a remesh pass that selects no edge evaluates the field on (0, 3) points; it must not fail
    f = ts.fields.enright()
    x = torch.zeros(0, 3, dtype=torch.float64)
    assert f(x, 0.5).shape == (0,)
    assert ts.project(f, x, 0.5).shape == (0, 3)
    assert [tuple(p.shape) for p in f.velocity.jet(x, 0.5, 3)] == [(0, 3), (0, 3, 3), (0, 3, 3, 3), (0, 3, 3, 3, 3)]


@pytest.mark.parametrize("order", [1, 2, 3])
@pytest.mark.parametrize("dtype", [F64, torch.float32])
@pytest.mark.parametrize("make", [ts.fields.single_vortex, ts.fields.enright], ids=["2d", "3d"])
def test_channels_first_path_equals_the_batched_one(make, dtype, order):
    """The separable fields' variations run channels first (``jet.channels_first``, D multiply-adds of
    contiguous rows; order 3 from ``_CF3_MIN_POINTS`` points); the result is that of the batched
    ``(N, D, …)`` RK4 to rounding (bit for bit on the CPU here, ``benchmarks/flow_map.py --parts layout``),
    and so are ``value_and_grad`` and the jet."""
    from torchsurf.geometry.flow_map_jet import _CF3_MIN_POINTS, flow_map_variations

    field = make(substeps=5, dtype=dtype)
    n = 40 if order < 3 else _CF3_MIN_POINTS + 16
    x, t = _points(field.dim, n=n, dtype=dtype), torch.tensor(0.7, dtype=dtype)
    _, jet, s_t, s_0, steps = field.integration(t)
    assert callable(jet.channels_first)
    calls = []

    def counted(y, s, order):
        return jet(y, s, order)

    counted.channels_first = lambda yc, s, o: (calls.append(o), jet.channels_first(yc, s, o))[1]
    cf = flow_map_variations(counted, x, s_t, s_0, steps, order=order)
    assert calls and set(calls) == {order}  # the channels-first right-hand side ran, at this order
    batched = flow_map_variations(lambda y, s, order: jet(y, s, order), x, s_t, s_0, steps, order=order)
    assert len(cf) == len(batched) == order + 1
    eps = torch.finfo(dtype).eps
    for a, b in zip(cf, batched):
        assert a.shape == b.shape and a.is_contiguous() and a.dtype == dtype
        torch.testing.assert_close(a, b, rtol=10 * eps, atol=10 * eps)
    if order == 3:
        # in blocks of points (each point's RK4 is its own): the same values as one block
        import torchsurf.geometry.flow_map_jet as fmj

        block, fmj._CF3_BLOCK = fmj._CF3_BLOCK, 24
        try:
            blocks = flow_map_variations(counted, x, s_t, s_0, steps, order=3)
        finally:
            fmj._CF3_BLOCK = block
        for a, b in zip(blocks, cf):
            assert a.shape == b.shape and a.is_contiguous()
            torch.testing.assert_close(a, b, rtol=10 * eps, atol=10 * eps)
        # below the threshold order 3 takes the batched path: no channels-first call, the same values
        calls.clear()
        few = flow_map_variations(counted, x[:_CF3_MIN_POINTS - 1], s_t, s_0, steps, order=3)
        assert not calls
        for a, b in zip(few, cf):
            torch.testing.assert_close(a, b[:_CF3_MIN_POINTS - 1], rtol=10 * eps, atol=10 * eps)
        return
    # through the fast path against the order-3 path's derivatives of the same orders
    dk, d3 = flow_map_derivatives(field, x, t, order=order), flow_map_derivatives(field, x, t, order=3)
    keys = ("f", "grad", "f_t") if order == 1 else ("f", "grad", "f_t", "hess", "grad_t")
    assert set(dk) == set(keys)
    for k in keys:
        torch.testing.assert_close(dk[k], d3[k], rtol=1e3 * eps, atol=1e2 * eps)


# ----------------------------------------------------------------------------------------------------- memo
class TestMemo:
    """``FlowMapField(memo=True)``: ``f`` and ``∇f`` of the latest time's order-1 evaluations, given again to
    an order-1 jet at bit for bit the same points, with the values an integration gives."""

    @staticmethod
    def counting(monkeypatch):
        import importlib

        fmj = importlib.import_module("torchsurf.geometry.flow_map_jet")
        rows, real = [], fmj._integrated_value_and_grad
        monkeypatch.setattr(fmj, "_integrated_value_and_grad", lambda f, x, t: rows.append(x.shape[0]) or real(f, x, t))
        return rows

    @pytest.mark.parametrize("dtype", [torch.float32, F64])
    @pytest.mark.parametrize("make", [ts.fields.enright, lambda **kw: ts.fields.single_vortex(period=2.0, **kw)])
    def test_the_same_values_without_integrating_the_stored_points(self, monkeypatch, make, dtype):
        plain, memo = make(), make(memo=True)
        x = _points(plain.dim, n=40, dtype=dtype)
        t = torch.tensor(0.7, dtype=dtype)
        rows = self.counting(monkeypatch)
        f, g = memo.value_and_grad(x[:25], t)  # stored
        y = torch.cat([x[30:], x[5:20]])  # 10 new points, 15 stored ones
        j, ref = ts.jet(memo, y, t, order=1), ts.jet(plain, y, t, order=1)
        assert rows == [25, 10, 25]  # the memo's jet integrates the new points only; the plain field all
        assert memo.memo.stats == {"lookup_rows": 25, "hit_rows": 15, "stored_rows": 35}
        for k in ("f", "grad", "f_t"):
            assert getattr(j, k).dtype == dtype and torch.equal(getattr(j, k), getattr(ref, k)), k
        assert torch.equal(f, plain.value_and_grad(x[:25], t)[0]) and torch.equal(g, plain.value_and_grad(x[:25], t)[1])

    def test_a_new_time_or_one_ulp_off_is_integrated(self, monkeypatch):
        field = ts.fields.enright(memo=True)
        x = _points(3, n=8)
        rows = self.counting(monkeypatch)
        field.value_and_grad(x, 0.5)
        ts.jet(field, x, 0.5000001, order=1)  # another time: the memo starts again
        ts.jet(field, torch.nextafter(x, torch.full_like(x, 2.0)), 0.5000001, order=1)
        ts.jet(field, x, 0.5000001, order=1)
        assert rows == [8, 8, 8]
        field.clear_memo()
        ts.jet(field, x, 0.5000001, order=1)
        assert rows == [8, 8, 8, 8]

    def test_interleaved_times_keep_their_points(self, monkeypatch):
        # the remesher projects carried start positions at t0 between the step's evaluations at t_n
        field = ts.fields.enright(memo=True)
        x, y = _points(3, n=8), _points(3, n=5, seed=1)
        rows = self.counting(monkeypatch)
        field.value_and_grad(x, 0.5)
        field.value_and_grad(y, 0.0)
        ts.jet(field, x, 0.5, order=1)
        ts.jet(field, y, 0.0, order=1)
        assert rows == [8, 5]
        for t in (0.1, 0.2, 0.3, 0.4):  # past max_times (4) the least recently stored time goes
            field.value_and_grad(y, t)
        ts.jet(field, x, 0.5, order=1)
        assert rows == [8, 5, 5, 5, 5, 5, 8] and len(field.memo._times) == 4

    def test_hash_collisions_are_misses(self, monkeypatch):
        memo = ts.fields.GradientMemo()
        monkeypatch.setattr(memo, "_hash", lambda x: torch.zeros(x.shape[0], dtype=torch.int64))
        x = _points(3, n=6)
        memo.store("k", x, x[:, 0], 2 * x)
        hit, f, g = memo.lookup("k", torch.cat([x[3:], x[:3]]))
        # every row has the same hash: each query finds one candidate, and only an equal row is a hit
        assert int(hit.sum()) <= 1 and torch.equal(g[hit], 2 * torch.cat([x[3:], x[:3]])[hit])
        assert memo.lookup("other", x) is None

    @pytest.mark.parametrize("dtype", [torch.float16, torch.float32, F64])
    def test_lookup_by_the_bits_in_every_float_width(self, dtype):
        memo = ts.fields.GradientMemo()
        x = _points(3, n=6).to(dtype)
        memo.store("k", x[:4], x[:4, 0], x[:4])
        hit, f, g = memo.lookup("k", x.flip(0))
        assert hit.tolist() == [False, False, True, True, True, True] and torch.equal(g[hit], x.flip(0)[hit])
        assert not memo.lookup("k", -x[:4])[0].any()

    def test_oldest_batches_dropped_past_max_rows(self):
        memo = ts.fields.GradientMemo(max_rows=10)
        x = _points(2, n=12)
        for i in range(3):
            memo.store("k", x[4 * i:4 * i + 4], x[4 * i:4 * i + 4, 0], x[4 * i:4 * i + 4])
        hit = memo.lookup("k", x)[0]
        assert memo.rows == 8 and hit.tolist() == [False] * 4 + [True] * 8

    def test_nothing_is_stored_where_a_gradient_could_be_lost(self):
        field = ts.fields.enright(memo=True)
        x = _points(3, n=5).requires_grad_(True)
        ts.jet(field, x, 0.4, order=1).f.sum().backward()
        assert field.memo.rows == 0 and x.grad is not None
        # a velocity that closes over a tensor requiring grad: the first evaluation turns the memo off
        c = torch.tensor([0.2, -0.1], dtype=F64, requires_grad=True)
        disc = ts.fields.SphereField(torch.tensor([0.5, 0.5], dtype=F64), 0.2)
        closed = ts.FlowMapField(disc, lambda y, t: c * torch.ones_like(y), substeps=2, memo=True)
        y = _points(2, n=3)
        closed.value_and_grad(y, 0.5)
        assert closed.memo is None
        ts.jet(closed, y, 0.5, order=1).f_t.sum().backward()
        assert c.grad is not None and c.grad.abs().max() > 0

    def test_bad_input(self):
        disc = ts.fields.SphereField(torch.tensor([0.5, 0.5], dtype=F64), 0.2)
        with pytest.raises(TypeError, match="memo must be a bool"):
            ts.FlowMapField(disc, lambda y, t: torch.ones_like(y), memo=1)
        with pytest.raises(ValueError, match="max_rows"):
            ts.fields.GradientMemo(max_rows=0)
