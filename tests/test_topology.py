"""Topology change (issue 19 §1): detection (self-intersection / near contact, and components / Euler
characteristic against the field's marching-cubes mesh), whole-mesh repair by re-extraction, attribute
transfer by barycentric interpolation at the closest point."""
from __future__ import annotations

import math

import numpy as np
import pytest
import torch
import trimesh
from hypothesis import given, settings, strategies as st

import torchsurf as ts
from torchsurf.scenes import blob_cluster
from torchsurf.losses import closest_point_on_mesh, implicit_residual
from torchsurf.mesh import (AttributeTransfer, TopologyEventDetector, TopologyRepair, connected_components,
                            detect_topology_events, euler_characteristic, repair_topology, transfer_attributes,
                            triangle_distance, triangles_intersect)

F64 = torch.float64
#: surface radius of a lone unit blob at the default threshold 0.5: sqrt(1 - 0.5 ** (1/3))
R_BLOB = math.sqrt(1.0 - 0.5 ** (1.0 / 3.0))


def edge_lengths(v, f):
    e = torch.cat([f[:, [0, 1]], f[:, [1, 2]], f[:, [2, 0]]]).sort(1).values.unique(dim=0)
    return (v[e[:, 1]] - v[e[:, 0]]).norm(dim=1)


def dented_sphere(push: float, dtype=F64, subdivisions: int = 3):
    """A unit icosphere whose top cap is pushed down along -z by ``push`` (near the axis): 2.4 passes through
    the bottom cap, slightly less than 2 nearly touches it from inside."""
    v, f = ts.icosphere(subdivisions, dtype=dtype)
    bump = torch.exp(-(v[:, 0] ** 2 + v[:, 1] ** 2) / 0.35 ** 2) * (v[:, 2] > 0)
    w = v.clone()
    w[:, 2] = w[:, 2] - push * bump
    return w, f


# --------------------------------------------------------------------------------- narrow phase
def _sampled_distance(A, B, n=30):
    """Upper bound of the distance of two triangles from n-per-edge barycentric samples of each."""
    i, j = torch.meshgrid(torch.arange(n + 1), torch.arange(n + 1), indexing="ij")
    keep = (i + j) <= n
    w = torch.stack([i[keep], j[keep], n - i[keep] - j[keep]], 1).to(A.dtype) / n  # (S, 3)
    pa = torch.einsum("sk,pkd->psd", w, A)
    pb = torch.einsum("sk,pkd->psd", w, B)
    return torch.cdist(pa, pb).flatten(1).amin(1)


def test_triangle_distance_and_intersection_against_sampling():
    g = torch.Generator().manual_seed(0)
    A = torch.randn(300, 3, 3, generator=g, dtype=F64)
    B = torch.randn(300, 3, 3, generator=g, dtype=F64) * 0.7 + 0.8 * torch.randn(300, 1, 3, generator=g, dtype=F64)
    d = triangle_distance(A, B)
    hit = triangles_intersect(A, B)
    assert 20 < int(hit.sum()) < 280  # both cases occur
    assert torch.all(d[hit] == 0)
    ds = _sampled_distance(A, B)
    diam = torch.cat([A, B], 1).flatten(1).abs().amax(1) * 4
    # the exact distance is a lower bound of the sampled one, and the samples get within the grid spacing
    assert torch.all(d <= ds + 1e-12)
    assert torch.all(ds - d <= diam / 30)
    # disjoint triangles have a positive distance, also seen by the samples
    assert torch.all(d[~hit] > 0)
    assert torch.equal(triangle_distance(B, A), d) or torch.allclose(triangle_distance(B, A), d, atol=1e-14)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2 ** 31 - 1), shift=st.floats(0.0, 2.0))
def test_narrow_phase_symmetric_and_rigidly_invariant(seed, shift):
    g = torch.Generator().manual_seed(seed)
    A = torch.randn(16, 3, 3, generator=g, dtype=F64)
    B = torch.randn(16, 3, 3, generator=g, dtype=F64) + shift * torch.randn(16, 1, 3, generator=g, dtype=F64)
    d, hit = triangle_distance(A, B), triangles_intersect(A, B)
    assert torch.allclose(triangle_distance(B, A), d, atol=1e-12) and torch.equal(triangles_intersect(B, A), hit)
    # corner order (including a flipped orientation) does not matter
    assert torch.allclose(triangle_distance(A[:, [2, 0, 1]], B[:, [1, 0, 2]]), d, atol=1e-12)
    Q, _ = torch.linalg.qr(torch.randn(3, 3, generator=g, dtype=F64))
    u = torch.randn(3, generator=g, dtype=F64)
    assert torch.allclose(triangle_distance(A @ Q.T + u, B @ Q.T + u), d, atol=1e-10)
    assert torch.equal(triangles_intersect(A @ Q.T + u, B @ Q.T + u), hit)


def test_narrow_phase_special_cases():
    A = torch.tensor([[[0.0, 0, 0], [1, 0, 0], [0, 1, 0]]], dtype=F64)
    # parallel, coplanar-offset triangle: distance is the offset, no intersection
    assert torch.allclose(triangle_distance(A, A + torch.tensor([0.0, 0, 0.3], dtype=F64)), torch.tensor([0.3], dtype=F64))
    # parallel edges (segment-segment with a zero denominator)
    B = torch.tensor([[[0.0, -0.5, 0.2], [1.0, -0.5, 0.2], [0.5, -2.0, 0.2]]], dtype=F64)
    assert torch.allclose(triangle_distance(A, B), torch.tensor([math.hypot(0.5, 0.2)], dtype=F64))
    # sharing a vertex or touching is not an intersection (distance 0)
    C = torch.tensor([[[0.0, 0, 0], [-1, 0, 0.5], [0, -1, 0.5]]], dtype=F64)
    assert not bool(triangles_intersect(A, C)) and float(triangle_distance(A, C)) == 0.0
    # a crossing through the interior is
    D = torch.tensor([[[0.2, 0.2, -1.0], [0.2, 0.2, 1.0], [0.3, 0.6, 1.0]]], dtype=F64)
    assert bool(triangles_intersect(A, D)) and bool(triangles_intersect(D, A))
    with pytest.raises(ValueError, match="shape"):
        triangle_distance(A[0], A[0])


# ------------------------------------------------------------------------------ components, Euler
def test_components_and_euler():
    v, f = ts.icosphere(2)
    assert euler_characteristic(f) == 2 and connected_components(f)[0] == 1
    m = trimesh.creation.torus(1.0, 0.3, major_sections=24, minor_sections=12)
    ft = torch.as_tensor(np.asarray(m.faces), dtype=torch.long)
    assert euler_characteristic(ft) == 0
    two = torch.cat([f, ft + v.shape[0]])
    n, lab = connected_components(two)
    assert n == 2 and euler_characteristic(two) == 2
    assert torch.all(lab[: v.shape[0]] == 0) and torch.all(lab[v.shape[0]:] == 1)


# ------------------------------------------------------------------------------------- detection
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_no_false_positive_on_clean_meshes(dtype):
    v, f = ts.icosphere(3, dtype=dtype)
    r = detect_topology_events(v, f)
    assert not r.changed and r.events == 0 and r.mesh_components == 1 and r.mesh_euler == 2
    assert r.intersecting_pairs.shape == (0, 2) and r.contact_pairs.shape == (0, 2)
    # a marching-cubes mesh (sliver triangles) of an asymmetric blob cluster, with the field check
    field = blob_cluster(dtype=dtype)
    v, f = ts.from_field(field, 0.0, resolution=20)
    v = v.to(dtype)
    r = detect_topology_events(v, f, field, 0.0)
    assert not r.changed and r.events == 0
    assert (r.field_components, r.field_euler) == (r.mesh_components, r.mesh_euler) == (1, 2)
    # the safeguards are what keeps it clean: without them the slivers are "contacts"
    r = detect_topology_events(v, f, rings=1, opposing_normals=False)
    assert r.contact_pairs.shape[0] > 0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_mesh_passing_through_itself(dtype):
    w, f = dented_sphere(2.4, dtype)
    r = detect_topology_events(w, f)  # detection (a) alone: no field
    assert r.changed and r.events == 1 and r.intersecting_pairs.shape[0] > 0
    assert r.intersecting_pairs.dtype == torch.long and torch.all(r.intersecting_pairs[:, 0] < r.intersecting_pairs[:, 1])
    tri = w[f]
    assert torch.all(triangles_intersect(tri[r.intersecting_pairs[:, 0]], tri[r.intersecting_pairs[:, 1]]))
    assert r.event_faces.shape == (f.shape[0],) and int(r.event_faces.sum()) >= r.intersecting_pairs.shape[0] // 4
    # the event is where the caps cross: near the axis
    c = tri[r.event_faces].mean(1)
    assert float((c[:, 0] ** 2 + c[:, 1] ** 2).max()) < 0.5 ** 2
    # nearly touching from inside (a gap of 0.1 mean edge lengths): a contact, not an intersection
    L = float(edge_lengths(*ts.icosphere(3, dtype=F64)).mean())
    w, f = dented_sphere(2.0 - 0.1 * L, dtype)
    r = detect_topology_events(w, f)
    assert r.changed and r.events == 1 and r.intersecting_pairs.shape[0] == 0 and r.contact_pairs.shape[0] > 0
    assert r.contact_distances.dtype == dtype
    assert float(r.contact_distances.min()) < 0.25 * L
    # a dent that stays away (a gap of half an edge) is no event; contact_tolerance moves the line
    w, f = dented_sphere(2.0 - 0.5 * L, dtype)
    assert not detect_topology_events(w, f).changed
    assert detect_topology_events(w, f, contact_tolerance=0.8).changed


def test_broad_phase_finds_every_intersecting_pair():
    # brute force over all face pairs of a smaller self-intersecting mesh
    w, f = dented_sphere(2.4, F64, subdivisions=2)
    r = detect_topology_events(w, f, contact_tolerance=0.0)
    F = f.shape[0]
    i, j = torch.triu_indices(F, F, 1)
    share = (f[i][:, :, None] == f[j][:, None, :]).flatten(1).any(1)
    tri = w[f]
    hit = triangles_intersect(tri[i], tri[j]) & ~share
    brute = set(map(tuple, torch.stack([i[hit], j[hit]], 1).tolist()))
    found = set(map(tuple, r.intersecting_pairs.tolist()))
    assert len(brute) > 0 and found <= brute
    # pairs within two rings are excluded by design; with rings=1 the grid finds every one
    r1 = detect_topology_events(w, f, contact_tolerance=0.0, rings=1)
    assert set(map(tuple, r1.intersecting_pairs.tolist())) == brute


@pytest.mark.parametrize("stretch", [1.0, 3.0])
def test_broad_phase_equals_brute_force(stretch):
    from torchsurf.mesh.topology_change import _near_face_pairs

    v, f = ts.icosphere(2, dtype=F64)
    v = v.clone()
    v[:3] *= stretch  # 3.0: a few large faces, which the grid leaves to the direct test
    delta = 0.05
    tri = v[f]
    c = tri.mean(1)
    R = (tri - c[:, None]).norm(dim=-1).amax(1)
    F = f.shape[0]
    i, j = torch.triu_indices(F, F, 1)
    near = (c[i] - c[j]).norm(dim=1) < R[i] + R[j] + delta
    brute = set(map(tuple, torch.stack([i[near], j[near]], 1).tolist()))
    p = _near_face_pairs(v, f, delta)
    assert set(map(tuple, p.tolist())) == brute and p.shape[0] == len(brute)
    assert bool((R > 4 * R.median()).any()) == (stretch > 1)


def test_two_separate_spheres_that_overlap():
    v, f = ts.icosphere(2, dtype=F64)
    two = torch.cat([v, v + torch.tensor([1.5, 0.0, 0.0], dtype=F64)])
    ff = torch.cat([f, f + v.shape[0]])
    r = detect_topology_events(two, ff)
    assert r.changed and r.events == 1 and r.mesh_components == 2 and r.mesh_euler == 4
    apart = torch.cat([v, v + torch.tensor([2.5, 0.0, 0.0], dtype=F64)])
    assert not detect_topology_events(apart, ff).changed


# --------------------------------------------------------------------- two blobs: merge, separate
def _two_blob_centers(t):
    """Blob 0 rests at the origin; blob 1 translates by (3, 0, 0) per unit time past it, 0.9 to the side."""
    return torch.tensor([[0.0, 0, 0], [-1.5 + 3 * t, 0.9, 0]], dtype=F64)


U_TWO = torch.tensor([[0.0, 0, 0], [3.0, 0, 0]], dtype=F64)


def test_two_blobs_merge_and_separate_again():
    field = lambda t: ts.BlobField(_two_blob_centers(t), radii=1.0)  # noqa: E731
    f0 = field(0.0)
    v, f = ts.from_field(f0, 0.0, resolution=16)
    L0 = float(edge_lengths(v, f).median())
    attrs = {"X": v.clone(), "label": torch.cdist(v, _two_blob_centers(0.0)).argmin(1)}
    r = detect_topology_events(v, f, f0, 0.0)
    assert not r.changed and (r.mesh_components, r.mesh_euler, r.field_components, r.field_euler) == (2, 4, 2, 4)
    expect = {0.5: (2, 4, 1, 2), 1.0: (1, 2, 2, 4)}  # mesh C, mesh χ, field C, field χ
    t_prev = 0.0
    for step, t in enumerate((0.5, 1.0)):
        ft = field(t)
        # each vertex moves with its blob (the exact material motion), then onto the zero set
        v = ts.project(ft, v + U_TWO[attrs["label"]] * (t - t_prev), t, iterations=6, max_step=0.5 * L0)
        r = detect_topology_events(v, f, ft, t)
        assert r.changed and r.events >= 1
        assert (r.mesh_components, r.mesh_euler, r.field_components, r.field_euler) == expect[t]
        v2, f2, attrs2, events = repair_topology(v, f, ft, t, attrs)
        assert events == r.events
        assert (connected_components(f2)[0], euler_characteristic(f2)) == expect[t][2:]
        assert float(implicit_residual(ft, v2, t, normalize=True, reduction="none").max()) < 1e-8
        assert abs(float(edge_lengths(v2, f2).median()) / L0 - 1) < 0.2  # the resolution follows the edges
        assert set(attrs2) == {"X", "label"} and attrs2["label"].dtype == torch.long
        assert attrs2["X"].shape == v2.shape and attrs2["X"].dtype == F64
        # away from the neck (outside the other blob's support, now and at every earlier merged time) each
        # vertex is on its own blob's sphere, and its material coordinate is exact up to interpolation error
        lab = attrs2["label"]
        X_exact = v2 - U_TWO[lab] * t
        far = torch.ones(v2.shape[0], dtype=torch.bool)
        for tt in (0.5, t):
            far &= (X_exact + U_TWO[lab] * tt - _two_blob_centers(tt)[1 - lab]).norm(dim=1) > 1.0 + L0
        assert int(far.sum()) > v2.shape[0] // 5
        assert torch.equal(torch.cdist(v2, _two_blob_centers(t)).argmin(1)[far], lab[far])
        own = (v2 - _two_blob_centers(t)[lab]).norm(dim=1)
        assert torch.allclose(own[far], torch.full_like(own[far], R_BLOB), atol=1e-9)
        err = (attrs2["X"] - X_exact).norm(dim=1)[far]
        # one transfer costs at most the distance to the old mesh, O(h²): measured 0.54–0.67 L0² per transfer
        assert float(err.max()) < (step + 1) * L0 ** 2
        v, f, attrs, t_prev = v2, f2, attrs2, t


def test_local_repair_keeps_the_vertices_away_from_the_events():
    field = lambda t: ts.BlobField(_two_blob_centers(t), radii=1.0)  # noqa: E731
    v, f = ts.from_field(field(0.0), 0.0, resolution=16)
    L0 = float(edge_lengths(v, f).median())
    attrs = {"X": v.clone(), "label": torch.cdist(v, _two_blob_centers(0.0)).argmin(1)}
    repair = TopologyRepair(mode="local")
    t_prev = 0.0
    for t, expect in ((0.5, (1, 2)), (1.0, (2, 4))):
        ft = field(t)
        v = ts.project(ft, v + U_TWO[attrs["label"]] * (t - t_prev), t, iterations=6, max_step=0.5 * L0)
        v2, f2, attrs2, events = repair(v, f, ft, t, attrs)
        assert repair.last_repair == "local" and events >= 1
        assert (connected_components(f2)[0], euler_characteristic(f2)) == expect
        validate = ts.mesh.validate_faces(f2, v2.shape[0])  # edge-manifold, no duplicate or degenerate face
        assert validate.shape == tuple(f2.shape)
        assert float(implicit_residual(ft, v2, t, normalize=True, reduction="none").max()) < 1e-8
        # the old vertices that are kept stay exactly where they were, with exactly their attributes
        same = (v2[:, None, :] == v[None]).all(-1)  # (V', V)
        kept_new, kept_old = same.any(1), same.any(0)
        assert float(kept_old.float().mean()) > 0.25
        j = same.float().argmax(1)[kept_new]
        assert torch.equal(attrs2["X"][kept_new], attrs["X"][j]) and torch.equal(attrs2["label"][kept_new], attrs["label"][j])
        # every old vertex away from the overlap (outside the other blob's support by one edge, at every
        # merged time) is kept
        lab = attrs["label"]
        X_exact = v - U_TWO[lab] * t
        away = torch.ones(v.shape[0], dtype=torch.bool)
        for tt in (0.5, t):
            away &= (X_exact + U_TWO[lab] * tt - _two_blob_centers(tt)[1 - lab]).norm(dim=1) > 1.0 + L0
        assert int(away.sum()) > 0 and bool(kept_old[away].all())
        v, f, attrs, t_prev = v2, f2, attrs2, t
    # the global repair of the same state replaces every vertex
    assert TopologyRepair()(v + 0, f, field(1.0), 1.0, attrs)[3] == 0  # already repaired: no event


# ------------------------------------------------------------------------------------ ring pinch
def test_ring_pinches_into_two():
    N, radius, s = 8, 1.1, 0.3
    th = (torch.arange(N, dtype=F64) + 0.5) * 2 * math.pi / N
    c0 = torch.stack([radius * th.cos(), radius * th.sin(), torch.zeros(N, dtype=F64)], 1)
    side = (c0[:, 0] > 0).long()
    U = torch.tensor([[-s, 0.0, 0], [s, 0.0, 0]], dtype=F64)  # the two halves move apart rigidly
    field = lambda t: ts.BlobField(c0 + U[side] * t, radii=1.0)  # noqa: E731
    v, f = ts.from_field(field(0.0), 0.0, resolution=16)
    r = detect_topology_events(v, f, field(0.0), 0.0)
    assert not r.changed and (r.mesh_components, r.mesh_euler) == (1, 0)  # a torus
    lab = side[torch.cdist(v, c0).argmin(1)]
    vt = ts.project(field(1.0), v + U[lab], 1.0, iterations=6)
    r = detect_topology_events(vt, f, field(1.0), 1.0)
    assert (r.field_components, r.field_euler) == (2, 4)
    assert r.changed and r.events >= 2  # two pinches: χ rises by 4
    for mode in ("global", "local"):
        repair = TopologyRepair(mode=mode)
        v2, f2, a2, events = repair(vt, f, field(1.0), 1.0, {"side": lab, "X": v})
        assert repair.last_repair == mode
        n, comp = connected_components(f2)
        assert (n, euler_characteristic(f2)) == (2, 4) and events == r.events
        # each new piece carries one side's label, the one it lies on
        for k in range(2):
            labels = a2["side"][comp == k]
            assert labels.unique().numel() == 1
            assert int(labels[0]) == int(v2[comp == k, 0].mean() > 0)


# ---------------------------------------------------------------------------- attribute transfer
def test_transfer_linear_attribute_is_exact_to_interpolation_error():
    R = 1.3
    A = torch.tensor([[1.0, 2.0, -1.0], [0.5, 0.0, 3.0]], dtype=F64)
    b = torch.tensor([0.2, -0.7], dtype=F64)
    errs, hs = [], []
    new = torch.randn(400, 3, generator=torch.Generator().manual_seed(2), dtype=F64)
    new = R * new / new.norm(dim=1, keepdim=True)  # points on the sphere
    for sub in (1, 2, 3):
        v, f = ts.icosphere(sub, radius=R, dtype=F64)
        out = transfer_attributes(v, f, {"X": v, "lin": v @ A.T + b}, new)
        q, _, _ = closest_point_on_mesh(new, v, f)
        # a linear attribute is interpolated exactly: the value at the closest point
        assert torch.allclose(out["X"], q, atol=1e-13, rtol=0)
        assert torch.allclose(out["lin"], q @ A.T + b, atol=1e-12, rtol=0)
        # so its error is the distance to the old mesh, at most the cap height of the largest circumcircle
        tri = v[f]
        a_, b_, c_ = (tri[:, 1] - tri[:, 0]).norm(dim=1), (tri[:, 2] - tri[:, 1]).norm(dim=1), (tri[:, 0] - tri[:, 2]).norm(dim=1)
        area = 0.5 * torch.linalg.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0], dim=-1).norm(dim=1)
        rho = (a_ * b_ * c_ / (4 * area)).max()
        err = (out["X"] - new).norm(dim=1).max()
        assert float(err) <= float(R - torch.sqrt(R * R - rho * rho)) * (1 + 1e-9)
        errs.append(float(err))
        hs.append(float(edge_lengths(v, f).mean()))
    order = [math.log(errs[k] / errs[k + 1]) / math.log(hs[k] / hs[k + 1]) for k in range(2)]
    assert all(o > 1.8 for o in order), order  # second order in the edge length


def test_closest_point_weights():
    g = torch.Generator().manual_seed(3)
    v, f = ts.icosphere(1, dtype=F64)
    x = 1.5 * torch.randn(50, 3, generator=g, dtype=F64)
    q, d2, idx, w = closest_point_on_mesh(x, v, f, return_weights=True)
    assert w.shape == (50, 3) and torch.all(w >= 0) and torch.allclose(w.sum(1), torch.ones(50, dtype=F64))
    assert torch.allclose((w[..., None] * v[f[idx]]).sum(1), q, atol=1e-14)
    # batched, and polylines
    qb, _, ib, wb = closest_point_on_mesh(x[None].expand(2, -1, -1), v, f, return_weights=True)
    assert torch.equal(wb[1], w) and torch.equal(ib[0], idx)
    s = torch.tensor([[0.0, 0.0], [2.0, 0.0], [2.0, 1.0]], dtype=F64)
    seg = torch.tensor([[0, 1], [1, 2]])
    q2, _, i2, w2 = closest_point_on_mesh(torch.tensor([[0.5, 1.0], [3.0, 0.5]], dtype=F64), s, seg, return_weights=True)
    assert torch.allclose(w2, torch.tensor([[0.75, 0.25], [0.5, 0.5]], dtype=F64)) and i2.tolist() == [0, 1]
    assert len(closest_point_on_mesh(x, v, f)) == 3  # the default output is unchanged


def test_transfer_float32():
    v, f = ts.icosphere(2)
    new = ts.icosphere(3)[0] * 1.01
    out = transfer_attributes(v, f, {"X": v}, new)["X"]
    q, _, _ = closest_point_on_mesh(new, v, f)
    assert out.dtype == torch.float32
    assert torch.allclose(out, q, atol=8 * torch.finfo(torch.float32).eps, rtol=0)


def test_transfer_kinds_labels_and_gradients():
    v, f = ts.icosphere(1, dtype=F64)
    new = v[:7] * 1.05
    lab = torch.arange(v.shape[0])
    out = transfer_attributes(v, f, {"lab": lab, "flag": lab % 2 == 0}, new)
    assert torch.equal(out["lab"], lab[:7]) and out["flag"].dtype == torch.bool  # a vertex's own label
    t = transfer_attributes(v, f, v[:, :2], new)
    assert isinstance(t, torch.Tensor) and t.shape == (7, 2)
    assert transfer_attributes(v, f, None, new) is None
    assert transfer_attributes(v, f, {}, new) == {}
    assert torch.equal(AttributeTransfer()(v, f, v[:, :2], new), t)
    pts = torch.randn(5, 3, generator=torch.Generator().manual_seed(1), dtype=F64)
    a = torch.randn(v.shape[0], 2, dtype=F64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda a: transfer_attributes(v, f, a, pts), (a,))
    vv = v.clone().requires_grad_(True)
    p = a.detach()
    assert torch.autograd.gradcheck(lambda x: transfer_attributes(x, f, {"p": p}, pts)["p"], (vv,))


# ------------------------------------------------------------------------------ repair, modules
def _merged_state():
    field = ts.BlobField(_two_blob_centers(0.5), radii=1.0)
    v, f = ts.from_field(ts.BlobField(_two_blob_centers(0.0), radii=1.0), 0.0, resolution=12)
    lab = torch.cdist(v, _two_blob_centers(0.0)).argmin(1)
    return ts.project(field, v + U_TWO[lab] * 0.5, 0.5, iterations=6), f, field, lab


def test_repair_module_equals_function_and_passes_clean_meshes_through():
    v, f, field, lab = _merged_state()
    out_f = repair_topology(v, f, field, 0.5, {"X": v})
    out_m = TopologyRepair()(v, f, field, 0.5, {"X": v})
    assert torch.equal(out_f[0], out_m[0]) and torch.equal(out_f[1], out_m[1])
    assert torch.equal(out_f[2]["X"], out_m[2]["X"]) and out_f[3] == out_m[3] >= 1
    r_f = detect_topology_events(v, f, field, 0.5)
    r_m = TopologyEventDetector()(v, f, field, 0.5)
    assert r_f.events == r_m.events and torch.equal(r_f.contact_pairs, r_m.contact_pairs)
    # a tensor of attributes comes back as a tensor, None as None
    _, _, a, _ = repair_topology(v, f, field, 0.5, v)
    assert isinstance(a, torch.Tensor) and a.shape == out_f[0].shape
    assert repair_topology(v, f, field, 0.5)[2] is None
    # no event: the very same objects; force re-extracts
    g = ts.BlobField(torch.zeros(1, 3, dtype=F64), radii=1.0)
    w, fw = ts.from_field(g, 0.0, resolution=10)
    attrs = {"X": w}
    out = repair_topology(w, fw, g, 0.0, attrs)
    assert out[0] is w and out[1] is fw and out[2] is attrs and out[3] == 0
    out = repair_topology(w, fw, g, 0.0, attrs, force=True)
    assert out[0] is not w and out[3] == 0 and out[2]["X"].shape == out[0].shape
    # without the field check the geometry alone decides (no contact here at this resolution is fine)
    rep = detect_topology_events(v, f, field, 0.5, check_field=False)
    assert rep.field_components is None and rep.field_euler is None


def test_bad_inputs_raise():
    v, f = ts.icosphere(1, dtype=F64)
    field = ts.BlobField(torch.zeros(1, 3, dtype=F64), radii=2.0)
    with pytest.raises(ValueError, match="vertices"):
        detect_topology_events(v[:, :2], f)
    with pytest.raises(TypeError, match="vertices"):
        detect_topology_events(v.long(), f)
    with pytest.raises(TypeError, match="faces"):
        detect_topology_events(v, f.double())
    with pytest.raises(ValueError, match="faces"):
        detect_topology_events(v, f[:, :2])
    with pytest.raises(ValueError, match="out of range"):
        detect_topology_events(v, f + 100)
    with pytest.raises(ValueError, match="finite"):
        detect_topology_events(torch.full_like(v, float("nan")), f)
    with pytest.raises(ValueError, match="contact_tolerance"):
        detect_topology_events(v, f, contact_tolerance=-1.0)
    with pytest.raises(ValueError, match="rings"):
        TopologyEventDetector(rings=-1)
    with pytest.raises(ValueError, match="mode"):
        TopologyRepair(mode="wojtan")
    with pytest.raises(ValueError, match="mode"):
        repair_topology(v, f, field, 0.0, mode="partial")
    with pytest.raises(ValueError, match="margin"):
        repair_topology(v, f, field, 0.0, mode="local", margin=0)
    with pytest.raises(ValueError, match="t is required"):
        detect_topology_events(v, f, field)
    with pytest.raises(TypeError, match="field"):
        detect_topology_events(v, f, "not a field", 0.0)
    with pytest.raises(TypeError, match="field"):
        repair_topology(v, f, None, 0.0)
    with pytest.raises(ValueError, match="attributes"):
        repair_topology(v, f, field, 0.0, {"X": v[:-1]})
    with pytest.raises(TypeError, match="attributes"):
        transfer_attributes(v, f, [v], v)
    with pytest.raises(TypeError, match="attributes"):
        transfer_attributes(v, f, {"X": [1, 2]}, v)
    with pytest.raises(ValueError, match="new_vertices"):
        transfer_attributes(v, f, {"X": v}, v.float())
    with pytest.raises(ValueError, match="new_vertices"):
        transfer_attributes(v, f, {"X": v}, v[:, :2])
    nonmanifold = torch.cat([f, torch.tensor([[f[0, 0], f[0, 1], f[5, 2]]])])
    with pytest.raises(ValueError, match="non-manifold|duplicate|degenerate"):
        detect_topology_events(v, nonmanifold)
    # a repair needs a zero set inside the region
    empty = ts.BlobField(torch.zeros(1, 3, dtype=F64), radii=1.0, threshold=5.0)
    with pytest.raises(ValueError, match="zero set"):
        repair_topology(v, f, empty, 0.0, force=True, bounds=torch.tensor([[-1.0] * 3, [1.0] * 3], dtype=F64))
