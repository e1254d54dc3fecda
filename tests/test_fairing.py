"""Spring and Laplacian fairing on the surface (torchsurf.fairing)."""
import math

import pytest
import torch

from torchsurf import BlobField, RigidMotion
from torchsurf.fairing import (LaplacianFairing, SpringFairing, laplacian_fairing, spring_displacement, spring_fairing,
                               spring_rest_lengths)
from torchsurf.mesh import MeshTopology, from_field, icosphere, min_triangle_angle, project
from torchsurf.testing import blob_cluster

F64 = torch.float64
CENTER = torch.tensor([0.15, 0.05, 0.0], dtype=F64)


@pytest.fixture(scope="module")
def field():
    return BlobField(torch.tensor([[0.0, 0.0, 0.0], [0.3, 0.1, 0.0]], dtype=F64), radii=1.0)


@pytest.fixture(scope="module")
def mesh(field):
    """A well-shaped mesh on the surface and a tangentially distorted copy of it (same surface)."""
    v, f = icosphere(2, radius=0.5, center=CENTER, dtype=F64)
    v = project(field, v, 0.0, iterations=8)
    g = torch.Generator().manual_seed(0)
    noise = 0.03 * torch.randn(v.shape, generator=g, dtype=F64)
    n = torch.nn.functional.normalize(v - CENTER, dim=1)
    noise = noise - (noise * n).sum(1, keepdim=True) * n
    vd = project(field, v + noise, 0.0, iterations=8)
    return v, f, MeshTopology(f, vertices=v), vd


def octahedron(field, scale=0.45):
    v = scale * torch.tensor([[1.0, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=F64)
    f = torch.tensor([[0, 2, 4], [2, 1, 4], [1, 3, 4], [3, 0, 4], [2, 0, 5], [1, 2, 5], [3, 1, 5], [0, 3, 5]])
    return project(field, v + 0.1 * CENTER, 0.0, iterations=6), f


@pytest.mark.parametrize("fn", [spring_fairing, laplacian_fairing])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_smoke_shapes_dtypes(fn, dtype):
    field = BlobField(torch.zeros(1, 3, dtype=dtype), radii=1.0)
    v, f = icosphere(1, radius=0.45, dtype=dtype)
    out = fn(v, f, field, 0.0, iterations=2)
    assert out.shape == v.shape and out.dtype == dtype and torch.isfinite(out).all()
    assert torch.equal(fn(v, f, field, 0.0, iterations=0), v)


@pytest.mark.parametrize("fn, kwargs", [(spring_fairing, dict(step=1.0)), (laplacian_fairing, dict(step=0.5))])
def test_improves_min_angle_stays_on_surface(field, mesh, fn, kwargs):
    v, f, topo, vd = mesh
    before = math.degrees(float(min_triangle_angle(vd, f)))
    out = fn(vd, topo, field, 0.0, iterations=10, **kwargs)
    after = math.degrees(float(min_triangle_angle(out, f)))
    assert before < 10.0 and after > 40.0  # measured: 6.7° → 50.8° (spring), 53.1° (Laplacian)
    assert float(field(out, 0.0).abs().max()) < 1e-10


def test_spring_returns_toward_initial_mesh(field, mesh):
    # rest lengths are those of the undistorted mesh, so spring fairing undoes most of the distortion
    v, f, topo, vd = mesh
    out = spring_fairing(vd, topo, field, 0.0, iterations=10, step=1.0)
    assert float((out - v).norm(dim=1).mean()) < 0.3 * float((vd - v).norm(dim=1).mean())


def test_spring_fixed_point_on_start_mesh(field, mesh):
    # rest lengths are measured as the springs measure them (tangent-plane one-ring lengths of the initial
    # mesh), so the initial mesh is an exact fixed point; 3D chord lengths drifted ~2% of an edge
    v, f, topo, _ = mesh
    h = float(topo.initial_edge_lengths.mean())
    out = spring_fairing(v, topo, field, 0.0, iterations=10)
    assert float((out - v).norm(dim=1).max()) < 1e-10 * h  # measured ~1e-16 h
    chord = spring_fairing(v, topo, field, 0.0, iterations=10, rest_lengths=topo.initial_edge_lengths)
    assert float((chord - v).norm(dim=1).max()) > 1e-3 * h  # the old default (measured 0.0045 h)


def test_rest_lengths_per_slot(field, mesh):
    v, f, topo, _ = mesh
    rest = spring_rest_lengths(v, topo, field, 0.0)
    assert rest.shape == topo.neighbors.shape and torch.all(rest[~topo.neighbor_mask] == 0)
    chord = topo.one_ring_rest_lengths(topo.initial_edge_lengths)
    m = topo.neighbor_mask
    assert torch.all(rest[m] <= chord[m] + 1e-15) and torch.all(rest[m] > 0.95 * chord[m])  # shadow of the chord
    assert torch.equal(spring_fairing(v, topo, field, 0.0, iterations=3, rest_lengths=rest),
                       spring_fairing(v, topo, field, 0.0, iterations=3))


def test_spring_fixed_point_after_rigid_motion():
    # tangent-plane lengths are invariant under a rigid motion of mesh and field together
    w = torch.tensor([0.3, -0.5, 0.8], dtype=F64)
    field = RigidMotion(blob_cluster(), w, torch.tensor([0.2, 0.1, -0.3], dtype=F64), torch.tensor([0.1, 0.0, 0.2], dtype=F64))
    v, f = from_field(field, 0.0, resolution=10)
    topo = MeshTopology(f, vertices=v)
    h = float(topo.initial_edge_lengths.mean())
    rest = spring_rest_lengths(v, topo, field, 0.0)
    assert float((spring_fairing(v, topo, field, 0.0, iterations=10) - v).norm(dim=1).max()) < 1e-10 * h
    for t in (0.7, 2.3):
        vt = field.material_position(v, t)
        assert torch.allclose(spring_rest_lengths(vt, topo, field, t), rest, rtol=0, atol=1e-13)
        out = spring_fairing(vt, topo, field, t, iterations=10, rest_lengths=rest)
        assert float((out - vt).norm(dim=1).max()) < 1e-10 * h  # measured ~3e-15 h


def test_anchors_held(field, mesh):
    v, f, topo, vd = mesh
    anchors = torch.zeros(v.shape[0], dtype=torch.bool)
    anchors[::3] = True
    for fn in (spring_fairing, laplacian_fairing):
        out = fn(vd, topo, field, 0.0, iterations=3, anchors=anchors)
        assert torch.equal(out[anchors], vd[anchors])
        assert float((out[~anchors] - vd[~anchors]).norm(dim=1).max()) > 1e-3


def test_spring_displacement_single_spring():
    d = torch.tensor([[[2.0, 0.0, 0.0]]], dtype=F64)
    u = spring_displacement(d, torch.tensor([[0.5]], dtype=F64), torch.tensor([[True]]), step=1.0)
    assert torch.allclose(u, torch.tensor([[1.5, 0.0, 0.0]], dtype=F64))  # now at distance 0.5


def test_polyline_2d_evens_segments():
    field = BlobField(torch.zeros(1, 2, dtype=F64), radii=1.0)
    v, s = from_field(field, 0.0, resolution=12)
    topo = MeshTopology(s, vertices=v)
    theta = torch.linspace(0, 2 * math.pi, v.shape[0] + 1, dtype=F64)[:-1]
    # re-space the vertices unevenly around the circle (same order), target = even spacing
    order = torch.atan2(v[:, 1], v[:, 0]).argsort().argsort()
    warped = theta[order] + 0.25 * torch.sin(theta[order])
    vd = project(field, 0.4 * torch.stack([warped.cos(), warped.sin()], 1), 0.0, iterations=8)
    rest = torch.full((topo.edges.shape[0],), float(topo.edge_lengths(vd).mean()), dtype=F64)
    out = spring_fairing(vd, topo, field, 0.0, iterations=30, step=1.0, rest_lengths=rest)
    assert float(topo.edge_lengths(out).std()) < 0.5 * float(topo.edge_lengths(vd).std())
    assert float(field(out, 0.0).abs().max()) < 1e-10


def test_module_equals_function(field, mesh):
    v, f, topo, vd = mesh
    mod = SpringFairing(iterations=3, step=0.7)
    assert torch.equal(mod(vd, topo, field, 0.0), spring_fairing(vd, topo, field, 0.0, iterations=3, step=0.7))
    assert torch.equal(mod.rest_lengths, spring_rest_lengths(v, topo, field, 0.0))  # of the topology's initial mesh
    lap = LaplacianFairing(iterations=3, step=0.4)
    assert torch.equal(lap(vd, topo, field, 0.0), laplacian_fairing(vd, topo, field, 0.0, iterations=3, step=0.4))


def test_module_captures_first_call_lengths(field, mesh):
    v, f, topo, vd = mesh
    mod = SpringFairing(iterations=2)
    out0 = mod(vd, f, field, 0.0)  # faces tensor: rest lengths of vd itself, so vd is a fixed point
    assert torch.allclose(mod.rest_lengths, spring_rest_lengths(vd, f, field, 0.0))
    assert float((out0 - vd).norm(dim=1).max()) < 1e-12
    out = mod(vd, topo, field, 0.0)  # stored lengths win over the topology's
    assert torch.equal(out, spring_fairing(vd, topo, field, 0.0, iterations=2, rest_lengths=mod.rest_lengths))
    v2, f2 = icosphere(1, radius=0.5, center=CENTER, dtype=F64)
    with pytest.raises(ValueError, match="reset"):
        mod(v2, f2, field, 0.0)
    mod.reset()
    assert mod(v2, f2, field, 0.0).shape == v2.shape


@pytest.mark.parametrize("kwargs, match", [
    (dict(step=0.0), "step"),
    (dict(step=3.0), "step"),
    (dict(inner_steps=0), "inner_steps"),
    (dict(iterations=-1), "iterations"),
    (dict(rest_lengths=torch.ones(3, dtype=F64)), "rest_lengths"),
    (dict(anchors=torch.zeros(5, dtype=torch.bool)), "anchors"),
    (dict(anchors=torch.zeros(162)), "anchors"),
])
def test_bad_input(field, mesh, kwargs, match):
    v, f, topo, vd = mesh
    with pytest.raises(ValueError, match=match):
        spring_fairing(vd, topo, field, 0.0, **kwargs)


def test_bad_mesh_input(field, mesh):
    v, f, topo, vd = mesh
    with pytest.raises(ValueError, match=r"\(V, 3\)"):
        spring_fairing(vd[:, :2], f, field, 0.0)
    with pytest.raises(ValueError, match="topology has 162"):
        laplacian_fairing(vd[:10], topo, field, 0.0)
    with pytest.raises(ValueError, match="out of range"):
        spring_fairing(vd[:10], f, field, 0.0)
    with pytest.raises(ValueError, match="step"):
        LaplacianFairing(step=1.5)


def test_gradcheck_spring(field):
    v, f = octahedron(field)
    topo = MeshTopology(f, vertices=v)
    g = torch.Generator().manual_seed(1)
    x = (v + 0.02 * torch.randn(v.shape, generator=g, dtype=F64)).requires_grad_(True)
    rest = (0.9 * topo.initial_edge_lengths).requires_grad_(True)
    c = field.centers.clone().requires_grad_(True)

    def fn(x, rest, c):
        return spring_fairing(x, topo, BlobField(c, radii=1.0), 0.0, iterations=2, step=0.7, rest_lengths=rest,
                              projection_iterations=2)

    assert torch.autograd.gradcheck(fn, (x, rest, c))


def test_gradcheck_laplacian(field):
    v, f = octahedron(field)
    topo = MeshTopology(f, vertices=v)
    g = torch.Generator().manual_seed(2)
    x = (v + 0.02 * torch.randn(v.shape, generator=g, dtype=F64)).requires_grad_(True)
    assert torch.autograd.gradcheck(lambda x: laplacian_fairing(x, topo, field, 0.0, iterations=2,
                                                                projection_iterations=2), (x,))


# ------------------------------------------------------------------------------- registry, strict options
def test_fairings_registry_builds_both_operators(field, mesh):
    from torchsurf.fairing import FAIRINGS, make_fairing

    assert sorted(FAIRINGS) == ["laplacian", "spring"]
    assert FAIRINGS.get("spring") is SpringFairing and FAIRINGS.get("laplacian") is LaplacianFairing
    _, _, topo, vd = mesh
    fair = make_fairing("laplacian", iterations=2, step=0.3)
    assert isinstance(fair, LaplacianFairing) and fair.iterations == 2 and fair.step == 0.3
    torch.testing.assert_close(fair(vd, topo, field, 0.0), laplacian_fairing(vd, topo, field, 0.0, iterations=2, step=0.3),
                               rtol=0, atol=0)
    with pytest.raises(ValueError, match=r"unknown fairing 'sprng' \(did you mean 'spring'\?\)"):
        make_fairing("sprng")
    with pytest.raises(TypeError, match=r"fairing 'laplacian' got an unknown option 'inner_steps'.*valid options: "
                                        r"\['iterations', 'projection_iterations', 'step'\]"):
        make_fairing("laplacian", inner_steps=2)


@pytest.mark.parametrize("fn, kw", [
    (spring_fairing, {"iteratons": 2}), (laplacian_fairing, {"stepp": 0.1}), (SpringFairing, {"fairing_iters": 0}),
    (LaplacianFairing, {"projection_iters": 1}), (spring_rest_lengths, {"tt": 0.0}),
    (spring_displacement, {"inner_step": 2}),
])
def test_unknown_fairing_option_raises_type_error(fn, kw):
    (bad,) = kw
    with pytest.raises(TypeError, match=rf"got an unknown option '{bad}'.*valid options: \["):
        fn(**kw)


@pytest.mark.parametrize("kw", [{"iterations": True}, {"projection_iterations": -1}, {"step": True}])
def test_bool_and_negative_counts_rejected(kw):
    with pytest.raises(ValueError, match=next(iter(kw))):
        SpringFairing(**kw)
