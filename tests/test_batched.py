"""Batches of scenes: ``torch.func.vmap`` over stacked ``BlobField`` states, and the native batched form
(``BlobField`` with ``(B, P, D)`` centres and a padding mask; ``surface_velocity`` of ``(B, N, D)`` points)."""
from __future__ import annotations

import pytest
import torch

import torchsurf as ts
from torchsurf.scenes import blob_cluster, zero_set_points

B = 8
METHODS = ("normal", "total", "curvature")


def _fields(n_points=40, dtype=torch.float64, seed=0, particles=None):
    g = torch.Generator().manual_seed(seed)
    fields, xs = [], []
    for b in range(B):
        base = blob_cluster(3)
        P = 3 if particles is None else particles[b]
        c = (base.centers + 0.05 * torch.randn(base.centers.shape, generator=g, dtype=torch.float64))[:P]
        vel = 0.3 * torch.randn(P, 3, generator=g, dtype=torch.float64)
        f = ts.BlobField(c.to(dtype), base.radii[:P].to(dtype), base.weights[:P].to(dtype), threshold=base.threshold,
                         velocities=vel.to(dtype))
        fields.append(f)
        xs.append(zero_set_points(f, 0.0, n_points, f.centers[0]).to(dtype))
    return fields, xs


class _Velocity(torch.nn.Module):
    def __init__(self, field, method, backend):
        super().__init__()
        self.field, self.method, self.backend = field, method, backend

    def forward(self, x):
        return ts.surface_velocity(self.field, x, 0.1, method=self.method, backend=self.backend)


@pytest.mark.parametrize("backend", ["blob", "autodiff"])
@pytest.mark.parametrize("method", METHODS)
def test_vmap_stack_module_state_matches_loop(method, backend):
    fields, xs = _fields()
    x = torch.stack(xs)
    loop = torch.stack([ts.surface_velocity(f, xi, 0.1, method=method, backend=backend) for f, xi in zip(fields, xs)])
    params, buffers = torch.func.stack_module_state(fields)
    model = _Velocity(fields[0], method, backend)
    state = {"field." + k: v for k, v in {**params, **buffers}.items()}
    with ts.checks(False):  # vmap needs the sync-free path (no value-dependent control flow)
        v = torch.func.vmap(lambda s, xi: torch.func.functional_call(model, s, (xi,)))(state, x)
    assert v.shape == (B, 40, 3) and v.dtype == torch.float64
    assert (v - loop).abs().max() <= 1e-12
    assert (loop.abs().amax((1, 2)) > 0.05).all()  # not a trivial (zero) comparison


def _batched_field(fields, P, learnable=False):
    """Pad each scene to P particles (far away, zero weight) and stack, with the padding mask."""
    c, r, w, v, m = [], [], [], [], []
    for f in fields:
        p = f.num_particles
        pad = P - p
        c.append(torch.cat([f.centers, torch.full((pad, 3), 50.0, dtype=f.centers.dtype)]))
        r.append(torch.cat([f.radii, torch.ones(pad, dtype=f.radii.dtype)]))
        w.append(torch.cat([f.weights, 7.0 * torch.ones(pad, dtype=f.weights.dtype)]))
        v.append(torch.cat([f.velocities, torch.ones(pad, 3, dtype=f.velocities.dtype)]))
        m.append(torch.arange(P) < p)
    return ts.BlobField(torch.stack(c), torch.stack(r), torch.stack(w), threshold=fields[0].threshold,
                        velocities=torch.stack(v), mask=torch.stack(m), learnable=learnable)


@pytest.mark.parametrize("backend", ["blob", "autodiff"])
@pytest.mark.parametrize("method", METHODS)
def test_native_batch_with_padding_matches_loop(method, backend):
    fields, xs = _fields(particles=[3, 2, 1, 3, 2, 3, 1, 2])
    bf = _batched_field(fields, 3)
    assert bf.batch_size == B and bf.num_particles == 3
    x = torch.stack(xs)
    v = ts.surface_velocity(bf, x, 0.1, method=method, backend=backend)
    loop = torch.stack([ts.surface_velocity(f, xi, 0.1, method=method, backend=backend) for f, xi in zip(fields, xs)])
    assert v.shape == x.shape
    assert (v - loop).abs().max() <= 1e-12
    # The field's own batched evaluation, and the bounds ignore the padding.
    vals = bf(x, 0.1)
    assert vals.shape == (B, 40)
    assert torch.allclose(vals, torch.stack([f(xi, 0.1) for f, xi in zip(fields, xs)]), atol=1e-14)
    assert bool((bf.bounds(0.0)[1] < 10).all())


def test_native_batch_padding_near_points_is_ignored():
    """Padding particles placed right at the points change nothing: the mask multiplies their weight by 0."""
    fields, xs = _fields(particles=[2] * B)
    x = torch.stack(xs)
    bf = _batched_field(fields, 3)
    near = bf.centers.detach().clone()
    near[:, 2] = x[:, 0]  # the padding slot sits on a surface point
    bf2 = ts.BlobField(near, bf.radii, bf.weights, threshold=bf.threshold, velocities=bf.velocities, mask=bf.mask)
    assert torch.equal(ts.surface_velocity(bf2, x, 0.0), ts.surface_velocity(bf, x, 0.0))


def test_native_batch_gradients_match_loop():
    fields, xs = _fields(n_points=20)
    bf = _batched_field(fields, 3, learnable=True)
    x = torch.stack(xs)
    loss = ts.surface_velocity(bf, x, 0.1).square().sum()
    gv, = torch.autograd.grad(loss, bf.velocities)
    for b, (f, xi) in enumerate(zip(fields, xs)):
        vel = f.velocities.clone().requires_grad_(True)
        fb = ts.BlobField(f.centers, f.radii, f.weights, threshold=f.threshold, velocities=vel)
        g, = torch.autograd.grad(ts.surface_velocity(fb, xi, 0.1).square().sum(), vel)
        assert torch.allclose(gv[b], g, atol=1e-12, rtol=1e-10)


def test_native_batch_info_and_errors():
    fields, xs = _fields(n_points=10)
    bf = _batched_field(fields, 3)
    x = torch.stack(xs)
    v, info = ts.surface_velocity(bf, x, 0.0, return_info=True)
    assert info["determined"].shape == (B, 10) and info["residuals"]["curvature"].shape == (B, 10, 2)
    with pytest.raises(ValueError, match="needs a batched field"):
        ts.surface_velocity(fields[0], x, 0.0)
    with pytest.raises(ValueError, match=r"\(B, N, D\)"):
        ts.surface_velocity(bf, x[:3], 0.0)
    bad = x.clone()
    bad[0, 0, 0] = float("nan")
    with pytest.raises(ValueError, match="x must be finite"):
        ts.surface_velocity(bf, bad, 0.0)
    with pytest.raises(TypeError, match="unknown option"):
        ts.surface_velocity(bf, x, 0.0, tolerance=1.0)
    with pytest.raises(ValueError, match="mask must be a bool tensor"):
        ts.BlobField(bf.centers, 1.0, mask=torch.ones(B, dtype=torch.bool))
    with pytest.raises(ValueError, match="one scene"):
        ts.jet(bf, x[0], 0.0, backend="blob")


@pytest.mark.parametrize("method", METHODS)
def test_native_batch_float32(method):
    fields, xs = _fields(n_points=20, dtype=torch.float32)
    bf = _batched_field(fields, 3)
    x = torch.stack(xs)
    v = ts.surface_velocity(bf, x, 0.1, method=method)
    assert v.dtype == torch.float32 and torch.isfinite(v).all()
    loop = torch.stack([ts.surface_velocity(f, xi, 0.1, method=method) for f, xi in zip(fields, xs)])
    assert (v - loop).abs().max() <= 1e-5


def test_training_over_a_batch_of_scenes():
    """Fit the particle velocities of 8 scenes (unequal particle counts, padded) to their surface velocities:
    one batched call per step; the loss falls, and the batched loss is the mean of the per-scene losses."""
    from torchsurf.learning import batched_velocity_loss, fit_particle_velocities

    fields, xs = _fields(n_points=30, particles=[3, 2, 3, 1, 2, 3, 3, 2])
    true = _batched_field(fields, 3)
    x = torch.stack(xs)
    target = ts.surface_velocity(true, x, 0.0, method="total")
    start = ts.BlobField(true.centers, true.radii, true.weights, threshold=true.threshold, mask=true.mask)
    loss0 = batched_velocity_loss(start, x, target, method="total")
    per_scene = [((ts.surface_velocity(f, xi, 0.0, method="total") * 0 - ti) ** 2).sum() / (ti ** 2).sum()
                 for f, xi, ti in zip(fields, xs, target)]
    assert torch.allclose(loss0, torch.stack(per_scene).mean(), rtol=1e-12)
    vel, hist = fit_particle_velocities(start, x, target, method="total", steps=60, lr=0.05)
    assert vel.shape == (B, 3, 3) and len(hist) == 60
    assert hist[-1] < 0.05 * hist[0]
    assert torch.equal(vel[~true.mask], torch.zeros_like(vel[~true.mask]))  # padding: no gradient, not moved


def test_vmap_with_checks_on_skips_only_the_unreadable_checks():
    """Under vmap the value checks cannot read values; they are skipped there (checks on or off)."""
    fields, xs = _fields(n_points=10)
    params, buffers = torch.func.stack_module_state(fields)
    model = _Velocity(fields[0], "curvature", "blob")
    state = {"field." + k: v for k, v in {**params, **buffers}.items()}
    v = torch.func.vmap(lambda s, xi: torch.func.functional_call(model, s, (xi,)))(state, torch.stack(xs))
    loop = torch.stack([ts.surface_velocity(f, xi, 0.1) for f, xi in zip(fields, xs)])
    assert (v - loop).abs().max() <= 1e-12


@pytest.mark.parametrize("method,solver,extra", [("isometric", None, "edges"), ("curvature", "finite_step", "dt")])
def test_native_batch_unsupported_solvers_raise_a_clear_error(method, solver, extra):
    # Both used to fail inside torch.func with a RuntimeError about data-dependent control flow or
    # requires_grad_; now a ValueError names the solver and says to call once per scene.
    fields, xs = _fields(n_points=10)
    bf = _batched_field(fields, 3)
    x = torch.stack(xs)
    opts = {"edges": torch.tensor([[0, 1], [1, 2]])} if extra == "edges" else {"dt": 0.01}
    with pytest.raises(ValueError, match="does not run on a batch of scenes.*once per scene"):
        ts.surface_velocity(bf, x, 0.0, method=method, solver=solver, **opts)
