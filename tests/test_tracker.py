"""Integrators and SurfaceTracker (torchsurf.tracking): physics, gradients, options, errors."""
import math
import warnings

import pytest
import torch

from torchsurf import BlobField, RigidMotion
from torchsurf.fairing import LaplacianFairing, SpringFairing, laplacian_fairing
from torchsurf.losses import chamfer_distance
from torchsurf.mesh import MeshTopology, field_value_and_grad, from_field, icosphere, project
from torchsurf.testing import blob_cluster, random_rigid_motion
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
        INTEGRATORS._entries.pop("test_euler_copy")  # Registry has no public removal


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
        opts = dict(total_weight=0.0) if method == "curvature" else {}  # options are bound to the method
        tracker = SurfaceTracker(field, method=method, fairing_iterations=0, progress=False, **opts)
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


@pytest.mark.parametrize("kwargs, error, match", [
    (dict(method="nope"), ValueError, "method"),
    (dict(integrator="rk3"), ValueError, "integrator"),
    (dict(fairing_iterations=-1), ValueError, "fairing_iterations"),
    (dict(projection_iterations=-2), ValueError, "projection_iterations"),
    (dict(max_displacement=0.0), ValueError, "max_displacement"),
    (dict(max_displacement=float("inf")), ValueError, "max_displacement"),
    # unknown velocity options raise at construction, with a hint
    (dict(fairing_iters=0), TypeError, "did you mean 'fairing_iterations'"),
    (dict(totl_weight=3.0), TypeError, "did you mean 'total_weight'"),
    (dict(method="isometric", isometry_wieght=5.0), TypeError, "did you mean 'isometry_weight'"),
    (dict(method="total", isometry_weight=5.0), TypeError, "isometry_weight"),  # not an option of this method
    (dict(method="isometric", edges=torch.zeros(1, 2, dtype=torch.long)), TypeError, "edges"),
])
def test_bad_construction(translating, kwargs, error, match):
    field, v, f = translating
    with pytest.raises(error, match=match):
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


# ----------------------------------------------------------------------------------------------- speed guard
@pytest.fixture(scope="module")
def blowup():
    """Total Velocity on the saddle-rich cluster: speeds ~26 at t0 where the exact maximum is 2.15."""
    field = random_rigid_motion(blob_cluster(), 0)
    v, f = from_field(field, 0.0, resolution=8)
    return field, v, f


def test_speed_guard_prevents_blowup(blowup):
    field, v, f = blowup
    exact = field.material_position(v, 0.2)
    # unguarded: vertices are thrown out of every blob's support (∇f = 0) -- and that is not silent
    raw = SurfaceTracker(field, method="total", fairing_iterations=0, max_displacement=None, progress=False)
    with pytest.warns(RuntimeWarning, match="∇f = 0"):
        traj = raw(v, f, 0.0, 0.2, 2)
    assert int(raw.info["zero_gradient"][-1]) > 0 and int(raw.info["fallback"].sum()) == 0
    assert float((traj[-1] - exact).norm(dim=1).max()) > 1.0  # measured 11.2
    assert float(raw.info["max_speed"].max()) > 20.0  # measured 93
    # guarded (default): the fast vertices get the normal velocity; none is lost
    steps = []
    tracker = SurfaceTracker(field, method="total", fairing_iterations=0, progress=False,
                             callback=lambda k, t, x, info: steps.append(info))
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)
        traj = tracker(v, f, 0.0, 0.2, 2)
    info = tracker.info
    assert info["fallback"].tolist() == [d["fallback"] for d in steps] and all(n > 0 for n in info["fallback"].tolist())
    assert info["zero_gradient"].tolist() == [0, 0] and [d["step"] for d in steps] == [1, 2]
    assert steps[0]["fallback_mask"].shape == (v.shape[0],) and int(steps[0]["fallback_mask"].sum()) == steps[0]["fallback"]
    assert float((traj[-1] - exact).norm(dim=1).max()) < 0.5  # measured 0.35 (Total Velocity is wrong on rotation)
    assert float(field(traj[-1], 0.2).abs().max()) < 1e-8
    h = float(MeshTopology(f, vertices=v).edge_lengths(v).mean())
    assert float(info["max_speed"].max()) <= tracker.max_displacement * 1.2 * h / 0.1  # the cap (h of each step)


def test_speed_guard_uses_normal_velocity(blowup):
    field, v, f = blowup
    tracker = SurfaceTracker(field, method="total", progress=False)
    vt = surface_velocity(field, v, 0.0, method="total")
    vn = surface_velocity(field, v, 0.0, method="normal")
    g, bad = tracker.guarded_velocity(v, 0.0, max_speed=5.0)
    assert torch.equal(bad, vt.norm(dim=1) > 5.0) and 0 < int(bad.sum()) < v.shape[0] // 4
    assert torch.allclose(g[bad], vn[bad], atol=1e-12) and torch.equal(g[~bad], vt[~bad])
    g0, bad0 = tracker.guarded_velocity(v, 0.0, max_speed=None)
    assert torch.equal(g0, vt) and not bool(bad0.any())


# ----------------------------------------------------------------------------------------------- exactness
@pytest.mark.parametrize("method", ["total", "curvature"])
def test_translation_material_over_unit_travel(method):
    u = torch.tensor([0.6, -0.48, 0.64], dtype=F64)  # |u| = 1: one unit of travel over t in [0, 1]
    field = RigidMotion(blob_cluster(), torch.zeros(3, dtype=F64), linear_velocity=u)
    v, f = from_field(field, 0.0, resolution=8)
    tracker = SurfaceTracker(field, method=method, integrator="rk4", progress=False)  # default fairing (10)
    traj = tracker(v, f, 0.0, 1.0, 4)
    for k in range(5):
        err = (traj[k] - field.material_position(v, k / 4)).norm(dim=1)
        assert float(err.max()) < 1e-6, (k, float(err.max()))  # measured ~1e-13
    assert tracker.info["fallback"].tolist() == [0] * 4 and tracker.info["zero_gradient"].tolist() == [0] * 4


def paper_rotation_scene(resolution=10):
    """Fig 4: three blobs on a circle about the origin, rotating about the viewing axis (z), one turn per unit.

    The marching-cubes mesh has slivers (min angle 0.08° at resolution 12) whose normals flip under any
    tangential jitter, so the start mesh is first evened out by tangential Laplacian smoothing (min angle 24°).
    """
    ang = torch.tensor([0.0, 2 * math.pi / 3, 4 * math.pi / 3], dtype=F64)
    c = torch.stack([0.35 * ang.cos(), 0.35 * ang.sin(), torch.zeros(3, dtype=F64)], 1)
    field = RigidMotion(BlobField(c, radii=1.0), torch.tensor([0.0, 0.0, 2 * math.pi], dtype=F64))
    v, f = from_field(field, 0.0, resolution=resolution)
    return field, laplacian_fairing(v, f, field, 0.0, iterations=10), f


def face_alignment(field, x, faces, t):
    """Per face: cosine between the face normal and −∇f at the centroid (+1: outward, not inverted)."""
    p = x[faces]
    nf = torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], dim=-1)
    _, g = field_value_and_grad(field, p.mean(1), torch.as_tensor(t, dtype=x.dtype))
    return -(torch.nn.functional.normalize(nf, dim=1) * torch.nn.functional.normalize(g, dim=1)).sum(1)


def test_fairing_on_paper_rotation_scene_keeps_surface_and_orientation():
    field, v, f = paper_rotation_scene()
    assert float(face_alignment(field, v, f, 0.0).min()) > 0.9
    seen = []

    def check(k, t, x):
        seen.append((float(field(x, t).abs().max()), float(face_alignment(field, x, f, t).min())))

    tracker = SurfaceTracker(field, method="curvature", fairing_iterations=10, progress=False, callback=check)
    traj = tracker(v, f, 0.0, 0.25, 8)  # a quarter turn
    assert len(seen) == 8
    for fmax, align in seen:
        # measured |f| <= 4.4e-16, min cosine 0.983: no triangle inverted. (Without fairing the curvature
        # velocity alone inverts a few triangles here: min cosine -0.26 -- see benchmarks/tracker.py.)
        assert fmax < 1e-8 and align > 0.5
    err = (traj[-1] - field.material_position(v, 0.25)).norm(dim=1)
    diag = float((v.max(0).values - v.min(0).values).norm())
    assert float(err.mean()) / diag < 0.1  # measured 0.045 (normal velocity: 0.34)


# ----------------------------------------------------------------------------------------------- gradients
def test_gradcheck_one_tracker_step():
    # one Euler step + eq-11 projection + 2 spring-fairing passes on a 12-vertex icosahedron on the cluster
    blob = blob_cluster()
    d, f = icosphere(0, dtype=F64)
    inside = torch.tensor([0.15, 0.15, 0.05], dtype=F64)
    lo, hi = torch.zeros(12, dtype=F64), torch.full((12,), 2.0, dtype=F64)
    for _ in range(60):  # bisection along the rays: the icosahedron's vertices put on the surface
        mid = 0.5 * (lo + hi)
        inn = blob(inside + mid[:, None] * d, 0.0) > 0
        lo, hi = torch.where(inn, mid, lo), torch.where(inn, hi, mid)
    v0 = inside + lo[:, None] * d
    assert float(blob(v0, 0.0).abs().max()) < 1e-12
    topo = MeshTopology(f, vertices=v0)
    g = torch.Generator().manual_seed(3)
    x = (v0 + 1e-3 * torch.randn(v0.shape, generator=g, dtype=F64)).requires_grad_(True)
    w = torch.tensor([0.3, -0.2, 0.9], dtype=F64, requires_grad=True)
    c = blob.centers.clone().requires_grad_(True)

    def step(x, w, c):
        field = RigidMotion(BlobField(c, blob.radii, blob.weights, threshold=0.3), w)
        tracker = SurfaceTracker(field, method="curvature", fairing=SpringFairing(2, projection_iterations=2),
                                 integrator="euler", projection_iterations=2, progress=False)
        return tracker(x, topo, 0.0, 0.05, 1)[-1]

    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no vertex lost
        assert torch.autograd.gradcheck(step, (x, w, c), eps=1e-6, atol=1e-5, rtol=1e-4)


def test_inverse_problem_recovers_angular_velocity():
    """Recover ω of a rigid motion of the asymmetric cluster from the surface at t1 (a target mesh with its
    own sampling, no vertex correspondence) by L-BFGS through 5 tracker steps on a symmetric Chamfer loss."""
    blob = blob_cluster()
    w_true = torch.tensor([1.0, -0.75, 1.5], dtype=F64)
    v, f = from_field(RigidMotion(blob, w_true), 0.0, resolution=12)  # t = 0: does not depend on ω
    target, _ = from_field(RigidMotion(blob, w_true), 1.0, resolution=40)  # dense, so sampling bias is small
    w = (w_true + torch.tensor([0.15, 0.1, -0.12], dtype=F64)).requires_grad_(True)  # 11% off
    tracker = SurfaceTracker(RigidMotion(blob, w), method="curvature", integrator="euler",
                             fairing=SpringFairing(5, projection_iterations=1), progress=False)
    opt = torch.optim.LBFGS([w], lr=1.0, max_iter=8, line_search_fn="strong_wolfe")

    def closure():
        opt.zero_grad()
        loss = chamfer_distance(tracker(v, f, 0.0, 1.0, 5)[-1], target)
        loss.backward()
        assert w.grad is not None and torch.isfinite(w.grad).all()
        return loss

    opt.step(closure)
    rel = float((w.detach() - w_true).norm() / w_true.norm())
    assert rel < 0.01, rel  # measured 0.0029 after 11 evaluations


def test_suspect_vertices_are_counted_and_never_anchors():
    """Ill-conditioned determined vertices (rcond < suspect_rcond) and speed-guard fallbacks are suspect:
    counted per step and left out of the fairing's anchors."""
    from torchsurf.testing import blob_cluster, random_rigid_motion

    field = random_rigid_motion(blob_cluster(3), 1, 3)
    v, f = from_field(field, 0.0, resolution=10)
    seen = {}

    class Recorder(torch.nn.Module):  # a fairing that records the anchors it is given
        def forward(self, x, topo, field, t, anchors=None, rest_lengths=None):
            seen.setdefault("anchors", []).append(anchors.clone())
            return x

    runs = {}
    for rc in (0.0, 1e-3, 1.0 + 1e-12):
        tr = SurfaceTracker(field, method="curvature", fairing=Recorder(), anchor_determined=True,
                            suspect_rcond=rc, progress=False)
        seen.clear()
        tr(v, f, 0.0, 0.1, 2)
        runs[rc] = (tr.info["suspect"].tolist(), tr.info["fallback"].tolist(), [int(a.sum()) for a in seen["anchors"]])
    assert runs[0.0][0] == runs[0.0][1]  # nothing is ill-conditioned below rcond 0: only fallbacks
    assert all(a == 0 for a in runs[1.0 + 1e-12][2])  # every determined vertex is suspect: no anchors
    assert all(s0 <= s1 for s0, s1 in zip(runs[0.0][0], runs[1e-3][0]))
    assert all(a1 <= a0 for a0, a1 in zip(runs[0.0][2], runs[1e-3][2]))
    assert sum(runs[0.0][2]) > 0
    with pytest.raises(ValueError, match="suspect_rcond"):
        SurfaceTracker(field, suspect_rcond=-1.0)


# ================================================================================ issues 16-19: track, hooks, guards
import io  # noqa: E402
from typing import NamedTuple  # noqa: E402

from torchsurf._registry import Registry  # noqa: E402
from torchsurf.mesh.projection import OffSurfaceWarning, check_on_surface  # noqa: E402
from torchsurf.tracking import (WARM_STARTS, SpeedGuardWarning, TrackResult, TrackState)  # noqa: E402


class RemeshResult(NamedTuple):  # the remesher contract (torchsurf.mesh.remesh returns one of these)
    vertices: torch.Tensor
    faces: torch.Tensor
    attributes: dict
    info: dict


def subdivide(vertices, faces, field, t, attributes):
    """Fake remesher: every triangle into four at its projected edge midpoints; attributes interpolated."""
    V = vertices.shape[0]
    E = MeshTopology(faces, num_vertices=V).edges
    key = lambda a, b: torch.minimum(a, b) * V + torch.maximum(a, b)  # noqa: E731
    ek = key(E[:, 0], E[:, 1])
    order = torch.argsort(ek)

    def eid(a, b):
        return V + order[torch.searchsorted(ek[order], key(a, b))]

    mids = project(field, 0.5 * (vertices[E[:, 0]] + vertices[E[:, 1]]), t, iterations=5)
    a, b, c = faces.unbind(1)
    ab, bc, ca = eid(a, b), eid(b, c), eid(c, a)
    nf = torch.cat([torch.stack(s, 1) for s in ((a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca))])
    attrs = {k: torch.cat([x, 0.5 * (x[E[:, 0]] + x[E[:, 1]])]) for k, x in attributes.items()}
    return RemeshResult(torch.cat([vertices, mids]), nf, attrs, {"splits": int(E.shape[0])})


def permute(vertices, faces, field, t, attributes):
    """Fake remesher: the same mesh, vertices re-indexed by a permutation (seeded by t)."""
    V = vertices.shape[0]
    perm = torch.randperm(V, generator=torch.Generator().manual_seed(int(round(t * 1e6))))
    inv = torch.argsort(perm)
    return RemeshResult(vertices[perm], inv[faces], {k: x[perm] for k, x in attributes.items()}, {"permuted": V})


def permute_forgetful(vertices, faces, field, t, attributes):
    """Like ``permute`` but carries only the user's attributes (drops the tracker's warm-start keys)."""
    out = permute(vertices, faces, field, t, attributes)
    return out._replace(attributes={k: x for k, x in out.attributes.items() if not k.startswith("_tracker")})


@pytest.fixture(scope="module")
def rotating_small():
    field = RigidMotion(blob_cluster(), torch.tensor([0.3, -0.2, 0.9], dtype=F64))
    v, f = from_field(field, 0.0, resolution=6)
    return field, v, f


def test_registries_are_registry():
    assert isinstance(INTEGRATORS, Registry) and isinstance(WARM_STARTS, Registry)
    assert {"carried", "previous", "none"} <= set(WARM_STARTS)
    with pytest.raises(ValueError, match="did you mean 'rk4'"):
        INTEGRATORS.get("rk5")


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_track_without_hooks_equals_forward(translating, dtype):
    field, v, f = translating
    v = v.to(dtype)
    colors = torch.rand(v.shape[0], 3, dtype=dtype)
    tr = SurfaceTracker(field, method="total", fairing_iterations=2, progress=False)
    traj = tr(v, f, 0.0, 0.3, 3)
    res = tr.track(v, f, 0.0, 0.3, 3, attributes={"rgb": colors}, save_every=2)
    assert isinstance(res, TrackResult) and torch.equal(res.vertices, traj[-1]) and res.vertices.dtype == dtype
    assert torch.equal(res.faces, MeshTopology(f, num_vertices=v.shape[0]).faces)
    assert [fr.step for fr in res.frames] == [0, 2, 3]
    assert [round(fr.t, 12) for fr in res.frames] == [0.0, 0.2, 0.3]
    assert torch.equal(res.frames[1].vertices, traj[2]) and res.attributes["rgb"] is colors
    assert res.info["num_vertices"].tolist() == [v.shape[0]] * 3 and res.info["topology_events"].tolist() == [0] * 3
    assert res.info["remesh"] == [] and res.info["max_speed"].dtype == dtype
    single = tr.track(v, f, 0.0, 0.3, 1, attributes=colors)  # one tensor in, one tensor out
    assert single.attributes is colors and set(single.frames[0].attributes) == {"attributes"}


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_track_with_subdividing_remesher_follows_translation(translating, dtype):
    field, v, f = translating
    v = v.to(dtype)
    X = v.clone()
    tr = SurfaceTracker(field, method="total", fairing_iterations=3, progress=False, remesh=subdivide, remesh_every=2)
    res = tr.track(v, f, 0.0, 0.3, 3, attributes={"X": X}, save_every=1)
    V, E = v.shape[0], MeshTopology(f, num_vertices=v.shape[0]).edges.shape[0]
    assert res.info["num_vertices"].tolist() == [V, V + E, V + E]
    assert res.vertices.shape == (V + E, 3) and res.vertices.dtype == dtype and res.faces.shape[0] == 4 * f.shape[0]
    assert res.attributes["X"].shape == (V + E, 3) and torch.equal(res.attributes["X"][:V], X)
    assert res.info["remesh"] == [{"step": 2, "t": pytest.approx(0.2), "splits": E}]
    # the remeshed mesh (frame 2) moves on with the translation: every vertex, old and new, exactly
    u = torch.tensor([0.7, -0.2, 0.1], dtype=dtype)
    tol = 1e-5 if dtype == torch.float32 else 1e-12  # measured 5.8e-8 / 2.7e-16
    assert float((res.vertices - res.frames[2].vertices - 0.1 * u).norm(dim=1).max()) < tol
    assert float(field(res.vertices.double(), 0.3).abs().max()) < (1e-5 if dtype == torch.float32 else 1e-10)
    with pytest.raises(RuntimeError, match="track"):
        tr(v, f, 0.0, 0.3, 3)


def test_isometric_gets_new_edges_and_carried_history_after_remesh(rotating_small):
    """A remesher that only re-indexes the vertices must not change the isometric run (beyond the solver's
    tolerance): the solve gets the new edges, and the warm-start history rides through as attributes.
    (No fairing: a remesh re-measures the springs' rest lengths, which moves vertices by ~1e-8 here.)"""
    field, v, f = rotating_small
    ids = torch.arange(v.shape[0], dtype=F64)[:, None]
    plain = SurfaceTracker(field, method="isometric", fairing_iterations=0, progress=False).track(v, f, 0.0, 0.3, 3)
    states = []
    tr = SurfaceTracker(field, method="isometric", fairing_iterations=0, progress=False, remesh=permute)
    res = tr.track(v, f, 0.0, 0.3, 3, attributes={"id": ids}, callback=lambda k, s: states.append(s))
    order = res.attributes["id"][:, 0].long()
    assert not torch.equal(order, torch.arange(v.shape[0]))
    assert float((res.vertices - plain.vertices[order]).abs().max()) < 1e-11  # measured 5.7e-13 (2.3e-11 reset)
    assert all(len(s.history) == 2 for s in states)  # remapped, not reset
    exact = field.material_position(v, 0.3)[order]
    assert float((res.vertices - exact).norm(dim=1).max()) < 1e-4
    forgetful = []
    SurfaceTracker(field, method="isometric", fairing_iterations=0, progress=False, remesh=permute_forgetful).track(
        v, f, 0.0, 0.2, 2, callback=lambda k, s: forgetful.append(len(s.history)))
    assert forgetful == [0, 0]  # the vertex set changed and nothing carried the history: reset


class _CountingGradients(torch.nn.Module):
    """``field`` with a ``value_and_grad`` that records how many points each call evaluates."""

    def __init__(self, field):
        super().__init__()
        self.field, self.rows = field, []

    def forward(self, x, t):
        return self.field(x, t)

    def value_and_grad(self, x, t):
        self.rows.append(x.shape[0])
        return field_value_and_grad(self.field, x, t)


def test_remesh_hook_that_takes_gradients_gets_the_steps_own(rotating_small):
    """A remesh hook with a ``gradients`` parameter (``Remesher``) gets ``∇f`` at its input vertices from the
    step's own zero-gradient check, bit for bit the field's value there, so the remesher need not evaluate
    it again; a tracked run is then the same as with a hook that does not take it."""
    from torchsurf.mesh import Remesher

    field, v, f = rotating_small
    got = []

    def hook(x, faces, field_, t, attrs, gradients=None):
        got.append(gradients is not None and torch.equal(
            gradients, field_value_and_grad(field_, x, torch.as_tensor(t, dtype=x.dtype))[1]))
        return permute(x, faces, field_, t, attrs)

    SurfaceTracker(field, method="isometric", fairing_iterations=2, progress=False, remesh=hook).track(
        v, f, 0.0, 0.3, 3)
    assert got == [True, True, True]
    # a topology hook that returns new vertices before the remesh: the gradient is not theirs, so none
    got.clear()
    moved = lambda x, faces, field_, t, attrs: (x.clone(), faces, attrs, 0)
    SurfaceTracker(field, method="isometric", fairing_iterations=0, progress=False, remesh=hook,
                   topology=moved).track(v, f, 0.0, 0.2, 2)
    assert got == [False, False]
    rem = Remesher(adaptive=True, chord_error=0.01, curvature="normals", relax="poor", iterations=2)
    runs, rows = [], []
    for r in (rem, lambda *a: rem(*a)):
        counting = _CountingGradients(field)
        runs.append(SurfaceTracker(counting, method="isometric", fairing_iterations=0, progress=False,
                                   remesh=r).track(v, f, 0.0, 0.2, 2, attributes={"X": v.clone()}))
        rows.append(sum(counting.rows))
    assert runs[0].info["remesh"][0]["splits"] + runs[0].info["remesh"][0]["collapses"] > 0
    assert rows[0] < rows[1]  # the Remesher took the step's gradients: fewer rows evaluated
    assert torch.equal(runs[0].vertices, runs[1].vertices) and torch.equal(runs[0].faces, runs[1].faces)
    assert torch.equal(runs[0].attributes["X"], runs[1].attributes["X"])


def test_isometric_subdivided_mid_run_stays_material(rotating_small):
    field, v, f = rotating_small
    tr = SurfaceTracker(field, method="isometric", fairing_iterations=0, progress=False, remesh=subdivide,
                        remesh_every=2)
    res = tr.track(v, f, 0.0, 0.2, 2, save_every=1)
    assert res.vertices.shape[0] > v.shape[0] and torch.isfinite(res.vertices).all()
    assert float(field(res.vertices, 0.2).abs().max()) < 1e-10


def test_topology_hook_counts_events_and_composes_with_remesh(rotating_small):
    field, v, f = rotating_small
    calls = []

    def repair(x, faces, field_, t, attrs):
        calls.append(round(t, 9))
        if len(calls) == 2:  # one event, repaired by re-indexing
            out = permute(x, faces, field_, t, attrs)
            return out.vertices, out.faces, out.attributes, 1
        return x, faces, attrs, 0

    seen = []
    tr = SurfaceTracker(field, method="curvature", fairing_iterations=2, progress=False, topology=repair,
                        remesh=subdivide, remesh_every=3, callback=lambda k, t, x, info: seen.append(info))
    res = tr.track(v, f, 0.0, 0.3, 3, attributes={"c": torch.ones(v.shape[0], 2, dtype=F64)})
    assert calls == [0.1, 0.2, 0.3] and res.info["topology_events"].tolist() == [0, 1, 0]
    assert [d["topology_events"] for d in seen] == [0, 1, 0]
    assert res.info["num_vertices"][-1] > v.shape[0] and torch.equal(res.attributes["c"], torch.ones_like(res.attributes["c"]))
    with pytest.raises(RuntimeError, match="track"):
        tr(v, f, 0.0, 0.3, 3)

    def bad(x, faces, field_, t, attrs):
        return x, faces, {}, 0

    with pytest.raises(ValueError, match="dropped the attributes"):
        SurfaceTracker(field, method="normal", progress=False, topology=bad).track(
            v, f, 0.0, 0.1, 1, attributes={"c": torch.ones(v.shape[0], dtype=F64)})


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_resume_is_bit_identical(rotating_small, dtype):
    """Stop a run after step 2 of 4 (its state through torch.save / torch.load(weights_only=True)), continue
    with a fresh tracker: the final mesh, attributes, frames and info equal the uninterrupted run's."""
    field, v, f = rotating_small
    v = v.to(dtype)
    method = "isometric" if dtype == F64 else "curvature"  # float32 isometric is the velocity issue's (#17)

    def make():
        return SurfaceTracker(field, method=method, fairing_iterations=2, progress=False, remesh=permute,
                              remesh_every=2)

    attrs = {"X": v.clone()}
    full = make().track(v, f, 0.0, 0.4, 4, attributes=attrs, save_every=1)
    saved = {}

    def checkpoint(step, state):
        assert isinstance(state, TrackState) and state.step == step
        if step == 2:
            buf = io.BytesIO()
            torch.save(state.as_dict(), buf)
            saved["bytes"] = buf.getvalue()

    make().track(v, f, 0.0, 0.4, 4, attributes=attrs, save_every=1, callback=checkpoint)
    state = torch.load(io.BytesIO(saved["bytes"]), weights_only=True)
    res = make().track(None, None, 0.0, 0.4, 4, save_every=1, state=state)
    assert torch.equal(res.vertices, full.vertices) and torch.equal(res.faces, full.faces)
    assert res.vertices.dtype == dtype and torch.equal(res.attributes["X"], full.attributes["X"])
    assert [fr.step for fr in res.frames] == [fr.step for fr in full.frames] == [0, 1, 2, 3, 4]
    assert all(torch.equal(a.vertices, b.vertices) for a, b in zip(res.frames, full.frames))
    for k in ("fallback", "suspect", "zero_gradient", "max_speed", "num_vertices", "topology_events"):
        assert torch.equal(res.info[k], full.info[k]), k
    assert res.info["remesh"] == full.info["remesh"]
    with pytest.raises(ValueError, match="state is of a run"):
        make().track(None, None, 0.0, 0.5, 4, state=state)


def test_speed_guard_warns_once_with_count_and_fraction(blowup):
    field, v, f = blowup
    tr = SurfaceTracker(field, method="total", fairing_iterations=0, progress=False)
    with warnings.catch_warnings(record=True) as rec:
        warnings.simplefilter("always")
        tr(v, f, 0.0, 0.2, 2)
    guard = [w for w in rec if issubclass(w.category, SpeedGuardWarning)]
    assert len(guard) == 1 and guard[0].filename == __file__  # once per run, pointing at the caller
    n, total = int(tr.info["fallback"].sum()), 2 * v.shape[0]
    assert n > 0 and f"replaced {n} of {total}" in str(guard[0].message)
    assert f"{n / total:.2%}" in str(guard[0].message)
    with warnings.catch_warnings():
        warnings.simplefilter("error", SpeedGuardWarning)  # nothing replaced: no warning
        SurfaceTracker(field, method="total", fairing_iterations=0, progress=False).track(v, f, 0.0, 0.002, 1)


@pytest.mark.slow
def test_speed_guard_default_per_method_and_why(rotating_small):
    field, v, f = rotating_small
    assert SurfaceTracker(field, method="isometric").max_displacement is None  # a global, smooth solve
    assert SurfaceTracker(field, method="material").max_displacement is None  # a given velocity
    assert SurfaceTracker(field, method="material", max_displacement=4.0).max_displacement == 4.0
    for m in ("normal", "total", "curvature"):
        assert SurfaceTracker(field, method=m).max_displacement == 4.0
    assert SurfaceTracker(field, method="isometric", max_displacement=4.0).max_displacement == 4.0
    # the measurement behind the default: 2D rotating cluster, 40 steps per turn, one turn
    f2 = RigidMotion(blob_cluster(2), torch.tensor(2 * math.pi, dtype=F64))
    v2, s2 = from_field(f2, 0.0, resolution=40)
    exact = f2.material_position(v2, 1.0)
    errs = {}
    for md in ("auto", 4.0):
        tr = SurfaceTracker(f2, method="isometric", fairing_iterations=0, progress=False, max_displacement=md)
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", SpeedGuardWarning)
            errs[md] = (float((tr(v2, s2, 0.0, 1.0, 40)[-1] - exact).norm(dim=1).max()), int(tr.info["fallback"].sum()))
    assert errs["auto"][1] == 0 and errs["auto"][0] < 1e-4 < 0.1 < errs[4.0][0]  # measured 2.7e-5 vs 0.29
    assert errs[4.0][1] > 0


def test_check_on_surface():
    blob = BlobField(torch.zeros(1, 3, dtype=F64), radii=1.0)
    v, f = from_field(blob, 0.0, resolution=8)
    h = float(MeshTopology(f, vertices=v).edge_lengths(v).mean())
    assert not bool(check_on_surface(blob, v, 0.0, mesh_size=h).any())
    off = v.clone()
    off[:3] *= 1.0 + 0.5 * h  # about half an edge outside
    mask = check_on_surface(blob, off, 0.0, mesh_size=h, on_fail="ignore")
    assert mask.tolist() == [True] * 3 + [False] * (v.shape[0] - 3)
    scaled = lambda x, t: 7.0 * blob(x, t)  # noqa: E731  relative to |∇f|: the same answer for 7 f
    assert torch.equal(check_on_surface(scaled, off, 0.0, mesh_size=h, on_fail="ignore"), mask)
    big = lambda x, t: blob(x / 2, t)  # noqa: E731  space and mesh scaled together: the same answer
    assert torch.equal(check_on_surface(big, 2 * off, 0.0, mesh_size=2 * h, on_fail="ignore"), mask)
    with pytest.warns(OffSurfaceWarning, match="3 of"):
        check_on_surface(blob, off, 0.0, mesh_size=h)
    with pytest.raises(ValueError, match="off the surface"):
        check_on_surface(blob, off, 0.0, mesh_size=h, on_fail="raise")
    far = torch.full((1, 3), 5.0, dtype=F64)  # outside the support: ∇f = 0, f ≠ 0
    assert bool(check_on_surface(blob, far, 0.0, mesh_size=h, on_fail="ignore")[0])
    assert check_on_surface(blob, v.float(), 0.0, mesh_size=h).dtype == torch.bool
    for kw, match in ((dict(on_fail="shout"), "on_fail"), (dict(rtol=-1.0), "rtol"), (dict(mesh_size=-1.0), "mesh_size")):
        with pytest.raises(ValueError, match=match):
            check_on_surface(blob, v, 0.0, **kw)
    with pytest.raises(TypeError):
        check_on_surface(blob, v.long(), 0.0)


def test_tracker_checks_input_is_on_surface(translating):
    field, v, f = translating
    off = v * 1.1
    with pytest.warns(OffSurfaceWarning):
        SurfaceTracker(field, method="normal", fairing_iterations=0, progress=False)(off, f, 0.0, 0.1, 1)
    with pytest.raises(ValueError, match="off the surface"):
        SurfaceTracker(field, method="normal", progress=False, check_surface="raise").track(off, f, 0.0, 0.1, 1)
    with warnings.catch_warnings():
        warnings.simplefilter("error", OffSurfaceWarning)
        SurfaceTracker(field, method="normal", fairing_iterations=0, progress=False, check_surface=None)(off, f, 0.0, 0.1, 1)
        SurfaceTracker(field, method="normal", fairing_iterations=0, progress=False)(v, f, 0.0, 0.1, 1)
    with pytest.raises(ValueError, match="check_surface"):
        SurfaceTracker(field, check_surface="loud")


def test_bad_inputs_raise_documented_errors(translating):
    field, v, f = translating
    tr = SurfaceTracker(field, method="total", fairing_iterations=0, progress=False)
    for steps in (True, 2.0, "3"):
        with pytest.raises(TypeError, match="steps"):
            tr(v, f, 0.0, 1.0, steps)
        with pytest.raises(TypeError, match="steps"):
            tr.track(v, f, 0.0, 1.0, steps)
    for t in (True, "0", None):
        with pytest.raises(TypeError, match="t0"):
            tr(v, f, t, 1.0, 1)
    with pytest.raises(ValueError, match="t0"):
        tr(v, f, torch.zeros(2), 1.0, 1)
    # a time that requires grad would lose its gradient silently (the step times are plain numbers)
    for name, (t0, t1) in {"t0": (torch.tensor(0.0, dtype=F64, requires_grad=True), 1.0),
                           "t1": (0.0, torch.tensor(1.0, dtype=F64, requires_grad=True))}.items():
        with pytest.raises(ValueError, match=f"{name} requires grad"):
            tr(v, f, t0, t1, 1)
        with pytest.raises(ValueError, match=f"{name} requires grad"):
            tr.track(v, f, t0, t1, 1)
    with torch.no_grad():  # nothing to lose: accepted
        tr(v, f, torch.tensor(0.0, dtype=F64, requires_grad=True), 0.1, 1)
    tr(v, f, torch.tensor(0.0, dtype=F64), 0.1, 1)  # a 0-dim tensor without grad is a time
    with pytest.raises(ValueError, match="save_every"):
        tr.track(v, f, 0.0, 1.0, 1, save_every=0)
    with pytest.raises(TypeError, match="save_every"):
        tr.track(v, f, 0.0, 1.0, 1, save_every=True)
    with pytest.raises(ValueError, match="attributes"):
        tr.track(v, f, 0.0, 1.0, 1, attributes={"c": torch.zeros(3)})
    with pytest.raises(TypeError, match="attributes"):
        tr.track(v, f, 0.0, 1.0, 1, attributes=[1, 2])
    with pytest.raises(ValueError, match="remesh_every"):
        SurfaceTracker(field, remesh_every=0)
    with pytest.raises(TypeError, match="topology_every"):
        SurfaceTracker(field, topology_every=True)
    for kw in (dict(remesh=3), dict(topology="x"), dict(callback=1)):
        with pytest.raises(TypeError, match="callable"):
            SurfaceTracker(field, **kw)
    with pytest.raises(TypeError, match="progress"):
        SurfaceTracker(field, progress="yes")


def test_velocity_options_are_checked_and_used(translating):
    field, v, f = translating
    with pytest.raises(ValueError, match="total_weight"):
        SurfaceTracker(field, method="curvature", total_weight=-1.0)  # the value, at construction
    with pytest.raises(ValueError, match="solver"):
        SurfaceTracker(field, method="curvature", solver="newton")
    tr = SurfaceTracker(field, method="curvature", total_weight=0.5, tol=1e-8, fairing_iterations=0, progress=False)
    assert tr.estimator.options == {"total_weight": 0.5, "tol": 1e-8}
    out = tr(v, f, 0.0, 0.1, 1)[-1]
    ref = SurfaceTracker(field, method="curvature", total_weight=0.5, tol=1e-8, fairing_iterations=0, progress=False,
                         integrator="rk4")(v, f, 0.0, 0.1, 1)[-1]
    assert torch.equal(out, ref)
    assert tr.needs_edges is False and SurfaceTracker(field, method="isometric").needs_edges is True


@pytest.mark.parametrize("vdtype, fdtype", [(torch.float32, F64), (F64, torch.float32), (torch.float32, torch.float32)])
def test_outputs_follow_the_vertices_dtype(vdtype, fdtype):
    field = BlobField(torch.zeros(1, 3, dtype=fdtype), radii=1.0,
                      velocities=torch.tensor([[1.0, 0.0, 0.0]], dtype=fdtype))
    v, f = from_field(field, 0.0, resolution=8)
    v = v.to(vdtype)
    tr = SurfaceTracker(field, method="total", fairing_iterations=2, progress=False)
    traj = tr(v, f, 0.0, 0.1, 2)
    assert traj.dtype == vdtype and traj.device == v.device and tr.info["max_speed"].dtype == vdtype
    assert tr.info["rest_lengths"].dtype == vdtype
    res = tr.track(v, f, 0.0, 0.1, 2, attributes={"X": v}, save_every=1)
    assert res.vertices.dtype == vdtype and all(fr.vertices.dtype == vdtype for fr in res.frames)
    shift = torch.tensor([0.1, 0.0, 0.0], dtype=vdtype)
    tol = 1e-5 if torch.float32 in (vdtype, fdtype) else 1e-9
    assert float((traj[-1] - (v + shift)).norm(dim=1).max()) < tol


def test_progress_default_is_quiet_for_short_runs(translating, capsys):
    field, v, f = translating
    tr = SurfaceTracker(field, method="total", fairing_iterations=0)
    assert tr.progress is None
    tr(v, f, 0.0, 0.1, 2)
    assert "tracking" not in capsys.readouterr().err


def split_segments(vertices, faces, field, t, attributes):
    """Fake 2D remesher: every segment split at its projected midpoint."""
    V, E = vertices.shape[0], faces.shape[0]
    mids = project(field, 0.5 * (vertices[faces[:, 0]] + vertices[faces[:, 1]]), t, iterations=5)
    m = V + torch.arange(E)
    nf = torch.cat([torch.stack([faces[:, 0], m], 1), torch.stack([m, faces[:, 1]], 1)])
    attrs = {k: torch.cat([x, 0.5 * (x[faces[:, 0]] + x[faces[:, 1]])]) for k, x in attributes.items()}
    return RemeshResult(torch.cat([vertices, mids]), nf, attrs, {"splits": E})


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_track_2d_polyline_remeshed(dtype):
    field = BlobField(torch.tensor([[0.0, 0.0], [0.3, 0.1]], dtype=F64), radii=1.0,
                      velocities=torch.tensor([[0.5, 0.2], [0.5, 0.2]], dtype=F64))
    v, s = from_field(field, 0.0, resolution=12)
    v = v.to(dtype)
    tr = SurfaceTracker(field, method="total", fairing_iterations=2, progress=False, remesh=split_segments,
                        remesh_every=1)
    res = tr.track(v, s, 0.0, 0.4, 2, attributes={"X": v})
    assert res.info["num_vertices"].tolist() == [2 * v.shape[0], 4 * v.shape[0]] and res.faces.shape == (4 * s.shape[0], 2)
    assert res.vertices.dtype == dtype and float(field(res.vertices.double(), 0.4).abs().max()) < 1e-5
    # the start vertices (kept first by the remesher) moved by the translation
    shift = torch.tensor([0.2, 0.08], dtype=dtype)
    assert float((res.vertices[:v.shape[0]] - (v + shift)).norm(dim=1).max()) < (1e-5 if dtype == torch.float32 else 1e-9)


def test_track_is_differentiable_through_remeshing():
    blob = cluster()
    w = torch.tensor([0.1, 0.2, 1.0], dtype=F64, requires_grad=True)
    v, f = from_field(RigidMotion(blob, w.detach()), 0.0, resolution=6)

    def loss(wv, remesh):
        tr = SurfaceTracker(RigidMotion(blob, wv), method="curvature", fairing_iterations=2, progress=False,
                            total_weight=0.0, remesh=remesh, remesh_every=1)
        x = tr.track(v, f, 0.0, 0.2, 2).vertices
        return (x * x).sum() + x[:, 0].sum()

    g_plain = torch.autograd.grad(loss(w, None), w)[0]
    tr = SurfaceTracker(RigidMotion(blob, w), method="curvature", fairing_iterations=2, progress=False, total_weight=0.0)
    x = tr(v, f, 0.0, 0.2, 2)[-1]
    assert torch.allclose(g_plain, torch.autograd.grad((x * x).sum() + x[:, 0].sum(), w)[0], rtol=0, atol=0)
    (g,) = torch.autograd.grad(loss(w, subdivide), w)
    eps = 1e-6
    with torch.no_grad():
        e = torch.tensor([0, 0, eps], dtype=F64)
        fd = (loss(w.detach() + e, subdivide) - loss(w.detach() - e, subdivide)) / (2 * eps)
    assert torch.isfinite(g).all() and float(g[2]) == pytest.approx(float(fd), rel=1e-5, abs=1e-7)
