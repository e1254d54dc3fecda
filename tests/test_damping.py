"""Damped least squares (``damping=μ`` for ``"total"`` and ``"curvature"``; torchsurf.velocity.damping).

The damping rows ``√μ · a = 0`` join the method's first level: off (μ = 0) the methods are bit for bit as
before; on, the solution is ``(AᵀA + μI)⁻¹ Aᵀb`` (checked against NumPy's lstsq of the stacked rows), its
tangential speed is at most ``|b| / (2√μ)`` even where the rows are singular, it tends to the normal
velocity as μ grows, it is smooth where the rank rule switches, and ``determined`` still reports the
method's own rows.
"""
import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, given, settings, strategies as st

import torchsurf as ts
from torchsurf import scenes
from oracle.prioritised import linear_rows
from oracle.velocity import _velocity, velocity_context
from helpers import oracle_jet

F64 = torch.float64


def moving_cluster(dim, seed=1, n=120, dtype=F64):
    """A dense cluster whose blobs move independently (a deforming surface: no method is exact)."""
    base = scenes.dense_cluster(dim, n_blobs=5, seed=seed, dtype=dtype)
    vel = 0.4 * torch.randn(base.num_particles, dim, generator=torch.Generator().manual_seed(seed + 1), dtype=F64)
    field = ts.BlobField(base.centers, base.radii, base.weights, threshold=base.threshold, velocities=vel.to(dtype))
    x = scenes.zero_set_points(field, 0.0, n, base.centers.mean(0), seed=seed + 2)
    return field, x


def neck_mesh(dtype=F64):
    """Two overlapping blobs and the vertices and faces of their zero set: at the neck a principal curvature
    passes through zero, so the Total-Velocity rows are (nearly) singular there."""
    blob = ts.BlobField(torch.tensor([[0.0, 0, 0], [0.6, 0.1, 0]], dtype=dtype), radii=torch.tensor([1.0, 0.8], dtype=dtype))
    v, f = ts.mesh.from_field(blob, 0.0, resolution=12)
    return blob, v.to(dtype), f


def neck_scene(dtype=F64):
    """The two blobs of :func:`neck_mesh` under a translation ``u``: ``(field, vertices, u)``."""
    blob, x, _ = neck_mesh(dtype)
    u = torch.tensor([1.0, 0.3, 0.0], dtype=dtype)
    return ts.RigidMotion(blob, torch.zeros(3, dtype=dtype), linear_velocity=u), x, u


def rows(field, x, method, **options):
    """``A (N, m, k)``, ``b (N, m)``, ``w (m,)`` of the method's first level, as the library assembles them."""
    j = ts.jet(field, x, 0.0)
    frame = ts.velocity.surface_frame(j)
    levels = ts.velocity.METHODS[method](**options).levels
    system = ts.velocity.assemble(j, frame, levels).subset(levels[0])
    return system.A, system.b, system.w


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("method,options", [("total", {}), ("curvature", {}), ("curvature", {"total_weight": 0.5})])
def test_zero_damping_is_the_method_bit_for_bit(dim, method, options):
    field, x = moving_cluster(dim)
    v, info = ts.surface_velocity(field, x, 0.0, method=method, return_info=True, **options)
    v0, info0 = ts.surface_velocity(field, x, 0.0, method=method, return_info=True, damping=0.0, **options)
    assert torch.equal(v, v0)
    assert torch.equal(info["determined"], info0["determined"])
    assert ts.velocity.METHODS[method](damping=0.0, **options) == ts.velocity.METHODS[method](**options)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("mu", [1e-3, 0.3, 10.0])
@pytest.mark.parametrize("method,total_weight", [("total", None), ("curvature", None), ("curvature", 0.5)])
def test_agrees_with_numpy_oracle(dim, mu, method, total_weight):
    """NumPy's lstsq of the oracle's rows stacked over ``√μ I`` (the prioritised curvature method's first
    level has full rank with damping, so its Total-Velocity level decides nothing)."""
    field, x = moving_cluster(dim)
    jet = oracle_jet(field, x, 0.0)
    tw = 1.0 if total_weight is None else total_weight
    ctx = velocity_context(jet, dim, method)
    A, b = linear_rows(ctx, dim, method, total_weight=tw)  # curvature: its rows, then √tw × the TV rows
    if method == "curvature" and total_weight is None:
        C = 2 if dim == 3 else 1
        A, b = A[:, :C], b[:, :C]
    k = dim - 1
    a = np.stack([np.linalg.lstsq(np.concatenate([A[i], np.sqrt(mu) * np.eye(k)]),
                                  np.concatenate([b[i], np.zeros(k)]), rcond=None)[0] for i in range(A.shape[0])])
    ref = _velocity(ctx, a)
    opts = {} if total_weight is None else {"total_weight": total_weight}
    v = ts.surface_velocity(field, x, 0.0, method=method, damping=mu, **opts).numpy()
    scale = np.linalg.norm(ref, axis=-1).max()
    assert np.abs(v - ref).max() < 1e-9 * scale, np.abs(v - ref).max() / scale


def test_bounded_where_the_rows_are_singular():
    """At the neck the undamped Total Velocity is not determined (a zero principal curvature); with damping
    the tangential speed obeys ``|a| ≤ |b| / (2√μ)`` everywhere, and is close to the exact translation where
    the rows are strong (``λ > 10 μ``: bias at most ``μ/(λ+μ)``; the rows' eigenvalues are below 1)."""
    field, x, u = neck_scene()
    v0, info0 = ts.surface_velocity(field, x, 0.0, method="total", return_info=True)
    lam = info0["eigenvalues"]
    assert lam[:, 0].min() < 1e-5  # the neck: nearly singular rows
    _, b, _ = rows(field, x, "total")
    for mu in (1e-3, 1e-2, 1.0):
        v, info = ts.surface_velocity(field, x, 0.0, method="total", damping=mu, return_info=True)
        frame = ts.velocity.surface_frame(ts.jet(field, x, 0.0, order=1))
        vt = v - (v * frame.normal).sum(-1, keepdim=True) * frame.normal  # the tangential part, |a|
        bound = b.norm(dim=-1) / (2 * mu ** 0.5)
        assert (vt.norm(dim=-1) <= bound * (1 + 1e-12) + 1e-15).all()
        strong = lam[:, 0] > 10 * mu
        assert strong.sum() > (10 if mu < 0.1 else -1)
        err = (v - u).norm(dim=-1)[strong]
        bias = (mu / (lam[:, 0] + mu))[strong]  # the largest relative bias along the weaker direction
        assert (err <= bias * u.norm() * (1 + 1e-9) + 1e-12).all()


@pytest.mark.parametrize("method", ["total", "curvature"])
def test_large_damping_tends_to_the_normal_velocity(method):
    field, x = moving_cluster(3)
    vn = ts.surface_velocity(field, x, 0.0, method="normal")
    d = [float((ts.surface_velocity(field, x, 0.0, method=method, damping=mu) - vn).norm(dim=-1).max())
         for mu in (1.0, 1e2, 1e4)]
    assert d[0] > d[1] > d[2]
    assert d[2] < 1e-2 * d[0]


@pytest.mark.parametrize("method", ["total", "curvature"])
def test_info_reports_the_methods_own_rows(method):
    field, x, _ = neck_scene()
    for tol in (None, 1e-5):  # 1e-5: the neck's rows fall below the threshold
        _, info0 = ts.surface_velocity(field, x, 0.0, method=method, return_info=True, tol=tol)
        _, info = ts.surface_velocity(field, x, 0.0, method=method, damping=0.5, return_info=True, tol=tol)
        for key in ("determined", "rank", "eigenvalues", "threshold"):
            assert torch.equal(info[key], info0[key]), key
    assert not info["determined"].all()  # still reported as not determined by the method's own rows


def test_gradcheck_through_the_rank_switch():
    """The rank rule switches a direction off at the neck (not differentiable there); damped, the velocity is
    a smooth function of the points through it."""
    field, x, _ = neck_scene()
    _, info = ts.surface_velocity(field, x, 0.0, method="total", return_info=True)
    order = info["eigenvalues"][:, 0].argsort()
    pts = torch.cat([x[order[:2]], x[order[-1:]]]).clone().requires_grad_(True)
    assert torch.autograd.gradcheck(lambda y: ts.surface_velocity(field, y, 0.0, method="total", damping=0.1),
                                    (pts,), eps=1e-6, atol=1e-5, rtol=1e-4)


def test_gradient_reaches_the_field_parameters():
    field, x = moving_cluster(3, n=20)
    vel = field.velocities.clone().requires_grad_(True)
    moved = ts.BlobField(field.centers, field.radii, field.weights, threshold=field.threshold, velocities=vel)
    v = ts.surface_velocity(moved, x, 0.0, method="total", damping=0.3)
    v.square().sum().backward()
    assert vel.grad is not None and torch.isfinite(vel.grad).all() and vel.grad.abs().sum() > 0


def test_module_equals_function_and_tracker_passes_it():
    field, x, _ = neck_scene()
    est = ts.VelocityEstimator(method="total", damping=0.3)
    assert torch.equal(est(field, x, 0.0), ts.surface_velocity(field, x, 0.0, method="total", damping=0.3))
    assert "damping" in repr(est)
    _, v, f = neck_mesh()
    tracker = ts.SurfaceTracker(field, method="total", damping=0.3, fairing_iterations=0)
    traj = tracker(v, f, 0.0, 0.05, 2)
    assert traj.shape == (3,) + v.shape and torch.isfinite(traj).all()
    with pytest.raises(ValueError, match="damping"):
        ts.SurfaceTracker(field, method="total", damping=-1.0)


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_float32_follows_float64(dtype):
    field64, x64 = moving_cluster(3)
    field = ts.BlobField(field64.centers.to(dtype), field64.radii.to(dtype), field64.weights.to(dtype),
                         threshold=field64.threshold, velocities=field64.velocities.to(dtype))
    x = x64.to(dtype)  # the same points (in float32 a rounding off the zero set)
    v = ts.surface_velocity(field, x, 0.0, method="total", damping=0.3)
    ref = ts.surface_velocity(field64, x64, 0.0, method="total", damping=0.3)
    assert v.dtype == dtype and torch.isfinite(v).all()
    tol = 1e-3 if dtype == torch.float32 else 1e-12
    assert (v.double() - ref).norm(dim=-1).max() < tol * ref.norm(dim=-1).max()


def test_jet_order_and_options():
    assert ts.velocity.jet_order("total", damping=1.0) == 2
    assert ts.velocity.jet_order("curvature", damping=1.0) == 3
    assert "damping" in ts.velocity.valid_options("total") and "damping" in ts.velocity.valid_options("curvature")
    assert ts.velocity.ROW_GROUP_JET_ORDERS["damping"] == 1


@pytest.mark.parametrize("bad", [-1.0, float("inf"), float("nan")])
def test_bad_damping_raises(bad):
    field, x, _ = neck_scene()
    with pytest.raises(ValueError, match="damping"):
        ts.surface_velocity(field, x, 0.0, method="total", damping=bad)
    with pytest.raises(ValueError, match="damping"):
        ts.VelocityEstimator(method="curvature", damping=bad)


def test_methods_without_the_option_refuse_it():
    field, x, _ = neck_scene()
    with pytest.raises(TypeError, match="damping"):
        ts.surface_velocity(field, x, 0.0, method="normal", damping=0.5)


@settings(max_examples=15, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(seed=st.integers(0, 10_000), mu=st.floats(1e-3, 1e2))
def test_translation_bias_is_lambda_over_lambda_plus_mu(seed, mu):
    """Under a random translation the undamped Total Velocity is exact (``A a* = b``); damped, each eigen-
    direction of ``AᵀA`` keeps the fraction ``λ/(λ+μ)`` of ``a*`` — the documented bias, nothing else."""
    base = scenes.dense_cluster(3, n_blobs=4, seed=seed % 97)
    g = torch.Generator().manual_seed(seed)
    u = torch.randn(3, generator=g, dtype=F64)
    field = ts.RigidMotion(base, torch.zeros(3, dtype=F64), linear_velocity=u)
    x = scenes.zero_set_points(field, 0.0, 40, base.centers.mean(0), seed=seed)
    A, b, _ = rows(field, x, "total")
    Nm = A.transpose(-1, -2) @ A
    frame = ts.velocity.surface_frame(ts.jet(field, x, 0.0, order=1))
    a_star = (frame.tangents.transpose(-1, -2) @ u[:, None]).squeeze(-1)  # the exact translation's a
    expect = torch.linalg.solve(Nm + mu * torch.eye(2, dtype=F64), (Nm @ a_star[..., None]))[..., 0]
    v = ts.surface_velocity(field, x, 0.0, method="total", damping=mu)
    a = (frame.tangents.transpose(-1, -2) @ v[..., None]).squeeze(-1)
    assert (a - expect).abs().max() < 1e-9 * max(1.0, float(u.norm()))
