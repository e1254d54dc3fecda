"""Fields: BlobField (eq 12), KeyframedBlobField (C¹ Hermite keyframes), RigidMotion (exact material motion)."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from torch.autograd import gradcheck

import torchsurf
from torchsurf import BlobField, KeyframedBlobField, RigidMotion
from torchsurf.fields import blob_value, finite_difference_velocities, rotation_matrix

from helpers import DTYPE, fd_time, max_rel_err, random_blob_cluster, zero_set_points

D64 = dict(dtype=DTYPE)


# ============================================================================================ BlobField
class TestBlobField:
    @pytest.mark.parametrize("shape", [(7,), (2, 5), (1, 2, 3), ()])
    def test_output_shape(self, dim, shape):
        field = random_blob_cluster(dim, 3, seed=1)
        x = torch.randn(*shape, dim, **D64)
        out = field(x, 0.3)
        assert out.shape == shape

    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_dtype_follows_inputs(self, dim, dtype):
        field = random_blob_cluster(dim, 3, seed=1, dtype=dtype)
        assert field.centers.dtype == dtype and field.radii.dtype == dtype
        out = field(torch.zeros(4, dim, dtype=dtype), torch.tensor(0.2, dtype=dtype))
        assert out.dtype == dtype
        # .to() converts the stored tensors (they are registered buffers)
        other = torch.float64 if dtype == torch.float32 else torch.float32
        moved = field.to(other)
        assert moved.centers.dtype == other and moved(torch.zeros(4, dim, dtype=other), 0.0).dtype == other

    def test_scalar_radii_and_weights_are_broadcast(self):
        field = BlobField(torch.zeros(3, 2, **D64), radii=2.0, weights=torch.tensor(0.5, **D64))
        assert field.radii.shape == (3,) and bool((field.radii == 2.0).all())
        assert field.weights.shape == (3,) and bool((field.weights == 0.5).all())
        assert field.radii.dtype == DTYPE and field.num_particles == 3 and field.dim == 2

    def test_buffers_by_default(self):
        field = random_blob_cluster(3, 3, seed=2)
        assert list(field.parameters()) == []
        buffers = dict(field.named_buffers())
        assert set(buffers) == {"centers", "radii", "weights", "velocities"}
        assert not any(b.requires_grad for b in buffers.values())
        assert set(field.state_dict()) == {"centers", "radii", "weights", "velocities"}

    def test_static_field_has_no_velocity_buffer(self):
        field = random_blob_cluster(3, 3, seed=2, moving=False)
        assert field.velocities is None
        c, v = field.particles(1.5)
        assert torch.equal(c, field.centers) and bool((v == 0).all())

    def test_learnable_params(self):
        field = random_blob_cluster(3, 3, seed=2, learnable=True)
        names = dict(field.named_parameters())
        assert set(names) == {"centers", "radii", "weights", "velocities"}
        assert all(isinstance(p, torch.nn.Parameter) for p in names.values())
        assert dict(field.named_buffers()) == {}

    def test_gradients_reach_parameters(self, dim):
        field = random_blob_cluster(dim, 4, seed=3, learnable=True)
        x = zero_set_points(field, 0.2, 16, seed=3) + 0.01
        field(x, 0.2).pow(2).sum().backward()
        for name, p in field.named_parameters():
            assert p.grad is not None and bool(torch.isfinite(p.grad).all()), name
            assert float(p.grad.abs().sum()) > 0, name

    def test_gradcheck_wrt_parameters(self, dim):
        field = random_blob_cluster(dim, 3, seed=4)
        x = zero_set_points(field, 0.0, 6, seed=4)
        c, r, w, v = (field.centers.clone().requires_grad_(), field.radii.clone().requires_grad_(),
                      field.weights.clone().requires_grad_(), field.velocities.clone().requires_grad_())

        def fn(c, r, w, v, t):
            return BlobField(c, r, w, velocities=v)(x, t)

        t = torch.tensor(0.3, **D64, requires_grad=True)
        assert gradcheck(fn, (c, r, w, v, t))

    def test_eq12_value(self, dim):
        """f(x) = Σ wᵢ (1 − rᵢ²)³₊ − T, rᵢ = |x − cᵢ(t)|/σᵢ, cᵢ(t) = cᵢ + vᵢ t, written out per particle."""
        field = random_blob_cluster(dim, 5, seed=5, threshold=0.37)
        rng = np.random.default_rng(5)
        x = rng.uniform(-1.5, 1.5, (200, dim))
        t = 0.4
        c = field.centers.numpy() + field.velocities.numpy() * t
        ref = np.full(len(x), -0.37)
        for i in range(field.num_particles):
            r = np.linalg.norm(x - c[i], axis=-1) / float(field.radii[i])
            ref += np.where(r < 1, float(field.weights[i]) * (1 - r * r) ** 3, 0.0)
        out = field(torch.tensor(x), t).numpy()
        np.testing.assert_allclose(out, ref, rtol=0, atol=1e-14)
        np.testing.assert_allclose(blob_value(torch.tensor(x), torch.tensor(c), field.radii, field.weights, 0.37).numpy(),
                                   ref, rtol=0, atol=1e-14)

    def test_lone_blob_surface_radius(self):
        """A unit-weight blob of radius σ with T = 0.5 has its surface at r = σ √(1 − 0.5^(1/3))."""
        sigma = 1.3
        field = BlobField(torch.zeros(1, 3, **D64), radii=sigma)
        x = zero_set_points(field, 0.0, 20, seed=0, center=torch.zeros(3, **D64))
        r = torch.linalg.vector_norm(x, dim=-1)
        torch.testing.assert_close(r, torch.full_like(r, sigma * math.sqrt(1 - 0.5 ** (1 / 3))), rtol=1e-13, atol=0)
        assert float(field(torch.zeros(1, 3, **D64), 0.0)) == 0.5  # centre: w − T
        assert float(field(torch.tensor([[sigma * 1.01, 0, 0]], **D64), 0.0)) == -0.5  # outside support: −T

    def test_moving_particles(self, dim):
        field = random_blob_cluster(dim, 3, seed=6)
        t = 0.7
        c, v = field.particles(t)
        torch.testing.assert_close(c, field.centers + field.velocities * t, rtol=0, atol=0)
        assert torch.equal(v, field.velocities)
        static = BlobField(c, field.radii, field.weights)
        x = torch.randn(30, dim, **D64) * 0.5
        torch.testing.assert_close(field(x, t), static(x, 0.0), rtol=0, atol=1e-15)

    def test_time_as_tensor_gets_gradient(self):
        field = random_blob_cluster(3, 3, seed=6)
        x = zero_set_points(field, 0.0, 8, seed=6)
        t = torch.tensor(0.0, **D64, requires_grad=True)
        (g,) = torch.autograd.grad(field(x, t).sum(), t)
        fd = fd_time(lambda s: field(x, s).sum(), 0.0, 1e-5)
        assert abs(float(g) - float(fd)) < 1e-8 * max(abs(float(fd)), 1.0)

    # ----------------------------------------------------------------------------------- bad inputs
    @pytest.mark.parametrize("kwargs, err, match", [
        (dict(centers=torch.zeros(2, 4)), ValueError, "centers"),
        (dict(centers=torch.zeros(3)), ValueError, "centers"),
        (dict(centers=torch.zeros(0, 3)), ValueError, "centers"),
        (dict(centers=torch.zeros(2, 3, dtype=torch.long)), TypeError, "centers"),
        (dict(centers=[[0.0, 0.0, 0.0]]), TypeError, "centers"),
        (dict(centers=torch.tensor([[0.0, float("nan"), 0.0]])), ValueError, "centers"),
        (dict(radii=torch.ones(3)), ValueError, "radii"),
        (dict(radii=0.0), ValueError, "radii"),
        (dict(radii=torch.tensor([1.0, -1.0])), ValueError, "radii"),
        (dict(radii=torch.tensor([1.0, float("inf")])), ValueError, "radii"),
        (dict(radii=torch.tensor([1.0, float("nan")])), ValueError, "radii"),
        (dict(radii="big"), TypeError, "radii"),
        (dict(weights=torch.ones(1)), ValueError, "weights"),
        (dict(weights=torch.tensor([1.0, float("inf")])), ValueError, "weights"),
        (dict(velocities=torch.ones(3, 3)), ValueError, "velocities"),
        (dict(velocities=torch.ones(2, 2)), ValueError, "velocities"),
        (dict(velocities=torch.full((2, 3), float("nan"))), ValueError, "velocities"),
        (dict(velocities=np.ones((2, 3))), TypeError, "velocities"),
        (dict(threshold=float("nan")), ValueError, "threshold"),
        (dict(threshold="0.5"), ValueError, "threshold"),
    ])
    def test_bad_construction(self, kwargs, err, match):
        args = dict(centers=torch.zeros(2, 3), radii=1.0)
        args.update(kwargs)
        with pytest.raises(err, match=match):
            BlobField(**args)

    def test_bad_points(self):
        field = random_blob_cluster(3, 2, seed=0)
        with pytest.raises(ValueError, match=r"x must have shape \(\.\.\., 3\)"):
            field(torch.zeros(4, 2, **D64), 0.0)
        with pytest.raises(TypeError, match="t must be"):
            field(torch.zeros(4, 3, **D64), "0")


# =================================================================================== KeyframedBlobField
def keyframe_data(dim, K=4, P=3, seed=0, uneven=True):
    rng = np.random.default_rng(seed)
    steps = rng.uniform(0.3, 1.2, K - 1) if uneven else np.full(K - 1, 0.5)
    times = np.concatenate([[-0.4], -0.4 + np.cumsum(steps)])
    base = rng.uniform(-0.3, 0.3, (P, dim))
    centers = base + 0.2 * np.sin(times[:, None, None] * rng.uniform(0.5, 2.0, (1, P, dim)))
    return torch.tensor(times, **D64), torch.tensor(centers, **D64)


class TestKeyframedBlobField:
    def test_interpolates_keyframes(self, dim):
        times, centers = keyframe_data(dim, seed=1)
        vel = torch.randn(centers.shape, **D64, generator=torch.Generator().manual_seed(1))
        field = BlobField.from_keyframes(times, centers, velocities=vel, radii=1.1)
        assert isinstance(field, KeyframedBlobField) and field.dim == dim and field.num_particles == 3
        for k in range(len(times)):
            c, v = field.particles(times[k])
            torch.testing.assert_close(c, centers[k], rtol=0, atol=1e-14)
            torch.testing.assert_close(v, vel[k], rtol=0, atol=1e-13)

    def test_from_keyframes_equals_constructor(self):
        times, centers = keyframe_data(3, seed=2)
        a = BlobField.from_keyframes(times, centers, radii=0.9, weights=1.2, threshold=0.4)
        b = KeyframedBlobField(times, centers, radii=0.9, weights=1.2, threshold=0.4)
        x = torch.randn(10, 3, **D64) * 0.4
        for t in (times[0], 0.1, times[-1]):
            torch.testing.assert_close(a(x, t), b(x, t), rtol=0, atol=0)

    def test_c1_hermite(self, dim):
        """Position and velocity are continuous across interior keyframes; the acceleration may jump."""
        times, centers = keyframe_data(dim, seed=3)
        field = KeyframedBlobField(times, centers)
        eps = 1e-7
        for k in range(1, len(times) - 1):
            (cl, vl), (cr, vr) = field.particles(times[k] - eps), field.particles(times[k] + eps)
            assert float((cl - cr).abs().max()) < 10 * eps
            assert float((vl - vr).abs().max()) < 1e3 * eps  # |a| eps-scaled: C¹, not merely C⁰

    def test_reproduces_cubic_exactly(self, dim):
        """Cubic Hermite interpolation with exact keyframe velocities reproduces a cubic trajectory."""
        rng = np.random.default_rng(4)
        coef = rng.standard_normal((4, 2, dim))  # c(t) = Σ coef[m] t^m
        times = torch.tensor([0.0, 0.3, 1.1, 1.5], **D64)
        pos = lambda t: sum(coef[m] * t ** m for m in range(4))  # noqa: E731
        dpos = lambda t: sum(m * coef[m] * t ** (m - 1) for m in range(1, 4))  # noqa: E731
        centers = torch.tensor(np.stack([pos(float(t)) for t in times]), **D64)
        vel = torch.tensor(np.stack([dpos(float(t)) for t in times]), **D64)
        field = KeyframedBlobField(times, centers, velocities=vel)
        for t in np.linspace(0.0, 1.5, 17):
            c, v = field.particles(float(t))
            np.testing.assert_allclose(c.numpy(), pos(t), rtol=0, atol=1e-13)
            np.testing.assert_allclose(v.numpy(), dpos(t), rtol=0, atol=1e-12)

    def test_particle_velocity_is_time_derivative(self, dim):
        times, centers = keyframe_data(dim, seed=5)
        field = KeyframedBlobField(times, centers)
        for t in np.linspace(float(times[0]) + 1e-3, float(times[-1]) - 1e-3, 9):
            _, v = field.particles(float(t))
            fd = fd_time(lambda s: field.particles(s)[0], float(t), 1e-6)
            assert max_rel_err(v, fd, floor=1.0) < 1e-8

    def test_f_t_matches_central_difference(self, dim):
        times, centers = keyframe_data(dim, seed=6)
        field = KeyframedBlobField(times, centers, radii=1.0, weights=1.0)
        t = float(0.5 * (times[1] + times[2]))
        x = zero_set_points(field, t, 24, seed=6)
        j = torchsurf.jet(field, x, t)
        fd = fd_time(lambda s: field(x, s), t, 1e-5)
        # central difference: truncation h² f_ttt/6 ~ 1e-10, rounding eps/h ~ 1e-11; floor 1 (|f_t| ~ 1)
        assert max_rel_err(j.f_t, fd, floor=1.0) < 1e-8
        fd_g = fd_time(lambda s: torchsurf.jet(field, x, s).grad, t, 1e-5)
        assert max_rel_err(j.grad_t, fd_g, floor=1.0) < 1e-8

    def test_default_velocities_are_finite_differences(self):
        """Second-order non-uniform differences are exact for quadratic trajectories (K ≥ 3) and the
        K = 2 case is exact for linear ones."""
        rng = np.random.default_rng(7)
        a, b, c = rng.standard_normal((3, 2, 3))
        times = torch.tensor([0.0, 0.2, 0.9, 1.0, 1.7], **D64)
        T = times.numpy()[:, None, None]
        centers = torch.tensor(a + b * T + c * T ** 2, **D64)
        field = KeyframedBlobField(times, centers)
        torch.testing.assert_close(field.key_velocities, torch.tensor(b + 2 * c * T, **D64), rtol=0, atol=1e-12)
        torch.testing.assert_close(field.key_velocities, finite_difference_velocities(times, centers), rtol=0, atol=0)
        two = KeyframedBlobField(times[:2], torch.tensor(a + b * T[:2], **D64))
        torch.testing.assert_close(two.key_velocities, torch.tensor(np.broadcast_to(b, (2, 2, 3)).copy(), **D64),
                                   rtol=0, atol=1e-13)

    def test_learnable_keyframes(self):
        times, centers = keyframe_data(3, seed=8)
        field = KeyframedBlobField(times, centers, learnable=True)
        names = set(dict(field.named_parameters()))
        assert {"key_centers", "key_velocities", "radii", "weights"} <= names and "key_times" not in names
        x = zero_set_points(field, 0.1, 8, seed=8)
        torchsurf.jet(field, x, 0.1).curvature.sum().backward()
        assert field.key_centers.grad is not None and float(field.key_centers.grad.abs().sum()) > 0

    @pytest.mark.parametrize("t", [-0.41, 5.0])
    def test_time_outside_range(self, t):
        times, centers = keyframe_data(3, seed=9)
        field = KeyframedBlobField(times, centers)
        with pytest.raises(ValueError, match=r"t must lie in the keyframe range"):
            torchsurf.jet(field, torch.zeros(2, 3, **D64), t)
        with pytest.raises(ValueError, match=r"t must lie"):
            field.check_time(torch.tensor(t))
        torchsurf.jet(field, torch.zeros(2, 3, **D64), times[-1])  # the ends are inside

    @pytest.mark.parametrize("times, centers, velocities, match", [
        ([0.0, 1.0, 1.0], (3, 2, 3), None, "times must be strictly increasing"),
        ([0.0, 2.0, 1.0], (3, 2, 3), None, "times must be strictly increasing"),
        ([0.0, 1.0], (3, 2, 3), None, "times must have shape"),
        ([0.0, float("nan"), 1.0], (3, 2, 3), None, "times must be finite"),
        ([0.0], (1, 2, 3), None, "centers must have shape"),
        ([0.0, 1.0], (2, 3), None, "centers must have shape"),
        ([0.0, 1.0], (2, 2, 4), None, "centers must have shape"),
        ([0.0, 1.0], (2, 2, 3), (2, 2, 2), "velocities must have shape"),
        ([0.0, 1.0], (2, 2, 3), (2, 3, 3), "velocities must have shape"),
    ])
    def test_bad_inputs(self, times, centers, velocities, match):
        c = torch.zeros(centers, **D64)
        v = None if velocities is None else torch.zeros(velocities, **D64)
        with pytest.raises(ValueError, match=match):
            KeyframedBlobField(torch.tensor(times, **D64), c, velocities=v)

    def test_bad_values(self):
        times, centers = keyframe_data(3, seed=10)
        with pytest.raises(ValueError, match="centers must be finite"):
            KeyframedBlobField(times, centers * float("nan"))
        with pytest.raises(ValueError, match="velocities must be finite"):
            KeyframedBlobField(times, centers, velocities=centers * float("inf"))
        with pytest.raises(ValueError, match="radii must be positive"):
            KeyframedBlobField(times, centers, radii=-1.0)
        with pytest.raises(TypeError, match="times must be a torch.Tensor"):
            KeyframedBlobField([0.0, 1.0, 2.0, 3.0], centers)


# ========================================================================================= RigidMotion
def rigid_scene(dim, seed=0, with_translation=True):
    """A static asymmetric cluster carried by a rotation about a pivot plus a translation."""
    g = random_blob_cluster(dim, 4, seed=seed, moving=False)
    rng = np.random.default_rng(seed)
    w = torch.tensor(rng.uniform(-2, 2, 3) if dim == 3 else rng.uniform(0.5, 2.0), **D64)
    u = torch.tensor(rng.uniform(-0.5, 0.5, dim) if with_translation else np.zeros(dim), **D64)
    p = torch.tensor(rng.uniform(-0.5, 0.5, dim), **D64)
    return g, RigidMotion(g, angular_velocity=w, linear_velocity=u, pivot=p)


class TestRigidMotion:
    def test_docstring_example(self):
        blob = BlobField(torch.tensor([[1.0, 0.0, 0.0]]), radii=1.0)
        field = RigidMotion(blob, angular_velocity=torch.tensor([0.0, 0.0, 1.0]))
        x = torch.tensor([[0.0, 1.0, 0.0]])
        torch.testing.assert_close(field(x, torch.pi / 2), blob(torch.tensor([[1.0, 0.0, 0.0]])))

    def test_rotation_matrix(self, dim):
        _, field = rigid_scene(dim, seed=1)
        R = field.rotation(0.7, like=torch.zeros((), **D64))
        torch.testing.assert_close(R @ R.T, torch.eye(dim, **D64), rtol=0, atol=1e-14)
        assert abs(float(torch.linalg.det(R)) - 1) < 1e-14
        if dim == 2:
            a = float(field.angular_velocity) * 0.7
            torch.testing.assert_close(R, torch.tensor([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]], **D64))
        else:  # exp([θ]×) fixes the axis
            w = field.angular_velocity
            torch.testing.assert_close(R @ w, w, rtol=0, atol=1e-14)
        torch.testing.assert_close(rotation_matrix(torch.zeros(3, **D64), 3), torch.eye(3, **D64))

    def test_field_at_zero_is_carried_field(self, dim):
        g, field = rigid_scene(dim, seed=2)
        x = torch.randn(20, dim, **D64) * 0.6
        torch.testing.assert_close(field(x, 0.0), g(x, 0.0), rtol=0, atol=1e-15)

    @pytest.mark.parametrize("t", [0.3, -1.1, 2.5])
    def test_material_position_stays_on_zero_set(self, dim, t):
        g, field = rigid_scene(dim, seed=3)
        X0 = zero_set_points(g, 0.0, 32, seed=3)
        assert float(field(X0, 0.0).abs().max()) < 1e-14
        x = field.material_position(X0, t)
        assert float(field(x, t).abs().max()) < 1e-13
        torch.testing.assert_close(field.material_position(X0, 0.0), X0, rtol=0, atol=1e-15)
        # rigid: pairwise distances are kept
        dist = lambda y: torch.linalg.vector_norm(y[:, None] - y[None], dim=-1)  # noqa: E731
        torch.testing.assert_close(dist(x), dist(X0), rtol=0, atol=1e-14)

    def test_material_velocity_is_time_derivative_of_position(self, dim):
        _, field = rigid_scene(dim, seed=4)
        X0 = torch.randn(16, dim, **D64)
        t = 0.8
        v = field.material_velocity(field.material_position(X0, t), t)
        fd = fd_time(lambda s: field.material_position(X0, s), t, 1e-5)
        assert max_rel_err(v, fd, floor=1.0) < 1e-9  # h² |x'''|/6 ~ 1e-10 with |ω| ≤ 3.5

    def test_material_velocity_satisfies_level_set_equation(self, dim):
        """Eq 2, f_t + ∇f·v = 0, holds at every point (f is constant along material paths)."""
        g, field = rigid_scene(dim, seed=5)
        t = 0.6
        x = torch.cat([field.material_position(zero_set_points(g, 0.0, 20, seed=5), t),
                       torch.randn(20, dim, **D64) * 0.4])
        j = torchsurf.jet(field, x, t)
        v = field.material_velocity(x, t)
        res = j.f_t + (j.grad * v).sum(-1)
        scale = (j.f_t.abs() + (j.grad.abs() * v.abs()).sum(-1)).max()
        assert float(res.abs().max()) < 1e-13 * float(scale)

    def test_f_t_matches_central_difference(self, dim):
        g, field = rigid_scene(dim, seed=6)
        t = 0.4
        x = field.material_position(zero_set_points(g, 0.0, 20, seed=6), t) + 0.02
        j = torchsurf.jet(field, x, t)
        fd = fd_time(lambda s: field(x, s), t, 1e-5)
        assert max_rel_err(j.f_t, fd, floor=1.0) < 1e-8
        fd_h = fd_time(lambda s: torchsurf.jet(field, x, s).hess, t, 1e-5)
        assert max_rel_err(j.hess_t, fd_h, floor=10.0) < 1e-7  # |hess_t| up to ~1e2

    def test_translation_only_equals_moving_blobs(self, dim):
        """A pure translation u of a static cluster is the cluster whose particles move with velocity u."""
        g = random_blob_cluster(dim, 3, seed=7, moving=False)
        u = torch.tensor([0.3, -0.2, 0.5][:dim], **D64)
        w = torch.zeros(3, **D64) if dim == 3 else torch.tensor(0.0, **D64)
        field = RigidMotion(g, angular_velocity=w, linear_velocity=u)
        moving = BlobField(g.centers, g.radii, g.weights, velocities=u.expand(3, dim))
        x = torch.randn(30, dim, **D64) * 0.5
        for t in (0.0, 0.5, -1.0):
            torch.testing.assert_close(field(x, t), moving(x, t), rtol=0, atol=1e-15)

    def test_parameters_registered(self):
        g = random_blob_cluster(3, 2, seed=8, moving=False)
        w = torch.nn.Parameter(torch.tensor([0.0, 0.0, 1.0], **D64))
        field = RigidMotion(g, angular_velocity=w, linear_velocity=0.1)
        assert dict(field.named_parameters()) == {"angular_velocity": w}
        assert field.angular_velocity is w

    def test_plain_float_and_list_motion(self):
        g2 = random_blob_cluster(2, 2, seed=8, moving=False)
        f2 = RigidMotion(g2, angular_velocity=1.0, linear_velocity=0.5, pivot=[0.1, 0.2])
        assert f2.dim == 2
        x = torch.randn(5, 2, **D64)
        assert f2(x, 0.3).dtype == DTYPE and f2.material_velocity(x, 0.3).dtype == DTYPE
        f3 = RigidMotion(random_blob_cluster(3, 2, seed=8, moving=False), angular_velocity=[0.0, 0.0, 1.0])
        assert f3.dim == 3

    def test_plain_function_field(self):
        """Any callable f(x, t) can be carried; its dim comes from ω."""
        sphere = lambda x, t: 1.0 - ((x - torch.tensor([1.0, 0.0, 0.0], dtype=x.dtype)) ** 2).sum(-1)  # noqa: E731
        field = RigidMotion(sphere, angular_velocity=torch.tensor([0.0, 0.0, 1.0], **D64))
        assert field.dim == 3
        x = torch.tensor([[0.0, 1.0, 0.0]], **D64)
        torch.testing.assert_close(field(x, math.pi / 2), torch.ones(1, **D64), rtol=0, atol=1e-15)

    # --------------------------------------------------------------------------------- gradients
    def motion_tensors(self, dim, seed=9):
        rng = np.random.default_rng(seed)
        w = torch.tensor(rng.uniform(-1, 1, 3) if dim == 3 else rng.uniform(0.5, 1.5), **D64, requires_grad=True)
        u = torch.tensor(rng.uniform(-0.5, 0.5, dim), **D64, requires_grad=True)
        p = torch.tensor(rng.uniform(-0.3, 0.3, dim), **D64, requires_grad=True)
        return w, u, p

    def test_gradients_reach_caller_tensors(self, dim):
        g = random_blob_cluster(dim, 3, seed=9, moving=False)
        w, u, p = self.motion_tensors(dim)
        field = RigidMotion(g, angular_velocity=w, linear_velocity=u, pivot=p)
        assert field.angular_velocity is w and field.linear_velocity is u and field.pivot is p
        X0 = zero_set_points(g, 0.0, 12, seed=9)
        x = field.material_position(X0.detach(), 0.7).detach() + 0.02
        field(x, 0.7).pow(2).sum().backward()
        for name, a in (("w", w), ("u", u), ("p", p)):
            assert a.grad is not None and float(a.grad.abs().sum()) > 0, name

    def test_gradcheck_motion_through_field(self, dim):
        g = random_blob_cluster(dim, 3, seed=10, moving=False)
        w, u, p = self.motion_tensors(dim, seed=10)
        X0 = zero_set_points(g, 0.0, 6, seed=10)
        t = 0.5
        with torch.no_grad():
            x = RigidMotion(g, w, u, p).material_position(X0, t) + 0.03

        def fn(w, u, p):
            return RigidMotion(g, w, u, p)(x, t)

        assert gradcheck(fn, (w, u, p))

    def test_gradcheck_motion_through_jet(self, dim):
        """Reverse mode through torchsurf.jet (vmap of nested jacfwd) reaches ω, u and p."""
        g = random_blob_cluster(dim, 3, seed=11, moving=False)
        w, u, p = self.motion_tensors(dim, seed=11)
        X0 = zero_set_points(g, 0.0, 2, seed=11)
        t = 0.5
        with torch.no_grad():
            x = RigidMotion(g, w, u, p).material_position(X0, t) + 0.02

        def fn(w, u, p):
            j = torchsurf.jet(RigidMotion(g, w, u, p), x, t)
            return j.f_t, j.grad_t, j.curvature, j.curvature_t

        assert gradcheck(fn, (w, u, p))
        field = RigidMotion(g, w, u, p)
        torchsurf.jet(field, x, t).curvature_grad.sum().backward()
        assert all(a.grad is not None and bool(torch.isfinite(a.grad).all()) for a in (w, u, p))

    def test_material_velocity_gradients(self, dim):
        g = random_blob_cluster(dim, 2, seed=12, moving=False)
        w, u, p = self.motion_tensors(dim, seed=12)
        x = torch.randn(5, dim, **D64)
        assert gradcheck(lambda w, u, p: RigidMotion(g, w, u, p).material_velocity(x, 0.4), (w, u, p))
        assert gradcheck(lambda w, u, p: RigidMotion(g, w, u, p).material_position(x, 0.4), (w, u, p))

    # -------------------------------------------------------------------------------- bad inputs
    @pytest.mark.parametrize("dim_field, kwargs, err, match", [
        (3, dict(angular_velocity=1.0), ValueError, "angular_velocity"),
        (3, dict(angular_velocity=torch.zeros(2)), ValueError, "angular_velocity"),
        (3, dict(angular_velocity=[0.0, 1.0]), ValueError, "angular_velocity"),
        (2, dict(angular_velocity=torch.zeros(3)), ValueError, "angular_velocity"),
        (3, dict(angular_velocity=torch.tensor([0.0, 0.0, float("nan")])), ValueError, "angular_velocity"),
        (2, dict(angular_velocity=float("inf")), ValueError, "angular_velocity"),
        (3, dict(linear_velocity=torch.zeros(2)), ValueError, "linear_velocity"),
        (3, dict(linear_velocity=float("nan")), ValueError, "linear_velocity"),
        (3, dict(linear_velocity="fast"), TypeError, "linear_velocity"),
        (3, dict(pivot=torch.zeros(4)), ValueError, "pivot"),
        (3, dict(pivot=torch.tensor([0.0, float("inf"), 0.0])), ValueError, "pivot"),
    ])
    def test_bad_construction(self, dim_field, kwargs, err, match):
        g = random_blob_cluster(dim_field, 2, seed=0, moving=False)
        args = dict(angular_velocity=torch.zeros(3) if dim_field == 3 else 0.5)
        args.update(kwargs)
        with pytest.raises(err, match=match):
            RigidMotion(g, **args)

    def test_bad_field(self):
        with pytest.raises(TypeError, match="field must be callable"):
            RigidMotion(3.0, angular_velocity=torch.zeros(3))

    def test_bad_points(self):
        _, field = rigid_scene(3, seed=0)
        with pytest.raises(ValueError, match="X0 must have shape"):
            field.material_position(torch.zeros(4, 2, **D64), 0.0)
        with pytest.raises(ValueError, match="x must have shape"):
            field.material_velocity(torch.zeros(4, 2, **D64), 0.0)
        with pytest.raises(ValueError, match="x must have shape"):
            field(torch.zeros(4, 2, **D64), 0.0)
        with pytest.raises(TypeError, match="X0 must be a torch.Tensor"):
            field.material_position([[0.0, 0.0, 0.0]], 0.0)
        with pytest.raises(ValueError, match="x must be finite"):
            torchsurf.jet(field, torch.full((2, 3), float("inf"), **D64), 0.0)


# ============================================================================ shared test helpers
def test_float64_fixture(float64):
    assert torch.get_default_dtype() == torch.float64
    field = BlobField(torch.zeros(2, 3), radii=1.0)
    assert field.centers.dtype == torch.float64 and field(torch.zeros(1, 3), 0.0).dtype == torch.float64


def test_cluster_and_zero_set_helpers(blob_cluster, surface_points, dim):
    assert blob_cluster.dim == dim and blob_cluster.num_particles == 4 and blob_cluster.velocities is not None
    for t in (0.0, 0.25):
        x = surface_points(blob_cluster, t, 16, 3)
        assert x.shape == (16, dim) and x.dtype == DTYPE
        assert float(blob_cluster(x, t).abs().max()) < 1e-14
    # asymmetric: no mirror symmetry through the centroid
    c = blob_cluster.centers.mean(0)
    x = zero_set_points(blob_cluster, 0.0, 16, 4)
    assert float(blob_cluster(2 * c - x, 0.0).abs().max()) > 1e-3
    with pytest.raises(ValueError, match="center must be inside"):
        zero_set_points(blob_cluster, 0.0, 4, 0, center=torch.full((dim,), 9.0, **D64))


# ================================================================================ bounds (Field.bounds)
class TestBounds:
    def test_blob_bounds_hold_the_zero_set(self, dim):
        field = random_blob_cluster(dim, 4, seed=2, moving=True)
        for t in (0.0, 0.7):
            lo, hi = field.bounds(t)
            assert lo.shape == hi.shape == (dim,) and lo.dtype == DTYPE and not lo.requires_grad
            c, _ = field.particles(t)
            torch.testing.assert_close(lo, (c - field.radii[:, None]).min(0).values, rtol=0, atol=0)
            x = zero_set_points(field, t, 64, seed=5)
            assert bool(((x >= lo) & (x <= hi)).all())

    def test_learnable_bounds_are_detached(self):
        field = random_blob_cluster(3, 3, seed=1, learnable=True)
        lo, hi = field.bounds(0.2)
        assert not lo.requires_grad and not hi.requires_grad

    def test_keyframed_bounds_follow_the_particles(self, dim):
        times, centers = keyframe_data(dim, seed=4)
        field = KeyframedBlobField(times, centers, radii=0.8)
        t = float(times[1]) + 0.1
        lo, hi = field.bounds(t)
        c, _ = field.particles(t)
        torch.testing.assert_close(hi, (c + 0.8).max(0).values, rtol=0, atol=0)
        torch.testing.assert_close(lo, (c - 0.8).min(0).values, rtol=0, atol=0)

    def test_rigid_motion_delegates(self, dim):
        g, field = rigid_scene(dim, seed=3)
        for t in (0.0, 0.9):
            lo, hi = field.bounds(t)
            X0 = zero_set_points(g, t, 64, seed=6)  # g is static: its zero set at any t
            x = field.material_position(X0, t)
            assert bool(((x >= lo - 1e-12) & (x <= hi + 1e-12)).all())
        # a carried field without bounds: the rigid motion has none either, and from_field asks for a box
        plain = RigidMotion(lambda x, t: 0.25 - (x * x).sum(-1), torch.tensor([0.0, 0.0, 1.0], **D64))
        with pytest.raises(NotImplementedError, match="no bounds"):
            plain.bounds(0.0)
        with pytest.raises(ValueError, match="bounds"):
            torchsurf.from_field(plain, 0.0, resolution=6)

    def test_base_class_has_no_bounds(self):
        class Ball(torchsurf.fields.ImplicitField):
            dim = 3

            def forward(self, x, t):
                return 0.25 - (x * x).sum(-1)

        with pytest.raises(NotImplementedError, match="Ball does not implement bounds"):
            Ball().bounds(0.0)
        assert torchsurf.mesh.field_bounds(Ball()) is None


def test_from_keyframes_lives_in_keyframes_and_blob_does_not_import_it():
    import ast
    import inspect

    from torchsurf.fields import blob, from_keyframes, keyframes

    tree = ast.parse(inspect.getsource(blob))
    imported = {n.module for n in ast.walk(tree) if isinstance(n, ast.ImportFrom)}
    assert not any(m and m.endswith("keyframes") for m in imported), imported
    assert BlobField.from_keyframes is keyframes.from_keyframes is from_keyframes
    times, centers = keyframe_data(2, seed=3)
    assert isinstance(from_keyframes(times, centers), KeyframedBlobField)


# ============================================================================ field outputs at the jet
BAD_OUTPUTS = {
    "N1": (lambda x, t: (0.25 - (x * x).sum(-1))[:, None], ValueError, r"shape \(N,\) = \(1,\).*got \(1, 1\)"),
    "N3": (lambda x, t: 0.25 - x * x, ValueError, r"shape \(N,\) = \(1,\).*got \(1, 3\)"),
    "scalar": (lambda x, t: torch.tensor(0.5, dtype=x.dtype), ValueError, r"shape \(N,\) = \(1,\).*got \(\)"),
    "numpy": (lambda x, t: np.asarray(0.25 - (x.detach() ** 2).sum(-1)), TypeError,
              r"torch.Tensor of shape \(N,\).*numpy.ndarray"),
    "integer": (lambda x, t: (x > 0).sum(-1), TypeError, "floating point"),
}


@pytest.mark.parametrize("name", sorted(BAD_OUTPUTS))
def test_bad_field_output_raises_the_documented_error(name):
    bad, err, match = BAD_OUTPUTS[name]
    x = torch.tensor([[0.5, 0.0, 0.0], [0.0, 0.5, 0.0]], **D64)
    with pytest.raises(err, match=match):
        torchsurf.jet(bad, x, 0.0)
    with pytest.raises(err, match=match):
        torchsurf.surface_velocity(bad, x, 0.0, method="total")


def test_good_plain_field_passes_the_output_check():
    x = torch.tensor([[0.5, 0.0, 0.0], [0.0, 0.5, 0.0]], **D64)
    j = torchsurf.jet(lambda y, t: 0.25 - (y * y).sum(-1), x, 0.0)
    torch.testing.assert_close(j.grad, -2 * x)
