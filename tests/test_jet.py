"""torchsurf.jet against the independent NumPy oracle (tests/oracle), analytic spheres and circles,
float32, points outside the support, gradcheck, and SurfaceJet indexing.

Relative error: ``|a − b| / max(|b|, floor)`` elementwise with ``b`` the oracle, ``floor = 1e-4 ·
max|b|`` over the compared array (so entries smaller than 1e-4 of their array's scale are held to an
absolute error of 1e-14 of that scale). Tolerance 1e-10 in float64. Run this file as a script
(``python tests/test_jet.py``) to print the measured maxima, with and without the floor.
"""
from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings, strategies as st
from torch.autograd import gradcheck
from torch.func import functional_call

from torchsurf import BlobField, KeyframedBlobField, RigidMotion, SurfaceJet, jet

from helpers import (DTYPE, max_rel_err, near_zero_set_points, oracle_jet, random_blob_cluster,
                     zero_set_points)

D64 = dict(dtype=DTYPE)
RTOL = 1e-10
FLOOR = 1e-4
SETTINGS = dict(max_examples=20, deadline=None, derandomize=True)
#: "auto" is the field's own backend (BlobField declares a closed-form one), "autodiff" the generic one.
BACKENDS = ("auto", "autodiff")


@pytest.fixture(params=BACKENDS)
def backend(request):
    return request.param


def jet_pairs(j: SurfaceJet):
    """The jet's quantities under the oracle's names."""
    p = dict(f=j.f, grad=j.grad, hess=j.hess, third=j.third, f_t=j.f_t, grad_t=j.grad_t, hess_t=j.hess_t)
    for c, name in enumerate(j.curvature_names):
        p[name] = j.curvature[:, c]
        p["grad_" + name] = j.curvature_grad[:, c]
        p[name + "_t"] = j.curvature_t[:, c]
    return p


def oracle_errors(field, x, t, floor=FLOOR, backend="auto"):
    """Max relative error of every jet quantity against the oracle: ``{name: err}``."""
    j = jet(field, x, t, backend=backend)
    assert bool(j.valid.all())
    o = oracle_jet(field, x, t)
    return {k: max_rel_err(v, o[k], max(floor * float(np.abs(o[k]).max()), 1e-300)) for k, v in jet_pairs(j).items()}


def assert_matches_oracle(field, x, t, rtol=RTOL, backends=BACKENDS):
    for backend in backends:
        errs = oracle_errors(field, x, t, backend=backend)
        bad = {k: e for k, e in errs.items() if not e < rtol}
        assert not bad, f"backend {backend!r}: max rel errors over {rtol:.0e}: {bad}"


# ============================================================================== torch vs NumPy oracle
@settings(**SETTINGS)
@given(seed=st.integers(0, 2 ** 31 - 1), dim=st.sampled_from([2, 3]), num=st.integers(1, 5),
       t=st.floats(-0.3, 0.3), offset=st.sampled_from([0.0, 0.02, 0.1]))
def test_blob_jet_matches_oracle(seed, dim, num, t, offset):
    """Random asymmetric moving clusters, points on and near the zero set at time t."""
    field = random_blob_cluster(dim, num, seed=seed, moving=True)
    x = near_zero_set_points(field, t, 16, seed, offset=offset) if offset else zero_set_points(field, t, 16, seed)
    if offset == 0.0:  # f is ~1e-16 on the surface: compare it absolutely instead
        j = jet(field, x, t)
        assert float(j.f.abs().max()) < 1e-14
        x = x + 1e-3 * j.normal
    assert_matches_oracle(field, x, t)


@pytest.mark.parametrize("dim", [2, 3])
def test_blob_jet_matches_oracle_random_points(dim):
    """Points anywhere inside the supports (not only near the surface), several particle counts.

    The curvature rows lose accuracy like 1/|∇f| towards critical points, in both implementations
    (measured: grad_K 1.5e-10 at |∇f| ≈ 0.02, 3e-11 at 0.1, 1e-12 above 1), so points keep |∇f| > 0.1.
    """
    rng = np.random.default_rng(dim)
    for seed in range(3):
        field = random_blob_cluster(dim, 2 + seed, seed=100 + seed)
        x = torch.tensor(rng.uniform(-0.9, 0.9, (200, dim)), **D64)
        j = jet(field, x, 0.1)
        x = x[j.valid & (j.grad_norm > 0.1)]
        assert len(x) > 50
        assert_matches_oracle(field, x, 0.1)


@pytest.mark.parametrize("dim", [2, 3])
def test_keyframed_jet_matches_oracle(dim):
    """The oracle's time derivatives need only the instantaneous particle velocities."""
    rng = np.random.default_rng(7 + dim)
    times = torch.tensor([0.0, 0.4, 1.0], **D64)
    centers = torch.tensor(rng.uniform(-0.25, 0.25, (3, 3, dim)), **D64)
    field = KeyframedBlobField(times, centers, radii=torch.tensor([1.0, 1.1, 0.9], **D64))
    for t in (0.0, 0.25, 0.4, 0.77):
        x = near_zero_set_points(field, t, 24, seed=dim, offset=0.05)
        assert_matches_oracle(field, x, t)


@pytest.mark.parametrize("dim", [2, 3])
def test_rigid_translation_jet_matches_oracle(dim):
    """RigidMotion with ω = 0 is the oracle's cluster moving with velocity u."""
    g = random_blob_cluster(dim, 3, seed=20 + dim, moving=False)
    u = torch.tensor([0.4, -0.3, 0.2][:dim], **D64)
    field = RigidMotion(g, angular_velocity=torch.zeros(3, **D64) if dim == 3 else 0.0, linear_velocity=u)
    t = 0.35
    x = near_zero_set_points(field, t, 24, seed=dim, center=u * t, offset=0.05)
    j = jet(field, x, t)
    ref = BlobField(g.centers + u * t, g.radii, g.weights, velocities=u.expand(3, dim).clone())
    o = oracle_jet(ref, x, 0.0)
    for k, v in jet_pairs(j).items():
        assert max_rel_err(v, o[k], FLOOR * float(np.abs(o[k]).max())) < RTOL, k
    # and the same moving cluster through BlobField's own backend(s)
    assert_matches_oracle(ref, x, 0.0)


@pytest.mark.parametrize("dim", [2, 3])
def test_rigid_motion_carries_curvature(dim):
    """Curvature invariance (eq 7/8) is exact for rigid motion: C_t + ∇C·v = 0 at the material velocity."""
    g = random_blob_cluster(dim, 4, seed=30 + dim, moving=False)
    w = torch.tensor([0.3, -1.2, 0.8], **D64) if dim == 3 else torch.tensor(1.3, **D64)
    field = RigidMotion(g, angular_velocity=w, linear_velocity=torch.tensor([0.2, 0.1, -0.3][:dim], **D64),
                        pivot=torch.tensor([0.1, -0.2, 0.05][:dim], **D64))
    t = 0.9
    x = field.material_position(zero_set_points(g, 0.0, 32, seed=dim), t)
    j = jet(field, x, t)
    v = field.material_velocity(x, t)
    res = j.curvature_t + (j.curvature_grad * v[:, None, :]).sum(-1)
    scale = j.curvature_t.abs() + (j.curvature_grad.abs() * v.abs()[:, None, :]).sum(-1)
    assert float((res.abs() / scale.clamp_min(FLOOR * float(scale.max()))).max()) < RTOL
    # ... and the curvature itself is the carried field's curvature at the start position
    X0 = zero_set_points(g, 0.0, 32, seed=dim)
    assert max_rel_err(j.curvature, jet(g, X0, 0.0).curvature, floor=1e-4) < RTOL


def test_batch_is_pointwise(backend):
    """vmap over points: the jet of a batch is the stack of the jets of single points."""
    field = random_blob_cluster(3, 3, seed=40)
    x = near_zero_set_points(field, 0.0, 5, seed=40)
    full = jet(field, x, 0.0, backend=backend)
    for i in range(5):
        one = jet(field, x[i:i + 1], 0.0, backend=backend)
        for k, v in jet_pairs(one).items():
            torch.testing.assert_close(v[0], jet_pairs(full)[k][i], rtol=1e-14, atol=1e-14)


# ================================================================================ analytic geometry
@pytest.mark.parametrize("dim", [2, 3])
def test_sphere_and_circle(dim, backend):
    """A lone blob: the level set through a point at distance r is a sphere (circle) of radius r:
    H = 1/r, K = 1/r², κ = 1/r, normal −r̂, ∇H = ∇κ = −r̂/r², ∇K = −2r̂/r³, and C_t = −∇C·v for a blob
    moving with velocity v."""
    rng = np.random.default_rng(50 + dim)
    c = torch.tensor(rng.uniform(-1, 1, (1, dim)), **D64)
    v = torch.tensor(rng.uniform(-1, 1, (1, dim)), **D64)
    sigma, t = 1.4, 0.3
    field = BlobField(c, radii=sigma, weights=1.2, velocities=v)
    dirs = torch.nn.functional.normalize(torch.randn(30, dim, **D64, generator=torch.Generator().manual_seed(dim)), dim=-1)
    r = torch.tensor(rng.uniform(0.1, 0.9, 30), **D64) * sigma
    x = c + v * t + r[:, None] * dirs
    j = jet(field, x, t, backend=backend)
    assert bool(j.valid.all())
    torch.testing.assert_close(j.normal, -dirs, rtol=0, atol=1e-14)
    if dim == 3:
        expect_c = torch.stack([1 / r ** 2, 1 / r], -1)
        expect_g = torch.stack([-2 * dirs / r[:, None] ** 3, -dirs / r[:, None] ** 2], 1)
        torch.testing.assert_close(j.mean_curvature, 1 / r, rtol=1e-12, atol=0)
        torch.testing.assert_close(j.gaussian_curvature, 1 / r ** 2, rtol=1e-12, atol=0)
    else:
        expect_c = (1 / r)[:, None]
        expect_g = (-dirs / r[:, None] ** 2)[:, None]
        torch.testing.assert_close(j.kappa, 1 / r, rtol=1e-12, atol=0)
    assert max_rel_err(j.curvature, expect_c, floor=1e-12) < RTOL
    assert max_rel_err(j.curvature_grad, expect_g, floor=FLOOR * float(expect_g.abs().max())) < RTOL
    assert max_rel_err(j.curvature_t, -(expect_g * v[:, None]).sum(-1), floor=FLOOR * 10) < RTOL


@pytest.mark.parametrize("dim", [2, 3])
def test_plain_function_sphere(dim):
    """The generic path with a plain callable (no ``dim``): f = R² − |x − c − v t|²."""
    c = torch.tensor([0.3, -0.2, 0.1][:dim], **D64)
    v = torch.tensor([0.5, 0.25, -1.0][:dim], **D64)

    def field(x, t):
        return 4.0 - ((x - c - v * t) ** 2).sum(-1)

    t = -0.4
    x = c + v * t + torch.tensor([[2.0, 0.0, 0.0][:dim], [0.0, -1.5, 0.0][:dim], [0.6, 0.8, 0.0][:dim]], **D64)
    j = jet(field, x, t)
    r = torch.linalg.vector_norm(x - c - v * t, dim=-1)
    torch.testing.assert_close(j.curvature[:, -1], 1 / r, rtol=1e-13, atol=0)
    torch.testing.assert_close(j.f_t, -(j.grad * v).sum(-1), rtol=1e-13, atol=1e-15)
    torch.testing.assert_close(j.third, torch.zeros_like(j.third), rtol=0, atol=0)


def test_docstring_example():
    field = BlobField(torch.zeros(1, 3, **D64), radii=1.0)
    j = jet(field, torch.tensor([[0.3, 0.0, 0.0]], **D64), 0.0)
    assert round(float(j.mean_curvature[0]), 6) == 3.333333


def test_derived_quantities_consistent():
    field = random_blob_cluster(3, 4, seed=60)
    x = near_zero_set_points(field, 0.1, 16, seed=60)
    j = jet(field, x, 0.1)
    torch.testing.assert_close(j.grad_norm, torch.linalg.vector_norm(j.grad, dim=-1), rtol=0, atol=0)
    torch.testing.assert_close(j.normal, j.grad / j.grad_norm[:, None], rtol=1e-15, atol=1e-15)
    torch.testing.assert_close(j.hess, j.hess.transpose(1, 2), rtol=0, atol=1e-13)
    for perm in [(0, 2, 1, 3), (0, 3, 2, 1), (0, 1, 3, 2)]:
        torch.testing.assert_close(j.third, j.third.permute(perm), rtol=0, atol=1e-12)
    assert j.curvature.shape == (16, 2) and j.curvature_grad.shape == (16, 2, 3) and j.curvature_t.shape == (16, 2)


# ============================================================================================ float32
@pytest.mark.parametrize("dim", [2, 3])
def test_float32(dim, backend):
    f64 = random_blob_cluster(dim, 4, seed=70 + dim)
    f32 = random_blob_cluster(dim, 4, seed=70 + dim, dtype=torch.float32)
    t = 0.2
    x64 = near_zero_set_points(f64, t, 32, seed=dim, offset=0.05)
    j = jet(f32, x64.float(), t, backend=backend)
    for name, value in jet_pairs(j).items():
        assert value.dtype == torch.float32, name
    assert j.normal.dtype == j.grad_norm.dtype == torch.float32 and bool(j.valid.all())
    # Against the float64 oracle at the float32-rounded inputs (floor 1e-3 of each array's scale);
    # the third-derivative rows lose the most (rounding in (1 − r²) and the chain through 1/|q|⁵).
    o = oracle_jet(f32.double(), x64.float().double(), t)
    for k, v in jet_pairs(j).items():
        assert max_rel_err(v, o[k], 1e-3 * float(np.abs(o[k]).max())) < 1e-3, k


def test_mixed_dtype_outputs_follow_x(backend):
    field = random_blob_cluster(3, 3, seed=72)  # float64 field
    x = near_zero_set_points(field, 0.0, 8, seed=72).float()
    j = jet(field, x, 0.0, backend=backend)
    for name, value in jet_pairs(j).items():
        assert value.dtype == torch.float32, name


# =============================================================================== outside the support
def test_outside_support_is_finite_and_invalid(dim, backend):
    field = random_blob_cluster(dim, 3, seed=80 + dim)
    far = torch.full((3, dim), 5.0, **D64) * torch.tensor([[1.0], [-1.0], [0.5]], **D64)
    near = near_zero_set_points(field, 0.0, 4, seed=dim)
    x = torch.cat([far, near]).requires_grad_()
    j = jet(field, x, 0.0, backend=backend)
    assert j.valid.tolist() == [False] * 3 + [True] * 4
    for name in ("f", "grad", "hess", "third", "f_t", "grad_t", "hess_t", "grad_norm", "normal",
                 "curvature", "curvature_grad", "curvature_t"):
        assert bool(torch.isfinite(getattr(j, name)).all()), name
    for name in ("grad", "normal", "curvature", "curvature_grad", "curvature_t", "grad_norm"):
        assert bool((getattr(j, name)[:3] == 0).all()), name
    torch.testing.assert_close(j.f[:3], torch.full((3,), -0.5, **D64))
    # the valid points are unaffected by the invalid ones
    sub = jet(field, near, 0.0, backend=backend)
    for k, v in jet_pairs(sub).items():
        torch.testing.assert_close(jet_pairs(j)[k][3:], v, rtol=0, atol=0)
    # backward through the safe stand-ins stays finite, and is zero at the invalid points
    (j.curvature.sum() + j.curvature_grad.sum() + j.normal.sum()).backward()
    assert bool(torch.isfinite(x.grad).all()) and bool((x.grad[:3] == 0).all())


def test_critical_point_is_invalid(backend):
    """The centre of a lone blob: ∇f = 0 inside the support."""
    field = BlobField(torch.zeros(1, 3, **D64), radii=1.0)
    j = jet(field, torch.zeros(1, 3, **D64), 0.0, backend=backend)
    assert not bool(j.valid[0]) and float(j.f[0]) == 0.5
    assert bool((j.curvature == 0).all()) and bool(torch.isfinite(j.hess).all())


# =========================================================================================== gradcheck
def curvature_outputs(j):
    return j.curvature, j.curvature_grad, j.curvature_t


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("dim", [2, 3])
def test_gradcheck_curvatures_wrt_x_and_t(dim, backend):
    field = random_blob_cluster(dim, 3, seed=90 + dim)
    x = near_zero_set_points(field, 0.1, 3, seed=dim, offset=0.05).requires_grad_()
    t = torch.tensor(0.1, **D64, requires_grad=True)
    # (fast_mode, a random projection of the Jacobian, for the slower generic backend)
    assert gradcheck(lambda x, t: curvature_outputs(jet(field, x, t, backend=backend)), (x, t),
                     fast_mode=backend == "autodiff")
    # the curvature gradient is the x-gradient of the curvature, and C_t its t-derivative
    j = jet(field, x, t, backend=backend)
    gx, gt = torch.autograd.grad(j.curvature[:, 0].sum(), (x, t))
    torch.testing.assert_close(gx, j.curvature_grad[:, 0].detach(), rtol=1e-12, atol=1e-12)
    torch.testing.assert_close(gt, j.curvature_t[:, 0].sum().detach(), rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("backend", BACKENDS)
@pytest.mark.parametrize("dim", [2, 3])
def test_gradcheck_curvatures_wrt_field_parameters(dim, backend):
    """gradcheck over the learnable field's own Parameters (gradcheck perturbs its inputs in place, so
    the numerical Jacobian sees the field change)."""
    field = random_blob_cluster(dim, 2, seed=95 + dim, learnable=True)
    assert set(n for n, _ in field.named_parameters()) == {"centers", "radii", "weights", "velocities"}
    x = near_zero_set_points(field, 0.1, 2, seed=dim, offset=0.05)
    params = tuple(field.parameters())

    def fn(*ps):
        assert all(a is b for a, b in zip(ps, field.parameters()))
        return curvature_outputs(jet(field, x, 0.1, backend=backend))

    assert gradcheck(fn, params, fast_mode=backend == "autodiff")
    # the same through torch.func.functional_call with detached copies of the parameters
    names = [n for n, _ in field.named_parameters()]
    copies = tuple(p.detach().clone().requires_grad_() for p in params)

    def fn_call(*ps):
        d = dict(zip(names, ps))
        return jet(lambda y, s: functional_call(field, d, (y, s)), x, 0.1).curvature

    assert gradcheck(fn_call, copies, fast_mode=True)
    # and plain backward fills the learnable field's .grad
    jet(field, x, 0.1, backend=backend).curvature_grad.sum().backward()
    assert all(p.grad is not None and bool(torch.isfinite(p.grad).all()) for p in field.parameters())


# ====================================================================================== SurfaceJet API
def test_surface_jet_getitem():
    field = random_blob_cluster(3, 3, seed=110)
    x = near_zero_set_points(field, 0.0, 6, seed=110)
    j = jet(field, x, 0.0)
    idx_cases = [slice(1, 4), torch.tensor([True, False, True, False, False, True]), torch.tensor([5, 0]), [2, 3]]
    for idx in idx_cases:
        sub = j[idx]
        assert isinstance(sub, SurfaceJet)
        ref = jet(field, x[idx], 0.0)
        for k, v in jet_pairs(sub).items():
            torch.testing.assert_close(v, jet_pairs(ref)[k], rtol=0, atol=0)
        assert torch.equal(sub.valid, ref.valid) and torch.equal(sub.normal, ref.normal)
    one = j[2]
    assert one.f.shape == () and one.grad.shape == (3,) and one.third.shape == (3, 3, 3)
    assert one.curvature.shape == (2,) and one.curvature_grad.shape == (2, 3)


def test_surface_jet_properties(dim):
    field = random_blob_cluster(dim, 3, seed=111)
    j = jet(field, near_zero_set_points(field, 0.0, 4, seed=111), 0.0)
    assert j.dim == dim
    if dim == 3:
        assert j.curvature_names == ("K", "H")
        assert torch.equal(j.gaussian_curvature, j.curvature[:, 0]) and torch.equal(j.mean_curvature, j.curvature[:, 1])
        with pytest.raises(AttributeError, match="kappa is defined for D=2"):
            j.kappa
    else:
        assert j.curvature_names == ("kappa",)
        assert torch.equal(j.kappa, j.curvature[:, 0])
        with pytest.raises(AttributeError, match="mean_curvature is defined for D=3"):
            j.mean_curvature
        with pytest.raises(AttributeError, match="gaussian_curvature"):
            j.gaussian_curvature


# ========================================================================================== bad inputs
@pytest.mark.parametrize("x, t, kwargs, err, match", [
    (torch.zeros(4, 2, **D64), 0.0, {}, ValueError, r"x must have shape \(N, 3\)"),
    (torch.zeros(4, 4, **D64), 0.0, {}, ValueError, "x must have shape"),
    (torch.zeros(3, **D64), 0.0, {}, ValueError, r"x must have shape \(N, D\)"),
    (torch.zeros(4, 3, dtype=torch.long), 0.0, {}, TypeError, "x must be a floating point"),
    ([[0.0, 0.0, 0.0]], 0.0, {}, TypeError, "x must be a torch.Tensor"),
    (torch.full((4, 3), float("nan"), **D64), 0.0, {}, ValueError, "x must be finite"),
    (torch.zeros(4, 3, **D64), float("inf"), {}, ValueError, "t must be finite"),
    (torch.zeros(4, 3, **D64), torch.zeros(2), {}, ValueError, "t must be a float or a 0-dim tensor"),
    (torch.zeros(4, 3, **D64), "0", {}, TypeError, "t must be"),
    (torch.zeros(4, 3, **D64), 0.0, dict(backend="nope"), ValueError, "unknown jet backend 'nope'"),
])
def test_jet_bad_inputs(x, t, kwargs, err, match):
    field = random_blob_cluster(3, 2, seed=0)
    with pytest.raises(err, match=match):
        jet(field, x, t, **kwargs)


# ================================================================================ measurement script
def measure(n_configs: int = 40):
    """Max relative errors torch vs oracle (float64) over random moving clusters, points within 0.05 of
    the zero set, per backend, with the test's floor and with no floor: ``{(backend, name, floor): err}``."""
    rng = np.random.default_rng(2024)
    worst = {}
    for i in range(n_configs):
        dim = (2, 3)[i % 2]
        seed, num, t = int(rng.integers(2 ** 31 - 1)), int(rng.integers(1, 6)), float(rng.uniform(-0.3, 0.3))
        field = random_blob_cluster(dim, num, seed=seed)
        x = near_zero_set_points(field, t, 32, seed, offset=0.05)
        for backend in BACKENDS:
            for floor in (FLOOR, 0.0):
                for k, e in oracle_errors(field, x, t, floor=floor, backend=backend).items():
                    key = (backend, k, floor)
                    worst[key] = max(worst.get(key, 0.0), e)
    return worst


if __name__ == "__main__":
    n = 40
    worst = measure(n)
    print(f"torch (float64) vs NumPy oracle, {n} random moving clusters (2D/3D, 1-5 blobs), 32 points each")
    names = list(dict.fromkeys(k for _, k, _ in worst))
    print(f"{'quantity':12s}" + "".join(f"{b + ' floor=1e-4max':>24s}{b + ' no floor':>20s}" for b in BACKENDS))
    for k in names + ["(all)"]:
        row = f"{k:12s}"
        for b in BACKENDS:
            for fl, w in ((FLOOR, 24), (0.0, 20)):
                v = worst[(b, k, fl)] if k != "(all)" else max(e for (bb, _, ff), e in worst.items() if bb == b and ff == fl)
                row += f"{v:{w}.2e}"
        print(row)


@pytest.mark.parametrize("dim", [2, 3])
def test_closed_form_curvature_partials_equal_forward_mode(dim):
    """The hand-derived ∂C/∂q, ∂C/∂M (used by every jet) equal forward-mode AD through ``curvatures``."""
    from torch.func import jvp

    from torchsurf.geometry.curvature import curvature_partials, curvatures

    g = torch.Generator().manual_seed(dim)
    q = torch.randn(50, dim, generator=g, dtype=torch.float64)
    M = torch.randn(50, dim, dim, generator=g, dtype=torch.float64)
    M = M + M.transpose(1, 2)
    dq = torch.randn(50, dim, generator=g, dtype=torch.float64)
    dM = torch.randn(50, dim, dim, generator=g, dtype=torch.float64)
    dM = dM + dM.transpose(1, 2)  # the partials are the symmetric ones
    C, dC_dq, dC_dM = curvature_partials(q, M)
    C_ref, tangent = jvp(curvatures, (q, M), (dq, dM))
    mine = torch.einsum("ncd,nd->nc", dC_dq, dq) + torch.einsum("ncij,nij->nc", dC_dM, dM)
    assert torch.allclose(C, C_ref, rtol=1e-13, atol=0)
    assert torch.allclose(mine, tangent, rtol=1e-11, atol=1e-11 * float(tangent.abs().max()))
