"""Issue 19 (topology repair cost at scale): the uniform-grid broad phase of ``closest_point_on_mesh``
(``search="grid"``) gives the blocked all-pairs search's answer (``search="brute"``) for points on, near and
far from the mesh, with the same gradients, and ``transfer_attributes`` inherits it."""
from __future__ import annotations

import math

import pytest
import torch
import trimesh

import torchsurf as ts
from torchsurf.losses import PointToMeshDistance, closest_point_on_mesh, point_to_mesh_distance
from torchsurf.losses import surface as surface_mod
from torchsurf.mesh import AttributeTransfer, transfer_attributes

DTYPES = [torch.float32, torch.float64]


# ------------------------------------------------------------------------------------------- meshes
def icosphere_mesh(dtype):
    m = trimesh.creation.icosphere(subdivisions=3, radius=1.3)
    return torch.tensor(m.vertices, dtype=dtype), torch.tensor(m.faces, dtype=torch.long)


def blob_mesh(dtype, resolution=20, shift=0.0):
    """Marching-cubes mesh of a 3-blob field (one component with a neck, uneven triangle sizes)."""
    c = torch.tensor([[0.0, 0.0, 0.0], [0.9 + shift, 0.1, 0.0], [0.3, 0.8, 0.2 - shift]], dtype=torch.float64)
    field = ts.BlobField(c, torch.tensor([1.2, 1.0, 0.9], dtype=torch.float64))
    v, f = ts.mesh.from_field(field, resolution=resolution, project_iterations=0)
    return v.to(dtype), f


def mixed_mesh(dtype):
    """Small faces (an icosphere) plus a few very large triangles (a floor, a wall), so the large-face path
    and the grid both decide points."""
    v, f = icosphere_mesh(torch.float64)
    big_v = torch.tensor([[-6.0, -6.0, -2.0], [6.0, -6.0, -2.0], [0.0, 7.0, -2.0],
                          [3.0, -5.0, -4.0], [3.0, 5.0, -4.0], [3.0, 0.0, 5.0]], dtype=torch.float64)
    n = v.shape[0]
    big_f = torch.tensor([[n, n + 1, n + 2], [n + 3, n + 4, n + 5]])
    # The large faces in the middle of the face list: index order matters for ties.
    h = f.shape[0] // 2
    return torch.cat([v, big_v]).to(dtype), torch.cat([f[:h], big_f, f[h:]])


MESHES = {"icosphere": icosphere_mesh, "blob": blob_mesh, "mixed": mixed_mesh}


def query_points(v, f, seed=0):
    """Points on (vertices: ties between faces; samples inside faces), near (normal offsets at several
    scales) and far (up to 20 mesh sizes away) from the mesh."""
    g = torch.Generator().manual_seed(seed)
    dt = v.dtype
    tri = v[f].double()
    w = torch.rand(400, 3, generator=g, dtype=torch.float64)
    w = w / w.sum(1, keepdim=True)
    k = torch.randint(0, f.shape[0], (400,), generator=g)
    on = torch.einsum("nk,nkd->nd", w, tri[k])
    size = float((v.double().amax(0) - v.double().amin(0)).max())
    scales = size * torch.logspace(-5, 0.5, 600, dtype=torch.float64)
    near = on[torch.randint(0, 400, (600,), generator=g)] + \
        scales[:, None] * torch.randn(600, 3, generator=g, dtype=torch.float64)
    far = v.double().mean(0) + size * torch.logspace(0, 1.3, 100, dtype=torch.float64)[:, None] * \
        torch.nn.functional.normalize(torch.randn(100, 3, generator=g, dtype=torch.float64), dim=1)
    return torch.cat([v.double(), on, near, far]).to(dt)


def assert_same(pg, pb):
    """Grid and brute outputs ``(closest, sq_dist, face)`` agree: the same squared distances to the bit, the
    same face (ties to the lowest index), hence the same closest points."""
    qg, dg, ig = pg[:3]
    qb, db, ib = pb[:3]
    assert torch.equal(dg, db)
    same = ig == ib
    # A different face only at an exact tie (equal distance, checked above).
    assert bool(same.all()), f"{int((~same).sum())} points chose another (tied) face"
    assert torch.equal(qg, qb)
    for a, b in zip(pg[3:], pb[3:]):
        assert torch.equal(a, b)


# ------------------------------------------------------------------------------------ equivalence
@pytest.mark.parametrize("dtype", DTYPES)
@pytest.mark.parametrize("name", sorted(MESHES))
def test_grid_equals_brute(name, dtype):
    v, f = MESHES[name](dtype)
    x = query_points(v, f)
    pg = closest_point_on_mesh(x, v, f, search="grid", return_weights=True)
    pb = closest_point_on_mesh(x, v, f, search="brute", return_weights=True)
    assert pg[0].dtype == dtype and pg[1].dtype == dtype and pg[2].dtype == torch.long
    assert_same(pg, pb)
    # The check has teeth: points really lie on, near and far from the mesh.
    d = pb[1].double().sqrt()
    size = float((v.double().amax(0) - v.double().amin(0)).max())
    assert float(d[: v.shape[0]].max()) < 1e-5 * size  # the vertices are on the mesh
    assert float(d.max()) > 5 * size


@pytest.mark.parametrize("dtype", DTYPES)
def test_grid_equals_brute_reextraction(dtype):
    """The use case: vertices of a slightly perturbed re-extraction against the old mesh."""
    v, f = blob_mesh(dtype, resolution=24)
    x, _ = blob_mesh(dtype, resolution=27, shift=0.02)
    assert_same(closest_point_on_mesh(x, v, f, search="grid"), closest_point_on_mesh(x, v, f, search="brute"))


def test_grid_ties_duplicate_and_degenerate_faces():
    """Duplicated faces (exact ties everywhere on them) and zero-area faces: the lowest index wins in both."""
    v, f = icosphere_mesh(torch.float64)
    g = torch.Generator().manual_seed(3)
    perm = torch.randperm(f.shape[0], generator=g)
    degenerate = torch.stack([f[:20, 0], f[:20, 0], f[:20, 1]], 1)  # a segment, as a triangle
    ff = torch.cat([f, f[perm[:100]], degenerate, f[perm[:50]].flip(1)])
    x = query_points(v, ff, seed=4)
    pg = closest_point_on_mesh(x, v, ff, search="grid")
    pb = closest_point_on_mesh(x, v, ff, search="brute")
    assert_same(pg, pb)
    # An exact duplicate (same corner order, so the same bits) never beats its original, of lower index.
    dup = (pb[2] >= f.shape[0]) & (pb[2] < f.shape[0] + 100)
    assert not bool(dup.any())
    assert bool((pg[2] >= f.shape[0] + 100).any())  # flipped copies / degenerate faces do win somewhere


def test_grid_equals_brute_polyline_2d():
    t = torch.linspace(0, 2 * math.pi, 301, dtype=torch.float64)[:-1]
    r = 1 + 0.3 * torch.cos(5 * t)
    v = torch.stack([r * torch.cos(t), r * torch.sin(t)], 1)
    e = torch.stack([torch.arange(300), (torch.arange(300) + 1) % 300], 1)
    g = torch.Generator().manual_seed(1)
    x = torch.cat([v, v + 0.05 * torch.randn(300, 2, generator=g, dtype=torch.float64),
                   8 * torch.randn(50, 2, generator=g, dtype=torch.float64)])
    assert_same(closest_point_on_mesh(x, v, e, search="grid", return_weights=True),
                closest_point_on_mesh(x, v, e, search="brute", return_weights=True))


def test_grid_equals_brute_batched():
    v, f = icosphere_mesh(torch.float64)
    x = query_points(v, f)
    vb = torch.stack([v, 0.7 * v + 0.1])
    xb = torch.stack([x, x.flip(0)])
    assert_same(closest_point_on_mesh(xb, vb, f, search="grid"), closest_point_on_mesh(xb, vb, f, search="brute"))
    dg = point_to_mesh_distance(xb, vb, f, reduction="none", search="grid")
    db = point_to_mesh_distance(xb, vb, f, reduction="none", search="brute")
    assert torch.equal(dg, db)


def test_grid_only_falls_back_for_far_points(monkeypatch):
    """Near points are settled by the grid; only points far from the mesh reach the all-faces search."""
    v, f = blob_mesh(torch.float64)
    x, _ = blob_mesh(torch.float64, resolution=23, shift=0.02)
    far = v.mean(0) + 50.0 * torch.tensor([[1.0, 0, 0], [0, -1.0, 0]], dtype=torch.float64)
    seen = []
    brute = surface_mod._nearest_face_brute

    def spy(p, tri, chunk_size):
        seen.append((p.shape[1], tri.shape[1]))
        return brute(p, tri, chunk_size)

    monkeypatch.setattr(surface_mod, "_nearest_face_brute", spy)
    closest_point_on_mesh(torch.cat([x, far]), v, f, search="grid")
    full = [n for n, nf in seen if nf == f.shape[0]]
    assert full == [2]  # the two far points, nothing else against every face


def test_auto_threshold(monkeypatch):
    calls = []
    grid = surface_mod._nearest_face_grid
    monkeypatch.setattr(surface_mod, "_nearest_face_grid", lambda *a: calls.append(1) or grid(*a))
    v, f = icosphere_mesh(torch.float64)  # 1280 faces
    small = v[: max(1, surface_mod._GRID_MIN_PAIRS // f.shape[0] - 1)]
    closest_point_on_mesh(small, v, f)
    assert calls == []
    big = query_points(v, f)[: surface_mod._GRID_MIN_PAIRS // f.shape[0] + 1]
    assert_same(closest_point_on_mesh(big, v, f), closest_point_on_mesh(big, v, f, search="brute"))
    assert calls == [1]


# ------------------------------------------------------------------------------------- gradients
def test_grid_gradients_equal_brute():
    v0, f = blob_mesh(torch.float64)
    x0 = query_points(v0, f)[: 1500]
    grads = {}
    for search in ("grid", "brute"):
        x = x0.clone().requires_grad_(True)
        v = v0.clone().requires_grad_(True)
        q, d2, _ = closest_point_on_mesh(x, v, f, search=search)
        loss = point_to_mesh_distance(x, v, f, search=search) + (q * torch.cos(x)).sum() + d2.sin().sum()
        grads[search] = torch.autograd.grad(loss, (x, v))
    for a, b in zip(grads["grid"], grads["brute"]):
        assert torch.equal(a, b)
    assert float(grads["grid"][1].abs().sum()) > 0  # gradients reach the vertices


def test_grid_gradcheck():
    m = trimesh.creation.icosphere(subdivisions=1)  # 42 vertices, 80 faces: gradcheck perturbs each coordinate
    v, f = torch.tensor(m.vertices), torch.tensor(m.faces)
    g = torch.Generator().manual_seed(5)
    x = (v[:12] * (1 + 0.05 * torch.rand(12, 1, generator=g, dtype=torch.float64))).requires_grad_(True)
    vv = v.clone().requires_grad_(True)
    torch.autograd.gradcheck(lambda a, b: closest_point_on_mesh(a, b, f, search="grid")[:2], (x, vv))


# ------------------------------------------------------------------------------------ arguments
def test_bad_search_raises():
    v, f = icosphere_mesh(torch.float64)
    x = v[:5]
    for bad in ("kdtree", "", None, 1):
        with pytest.raises(ValueError, match="search"):
            closest_point_on_mesh(x, v, f, search=bad)
        with pytest.raises(ValueError, match="search"):
            point_to_mesh_distance(x, v, f, search=bad)
        with pytest.raises(ValueError, match="search"):
            PointToMeshDistance(search=bad)
        with pytest.raises(ValueError, match="search"):
            transfer_attributes(v, f, {"a": v}, x, search=bad)
        with pytest.raises(ValueError, match="search"):
            AttributeTransfer(search=bad)
    assert "search='grid'" in repr(PointToMeshDistance(search="grid"))
    assert "search='brute'" in repr(AttributeTransfer(search="brute"))


@pytest.mark.parametrize("search", ["auto", "grid", "brute"])
def test_empty_query_set(search):
    """No query points: the same ValueError naming the argument whatever the search (as before the grid)."""
    v, f = icosphere_mesh(torch.float64)
    empty = v[:0]
    with pytest.raises(ValueError, match="points must be non-empty"):
        closest_point_on_mesh(empty, v, f, search=search)
    with pytest.raises(ValueError, match="points must be non-empty"):
        point_to_mesh_distance(empty, v, f, search=search)
    with pytest.raises(ValueError, match="new_vertices is empty"):
        transfer_attributes(v, f, {"a": v}, empty, search=search)


# ---------------------------------------------------------------------------- attribute transfer
@pytest.mark.parametrize("dtype", DTYPES)
def test_transfer_attributes_grid_equals_brute(dtype):
    v, f = blob_mesh(dtype, resolution=22)
    nv, _ = blob_mesh(dtype, resolution=25, shift=0.03)
    attrs = {"pos": v.clone().requires_grad_(True), "s": torch.cos(3 * v[:, :1]),
             "label": (v[:, 0] > 0.3).long() + 2 * (v[:, 2] > 0).long()}
    vg = v.clone().requires_grad_(True)
    vb = v.clone().requires_grad_(True)
    og = transfer_attributes(vg, f, attrs, nv, search="grid")
    ob = transfer_attributes(vb, f, attrs, nv, search="brute")
    assert og.keys() == ob.keys()
    for k in og:
        assert og[k].dtype == ob[k].dtype
        assert torch.equal(og[k], ob[k]), k
    assert og["pos"].dtype == dtype
    gg = torch.autograd.grad(og["pos"].sum() + og["s"].square().sum(), (attrs["pos"], vg), allow_unused=True)
    gb = torch.autograd.grad(ob["pos"].sum() + ob["s"].square().sum(), (attrs["pos"], vb), allow_unused=True)
    for a, b in zip(gg, gb):
        assert (a is None) == (b is None)
        if a is not None:
            assert torch.equal(a, b)
    module = AttributeTransfer(search="grid")(v, f, attrs, nv)
    for k in og:
        assert torch.equal(module[k], og[k])
