"""The closed-form "blob" jet backend and the uniform-grid neighbour search (issue 7).

Reference: the generic "autodiff" backend (torch.func) and the NumPy oracle ``tests/oracle/blob.py``.
"""
from __future__ import annotations

import resource

import numpy as np
import pytest
import torch

import torchsurf as ts

from torchsurf.fields import BlobField, KeyframedBlobField, blob_value
from torchsurf.geometry import JET_BACKENDS, jet, radius_candidates
from torchsurf.geometry import blob_jet
from torchsurf.geometry.jet import RAW_KEYS, _auto_backend
from oracle.blob import blob_jet as oracle_blob_jet

F64 = torch.float64


def _gen(seed: int) -> torch.Generator:
    return torch.Generator().manual_seed(seed)


def _moving_field(D: int, P: int, seed: int, learnable: bool = False, dtype=F64) -> BlobField:
    g = _gen(seed)
    centers = torch.rand(P, D, generator=g, dtype=F64) * 2.0
    radii = 0.4 + 0.5 * torch.rand(P, generator=g, dtype=F64)
    weights = 0.5 + torch.rand(P, generator=g, dtype=F64)
    vel = torch.randn(P, D, generator=g, dtype=F64)
    return BlobField(centers.to(dtype), radii=radii.to(dtype), weights=weights.to(dtype), velocities=vel.to(dtype),
                     threshold=0.3, learnable=learnable)


def _keyframed_field(D: int, P: int, seed: int, learnable: bool = False) -> KeyframedBlobField:
    g = _gen(seed)
    times = torch.tensor([0.0, 0.4, 1.0, 1.5], dtype=F64)
    centers = torch.rand(4, P, D, generator=g, dtype=F64) * 2.0
    radii = 0.5 + 0.4 * torch.rand(P, generator=g, dtype=F64)
    return KeyframedBlobField(times, centers, radii=radii, weights=1.0, threshold=0.3, learnable=learnable)


def _points(field, n: int, seed: int, t: float) -> torch.Tensor:
    """Points near particles (many in overlapping supports) plus points far outside every support."""
    g = _gen(seed)
    c, _ = field.particles(torch.tensor(t, dtype=F64))
    c = c.detach()
    D = c.shape[1]
    near = c[torch.randint(0, c.shape[0], (n,), generator=g)] + 0.5 * torch.randn(n, D, generator=g, dtype=F64)
    far = c.amax(0) + 3.0 + torch.rand(max(n // 10, 2), D, generator=g, dtype=F64)
    return torch.cat([near, far])


def _neighbour_counts(field, x, t) -> torch.Tensor:
    c, _ = field.particles(torch.tensor(t, dtype=x.dtype))
    return (torch.cdist(x, c.detach()) < field.radii.detach()).sum(1)


def _assert_raw_close(a, b, rtol=1e-10):
    for k in RAW_KEYS:
        assert a[k].shape == b[k].shape, k
        scale = float(b[k].abs().max()) + 1e-300
        torch.testing.assert_close(a[k], b[k], rtol=rtol, atol=rtol * scale, msg=lambda m: f"{k}: {m}")


@pytest.fixture(params=["dense", "grid"])
def path(request, monkeypatch):
    """Run a test through the dense all-particles path or the grid path (small chunks, so chunking runs too)."""
    if request.param == "dense":
        monkeypatch.setitem(blob_jet.OPTIONS, "dense_max_particles", 10**9)
    else:
        monkeypatch.setitem(blob_jet.OPTIONS, "dense_max_particles", 0)
        monkeypatch.setitem(blob_jet.OPTIONS, "dense_max_pairs", 0)
        monkeypatch.setitem(blob_jet.OPTIONS, "chunk_pairs", 256)
    return request.param


@pytest.mark.parametrize("D", [2, 3])
def test_blob_backend_equals_autodiff_moving(D, path):
    field = _moving_field(D, P=30, seed=D)
    t = 0.37
    x = _points(field, 160, seed=10 + D, t=t)
    counts = _neighbour_counts(field, x, t)
    assert int((counts >= 2).sum()) > 30 and int((counts == 0).sum()) >= 16  # overlaps and empty space
    tt = torch.tensor(t, dtype=F64)
    got = JET_BACKENDS["blob"](field, x, tt)
    want = JET_BACKENDS["autodiff"](field, x, tt)
    _assert_raw_close(got, want)
    outside = counts == 0
    assert torch.all(got["f"][outside] == -field.threshold)
    for k in RAW_KEYS[1:]:
        assert torch.all(got[k][outside] == 0)


@pytest.mark.parametrize("D", [2, 3])
@pytest.mark.parametrize("t", [0.0, 0.4, 0.73, 1.5])  # keyframe times (segment switches), interior, end
def test_blob_backend_equals_autodiff_keyframed(D, t, path):
    field = _keyframed_field(D, P=12, seed=20 + D)
    x = _points(field, 80, seed=30 + D, t=t)
    tt = torch.tensor(t, dtype=F64)
    _assert_raw_close(JET_BACKENDS["blob"](field, x, tt), JET_BACKENDS["autodiff"](field, x, tt))


def test_keyframed_particle_velocity_is_time_derivative_of_position():
    field = _keyframed_field(3, P=5, seed=3)
    for t in (0.1, 0.4, 0.9, 1.2):
        tt = torch.tensor(t, dtype=F64)
        pos_t = torch.func.jacfwd(lambda s: field.particles(s)[0])(tt)
        torch.testing.assert_close(field.particles(tt)[1], pos_t, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("D", [2, 3])
def test_blob_backend_equals_numpy_oracle(D, path):
    field = _moving_field(D, P=25, seed=40 + D)
    t = -0.2
    x = _points(field, 200, seed=50 + D, t=t)
    c, v = field.particles(torch.tensor(t, dtype=F64))
    ref = oracle_blob_jet(x.numpy(), c.numpy(), v.numpy(), field.radii.numpy(), field.weights.numpy(), field.threshold)
    got = JET_BACKENDS["blob"](field, x, torch.tensor(t, dtype=F64))
    _assert_raw_close(got, {k: torch.from_numpy(np.ascontiguousarray(ref[k])) for k in RAW_KEYS})


def test_auto_backend_and_surface_jet():
    field3, kf = _moving_field(3, P=10, seed=5), _keyframed_field(3, P=6, seed=6)
    assert _auto_backend(field3) == "blob" and _auto_backend(kf) == "blob"
    for field in (field3, kf):
        x = _points(field, 100, seed=7, t=0.5)
        a, b = jet(field, x, 0.5), jet(field, x, 0.5, backend="autodiff")
        assert torch.equal(a.valid, b.valid)
        for name in ("curvature", "curvature_grad", "curvature_t", "normal"):
            ref = getattr(b, name)
            torch.testing.assert_close(getattr(a, name), ref, rtol=1e-9, atol=1e-9 * float(ref.abs().max()))


def test_blob_backend_rejects_other_fields():
    with pytest.raises(TypeError, match="BlobField"):
        jet(lambda x, t: (x * x).sum(-1) - 1.0, torch.zeros(2, 3, dtype=F64), 0.0, backend="blob")


# ------------------------------------------------------------------------------------------ gradients
def _raw_cat(field, x, t):
    d = JET_BACKENDS["blob"](field, x, t)
    return torch.cat([d[k].reshape(-1) for k in RAW_KEYS])


def test_gradcheck_blob_params_and_x(path):
    g = _gen(60)
    P, D = 4, 3
    centers = (torch.rand(P, D, generator=g, dtype=F64) * 0.6).requires_grad_()
    radii = (0.7 + 0.3 * torch.rand(P, generator=g, dtype=F64)).requires_grad_()
    weights = (0.5 + torch.rand(P, generator=g, dtype=F64)).requires_grad_()
    vel = torch.randn(P, D, generator=g, dtype=F64).requires_grad_()
    x = (0.3 + 0.3 * torch.rand(5, D, generator=g, dtype=F64)).requires_grad_()
    t = torch.tensor(0.1, dtype=F64, requires_grad=True)

    def fn(x, t, centers, radii, weights, vel):
        field = BlobField(centers, radii=radii, weights=weights, velocities=vel)
        return _raw_cat(field, x, t)

    assert torch.autograd.gradcheck(fn, (x, t, centers, radii, weights, vel), fast_mode=True)


def test_gradcheck_keyframed(path):
    g = _gen(61)
    times = torch.tensor([0.0, 0.5, 1.0], dtype=F64)
    kc = (torch.rand(3, 3, 2, generator=g, dtype=F64) * 0.5).requires_grad_()
    kv = torch.randn(3, 3, 2, generator=g, dtype=F64).requires_grad_()
    x = (0.2 + 0.3 * torch.rand(4, 2, generator=g, dtype=F64)).requires_grad_()
    t = torch.tensor(0.7, dtype=F64, requires_grad=True)

    def fn(x, t, kc, kv):
        return _raw_cat(KeyframedBlobField(times, kc, velocities=kv, radii=0.9), x, t)

    assert torch.autograd.gradcheck(fn, (x, t, kc, kv), fast_mode=True)


@pytest.mark.parametrize("make", [_moving_field, _keyframed_field])
def test_parameter_gradients_match_autodiff(make, path):
    """A loss through jet(): the learnable parameters get the same gradients from both backends."""
    field = make(3, P=8, seed=70, learnable=True)
    x = _points(field, 60, seed=71, t=0.3).requires_grad_()
    grads = []
    for backend in ("blob", "autodiff"):
        j = jet(field, x, 0.3, backend=backend)
        loss = (j.curvature_t ** 2).sum() + (j.curvature_grad ** 2).sum() + j.f.square().sum()
        params = [p for p in field.parameters()] + [x]
        grads.append(torch.autograd.grad(loss, params))
    assert len(grads[0]) >= 3
    for a, b in zip(*grads):
        torch.testing.assert_close(a, b, rtol=1e-8, atol=1e-8 * float(b.abs().max() + 1e-300))


# -------------------------------------------------------------------------------------- float32, size
def test_float32(path):
    f64 = _moving_field(3, P=30, seed=80)
    f32 = _moving_field(3, P=30, seed=80, dtype=torch.float32)
    x = _points(f64, 300, seed=81, t=0.2)
    got = JET_BACKENDS["blob"](f32, x.float(), torch.tensor(0.2))
    want = JET_BACKENDS["blob"](f64, x, torch.tensor(0.2, dtype=F64))
    for k in RAW_KEYS:
        assert got[k].dtype == torch.float32
        scale = float(want[k].abs().max())
        torch.testing.assert_close(got[k].double(), want[k], rtol=1e-4, atol=1e-4 * scale)
    j = jet(f32, x.float(), 0.2)
    assert j.curvature.dtype == torch.float32 and bool(j.valid.any())


def test_large_particle_count_stays_sparse():
    """20k particles, 5k points: the grid path runs without an N×P allocation (N×P×D doubles = 2.4 GB)."""
    g = _gen(90)
    P, N = 20000, 5000
    side = 0.5 * P ** (1 / 3)  # 0.5 σ spacing, σ = 1: ~34 particles per support
    centers = torch.rand(P, 3, generator=g, dtype=F64) * side
    field = BlobField(centers, radii=1.0, velocities=torch.randn(P, 3, generator=g, dtype=F64))
    x = torch.rand(N, 3, generator=g, dtype=F64) * side
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss  # KiB on Linux
    d = JET_BACKENDS["blob"](field, x, torch.tensor(0.0, dtype=F64))
    grown_mib = (resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss0) / 1024
    assert grown_mib < 600, grown_mib
    assert all(bool(torch.isfinite(d[k]).all()) for k in RAW_KEYS)
    sub = x[:50]
    torch.testing.assert_close(d["f"][:50], blob_value(sub, centers, field.radii, field.weights, field.threshold),
                               rtol=1e-12, atol=1e-12)


# ------------------------------------------------------------------------------------ neighbour search
def _as_sets(idx, mask):
    return [set(r[m].tolist()) for r, m in zip(idx, mask)]


@pytest.mark.parametrize("D", [2, 3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_radius_candidates_equal_brute_force(D, seed):
    g = _gen(100 + seed)
    P = 400
    centers = torch.rand(P, D, generator=g, dtype=F64) * 4.0
    centers[:20] = centers[20:40]  # duplicated centres
    radius = 0.1 + 0.5 * torch.rand(P, generator=g, dtype=F64)
    x = torch.cat([torch.rand(300, D, generator=g, dtype=F64) * 6.0 - 1.0,
                   torch.full((3, D), 1e6, dtype=F64), centers[:5]])  # far away, on a centre
    idx, mask = radius_candidates(x, centers, radius)
    brute = torch.cdist(x, centers) < radius
    assert idx.dtype == torch.long and mask.dtype == torch.bool and idx.shape == mask.shape
    assert idx.shape[1] == int(brute.sum(1).max())
    assert _as_sets(idx, mask) == [set(torch.nonzero(r).flatten().tolist()) for r in brute]
    # neighbours first and in increasing index, padding idx 0
    assert torch.equal(mask, torch.arange(idx.shape[1]) < mask.sum(1, keepdim=True))
    assert bool((idx[~mask] == 0).all())
    assert bool((idx[:, 1:] > idx[:, :-1])[mask[:, 1:]].all())
    # one scalar radius
    idx1, mask1 = radius_candidates(x, centers, 0.3)
    assert _as_sets(idx1, mask1) == [set(torch.nonzero(r).flatten().tolist()) for r in torch.cdist(x, centers) < 0.3]


@pytest.mark.parametrize("D", [2, 3])
@pytest.mark.parametrize("subdivisions", [2, 3])
def test_uniform_grid_subdivisions_give_the_same_lists(D, subdivisions):
    from torchsurf.geometry.neighbors import UniformGrid

    g = _gen(200 + D)
    centers = torch.rand(300, D, generator=g, dtype=F64) * 3.0
    radius = 0.1 + 0.4 * torch.rand(300, generator=g, dtype=F64)
    x = torch.cat([torch.rand(200, D, generator=g, dtype=F64) * 5.0 - 1.0, torch.full((2, D), 1e6, dtype=F64)])
    ref = UniformGrid(centers, radius).query(x)
    out = UniformGrid(centers, radius, subdivisions=subdivisions).query(x)
    assert torch.equal(ref[0], out[0]) and torch.equal(ref[1], out[1])
    brute = torch.cdist(x, centers) < radius
    assert _as_sets(*out) == [set(torch.nonzero(r).flatten().tolist()) for r in brute]
    with pytest.raises(ValueError, match="subdivisions"):
        UniformGrid(centers, radius, subdivisions=0)


def test_radius_candidates_sparse_grid_and_edge_cases():
    # particles spread over a huge box: the sorted-key (binary search) path instead of a dense cell table
    g = _gen(7)
    centers = torch.rand(300, 3, generator=g, dtype=F64) * 1e4
    x = centers[:50] + 0.1 * torch.randn(50, 3, generator=g, dtype=F64)
    idx, mask = radius_candidates(x, centers, 1.0)
    brute = torch.cdist(x, centers) < 1.0
    assert _as_sets(idx, mask) == [set(torch.nonzero(r).flatten().tolist()) for r in brute]
    # nobody in reach
    idx, mask = radius_candidates(torch.full((4, 2), 50.0), torch.zeros(3, 2), 1.0)
    assert idx.shape == (4, 0) and mask.shape == (4, 0)
    # no points
    idx, mask = radius_candidates(torch.zeros(0, 3), torch.zeros(3, 3), 1.0)
    assert idx.shape == (0, 0)
    with pytest.raises(ValueError):
        radius_candidates(torch.zeros(2, 3), torch.zeros(3, 3), torch.tensor([1.0, 0.0, 1.0]))
    with pytest.raises(ValueError):
        radius_candidates(torch.zeros(2, 3), torch.zeros(3, 2), 1.0)


@pytest.mark.parametrize("dim", [2, 3])
def test_rigid_motion_of_blobs_uses_blob_backend(dim):
    """A RigidMotion of a (moving) BlobField is the same kernels at moved centres: the closed-form backend
    must equal the torch.func jet of RigidMotion.forward."""
    from torchsurf.testing import blob_cluster, cluster_inside, random_rigid_motion, zero_set_points

    g = torch.Generator().manual_seed(dim)
    b = blob_cluster(dim)
    moving = ts.BlobField(b.centers, b.radii, b.weights, threshold=b.threshold,
                          velocities=0.3 * torch.randn(3, dim, generator=g, dtype=torch.float64))
    field = random_rigid_motion(moving, 2, dim)
    assert field.jet_backend == "blob"
    x = zero_set_points(field, 0.7, 40, cluster_inside(field, 0.7))
    x = torch.cat([x, x[:5] * 1.1, torch.full((1, dim), 9.0, dtype=torch.float64)])  # off the surface, outside
    ja, jb = ts.jet(field, x, 0.7, backend="autodiff"), ts.jet(field, x, 0.7)
    for k in ("f", "grad", "hess", "third", "f_t", "grad_t", "hess_t", "curvature", "curvature_grad", "curvature_t"):
        a, b_ = getattr(ja, k), getattr(jb, k)
        assert torch.allclose(b_, a, rtol=1e-10, atol=1e-10 * float(a.abs().max())), k
    assert torch.equal(ja.valid, jb.valid)
    plain = ts.RigidMotion(lambda y, t: moving(y, t), field.angular_velocity, field.linear_velocity, field.pivot)
    assert plain.jet_backend is None and not hasattr(plain, "radii")
