"""float32 end to end for the per-point methods: outputs follow the points' dtype and device, forward and
backward agree with float64 to float32 accuracy at well-conditioned points."""
from __future__ import annotations

import pytest
import torch

import torchsurf as ts
from torchsurf.scenes import blob_cluster, zero_set_points

METHODS = ("normal", "total", "curvature")


def _scene(dtype, learnable=False):
    base = blob_cluster(3)
    vel = torch.tensor([[0.3, 0.0, 0.1], [-0.2, 0.4, 0.0], [0.0, -0.3, 0.2]], dtype=torch.float64)
    f64 = ts.BlobField(base.centers, base.radii, base.weights, threshold=base.threshold, velocities=vel)
    x = zero_set_points(f64, 0.0, 200, base.centers[0])
    field = ts.BlobField(base.centers.to(dtype), base.radii.to(dtype), base.weights.to(dtype),
                         threshold=base.threshold, velocities=vel.to(dtype), learnable=learnable)
    return field, x.to(dtype)


def _well_conditioned(method, x64, field64):
    """Points where the float64 system is far from the rank rule's threshold (float32 can resolve them)."""
    _, info = ts.surface_velocity(field64, x64, 0.1, method=method, return_info=True)
    if method == "normal":
        return info["valid"]
    return info["valid"] & (info["rcond"] > 1e-2)


@pytest.mark.parametrize("backend", ["blob", "autodiff"])
@pytest.mark.parametrize("method", METHODS)
def test_float32_forward(method, backend):
    f32, x32 = _scene(torch.float32)
    f64, x64 = _scene(torch.float64)
    v32 = ts.surface_velocity(f32, x32, 0.1, method=method, backend=backend)
    assert v32.dtype == torch.float32 and v32.device == x32.device and torch.isfinite(v32).all()
    v64 = ts.surface_velocity(f64, x32.double(), 0.1, method=method, backend=backend)
    good = _well_conditioned(method, x32.double(), f64)
    assert good.sum() >= 40  # (curvature: ~70 of the 200 points have rcond > 1e-2 in this scene)
    # Speeds are O(0.3): float32 (eps 1.2e-7) through third derivatives and a k ≤ 2 solve loses ~3 digits.
    err = (v32.double() - v64).norm(dim=-1)[good]
    assert err.max() <= 1e-3 * v64.norm(dim=-1).max()


@pytest.mark.parametrize("method", METHODS)
def test_float32_backward(method):
    f32, x32 = _scene(torch.float32, learnable=True)
    f64, _ = _scene(torch.float64, learnable=True)
    x64 = x32.double()
    good = _well_conditioned(method, x64, f64)
    w = good.to(torch.float64)[:, None]
    g = []
    for f, x in ((f32, x32), (f64, x64)):
        v = ts.surface_velocity(f, x, 0.1, method=method)
        loss = (v * w.to(v.dtype)).square().sum()
        g.append(torch.autograd.grad(loss, [f.velocities, f.centers]))
    for a, b in zip(*g):
        assert a.dtype == torch.float32 and torch.isfinite(a).all()
        assert (a.double() - b).abs().max() <= 2e-3 * b.abs().max()


@pytest.mark.parametrize("method", METHODS)
def test_float32_points_on_float64_field(method):
    """Outputs follow the points, not the field."""
    f64, x64 = _scene(torch.float64)
    v = ts.surface_velocity(f64, x64.float(), 0.1, method=method)
    assert v.dtype == torch.float32
    with ts.checks(False):
        assert ts.surface_velocity(f64, x64.float(), 0.1, method=method).dtype == torch.float32
    assert ts.project(f64, x64.float(), 0.1).dtype == torch.float32


def test_float32_tracker_trajectory_follows_vertices():
    field = ts.BlobField(torch.zeros(1, 3, dtype=torch.float64), radii=1.0,
                         velocities=torch.tensor([[0.2, 0.0, 0.0]], dtype=torch.float64))
    v, f = ts.icosphere(1, radius=0.4542, dtype=torch.float32)
    traj = ts.SurfaceTracker(field, method="curvature", fairing_iterations=1, check_surface=None)(v, f, 0.0, 0.1, 2)
    assert traj.dtype == torch.float32 and torch.isfinite(traj).all()
