"""Surface velocity (issue 3): normal (eq 4), Total Velocity (eq 5), curvature invariance (eq 8/10), solvers."""
import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st

import torchsurf as ts
from torchsurf.testing import blob_cluster, cluster_inside, random_rigid_motion, zero_set_points
from torchsurf.velocity import DEFAULT_TOTAL_WEIGHT, SOLVERS
import oracle

F64 = torch.float64


def rel_err(v, ref):
    return (v - ref).norm(dim=-1) / ref.norm(dim=-1)


def rigid(dim, omega, u, pivot, dtype=F64):
    field = blob_cluster(dim, dtype)
    w = torch.tensor(omega, dtype=dtype) if dim == 3 else torch.tensor(float(omega), dtype=dtype)
    return ts.RigidMotion(field, w, torch.tensor(u, dtype=dtype), torch.tensor(pivot, dtype=dtype))


def surface_points(field, n=200, seed=0, t=0.0):
    return zero_set_points(field, t, n, cluster_inside(field, t), seed=seed)


def moving_blobs(dim, seed=0):
    """A BlobField with moving particles (the oracle's field) and points on its zero set."""
    g = torch.Generator().manual_seed(seed)
    base = blob_cluster(dim)
    vel = 0.5 * torch.randn(3, dim, generator=g, dtype=F64)
    field = ts.BlobField(base.centers, base.radii, base.weights, threshold=base.threshold, velocities=vel)
    x = zero_set_points(field, 0.0, 120, base.centers[0], seed=seed)
    return field, x


def oracle_jet(field, x):
    c, v = field.particles(0.0)
    return oracle.blob_jet(x.numpy(), c.numpy(), v.numpy(), field.radii.numpy(), field.weights.numpy(),
                           field.threshold)


# --------------------------------------------------------------------------------------- smoke / API


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("method", ["normal", "total", "curvature"])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_smoke_shapes_dtypes(dim, method, dtype):
    field = rigid(dim, [0.2, 0.4, -0.3] if dim == 3 else 0.5, [0.1] * dim, [0.0] * dim, dtype)
    x = surface_points(field, 50).to(dtype)
    v, info = ts.surface_velocity(field, x, 0.0, method=method, return_info=True)
    assert v.shape == x.shape and v.dtype == dtype and torch.isfinite(v).all()
    assert info["determined"].shape == (50,) and info["determined"].dtype == torch.bool
    assert info["objective"].shape == (50,) and info["rcond"].shape == (50,)
    assert info["eigenvalues"].shape == (50, dim - 1)
    assert info["residuals"]["level_set"].shape == (50,)
    if method != "normal":
        assert info["residuals"]["total"].shape == (50, dim - 1)
    if method == "curvature":
        assert info["residuals"]["curvature"].shape == (50, 2 if dim == 3 else 1)


@pytest.mark.parametrize("method", ["normal", "total", "curvature"])
@pytest.mark.parametrize("solver", ["lstsq", "lbfgs", "adam"])
def test_module_equals_function(method, solver):
    field = rigid(3, [0.2, 0.4, -0.3], [0.1, 0.0, 0.2], [0.1, 0.0, 0.0])
    x = surface_points(field, 40)
    opts = {"total_weight": 0.01} if method == "curvature" else {}
    est = ts.VelocityEstimator(method=method, solver=solver, **opts)
    assert torch.equal(est(field, x, 0.3), ts.surface_velocity(field, x, 0.3, method=method, solver=solver, **opts))
    assert "method='%s'" % method in repr(est)


def test_deterministic_and_jet_reuse():
    field = rigid(3, [0.2, 0.4, -0.3], [0.1, 0.0, 0.2], [0.1, 0.0, 0.0])
    x = surface_points(field, 60)
    v1 = ts.surface_velocity(field, x, 0.1)
    v2 = ts.surface_velocity(field, x, 0.1)
    v3 = ts.surface_velocity(field, x, 0.1, jet=ts.jet(field, x, 0.1))
    assert torch.equal(v1, v2) and torch.equal(v1, v3)


def test_registries():
    assert {"normal", "total", "curvature"} <= set(ts.METHODS)
    assert {"lstsq", "adam", "lbfgs", "finite_step"} <= set(SOLVERS)


# --------------------------------------------------------------------------------------- bad input


@pytest.fixture
def scene():
    field = rigid(3, [0.2, 0.4, -0.3], [0.1, 0.0, 0.2], [0.1, 0.0, 0.0])
    return field, surface_points(field, 10)


def test_bad_method_and_solver(scene):
    field, x = scene
    with pytest.raises(ValueError, match="method"):
        ts.surface_velocity(field, x, 0.0, method="nope")
    with pytest.raises(ValueError, match="solver"):
        ts.surface_velocity(field, x, 0.0, solver="nope")
    with pytest.raises(ValueError, match="method"):
        ts.VelocityEstimator(method="nope")


def test_bad_points(scene):
    field, x = scene
    with pytest.raises(ValueError, match=r"x"):
        ts.surface_velocity(field, torch.zeros(5, 4, dtype=F64), 0.0)
    with pytest.raises(ValueError, match=r"x"):
        ts.surface_velocity(field, torch.zeros(5, 2, dtype=F64), 0.0)  # 2D points, 3D field
    with pytest.raises(TypeError, match=r"x"):
        ts.surface_velocity(field, torch.zeros(5, 3, dtype=torch.int64), 0.0)
    bad = x.clone()
    bad[0, 0] = float("nan")
    with pytest.raises(ValueError, match=r"x"):
        ts.surface_velocity(field, bad, 0.0)


def test_bad_options(scene):
    field, x = scene
    with pytest.raises(ValueError, match="total_weight"):
        ts.surface_velocity(field, x, 0.0, method="curvature", total_weight=-1.0)
    with pytest.raises(ValueError, match="dt"):
        ts.surface_velocity(field, x, 0.0, solver="finite_step")
    with pytest.raises(ValueError, match="jet"):
        ts.surface_velocity(field, x, 0.0, jet=ts.jet(field, x[:3], 0.0))


def test_robust_outside_support_and_critical_points():
    """|∇f| = 0 (outside every support, at a blob centre) gives a zero velocity, flagged, never NaN."""
    blob = ts.BlobField(torch.zeros(1, 3, dtype=F64), radii=1.0)
    field = ts.RigidMotion(blob, torch.tensor([0.3, 0.1, 0.2], dtype=F64), torch.tensor([1.0, 0, 0], dtype=F64))
    x = torch.tensor([[5.0, 0, 0], [0.0, 0, 0], [0.0, 0.45, 0.0], [0.0, 0, 1.0]], dtype=F64)
    for method in ("normal", "total", "curvature"):  # the per-point methods ("isometric": test_isometric.py)
        for solver in ("lstsq", "adam", "lbfgs"):
            v, info = ts.surface_velocity(field, x, 0.0, method=method, solver=solver, return_info=True)
            assert torch.isfinite(v).all()
            assert info["valid"].tolist() == [False, False, True, False]
            assert (v[~info["valid"]] == 0).all()
            assert not info["determined"][~info["valid"]].any()
            for value in info["residuals"].values():
                assert torch.isfinite(value).all()


def test_rank_deficient_keeps_normal_part():
    """On a sphere the curvature rows vanish: the answer is the eq-4 normal part, flagged not determined."""
    blob = ts.BlobField(torch.zeros(1, 3, dtype=F64), radii=1.0)
    field = ts.RigidMotion(blob, torch.tensor([0.3, 0.1, 0.2], dtype=F64), torch.tensor([1.0, 0.5, 0], dtype=F64))
    x = zero_set_points(field, 0.0, 30, torch.zeros(3, dtype=F64))
    v, info = ts.surface_velocity(field, x, 0.0, method="curvature", total_weight=0.0, return_info=True)
    vn = ts.surface_velocity(field, x, 0.0, method="normal")
    assert not info["determined"].any()
    assert torch.allclose(v, vn, rtol=0, atol=1e-12)


# --------------------------------------------------------------------------------------- physics


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("method", ["total", "curvature"])
def test_translation_exact(dim, method):
    u = [0.3, -0.2, 0.5][:dim]
    field = rigid(dim, [0.0, 0.0, 0.0] if dim == 3 else 0.0, u, [0.0] * dim)
    x = surface_points(field, 200, t=0.4)
    v, info = ts.surface_velocity(field, x, 0.4, method=method, return_info=True)
    ref = torch.tensor(u, dtype=F64).expand_as(v)
    # Every point: the curvature rows and, where they leave directions free, the Total-Velocity rows fix
    # every tangential direction here.
    assert (info["rank"] + info["secondary_rank"] == dim - 1).all()
    assert rel_err(v, ref).max() < 1e-10


@settings(max_examples=8, deadline=None)
@given(seed=st.integers(0, 10_000), dim=st.sampled_from([2, 3]))
def test_rotation_curvature_exact_total_wrong(seed, dim):
    """Random rigid motions: pure curvature invariance is exact where determined; Total Velocity is not."""
    field = random_rigid_motion(blob_cluster(dim), seed, dim)
    w = field.angular_velocity
    if float(w.norm()) < 0.2:  # a near-translation: Total Velocity is then almost right, as it should be
        return
    x = surface_points(field, 200, seed=seed)
    vt = field.material_velocity(x, 0.0)
    v, info = ts.surface_velocity(field, x, 0.0, method="curvature", total_weight=0.0, return_info=True)
    det = info["determined"]
    assert det.sum() >= 5
    assert rel_err(v, vt)[det].median() < 1e-8
    v_tv = ts.surface_velocity(field, x, 0.0, method="total")
    assert rel_err(v_tv, vt).median() > 1e-2


@pytest.mark.parametrize("dim", [2, 3])
def test_normal_is_eq4_and_oracle(dim):
    field, x = moving_blobs(dim)
    v = ts.surface_velocity(field, x, 0.0, method="normal")
    j = ts.jet(field, x, 0.0)
    eq4 = -j.f_t[:, None] * j.grad / (j.grad * j.grad).sum(-1, keepdim=True)
    assert torch.allclose(v, eq4, rtol=1e-12, atol=1e-14)
    ref = oracle.powell_velocity(oracle_jet(field, x), dim, "normal")
    assert np.abs(v.numpy() - ref).max() <= 1e-10 * np.abs(ref).max()
    # eq 2 holds and the tangential part is zero
    assert (j.f_t + (j.grad * v).sum(-1)).abs().max() < 1e-12


@pytest.mark.parametrize("dim", [2, 3])
def test_scale_and_field_multiple_invariance(dim):
    """Scaling space by s scales the velocity by s; multiplying f by a constant changes nothing."""
    s = 3.7
    base = rigid(dim, [0.4, -0.3, 0.9] if dim == 3 else 0.8, [0.1] * dim, [0.2] + [0.0] * (dim - 1))
    x = surface_points(base, 80)
    b = base.field
    scaled_blob = ts.BlobField(b.centers * s, b.radii * s, b.weights, threshold=b.threshold)
    scaled = ts.RigidMotion(scaled_blob, base.angular_velocity, base.linear_velocity * s, base.pivot * s)

    def times_const(y, t):
        return 42.0 * base(y, t)

    for method in ("total", "curvature"):
        v0 = ts.surface_velocity(base, x, 0.0, method=method)
        v1 = ts.surface_velocity(scaled, x * s, 0.0, method=method)
        v2 = ts.surface_velocity(times_const, x, 0.0, method=method)
        assert torch.allclose(v1, v0 * s, rtol=1e-9, atol=1e-9 * s)
        assert torch.allclose(v2, v0, rtol=1e-9, atol=1e-9)


# --------------------------------------------------------------------------------------- solvers


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("method,tw", [("total", None), ("curvature", 0.0), ("curvature", 1.0)])
def test_solvers_agree_with_closed_form(dim, method, tw):
    field = random_rigid_motion(blob_cluster(dim), 3, dim)
    x = surface_points(field, 150)
    opts = {} if tw is None else {"total_weight": tw}
    v0, info = ts.surface_velocity(field, x, 0.0, method=method, return_info=True, **opts)
    full = info["eigenvalues"][:, 0] > 1e-6
    assert full.sum() > 5
    for solver in ("adam", "lbfgs"):
        v = ts.surface_velocity(field, x, 0.0, method=method, solver=solver, **opts)
        assert rel_err(v, v0)[full].max() < 1e-6, solver


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("method,tw", [("total", 1.0), ("curvature", 0.0), ("curvature", 1.0)])
def test_closed_form_matches_oracle_powell(dim, method, tw):
    """Same objective as the NumPy oracle's Powell minimisation (the paper's procedure), on points where the
    system is full rank (elsewhere the minimiser is not unique and Powell wanders to its iteration limit)."""
    field, x = moving_blobs(dim, seed=1)
    opts = {"total_weight": tw} if method == "curvature" else {}
    # full rank of the whole weighted system (curvature and Total-Velocity rows together)
    system = ts.velocity.assemble(ts.jet(field, x, 0.0), ts.velocity.surface_frame(ts.jet(field, x, 0.0)),
                                  ts.METHODS[method](**opts).levels)
    x = x[ts.linalg.sym_eigvalsh(system.normal_equations()[0])[:, 0] > 1e-4][:25]
    assert x.shape[0] >= 8
    v, info = ts.surface_velocity(field, x, 0.0, method=method, return_info=True, **opts)
    jet_np = oracle_jet(field, x)
    ref, pinfo = oracle.powell_velocity(jet_np, dim, method, total_weight=tw, return_info=True)
    # the torch solution's objective, evaluated by the oracle in the oracle's own tangent basis
    T = oracle.tangent_basis(jet_np["grad"] / np.linalg.norm(jet_np["grad"], axis=-1, keepdims=True))
    a = np.einsum("ndk,nd->nk", T, v.numpy())
    e_torch = oracle.velocity_objective(jet_np, dim, method, a, total_weight=tw)
    assert np.allclose(info["objective"].numpy(), e_torch, rtol=1e-8, atol=1e-24)
    assert (e_torch <= pinfo["e"] * (1 + 1e-9) + 1e-24).all()  # the closed form is the minimum
    err = np.linalg.norm(v.numpy() - ref, axis=-1) / np.linalg.norm(ref, axis=-1)
    assert err.max() < 1e-5


def test_finite_step_helps_for_large_steps():
    """One explicit step of size dt along the finite-step velocity lands closer to the material position."""
    field = random_rigid_motion(blob_cluster(3), 1, 3)
    x = surface_points(field, 200, seed=1)
    dt = 0.2
    v_lin, info = ts.surface_velocity(field, x, 0.0, method="curvature", total_weight=0.0, return_info=True)
    v_fs = ts.surface_velocity(field, x, 0.0, method="curvature", total_weight=0.0, solver="finite_step", dt=dt)
    target = field.material_position(x, dt)
    det = info["determined"]
    assert det.sum() >= 8
    e_lin = (x + dt * v_lin - target).norm(dim=-1)[det]
    e_fs = (x + dt * v_fs - target).norm(dim=-1)[det]
    assert e_fs.median() < 1e-2 * e_lin.median()
    assert (e_fs < e_lin).double().mean() >= 0.75
    assert torch.isfinite(v_fs).all()


# --------------------------------------------------------------------------------------- gradients


def _tw(method):
    """The weighted curvature method for gradchecks at points of any rank (smooth in the weight)."""
    return {"total_weight": 1e-2} if method == "curvature" else {}


def _gradcheck_field(dim, method):
    blob = blob_cluster(dim)
    w = torch.tensor([0.3, -0.5, 0.8], dtype=F64) if dim == 3 else torch.tensor(0.7, dtype=F64)
    field = ts.RigidMotion(blob, w, torch.tensor([0.1] * dim, dtype=F64), torch.tensor([0.1] + [0.0] * (dim - 1), dtype=F64))
    x = surface_points(field, 60, seed=2)
    _, info = ts.surface_velocity(field, x, 0.0, method=method, return_info=True, **_tw(method))
    keep = info["eigenvalues"][:, 0] > 1e-3 if method != "normal" else info["valid"]
    return field, x[keep][:3].clone()


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("method", ["normal", "total", "curvature"])
def test_gradcheck_points(dim, method):
    field, x = _gradcheck_field(dim, method)
    x.requires_grad_(True)
    fn = lambda y: ts.surface_velocity(field, y, 0.0, method=method, **_tw(method))  # noqa: E731
    assert torch.autograd.gradcheck(fn, (x,), eps=1e-6, atol=1e-6, rtol=1e-5)


@pytest.mark.parametrize("method", ["normal", "total", "curvature"])
@pytest.mark.parametrize("solver", ["lstsq", "lbfgs"])
def test_gradcheck_field_parameters(method, solver):
    """Velocities are differentiable in the field's parameters (blob centres, radii; angular velocity)."""
    field, x = _gradcheck_field(3, method)
    blob = field.field
    c0, r0 = blob.centers.clone(), blob.radii.clone()
    w0 = field.angular_velocity.clone()

    def fn(c, r, w):
        b = ts.BlobField(c, r, blob.weights, threshold=blob.threshold)
        f = ts.RigidMotion(b, w, field.linear_velocity, field.pivot)
        return ts.surface_velocity(f, x, 0.0, method=method, solver=solver, **_tw(method))

    args = tuple(a.requires_grad_(True) for a in (c0, r0, w0))
    # fast_mode: checks a random projection of the Jacobian (the full one costs ~13 s per case here)
    assert torch.autograd.gradcheck(fn, args, eps=1e-6, atol=1e-6, rtol=1e-5, fast_mode=True)


def test_curvature_default_is_prioritised():
    assert ts.METHODS["curvature"]().levels == ({"curvature": 1.0}, {"total": 1.0})
    assert ts.METHODS["curvature"](total_weight=DEFAULT_TOTAL_WEIGHT).levels == (
        {"curvature": 1.0, "total": DEFAULT_TOTAL_WEIGHT},)
    assert ts.METHODS["paper"]().levels == ({"curvature": 1.0, "total": 1.0},)


@pytest.mark.parametrize("dim", [2, 3])
def test_zero_points_through_the_torch_func_paths(dim):
    # torch.func.vmap cannot map an empty batch: a plain callable (autodiff jet), projection through
    # vmap(grad), the finite-step solver's derivatives and a FlowMapField's autodiff velocity jet all failed
    # with "IndexError: select(): index 0 out of range" on zero points, while blob fields returned (0, D).
    x = torch.zeros(0, dim, dtype=torch.float64, requires_grad=True)
    sphere = lambda p, t: 1.0 - (p * p).sum(-1) + t  # noqa: E731
    rotate = (lambda p, t: torch.stack([-p[..., 1], p[..., 0]] + [torch.zeros_like(p[..., 0])] * (dim - 2), -1))
    flow = ts.FlowMapField(ts.BlobField(torch.zeros(1, dim, dtype=torch.float64), radii=0.6), rotate,
                           bounds=([-1.5] * dim, [1.5] * dim))
    blob = ts.BlobField(torch.zeros(1, dim, dtype=torch.float64), radii=0.6)
    for field in (sphere, flow, blob):
        for method in ("normal", "total", "curvature", "paper"):
            v = ts.surface_velocity(field, x, 0.1, method=method)
            assert v.shape == (0, dim) and v.dtype == torch.float64
        assert ts.surface_velocity(field, x, 0.1, solver="finite_step", dt=0.01).shape == (0, dim)
        j = ts.jet(field, x, 0.1)
        assert j.normal.shape == (0, dim) and j.f.shape == (0,)
        y = ts.project(field, x, 0.1)
        assert y.shape == (0, dim) and y.dtype == torch.float64
        (y.sum() + j.normal.sum()).backward()
        assert x.grad is not None and x.grad.shape == (0, dim)
        x.grad = None
    assert ts.surface_velocity(flow, x, 0.1, method="material").shape == (0, dim)
