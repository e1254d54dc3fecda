"""Integrators and SurfaceTracker (torchsurf.tracking): physics, gradients, options, errors."""
import math

import pytest
import torch

from torchsurf import BlobField, RigidMotion
from torchsurf.fairing import LaplacianFairing, SpringFairing
from torchsurf.mesh import MeshTopology, from_field
from torchsurf.tracking import INTEGRATORS, SurfaceTracker, register_integrator
from torchsurf.velocity import surface_velocity

F64 = torch.float64


def cluster(radius_scale=1.2, spread=0.35):
    """Asymmetric three-blob cluster (different radii and weights)."""
    c = spread * torch.tensor([[1.0, 0, 0], [-0.45, 0.85, 0.1], [-0.35, -0.8, -0.15]], dtype=F64)
    return BlobField(c, radii=radius_scale * torch.tensor([1.0, 0.9, 0.8], dtype=F64),
                     weights=torch.tensor([1.0, 0.9, 1.1], dtype=F64))


@pytest.fixture(scope="module")
def translating():
    u = torch.tensor([0.7, -0.2, 0.1], dtype=F64)
    field = RigidMotion(BlobField(torch.zeros(1, 3, dtype=F64), radii=1.0), torch.zeros(3, dtype=F64), linear_velocity=u)
    v, f = from_field(field, 0.0, resolution=10)
    return field, v, f


@pytest.fixture(scope="module")
def rotating():
    field = RigidMotion(cluster(), torch.tensor([0.1, 0.2, 1.0], dtype=F64))
    v, f = from_field(field, 0.0, resolution=10)
    return field, v, f


# ----------------------------------------------------------------------------------------------- integrators
def test_integrator_registry_and_order():
    assert {"euler", "rk2", "rk4"} <= set(INTEGRATORS)
    x0 = torch.ones(1, 2, dtype=F64)
    exact = math.exp(-1.0)

    def err(name, n):
        x = x0
        for k in range(n):
            x = INTEGRATORS[name](lambda y, t: -y, x, k / n, 1.0 / n)
        return abs(float(x[0, 0]) - exact)

    for name, order in (("euler", 1), ("rk2", 2), ("rk4", 4)):
        rate = math.log2(err(name, 10) / err(name, 20))
        assert abs(rate - order) < 0.3, (name, rate)


def test_register_custom_integrator(translating):
    field, v, f = translating

    @register_integrator("test_euler_copy")
    def step(velocity, x, t, dt):
        return x + dt * velocity(x, t)

    try:
        a = SurfaceTracker(field, method="total", integrator="test_euler_copy", fairing_iterations=0, progress=False)(v, f, 0, 0.1, 1)
        b = SurfaceTracker(field, method="total", integrator="euler", fairing_iterations=0, progress=False)(v, f, 0, 0.1, 1)
        assert torch.equal(a, b)
    finally:
        INTEGRATORS.pop("test_euler_copy")


# ----------------------------------------------------------------------------------------------- physics
def test_translation_total_is_material(translating):
    field, v, f = translating
    traj = SurfaceTracker(field, method="total", fairing_iterations=0, integrator="rk4", progress=False)(v, f, 0.0, 0.5, 3)
    assert traj.shape == (4, v.shape[0], 3) and traj.dtype == F64
    for k, t in enumerate(torch.linspace(0, 0.5, 4).tolist()):
        assert float((traj[k] - field.material_position(v, t)).norm(dim=1).max()) < 1e-6  # measured ~3e-16
    assert float(field(traj[-1], 0.5).abs().max()) < 1e-10


def test_translation_normal_lags(translating):
    field, v, f = translating
    traj = SurfaceTracker(field, method="normal", fairing_iterations=0, progress=False)(v, f, 0.0, 0.5, 3)
    err = (traj[-1] - field.material_position(v, 0.5)).norm(dim=1)
    assert float(err.max()) > 0.1  # vertices with normal ⟂ motion are left behind (Fig 3)
    assert float(field(traj[-1], 0.5).abs().max()) < 1e-8  # but they stay on the surface


def test_rotation_curvature_beats_normal(rotating):
    field, v, f = rotating
    diag = float((v.max(0).values - v.min(0).values).norm())
    _, info = surface_velocity(field, v, 0.0, method="curvature", total_weight=0.0, return_info=True)
    det = info["determined"]
    assert 0.2 < float(det.double().mean()) < 1.0
    errs = {}
    for method in ("normal", "curvature"):
        tracker = SurfaceTracker(field, method=method, fairing_iterations=0, progress=False, total_weight=0.0)
        traj = tracker(v, f, 0.0, 0.2, 2)
        errs[method] = (traj[-1] - field.material_position(v, 0.2)).norm(dim=1) / diag
    # measured: mean 0.0087 vs 0.049; on determined vertices 4e-8 vs 0.043
    assert float(errs["curvature"].mean()) < 0.3 * float(errs["normal"].mean())
    assert float(errs["curvature"][det].max()) < 1e-5 < 1e-2 < float(errs["normal"][det].mean())


def test_translation_2d():
    field = BlobField(torch.tensor([[0.0, 0.0], [0.3, 0.1]], dtype=F64), radii=1.0,
                      velocities=torch.tensor([[0.5, 0.2], [0.5, 0.2]], dtype=F64))
    v, s = from_field(field, 0.0, resolution=12)
    traj = SurfaceTracker(field, method="total", fairing_iterations=0, progress=False)(v, s, 0.0, 0.4, 2)
    shift = torch.tensor([0.2, 0.08], dtype=F64)
    assert float((traj[-1] - (v + shift)).norm(dim=1).max()) < 1e-6


# ----------------------------------------------------------------------------------------------- gradients
def test_gradients_reach_angular_velocity():
    blob = cluster()
    w = torch.tensor([0.1, 0.2, 1.0], dtype=F64, requires_grad=True)
    v, f = from_field(RigidMotion(blob, w.detach()), 0.0, resolution=8)

    def loss(wv):
        tracker = SurfaceTracker(RigidMotion(blob, wv), method="curvature", fairing_iterations=2, progress=False,
                                 total_weight=0.0)
        x = tracker(v, f, 0.0, 0.2, 2)[-1]
        return (x * x).sum() + x[:, 0].sum()

    (g,) = torch.autograd.grad(loss(w), w)
    assert torch.isfinite(g).all() and float(g.abs().max()) > 1e-3
    eps = 1e-5
    with torch.no_grad():
        fd = (loss(w.detach() + torch.tensor([0, 0, eps], dtype=F64))
              - loss(w.detach() - torch.tensor([0, 0, eps], dtype=F64))) / (2 * eps)
    assert float(g[2]) == pytest.approx(float(fd), rel=1e-4, abs=1e-6)


# ----------------------------------------------------------------------------------------------- options
def test_attributes_callback_and_fairing_options(rotating):
    field, v, f = rotating
    colors = torch.rand(v.shape[0], 3)
    calls = []
    tracker = SurfaceTracker(field, method="curvature", fairing_iterations=2, integrator="rk2", total_weight=0.0,
                             callback=lambda k, t, x: calls.append((k, t, x.shape)), progress=True)
    assert isinstance(tracker.fairing, SpringFairing)
    traj, attrs = tracker(v, MeshTopology(f, vertices=v), 0.0, 0.1, 2, attributes=colors)
    assert traj.shape == (3,) + tuple(v.shape) and attrs is colors
    assert [(k, round(t, 12)) for k, t, _ in calls] == [(1, 0.05), (2, 0.1)]
    assert torch.equal(traj[0], v)
    assert SurfaceTracker(field, fairing_iterations=0).fairing is None
    lap = LaplacianFairing(iterations=1)
    assert SurfaceTracker(field, fairing=lap).fairing is lap
    out = SurfaceTracker(field, method="normal", fairing=lap, integrator="euler", progress=False)(v, f, 0.0, 0.1, 1)
    assert float(field(out[-1], 0.1).abs().max()) < 1e-8


def test_anchor_determined_reduces_fairing_drift(rotating):
    field, v, f = rotating
    diag = float((v.max(0).values - v.min(0).values).norm())
    errs = []
    for anchor in (False, True):
        traj = SurfaceTracker(field, method="curvature", fairing_iterations=5, total_weight=0.0, progress=False,
                              anchor_determined=anchor)(v, f, 0.0, 0.2, 2)
        errs.append(float((traj[-1] - field.material_position(v, 0.2)).norm(dim=1).mean()) / diag)
    assert errs[1] < errs[0]


@pytest.mark.parametrize("kwargs, match", [
    (dict(method="nope"), "method"),
    (dict(integrator="rk3"), "integrator"),
    (dict(fairing_iterations=-1), "fairing_iterations"),
    (dict(projection_iterations=-2), "projection_iterations"),
])
def test_bad_construction(translating, kwargs, match):
    field, v, f = translating
    with pytest.raises(ValueError, match=match):
        SurfaceTracker(field, **kwargs)


def test_bad_call(translating):
    field, v, f = translating
    tracker = SurfaceTracker(field, method="total", fairing_iterations=0, progress=False)
    with pytest.raises(ValueError, match="steps"):
        tracker(v, f, 0.0, 1.0, 0)
    with pytest.raises(ValueError, match="attributes"):
        tracker(v, f, 0.0, 1.0, 1, attributes=torch.zeros(3, 3))
    with pytest.raises(ValueError, match="finite"):
        tracker(v, f, 0.0, float("inf"), 1)
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        tracker(v[:, :2], f, 0.0, 1.0, 1)
    with pytest.raises(ValueError, match="degenerate"):
        tracker(v, torch.tensor([[0, 0, 1]]), 0.0, 1.0, 1)
    with pytest.raises(TypeError, match="callable"):
        SurfaceTracker(field, fairing=3)


def test_float32_smoke_and_top_level_exports():
    import torchsurf

    for name in ("MeshTopology", "from_field", "icosphere", "project", "SpringFairing", "LaplacianFairing",
                 "spring_fairing", "laplacian_fairing", "SurfaceTracker", "INTEGRATORS", "save_mesh", "load_mesh"):
        assert hasattr(torchsurf, name) and name in torchsurf.__all__
    field = BlobField(torch.zeros(1, 3), radii=1.0, velocities=torch.tensor([[1.0, 0.0, 0.0]]))
    v, f = torchsurf.from_field(field, 0.0, resolution=8)
    assert v.dtype == torch.float32
    traj = torchsurf.SurfaceTracker(field, method="total", fairing_iterations=1, progress=False)(v, f, 0.0, 0.1, 1)
    assert traj.dtype == torch.float32 and torch.isfinite(traj).all()
    assert float(field(traj[-1], 0.1).abs().max()) < 1e-5
