"""The sync-free hot path: with the value checks off (``ts.set_checks(False)`` / ``ts.checks(False)``),
``surface_velocity`` (normal, total, curvature; blob and autodiff backends), ``project``, the spring fairing
and a tracker step make no host synchronisation.

Syncs are counted two ways: the Python entry points that read a tensor's value on the host
(``Tensor.__bool__``, ``item``, ``__int__``, ``__float__``, ``__index__``, ``tolist``, ``numpy``, ``nonzero``)
are patched, and a ``TorchDispatchMode`` records every ATen op that reads values on the host or has a
data-dependent output shape (``_local_scalar_dense`` — what ``item()``/``bool()`` call in C++ —,
``nonzero``, ``masked_select``, ``unique``, boolean-mask indexing, ...), which also catches syncs made from
C++ (e.g. ``x[mask]``). Where a CUDA device exists, ``torch.cuda.set_sync_debug_mode("error")`` is a third
check (skipped otherwise).
"""
from __future__ import annotations

import collections
import contextlib

import pytest
import torch
from torch.utils._python_dispatch import TorchDispatchMode

import torchsurf as ts
from torchsurf.scenes import blob_cluster, zero_set_points

aten = torch.ops.aten
#: ATen ops that read tensor values on the host or have data-dependent output shapes.
SYNC_OPS = {aten._local_scalar_dense.default, aten.nonzero.default, aten.masked_select.default,
            aten.unique_consecutive.default, aten._unique2.default, aten.unique_dim.default,
            aten.repeat_interleave.Tensor, aten.argwhere.default, aten.nonzero_static.default}
PATCHED = ("__bool__", "item", "__int__", "__float__", "__index__", "tolist", "numpy", "nonzero")


class _SyncOps(TorchDispatchMode):
    def __init__(self, counts):
        super().__init__()
        self.counts = counts

    def __torch_dispatch__(self, func, types, args=(), kwargs=None):
        kwargs = kwargs or {}
        if func in SYNC_OPS:
            self.counts[str(func)] += 1
        elif func in (aten.index.Tensor, aten.index_put.default, aten.index_put_.default):
            idx = args[1] if len(args) > 1 else kwargs.get("indices", ())
            if any(isinstance(i, torch.Tensor) and i.dtype == torch.bool for i in idx):
                self.counts["bool-mask index " + str(func)] += 1
        return func(*args, **kwargs)


@contextlib.contextmanager
def count_syncs():
    """Counter of host syncs made inside the block (see the module docstring)."""
    counts: collections.Counter = collections.Counter()
    saved = {n: getattr(torch.Tensor, n) for n in PATCHED}

    def wrap(n, f):
        def w(self, *a, **k):
            counts["Tensor." + n] += 1
            return f(self, *a, **k)
        return w

    for n, f in saved.items():
        setattr(torch.Tensor, n, wrap(n, f))
    try:
        with _SyncOps(counts):
            yield counts
    finally:
        for n, f in saved.items():
            setattr(torch.Tensor, n, f)


def test_counter_counts():
    """The counter is not blind: each kind of sync is seen."""
    x = torch.tensor([1.0, -1.0])
    with count_syncs() as c:
        bool(x[0] > 0)
        float(x.sum())
        x[x > 0]
        torch.nonzero(x)
    assert c["Tensor.__bool__"] == 1 and c["Tensor.__float__"] == 1
    assert sum(v for k, v in c.items() if "bool-mask" in k) == 1
    assert c[str(aten._local_scalar_dense.default)] >= 2 and c[str(aten.nonzero.default)] >= 1


def _scene(dtype=torch.float64, n=64):
    base = blob_cluster(3)
    vel = torch.tensor([[0.3, 0.0, 0.1], [-0.2, 0.4, 0.0], [0.0, -0.3, 0.2]], dtype=torch.float64)
    field = ts.BlobField(base.centers, base.radii, base.weights, threshold=base.threshold, velocities=vel)
    x = zero_set_points(field, 0.0, n, base.centers[0])
    if dtype != torch.float64:
        field = ts.BlobField(field.centers.to(dtype), field.radii.to(dtype), field.weights.to(dtype),
                             threshold=field.threshold, velocities=vel.to(dtype))
        x = x.to(dtype)
    return field, x


@pytest.mark.parametrize("backend", ["blob", "autodiff"])
@pytest.mark.parametrize("method", ["normal", "total", "curvature"])
def test_surface_velocity_sync_free(method, backend):
    field, x = _scene()
    x = x.clone().requires_grad_(True)
    t = torch.tensor(0.1, dtype=torch.float64)
    ts.surface_velocity(field, x, t, method=method, backend=backend)  # first-call costs outside
    with ts.checks(False), count_syncs() as c:
        v = ts.surface_velocity(field, x, t, method=method, backend=backend)
        g, = torch.autograd.grad(v.square().sum(), x)  # the backward too
    assert dict(c) == {}
    # Checks on: the same values (the switch only skips checking).
    v_on = ts.surface_velocity(field, x, t, method=method, backend=backend)
    assert torch.equal(v, v_on)
    assert torch.isfinite(g).all()


def test_checks_on_still_raise_and_off_masks():
    field, x = _scene(n=8)
    bad = x.clone()
    bad[0, 0] = float("nan")
    with pytest.raises(ValueError, match="x must be finite"):
        ts.surface_velocity(field, bad, 0.0)
    with pytest.raises(ValueError, match="t must be finite"):
        ts.surface_velocity(field, x, float("inf"))
    with ts.checks(False):
        v = ts.surface_velocity(field, bad, 0.0)
    assert torch.equal(v[0], torch.zeros_like(v[0]))  # masked (invalid point), no NaN
    assert torch.isfinite(v).all()
    assert ts.checks_enabled()  # restored
    # A large grid-path scene gives the same velocity with the checks off (dense path) as on (grid path).
    with pytest.raises(TypeError):
        ts.set_checks(0)


def test_set_checks_returns_previous_and_decorator():
    prev = ts.set_checks(False)
    try:
        assert prev is True and not ts.checks_enabled()
    finally:
        ts.set_checks(prev)

    @ts.checks(False)
    def f():
        return ts.checks_enabled()

    assert f() is False and ts.checks_enabled()


def test_project_sync_free():
    field, x = _scene()
    y0 = ts.project(field, 1.02 * x, 0.0, iterations=3)
    with ts.checks(False), count_syncs() as c:
        y = ts.project(field, 1.02 * x, 0.0, iterations=3)
    assert dict(c) == {}
    assert torch.equal(y, y0)


def _mesh(dtype=torch.float64):
    from torchsurf.mesh import MeshTopology
    field = ts.BlobField(torch.zeros(1, 3, dtype=dtype), radii=torch.ones(1, dtype=dtype),
                         velocities=torch.tensor([[0.2, 0.0, 0.0]], dtype=dtype))
    v, f = ts.icosphere(2, radius=0.4542, dtype=dtype)
    v = ts.project(field, v, 0.0, iterations=5)
    return field, v, MeshTopology(f, vertices=v)


def test_spring_fairing_sync_free():
    field, v, topo = _mesh()
    rest = ts.fairing.spring_rest_lengths(v, topo, field, 0.0)
    noisy = v + 0.01 * torch.sin(torch.arange(v.numel(), dtype=v.dtype)).view_as(v)
    out0 = ts.spring_fairing(noisy, topo, field, 0.0, iterations=3, rest_lengths=rest)
    with ts.checks(False), count_syncs() as c:
        out = ts.spring_fairing(noisy, topo, field, 0.0, iterations=3, rest_lengths=rest)
    assert dict(c) == {}
    assert torch.equal(out, out0)


@pytest.mark.parametrize("max_displacement", [None, 0.5])
def test_tracker_step_sync_free(max_displacement):
    field, v, topo = _mesh()
    tracker = ts.SurfaceTracker(field, method="curvature", fairing_iterations=2, max_displacement=max_displacement)
    rest = tracker._rest_lengths(v, topo, 0.0, None)
    tracker._set_mesh(topo)
    x0, d0 = tracker._step(v, topo, rest, 0.0, 0.05, 0.05)
    with ts.checks(False), count_syncs() as c:
        x, d = tracker._step(v, topo, rest, 0.0, 0.05, 0.05)
    assert dict(c) == {}
    assert torch.equal(x, x0)
    # The step's diagnostics stay tensors with the checks off (ints and floats with them on).
    assert int(d["fallback"]) == d0["fallback"] and float(d["max_speed"]) == pytest.approx(d0["max_speed"])


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device (torch.cuda.set_sync_debug_mode)")
@pytest.mark.parametrize("method", ["normal", "total", "curvature"])
def test_cuda_sync_debug_mode(method):
    field, x = _scene()
    field, x = field.cuda(), x.cuda()
    ts.surface_velocity(field, x, 0.0, method=method)
    torch.cuda.set_sync_debug_mode("error")
    try:
        with ts.checks(False):
            ts.surface_velocity(field, x, 0.0, method=method)
    finally:
        torch.cuda.set_sync_debug_mode("default")


@pytest.mark.parametrize("kind", ["keyframes", "rigid"])
def test_other_blob_fields_sync_free(kind):
    from torchsurf.scenes import random_rigid_motion
    base = blob_cluster(3)
    if kind == "keyframes":
        c = base.centers
        field = ts.BlobField.from_keyframes(torch.tensor([0.0, 1.0, 2.0], dtype=torch.float64),
                                            torch.stack([c, c + 0.1, c]), radii=base.radii, weights=base.weights,
                                            threshold=base.threshold)
    else:
        field = random_rigid_motion(base, 0)
    x = zero_set_points(field, 1.5, 40, base.centers[0])
    v0 = ts.surface_velocity(field, x, 1.5)
    with ts.checks(False), count_syncs() as c:
        v = ts.surface_velocity(field, x, 1.5)
    assert dict(c) == {}
    assert torch.equal(v, v0)
