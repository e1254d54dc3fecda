"""Remeshing (torchsurf.mesh.remesh): split / collapse / flip on tiny meshes, quality on stretched and
marching-cubes meshes, guards, attribute transfer, 2D polylines, gradcheck, dtypes, bad input, module."""
import math

import pytest
import torch
from hypothesis import given, settings, strategies as st

import torchsurf as ts
from torchsurf.mesh import Remesher, RemeshResult, remesh, triangle_angles, validate_faces
from torchsurf.mesh.remesh import _signed_volume
from torchsurf.scenes import blob_cluster

F64 = torch.float64
AXES = (3.0, 1.0, 1.0)


def ellipsoid(x, t):
    """``1 − Σ (x_i / a_i)²``, positive inside the ellipsoid with semi-axes (3, 1, 1)."""
    return 1.0 - ((x / torch.tensor(AXES, dtype=x.dtype, device=x.device)) ** 2).sum(-1)


def circle(x, t):
    return 1.0 - (x * x).sum(-1)


def stretched_sphere(subdivisions=3, dtype=F64):
    v, f = ts.icosphere(subdivisions, dtype=dtype)
    return v * torch.tensor(AXES, dtype=dtype), f  # on the ellipsoid: long edges along x


def edges_of(faces):
    if faces.shape[1] == 2:
        return faces
    e = torch.sort(faces[:, [0, 1, 1, 2, 2, 0]].reshape(-1, 2), dim=1).values
    return torch.unique(e, dim=0)


def edge_lengths(v, faces):
    e = edges_of(faces)
    return (v[e[:, 1]] - v[e[:, 0]]).norm(dim=1)


def assert_healthy(v, faces, closed=True):
    """Manifold, no degenerate or duplicate faces, consistent orientation, every vertex used, finite."""
    assert torch.isfinite(v).all()
    validate_faces(faces, v.shape[0])  # raises on degenerate / duplicate faces and non-manifold edges
    used = torch.zeros(v.shape[0], dtype=torch.bool)
    used[faces.reshape(-1)] = True
    assert used.all(), "unreferenced vertex"
    if faces.shape[1] == 3:
        h = torch.stack([faces.reshape(-1), faces[:, [1, 2, 0]].reshape(-1)], 1)
        keys = h[:, 0] * v.shape[0] + h[:, 1]
        assert torch.unique(keys).numel() == keys.numel(), "a directed edge used twice: orientation flipped"
        if closed:
            rev = h[:, 1] * v.shape[0] + h[:, 0]
            assert torch.isin(rev, keys).all(), "an edge with a single face on a closed mesh"
    else:
        assert (torch.bincount(faces[:, 0], minlength=v.shape[0]) <= 1).all()
        assert (torch.bincount(faces[:, 1], minlength=v.shape[0]) <= 1).all()


def euler(v, faces):
    return v.shape[0] - edges_of(faces).shape[0] + faces.shape[0]


def min_angle_deg(v, f):
    return math.degrees(float(triangle_angles(v, f).min()))


NO_OPS = dict(flip=None, relax_weight=0.0)


# ------------------------------------------------------------------------------------------ split
class TestSplit:
    def test_single_split_of_a_quad(self):
        v = torch.tensor([[0.0, 0, 0], [1, 0, 0], [1, 1, 0], [0, 1, 0]], dtype=F64)
        f = torch.tensor([[0, 1, 2], [0, 2, 3]])
        out = remesh(v, f, target_length=1.0, lo=0.01, hi=1.2, iterations=1, **NO_OPS)
        assert out.info["splits"] == 1 and out.info["collapses"] == 0
        assert out.vertices.shape == (5, 3) and out.faces.shape == (4, 3)
        assert torch.allclose(out.vertices[4], torch.tensor([0.5, 0.5, 0.0], dtype=F64))
        assert_healthy(out.vertices, out.faces, closed=False)
        # every new face keeps the +z orientation of the input
        p = out.vertices[out.faces]
        n = torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], dim=-1)
        assert (n[:, 2] > 0).all()

    def test_counts_and_lengths_closed(self):
        v, f = stretched_sphere(1)
        L = 0.4
        out = remesh(v, f, target_length=L, lo=1e-3, iterations=1, max_passes=50, **NO_OPS)
        s = out.info["splits"]
        assert s > 0 and out.info["collapses"] == 0
        assert out.vertices.shape[0] == v.shape[0] + s and out.faces.shape[0] == f.shape[0] + 2 * s
        assert float(edge_lengths(out.vertices, out.faces).max()) <= 4 / 3 * L
        assert_healthy(out.vertices, out.faces)
        assert euler(out.vertices, out.faces) == 2
        # a midpoint split keeps a linear attribute exact and the volume unchanged (the faces stay planar)
        X = out.attributes
        assert X == {}
        out2 = remesh(v, f, target_length=L, lo=1e-3, iterations=1, max_passes=50, attributes={"X": 2 * v + 1}, **NO_OPS)
        assert torch.allclose(out2.attributes["X"], 2 * out2.vertices + 1, atol=1e-14)
        assert abs(out2.info["volume_change"]) < 1e-13

    def test_split_projects_onto_field(self):
        v, f = stretched_sphere(1)
        out = remesh(v, f, ellipsoid, target_length=0.4, lo=1e-3, iterations=1, max_passes=50, project_iterations=6, **NO_OPS)
        assert float(ellipsoid(out.vertices, 0.0).abs().max()) < 1e-12


# --------------------------------------------------------------------------------------- collapse
class TestCollapse:
    def test_single_collapse(self):
        v, f = ts.icosphere(0, dtype=F64)
        nb = int(f[(f == 0).any(1)].reshape(-1).unique()[1])  # a neighbour of vertex 0
        v = v.clone()
        v[nb] = v[0] + 0.1 * (v[nb] - v[0])
        a, b = v[0].clone(), v[nb].clone()
        out = remesh(v, f, target_length=1.05, lo=0.3, hi=10.0, iterations=1, attributes={"c": torch.arange(12.0, dtype=F64)},
                     max_volume_change=None, sliver_angle=0.0, max_normal_change=180.0, **NO_OPS)
        assert out.info["collapses"] == 1
        assert out.vertices.shape == (11, 3) and out.faces.shape == (18, 3)
        assert_healthy(out.vertices, out.faces)
        mid = 0.5 * (a + b)
        k = int((out.vertices - mid).norm(dim=1).argmin())
        assert torch.allclose(out.vertices[k], mid, atol=1e-15)
        assert float(out.attributes["c"][k]) == pytest.approx(0.5 * nb)  # average of 0 and nb

    def test_tetrahedron_cannot_collapse(self):
        v = torch.tensor([[1.0, 1, 1], [1, -1, -1], [-1, 1, -1], [-1, -1, 1]], dtype=F64)
        f = torch.tensor([[0, 1, 2], [0, 2, 3], [0, 3, 1], [1, 3, 2]])
        f = f if float(_signed_volume(v, f, v.mean(0))) > 0 else f.flip(1)
        out = remesh(v, f, target_length=10.0, iterations=1, **NO_OPS)
        assert out.info["collapses"] == 0 and out.info["collapses_rejected"] == 6
        assert torch.equal(out.faces, f)

    @settings(max_examples=8, deadline=None)
    @given(st.integers(0, 2 ** 31 - 1), st.floats(1.5, 4.0))
    def test_aggressive_coarsening_stays_manifold(self, seed, scale):
        # random jitter, then a target several times the mean edge: many collapses, the genus must stay 0
        g = torch.Generator().manual_seed(seed)
        v, f = ts.icosphere(2, dtype=F64)
        v = v * (1 + 0.1 * torch.rand(v.shape[0], 1, generator=g, dtype=F64))
        L = scale * float(edge_lengths(v, f).mean())
        out = remesh(v, f, target_length=L, iterations=3, max_volume_change=None)
        assert out.info["collapses"] > 0
        assert_healthy(out.vertices, out.faces)
        assert euler(out.vertices, out.faces) == 2
        assert min_angle_deg(out.vertices, out.faces) > 5.0


# ------------------------------------------------------------------------------------------- flip
class TestFlip:
    def test_flip_of_a_thin_rhombus(self):
        v = torch.tensor([[-1.0, 0, 0], [1, 0, 0], [0, 0.3, 0], [0, -0.3, 0]], dtype=F64)
        f = torch.tensor([[0, 1, 2], [1, 0, 3]])
        before = min_angle_deg(v, f)
        out = remesh(v, f, target_length=1.0, lo=0.01, hi=10.0, iterations=1, relax_weight=0.0)
        assert out.info["flips"] == 1
        assert_healthy(out.vertices, out.faces, closed=False)
        assert {tuple(sorted(r)) for r in out.faces.tolist()} == {(0, 2, 3), (1, 2, 3)}
        assert min_angle_deg(out.vertices, out.faces) > before
        p = out.vertices[out.faces]
        assert (torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], dim=-1)[:, 2] > 0).all()

    def test_no_flip_when_it_would_not_improve(self):
        v = torch.tensor([[-0.3, 0, 0], [0.3, 0, 0], [0, 1, 0], [0, -1, 0]], dtype=F64)  # already the short diagonal
        f = torch.tensor([[0, 1, 2], [1, 0, 3]])
        out = remesh(v, f, target_length=1.0, lo=0.01, hi=10.0, iterations=1, relax_weight=0.0)
        assert out.info["flips"] == 0 and torch.equal(out.faces, f)

    @pytest.mark.parametrize("criterion", ["delaunay", "valence"])
    def test_flips_on_a_closed_mesh(self, criterion):
        v, f = ts.from_field(blob_cluster(), 0.0, resolution=12)  # irregular valences, thin triangles
        out = remesh(v, f, target_length=1.0, lo=1e-6, hi=1e3, iterations=2, flip=criterion, relax_weight=0.0)
        assert out.info["flips"] > 0 and out.info["splits"] == out.info["collapses"] == 0
        assert out.vertices.shape == v.shape and torch.equal(out.vertices, v)  # flips move nothing
        assert_healthy(out.vertices, out.faces)
        assert euler(out.vertices, out.faces) == euler(v, f)
        if criterion == "delaunay":  # every flip raises the smaller angle of its pair: the global minimum cannot fall
            assert min_angle_deg(out.vertices, out.faces) >= min_angle_deg(v, f)
            worst = lambda f_: triangle_angles(v, f_).min(1).values  # noqa: E731
            assert float(worst(out.faces).mean()) > float(worst(f).mean())
            assert int((worst(out.faces) < math.radians(20)).sum()) < int((worst(f) < math.radians(20)).sum())
        else:
            val = lambda f_: ((torch.bincount(edges_of(f_).reshape(-1), minlength=v.shape[0]) - 6.0) ** 2).sum()  # noqa: E731
            assert float(val(out.faces)) < 0.8 * float(val(f))


# ------------------------------------------------------------------------------------------ quality
class TestQuality:
    def test_stretched_sphere_on_ellipsoid(self):
        v, f = stretched_sphere(3)
        assert min_angle_deg(v, f) < 20.0
        L = 0.6 * float(edge_lengths(v, f).mean())
        out = remesh(v, f, ellipsoid, attributes={"X": v}, target_length=L)
        assert_healthy(out.vertices, out.faces)
        assert euler(out.vertices, out.faces) == 2
        ang = triangle_angles(out.vertices, out.faces).min(1).values
        assert math.degrees(float(ang.min())) >= 25.0
        e = edge_lengths(out.vertices, out.faces) / L
        assert float(((e >= 0.8) & (e <= 4 / 3)).double().mean()) >= 0.95
        assert float(e.max()) <= 1.5 and float(e.min()) >= 0.6
        assert float(ellipsoid(out.vertices, 0.0).abs().max()) < 1e-12
        # vertices on the convex surface: the polyhedron is inside the ellipsoid, within its chord error
        exact = 4.0 / 3.0 * math.pi * 3.0
        vol = out.info["volume_after"]
        assert vol < exact and (exact - vol) / exact < 0.01
        # X = x is linear: it stays exact up to the chord (projection) distance, O(κ L²)
        kmax = 3.0  # largest principal curvature of the (3, 1, 1) ellipsoid, at the tips
        assert float((out.attributes["X"] - out.vertices).norm(dim=1).max()) <= kmax * L * L

    @pytest.mark.parametrize("relax", ["all", "touched"])
    def test_marching_cubes_blobs(self, relax):
        field = blob_cluster()
        v, f = ts.from_field(field, 0.0, resolution=16)
        assert min_angle_deg(v, f) < 5.0
        out = remesh(v, f, field, relax=relax)
        assert_healthy(out.vertices, out.faces)
        assert euler(out.vertices, out.faces) == euler(v, f)
        assert min_angle_deg(out.vertices, out.faces) >= 25.0
        assert float(field(out.vertices, 0.0).abs().max()) < 1e-10
        assert abs(out.info["volume_change"]) < 0.02

    def test_volume_guard_bounds_each_operation(self):
        # no field: collapses and flips change the volume; splits (planar) and no relaxation do not
        v, f = ts.icosphere(3, dtype=F64)
        L = 2.5 * float(edge_lengths(v, f).mean())
        res = []
        for bound in (1e-3, 1e-4):
            out = remesh(v, f, target_length=L, iterations=2, relax_weight=0.0, max_volume_change=bound)
            ops = out.info["collapses"] + out.info["flips"]
            assert ops > 0 and abs(out.info["volume_change"]) <= ops * bound
            res.append(out.info["collapses_rejected"])
        assert res[1] > res[0]

    def test_adaptive_targets_follow_curvature(self):
        v, f = stretched_sphere(3)
        L = float(edge_lengths(v, f).mean())
        for field in (ellipsoid, None):
            out = remesh(v, f, field, target_length=L, adaptive=True, curvature_factor=2.0)
            assert_healthy(out.vertices, out.faces)
            e = edges_of(out.faces)
            mid_x = out.vertices[e].mean(1)[:, 0].abs()
            le = edge_lengths(out.vertices, out.faces)
            tips, waist = le[mid_x > 2.7].mean(), le[mid_x < 0.5].mean()
            assert float(waist / tips) > 1.3, (field, float(waist / tips))

    def test_iterations_zero_is_identity(self):
        v, f = stretched_sphere(1)
        out = remesh(v, f, iterations=0, attributes={"X": v})
        assert torch.equal(out.vertices, v) and torch.equal(out.faces, f) and torch.equal(out.attributes["X"], v)


# ------------------------------------------------------------------------------------- attributes
class TestAttributes:
    def test_affine_attributes_exact_on_a_plane(self):
        # on a plane every interpolation (edge midpoint, barycentric after relaxation) is exact for an affine map
        g = torch.Generator().manual_seed(3)
        n = 9
        xs = torch.linspace(0, 1, n, dtype=F64)
        gx, gy = torch.meshgrid(xs, xs * 0.3, indexing="ij")  # anisotropic grid: thin triangles
        v = torch.stack([gx.reshape(-1), gy.reshape(-1), torch.zeros(n * n, dtype=F64)], 1)
        inner = (v[:, 0] > 0) & (v[:, 0] < 1) & (v[:, 1] > 0) & (v[:, 1] < 0.3)
        v[inner, :2] += 0.01 * torch.randn(int(inner.sum()), 2, generator=g, dtype=F64)
        i = torch.arange(n * n).reshape(n, n)
        a, b, c, d = i[:-1, :-1].reshape(-1), i[1:, :-1].reshape(-1), i[1:, 1:].reshape(-1), i[:-1, 1:].reshape(-1)
        f = torch.cat([torch.stack([a, b, c], 1), torch.stack([a, c, d], 1)])
        A = torch.tensor([[1.0, 2.0, 0.0], [-0.5, 0.3, 0.0]], dtype=F64)
        colour = v @ A.T + torch.tensor([0.1, 0.2], dtype=F64)
        out = remesh(v, f, attributes={"colour": colour, "X": v}, target_length=0.08)
        assert out.info["splits"] > 0 and out.info["flips"] > 0
        assert_healthy(out.vertices, out.faces, closed=False)
        assert torch.allclose(out.attributes["X"], out.vertices, atol=1e-13)
        assert torch.allclose(out.attributes["colour"], out.vertices @ A.T + torch.tensor([0.1, 0.2], dtype=F64), atol=1e-13)
        # the boundary is kept: its vertices never move
        assert float(out.vertices[:, 2].abs().max()) == 0.0

    def test_relax_touched_keeps_untouched_vertices_exact(self):
        # only one region needs work: vertices far from it keep their positions and attributes bit for bit
        v, f = ts.icosphere(3, dtype=F64)
        v = v * (1 + 3.0 * torch.relu(v[:, :1] - 0.7))  # a bump at x > 0.7: long edges there only
        X = torch.randn(v.shape[0], 3, dtype=F64, generator=torch.Generator().manual_seed(0))
        L = float(edge_lengths(ts.icosphere(3, dtype=F64)[0], f).mean())
        out_all = remesh(v, f, attributes={"X": X}, target_length=L, iterations=2)
        out = remesh(v, f, attributes={"X": X}, target_length=L, iterations=2, relax="touched")
        assert out.info["splits"] > 0
        assert_healthy(out.vertices, out.faces)
        far = v[:, 0] < -0.5
        d = torch.cdist(v[far], out.vertices, compute_mode="donot_use_mm_for_euclid_dist")
        k = d.argmin(1)
        assert float(d.min(1).values.max()) == 0.0  # still there, unmoved
        assert torch.equal(out.attributes["X"][k], X[far])
        d_all = torch.cdist(v[far], out_all.vertices, compute_mode="donot_use_mm_for_euclid_dist").min(1).values
        assert float(d_all.max()) > 0.0  # relax="all" moves them

    def test_relax_poor_moves_only_corners_of_poor_triangles(self):
        # relaxation alone (no split, collapse or flip): only corners of triangles below 30° may move
        v, f = stretched_sphere(2)
        X = torch.randn(v.shape[0], 3, dtype=F64, generator=torch.Generator().manual_seed(0))
        ang = triangle_angles(v, f).min(-1).values
        poor = torch.zeros(v.shape[0], dtype=torch.bool)
        poor[f[ang < math.radians(30.0)].reshape(-1)] = True
        assert 0 < int(poor.sum()) < v.shape[0]
        out = remesh(v, f, ellipsoid, attributes={"X": X}, lo=1e-6, hi=1e6, flip=None, iterations=1, relax="poor")
        assert torch.equal(out.faces, f)
        moved = (out.vertices != v).any(-1)
        assert bool(moved.any()) and not bool((moved & ~poor).any())
        assert torch.equal(out.attributes["X"][~poor], X[~poor])
        assert min_angle_deg(out.vertices, out.faces) > min_angle_deg(v, f)

    def test_attribute_shapes_kept(self):
        v, f = stretched_sphere(1)
        attrs = {"uv": torch.rand(v.shape[0], 2, dtype=F64), "rgb": torch.rand(v.shape[0], 3, 1, dtype=F64),
                 "s": torch.rand(v.shape[0], dtype=F64)}
        out = remesh(v, f, ellipsoid, attributes=attrs, target_length=0.3)
        Vn = out.vertices.shape[0]
        assert out.attributes["uv"].shape == (Vn, 2) and out.attributes["rgb"].shape == (Vn, 3, 1)
        assert out.attributes["s"].shape == (Vn,)
        # interpolation is convex: the values stay in the input's range
        for k, a in attrs.items():
            assert float(out.attributes[k].min()) >= float(a.min()) - 1e-12
            assert float(out.attributes[k].max()) <= float(a.max()) + 1e-12


# --------------------------------------------------------------------------------------- polyline
def uneven_circle(n=40, seed=0, dtype=F64):
    g = torch.Generator().manual_seed(seed)
    ang = torch.cumsum(torch.rand(n, generator=g, dtype=dtype) ** 3 + 0.02, 0)
    ang = 2 * math.pi * ang / ang[-1]
    v = torch.stack([ang.cos(), ang.sin()], 1)
    f = torch.stack([torch.arange(n), torch.arange(n).roll(-1)], 1)
    return v, f


class TestPolyline:
    def test_closed_circle(self):
        v, f = uneven_circle()
        L = 0.15
        le0 = edge_lengths(v, f)
        lmax = float(le0.max())
        assert float(le0.max()) > 4 / 3 * L and float(le0.min()) < 0.8 * L
        out = remesh(v, f, circle, attributes={"X": v}, target_length=L)
        assert out.info["splits"] > 0 and out.info["collapses"] > 0
        assert_healthy(out.vertices, out.faces)
        assert out.faces.shape[0] == out.vertices.shape[0]  # one closed loop
        e = edge_lengths(out.vertices, out.faces) / L
        assert float(e.max()) <= 4 / 3 and float(((e >= 0.8) & (e <= 4 / 3)).double().mean()) >= 0.9
        assert float(circle(out.vertices, 0.0).abs().max()) < 1e-12
        area = float(_signed_volume(out.vertices, out.faces, torch.zeros(2, dtype=F64)))
        assert 0 < math.pi - area < math.pi * 0.01  # orientation kept; inscribed polygon, chord error only
        # X = x is linear: off by the sagittas of the chords it was interpolated on (κ = 1): l²/8 for a
        # split of an input chord of length l, plus the smaller ones of its halves
        err = float((out.attributes["X"] - out.vertices).norm(dim=1).max())
        assert err <= lmax ** 2 / 6

    def test_open_polyline_keeps_its_ends(self):
        t = torch.linspace(0, 1, 12, dtype=F64) ** 2
        v = torch.stack([t, 0.1 * t], 1)
        f = torch.stack([torch.arange(11), torch.arange(1, 12)], 1)
        out = remesh(v, f, attributes={"X": v}, target_length=0.1)
        assert_healthy(out.vertices, out.faces, closed=False)
        assert out.faces.shape[0] == out.vertices.shape[0] - 1
        ends = out.vertices[[int(out.faces[0, 0]), int(out.faces[-1, 1])]]
        assert {tuple(r) for r in ends.tolist()} == {(0.0, 0.0), (1.0, 0.1)}
        assert torch.allclose(out.attributes["X"], out.vertices, atol=1e-15)  # straight: midpoints are exact

    @pytest.mark.parametrize("use_field", [True, False])
    def test_adaptive_ellipse(self, use_field):
        ang = torch.linspace(0, 2 * math.pi, 201, dtype=F64)[:-1]
        v = torch.stack([3 * ang.cos(), ang.sin()], 1)
        f = torch.stack([torch.arange(200), torch.arange(200).roll(-1)], 1)
        field = (lambda x, t: 1.0 - (x[..., 0] / 3) ** 2 - x[..., 1] ** 2) if use_field else None
        out = remesh(v, f, field, target_length=0.3, adaptive=True, curvature_factor=2.0)
        assert_healthy(out.vertices, out.faces)
        mid = out.vertices[out.faces].mean(1)[:, 0].abs()
        le = edge_lengths(out.vertices, out.faces)
        assert float(le[mid < 0.5].mean() / le[mid > 2.9].mean()) > 2.0  # κ = 1/3 at the waist, 3 at the tips

    @settings(max_examples=15, deadline=None)
    @given(st.integers(5, 60), st.integers(0, 2 ** 31 - 1), st.floats(0.05, 2.0), st.booleans())
    def test_random_loops_stay_one_loop(self, n, seed, target, use_field):
        v, f = uneven_circle(n, seed)
        out = remesh(v, f, circle if use_field else None, target_length=target)
        assert_healthy(out.vertices, out.faces)
        assert out.faces.shape[0] == out.vertices.shape[0] >= 3
        # one cycle: following the segments from vertex 0 visits every vertex
        nxt = torch.empty(out.vertices.shape[0], dtype=torch.long)
        nxt[out.faces[:, 0]] = out.faces[:, 1]
        seen, k = {0}, int(nxt[0])
        while k != 0:
            seen.add(k)
            k = int(nxt[k])
        assert len(seen) == out.vertices.shape[0]
        assert float(_signed_volume(out.vertices, out.faces, torch.zeros(2, dtype=F64))) > 0  # orientation kept

    def test_split_guard_rejects_a_chord_across_the_circle(self):
        # a chord spanning 196° of arc: its midpoint projects onto the wrong arc, which would fold the loop
        ang = torch.tensor([-2.8487, -2.1267, -0.5834, -0.4444, 0.0], dtype=F64)
        v = torch.stack([ang.cos(), ang.sin()], 1)
        f = torch.stack([torch.arange(5), torch.arange(5).roll(-1)], 1)
        out = remesh(v, f, circle, target_length=1.0)
        assert out.info["splits_rejected"] >= 1
        area = float(_signed_volume(out.vertices, out.faces, torch.zeros(2, dtype=F64)))
        assert area >= float(_signed_volume(v, f, torch.zeros(2, dtype=F64)))  # still counter-clockwise, no fold

    @pytest.mark.parametrize("dim", [2, 3])
    def test_inward_orientation_works_too(self, dim):
        if dim == 3:
            v, f = stretched_sphere(2)
            field = ellipsoid
        else:
            v, f = uneven_circle(40)
            field = circle
        a = remesh(v, f, field, target_length=0.3, relax_weight=0.0)
        b = remesh(v, f.flip(1), field, target_length=0.3, relax_weight=0.0)
        assert a.info["splits"] > 0 and b.info["splits_rejected"] == a.info["splits_rejected"] == 0
        assert b.info["volume_after"] == pytest.approx(-a.info["volume_after"], rel=0.02)

    def test_orientation_of_a_large_mesh_from_a_sample(self, monkeypatch):
        """Above ``_ORIENT_SAMPLE`` vertices the orientation sign is read from a sample of them: the same
        remesh as from every vertex, in both orientations."""
        import importlib

        R = importlib.import_module("torchsurf.mesh.remesh")  # the module; ts.mesh.remesh is the function
        v, f = stretched_sphere(4)  # 2562 vertices
        assert v.shape[0] > R._ORIENT_SAMPLE
        sample = R._ORIENT_SAMPLE
        for faces in (f, f.flip(1)):
            a = remesh(v, faces, ellipsoid, target_length=0.1, relax_weight=0.0, iterations=1)
            monkeypatch.setattr(R, "_ORIENT_SAMPLE", 10 ** 9)  # every vertex
            b = remesh(v, faces, ellipsoid, target_length=0.1, relax_weight=0.0, iterations=1)
            monkeypatch.setattr(R, "_ORIENT_SAMPLE", sample)
            assert a.info["splits"] > 0 and a.info["splits_rejected"] == 0
            assert torch.equal(a.vertices, b.vertices) and torch.equal(a.faces, b.faces)

    def test_triangle_loop_is_not_collapsed(self):
        v = torch.tensor([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]], dtype=F64)
        f = torch.tensor([[0, 1], [1, 2], [2, 0]])
        out = remesh(v, f, target_length=100.0)
        assert out.info["collapses"] == 0 and out.vertices.shape == (3, 2)


# ------------------------------------------------------------------------ attribute options (issue 18)
def _collapse_only(**kw):
    return dict(hi=1e9, flip=None, relax_weight=0.0, iterations=1, max_passes=10, **kw)


class TestAttributeOptions:
    def test_half_edge_collapse_keeps_the_kept_vertex_exact(self):
        # every surviving vertex is an input vertex: position and attributes bit for bit (no averaging)
        v, f = stretched_sphere(2)
        g = torch.Generator().manual_seed(4)
        attrs = {"X": v.clone(), "c": torch.randn(v.shape[0], 2, 3, generator=g, dtype=F64),
                 "id": torch.arange(v.shape[0], dtype=F64)}
        L = 1.6 * float(edge_lengths(v, f).mean())
        out = remesh(v, f, ellipsoid, attributes=attrs, target_length=L, collapse="half_edge", **_collapse_only())
        assert out.info["collapses"] > 20
        assert_healthy(out.vertices, out.faces)
        ids = out.attributes["id"].long()
        assert torch.equal(out.attributes["id"], ids.to(F64)) and torch.unique(ids).numel() == ids.numel()
        assert torch.equal(out.vertices, v[ids]) and torch.equal(out.attributes["X"], v[ids])
        assert torch.equal(out.attributes["c"], attrs["c"][ids])
        # the midpoint collapse does average: non-integer ids and moved positions
        mid = remesh(v, f, ellipsoid, attributes=attrs, target_length=L, **_collapse_only())
        assert mid.info["collapses"] > 20
        assert not torch.equal(mid.attributes["id"], mid.attributes["id"].round())

    def test_half_edge_collapse_in_a_full_remesh_keeps_quality(self):
        v, f = stretched_sphere(3)
        a = remesh(v, f, ellipsoid, attributes={"X": v}, target_length=0.3)
        b = remesh(v, f, ellipsoid, attributes={"X": v}, target_length=0.3, collapse="half_edge")
        assert b.info["collapses"] > 0
        assert_healthy(b.vertices, b.faces)
        assert min_angle_deg(b.vertices, b.faces) > 25.0 and min_angle_deg(a.vertices, a.faces) > 25.0
        assert float(edge_lengths(b.vertices, b.faces).max()) < 4.0 / 3.0 * 0.3  # the long-edge guard holds
        # known cost: a collapse into an endpoint makes longer new edges than one into the midpoint, so the
        # unchanged guard (no new edge above hi · L) rejects more and fewer short edges go (measured: 514
        # against 385 vertices here)
        assert a.vertices.shape[0] <= b.vertices.shape[0] < 1.5 * a.vertices.shape[0]

    def test_half_edge_first_falls_back_to_the_midpoint(self):
        # the midpoint collapse where no half-edge passes the guards: it coarsens like "midpoint", and the
        # vertices it did not merge at a midpoint are still input vertices, bit for bit
        v, f = ts.icosphere(3, dtype=F64)
        ids = {"r": torch.randn(v.shape[0], dtype=F64, generator=torch.Generator().manual_seed(5))}
        L = 1.5 * float(edge_lengths(v, f).mean())  # every edge below hi · L: collapses only
        opts = {**_collapse_only(), "hi": 4.0 / 3.0}
        out = {c: remesh(v, f, circle, attributes=ids, target_length=L, collapse=c, **opts)
               for c in ("midpoint", "half_edge", "half_edge_first")}
        first = out["half_edge_first"]
        assert_healthy(first.vertices, first.faces)
        assert all(o.info["splits"] == 0 for o in out.values())
        assert first.info["collapses"] > out["half_edge"].info["collapses"]
        n_mid, n_half = out["midpoint"].vertices.shape[0], out["half_edge"].vertices.shape[0]
        n_first = first.vertices.shape[0]
        assert n_first < n_half and abs(n_first - n_mid) < abs(n_half - n_mid)
        # random values: an average never equals an input value by chance (an average of integer ids can)
        hit = first.attributes["r"][:, None] == ids["r"][None, :]
        exact = hit.any(1)
        assert exact.double().mean() > 0.5 and not exact.all()
        assert torch.equal(first.vertices[exact], v[hit[exact].long().argmax(1)])

    def test_half_edge_collapse_2d(self):
        th = torch.linspace(0, 2 * math.pi, 65, dtype=F64)[:-1]
        th = th + 0.02 * torch.sin(5 * th)
        v = torch.stack([th.cos(), th.sin()], 1)
        n = v.shape[0]
        f = torch.stack([torch.arange(n), (torch.arange(n) + 1) % n], 1)
        out = remesh(v, f, circle, attributes={"id": torch.arange(n, dtype=F64)}, target_length=0.3,
                     collapse="half_edge", hi=10.0)
        assert out.info["collapses"] > 10
        assert_healthy(out.vertices, out.faces)
        ids = out.attributes["id"].long()
        assert torch.equal(out.attributes["id"], ids.to(F64)) and torch.equal(out.vertices, v[ids])

    @pytest.mark.parametrize("opts", [dict(), dict(split_attributes="projected"), dict(interpolation="gradient"),
                                      dict(collapse="half_edge_first", interpolation="gradient")])
    def test_affine_attributes_exact_on_a_plane_every_option(self, opts):
        n = 7
        xs = torch.linspace(0, 1, n, dtype=F64)
        gx, gy = torch.meshgrid(xs, xs * 0.3, indexing="ij")
        v = torch.stack([gx.reshape(-1), gy.reshape(-1), torch.zeros(n * n, dtype=F64)], 1)
        i = torch.arange(n * n).reshape(n, n)
        a, b, c, d = i[:-1, :-1].reshape(-1), i[1:, :-1].reshape(-1), i[1:, 1:].reshape(-1), i[:-1, 1:].reshape(-1)
        f = torch.cat([torch.stack([a, b, c], 1), torch.stack([a, c, d], 1)])
        A = torch.tensor([[1.0, 2.0, 0.0], [-0.5, 0.3, 0.0]], dtype=F64)
        colour = v @ A.T + torch.tensor([0.1, 0.2], dtype=F64)
        plane = lambda x, t: x[..., 2]  # noqa: E731 (a field: splits and relaxation project onto z = 0)
        out = remesh(v, f, plane, attributes={"colour": colour}, target_length=0.06, **opts)
        assert out.info["splits"] > 0
        assert torch.allclose(out.attributes["colour"], out.vertices @ A.T + torch.tensor([0.1, 0.2], dtype=F64),
                              atol=1e-12)

    def test_linear_attributes_follow_the_projection_on_a_sphere(self):
        # splits on the unit sphere: the projected midpoint leaves the chord, so the linear average of
        # A·x + b misses A·x' + b by about |A|·sagitta; the gradient correction follows x'
        v, f = ts.icosphere(2, dtype=F64)
        L = float(edge_lengths(v, f).mean())
        A = torch.tensor([[1.0, 2.0, -0.5], [-0.5, 0.3, 0.7]], dtype=F64)
        b = torch.tensor([0.1, 0.2], dtype=F64)
        err = {}
        for mode in ("linear", "gradient"):
            out = remesh(v, f, circle, attributes={"c": v @ A.T + b}, target_length=0.6 * L, lo=1e-6, iterations=1,
                         interpolation=mode, **NO_OPS)
            assert out.info["splits"] > 500
            err[mode] = float((out.attributes["c"] - (out.vertices @ A.T + b)).norm(dim=-1).max())
        assert err["linear"] > 0.02  # about |A| times the sagitta of a 0.3-long chord
        assert err["gradient"] < err["linear"] / 50

    def test_gradient_interpolation_with_nothing_to_split(self):
        # a pass with no split candidates (every edge below hi · L): the limiter sees zero rows
        v, f = ts.icosphere(2, dtype=F64)
        out = remesh(v, f, circle, attributes={"X": v.clone()}, hi=50.0, iterations=1, interpolation="gradient")
        assert out.info["splits"] == 0 and torch.isfinite(out.attributes["X"]).all()

    def test_gradient_correction_is_limited(self):
        # an attribute with a jump (0 | 100): the fitted gradients are large near it. The correction is at
        # most half the corners' spread about the linear value: an edge with equal corners keeps their value,
        # one across the jump stays within [25, 75], so nothing leaves [0, 100]
        v, f = ts.icosphere(2, dtype=F64)
        L = float(edge_lengths(v, f).mean())
        c = (v[:, :1] > 0).to(F64) * 100.0
        out = remesh(v, f, circle, attributes={"c": c}, target_length=0.6 * L, lo=1e-6, iterations=1,
                     interpolation="gradient", **NO_OPS)
        assert out.info["splits"] > 500
        assert float(out.attributes["c"].min()) >= 0.0 and float(out.attributes["c"].max()) <= 100.0

    def test_gradient_interpolation_keeps_the_mesh(self):
        # the option changes attributes only: positions and connectivity are those of interpolation="linear"
        v, f = stretched_sphere(2)
        X = torch.randn(v.shape[0], 3, dtype=F64, generator=torch.Generator().manual_seed(2))
        a = remesh(v, f, ellipsoid, attributes={"X": X}, target_length=0.3)
        b = remesh(v, f, ellipsoid, attributes={"X": X}, target_length=0.3, interpolation="gradient")
        assert torch.equal(a.faces, b.faces) and torch.equal(a.vertices, b.vertices)
        assert not torch.equal(a.attributes["X"], b.attributes["X"])

    @pytest.mark.parametrize("opts", [dict(collapse="half_edge"), dict(interpolation="gradient"),
                                      dict(collapse="half_edge_first", interpolation="gradient"),
                                      dict(split_attributes="projected", interpolation="gradient")])
    def test_gradcheck_with_options(self, opts):
        centers = torch.tensor([[0.0, 0.0, 0.0], [0.3, 0.1, 0.05]], dtype=F64)
        v, f = TestGradients.generic_mesh()
        v = ts.project(ts.BlobField(centers, radii=1.0), 0.4 * v, 0.0, iterations=8)
        L = 0.8 * float(edge_lengths(v, f).mean())
        X = torch.randn(v.shape[0], 2, dtype=F64, generator=torch.Generator().manual_seed(1))
        ref = remesh(v, f, ts.BlobField(centers, radii=1.0), 0.0, target_length=L, iterations=1, attributes={"X": X},
                     **opts)
        assert min(ref.info["splits"], ref.info["collapses"]) > 0

        def fn(x, a, c):
            out = remesh(x, f, ts.BlobField(c, radii=1.0), 0.0, target_length=L, iterations=1, attributes={"X": a},
                         **opts)
            assert torch.equal(out.faces, ref.faces)
            return out.vertices, out.attributes["X"]

        assert torch.autograd.gradcheck(fn, (v.clone().requires_grad_(), X.clone().requires_grad_(),
                                             centers.clone().requires_grad_()), fast_mode=True)


_V0, _F0 = ts.icosphere(0, dtype=F64)


class TestSurfaceAttributes:
    """``surface_attributes={name: t_a}``: an attribute that is a point on ``f(·, t_a) = 0`` (a material start
    position) is projected back onto that zero set after every interpolation."""

    @staticmethod
    def shifted_sphere(x, t):
        # the unit sphere centred at (t, 0, 0): the zero set at t = 0 is the unit sphere, at t = 1 it is not
        c = torch.stack([torch.as_tensor(t, dtype=x.dtype), torch.zeros((), dtype=x.dtype), torch.zeros((), dtype=x.dtype)])
        return 1.0 - ((x - c) ** 2).sum(-1)

    def test_interpolated_rows_on_the_zero_set_the_rest_exact(self):
        v, f = stretched_sphere(2)
        X = v.clone()
        opts = dict(target_length=0.3, relax="touched", iterations=2)
        a = remesh(v, f, ellipsoid, attributes={"X": X}, **opts)
        b = remesh(v, f, ellipsoid, attributes={"X": X}, surface_attributes={"X": 0.0}, **opts)
        assert min(a.info["splits"], a.info["collapses"], a.info["flips"]) > 0
        # positions and connectivity do not depend on the option
        assert torch.equal(a.faces, b.faces) and torch.equal(a.vertices, b.vertices)
        off_a, off_b = ellipsoid(a.attributes["X"], 0.0).abs(), ellipsoid(b.attributes["X"], 0.0).abs()
        assert float(off_a.max()) > 1e-2  # averages of points on the ellipsoid leave it (chords)
        assert float(off_b.max()) < 1e-10
        # splits only: the old rows are not interpolated and stay bit for bit
        c = remesh(v, f, ellipsoid, attributes={"X": X}, target_length=0.3, lo=1e-6, iterations=1,
                   surface_attributes={"X": 0.0}, **NO_OPS)
        assert c.info["splits"] > 0 and torch.equal(c.attributes["X"][:v.shape[0]], X)
        assert float(ellipsoid(c.attributes["X"], 0.0).abs().max()) < 1e-10

    def test_projects_onto_the_zero_set_at_its_own_time(self):
        # the mesh is on the sphere at t = 1, X on the sphere at t = 0: X goes to f(·, 0) = 0, not f(·, 1) = 0
        v, f = ts.icosphere(2, dtype=F64)
        x = v + torch.tensor([1.0, 0.0, 0.0], dtype=F64)
        L = 0.6 * float(edge_lengths(v, f).mean())
        out = remesh(x, f, self.shifted_sphere, 1.0, attributes={"X": v.clone()}, target_length=L, lo=1e-6,
                     iterations=1, surface_attributes={"X": 0.0}, **NO_OPS)
        assert out.info["splits"] > 100
        assert float(self.shifted_sphere(out.attributes["X"], 0.0).abs().max()) < 1e-10
        assert float(self.shifted_sphere(out.vertices, 1.0).abs().max()) < 1e-10
        # the split midpoint of X is the chord midpoint moved out along the sphere's normal: X follows x
        assert float((out.attributes["X"] + torch.tensor([1.0, 0.0, 0.0], dtype=F64) - out.vertices).norm(dim=-1).max()) < 1e-10

    def test_polyline(self):
        th = torch.linspace(0, 2 * math.pi, 13, dtype=F64)[:-1]
        v = torch.stack([th.cos(), th.sin()], 1)
        f = torch.stack([torch.arange(12), torch.arange(1, 13) % 12], 1)
        out = remesh(v, f, circle, attributes={"X": v.clone(), "c": v[:, :1].clone()}, target_length=0.2,
                     iterations=2, surface_attributes={"X": 0.0})
        assert out.info["splits"] >= 12
        assert float(circle(out.attributes["X"], 0.0).abs().max()) < 1e-10
        plain = remesh(v, f, circle, attributes={"X": v.clone()}, target_length=0.2, iterations=2)
        assert float(circle(plain.attributes["X"], 0.0).abs().max()) > 1e-3

    def test_gradcheck(self):
        centers = torch.tensor([[0.0, 0.0, 0.0], [0.3, 0.1, 0.05]], dtype=F64)
        v, f = TestGradients.generic_mesh()
        v = ts.project(ts.BlobField(centers, radii=1.0), 0.4 * v, 0.0, iterations=8)
        L = 0.8 * float(edge_lengths(v, f).mean())
        ref = remesh(v, f, ts.BlobField(centers, radii=1.0), 0.0, target_length=L, iterations=1,
                     attributes={"X": v.clone()}, surface_attributes={"X": 0.0})
        assert min(ref.info["splits"], ref.info["collapses"]) > 0

        def fn(x, a, c):
            out = remesh(x, f, ts.BlobField(c, radii=1.0), 0.0, target_length=L, iterations=1, attributes={"X": a},
                         surface_attributes={"X": 0.0})
            assert torch.equal(out.faces, ref.faces)
            return out.vertices, out.attributes["X"]

        assert torch.autograd.gradcheck(fn, (v.clone().requires_grad_(), v.clone().requires_grad_(),
                                             centers.clone().requires_grad_()), fast_mode=True)

    def test_module_equals_function(self):
        v, f = stretched_sphere(2)
        opts = dict(target_length=0.3, iterations=2, surface_attributes={"X": 0.0})
        a = remesh(v, f, ellipsoid, 0.5, {"X": v}, **opts)
        b = Remesher(**opts)(v, f, ellipsoid, 0.5, {"X": v})
        assert torch.equal(a.vertices, b.vertices) and torch.equal(a.attributes["X"], b.attributes["X"])
        assert "surface_attributes={'X': 0.0}" in repr(Remesher(**opts))

    @pytest.mark.parametrize("kwargs, err, match", [
        (dict(field=None), ValueError, "needs a field"),
        (dict(surface_attributes={"Y": 0.0}), ValueError, "'Y', which is not among"),
        (dict(attributes={"X": _V0[:, :2].contiguous()}), ValueError, "vertices' shape"),
        (dict(surface_attributes=["X"]), TypeError, "dict"),
        (dict(surface_attributes={"X": float("nan")}), ValueError, r"surface_attributes\['X'\]"),
        (dict(surface_attributes={1: 0.0}), TypeError, "names must be str"),
    ])
    def test_bad_input(self, kwargs, err, match):
        args = dict(field=circle, attributes={"X": _V0.clone()}, surface_attributes={"X": 0.0})
        args.update(kwargs)
        with pytest.raises(err, match=match):
            remesh(_V0, _F0, args.pop("field"), 0.0, **args)


# --------------------------------------------------------------------------------- material guard
def _grid(n, h=1.0):
    """A flat ``n × n`` grid of spacing ``h`` (open mesh, consistently oriented) in the z = 0 plane."""
    i, j = torch.meshgrid(torch.arange(n), torch.arange(n), indexing="ij")
    X = torch.stack([i.reshape(-1) * h, j.reshape(-1) * h, torch.zeros(n * n)], 1).to(F64)
    q = (i[:-1, :-1] * n + j[:-1, :-1]).reshape(-1)
    return X, torch.cat([torch.stack([q, q + n, q + n + 1], 1), torch.stack([q, q + n + 1, q + 1], 1)])


def _material_lengths(out, name="X"):
    e = edges_of(out.faces)
    Xo = out.attributes[name]
    return (Xo[e[:, 0]] - Xo[e[:, 1]]).norm(dim=1)


class TestMaterialGuard:
    """``material="X"``: collapses and flips may not join points further apart in ``X`` than
    ``material_stretch · hi · L`` (the surface compressed 4x along x: every x edge is a collapse candidate)."""

    @pytest.mark.parametrize("collapse", ["half_edge", "midpoint", "half_edge_first"])
    def test_compressed_grid_keeps_material_edges_bounded(self, collapse):
        X, f = _grid(12)
        v = X * torch.tensor([0.25, 1.0, 1.0], dtype=F64)
        opts = dict(attributes={"X": X}, target_length=1.0, iterations=3, relax_weight=0.0, collapse=collapse)
        free = remesh(v, f, **opts)
        bound = 2.0 * (4.0 / 3.0)  # material_stretch · hi · L
        assert free.info["collapses"] > 0 and float(_material_lengths(free).max()) > bound  # what the guard stops
        out = remesh(v, f, material="X", material_stretch=2.0, **opts)
        assert_healthy(out.vertices, out.faces, closed=False)
        assert out.info["collapses"] > 0  # the guard does not forbid every collapse
        assert float(_material_lengths(out).max()) <= bound + 1e-12
        assert out.vertices.shape[0] > free.vertices.shape[0]
        # a tighter stretch, a tighter bound (half_edge_first may then take more midpoint collapses)
        tight = remesh(v, f, material="X", material_stretch=1.5, **opts)
        assert_healthy(tight.vertices, tight.faces, closed=False)
        assert float(_material_lengths(tight).max()) <= 1.5 * (4.0 / 3.0) + 1e-12

    def test_flip_guard_rejects_a_long_material_diagonal(self):
        # a thin rhombus in space that the Delaunay flip would fix, whose new diagonal is long in X
        v = torch.tensor([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [1.0, 0.2, 0.0], [1.0, -0.2, 0.0]], dtype=F64)
        f = torch.tensor([[0, 1, 2], [1, 0, 3]])
        X = torch.tensor([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [1.0, 3.0, 0.0], [1.0, -3.0, 0.0]], dtype=F64)
        opts = dict(attributes={"X": X}, target_length=2.0, iterations=1, relax_weight=0.0, lo=1e-3, hi=10.0)
        assert remesh(v, f, **opts).info["flips"] == 1
        out = remesh(v, f, material="X", material_stretch=0.2, **opts)  # bound 0.2 · 10 · 2 = 4 < |X_c − X_d| = 6
        assert out.info["flips"] == 0 and out.info["flips_rejected"] == 1 and torch.equal(out.faces, f)
        # allowed where the old diagonal was longer in the material than the new one
        X2 = torch.tensor([[-9.0, 0.0, 0.0], [9.0, 0.0, 0.0], [1.0, 3.0, 0.0], [1.0, -3.0, 0.0]], dtype=F64)
        assert remesh(v, f, material="X", material_stretch=0.2, **{**opts, "attributes": {"X": X2}}).info["flips"] == 1

    def test_polyline(self):
        # a straight open polyline with 4x compressed spacing in space, material spacing 1
        n = 25
        s = torch.arange(n, dtype=F64)
        X = torch.stack([s, torch.zeros_like(s)], 1)
        v = X * 0.25
        f = torch.stack([torch.arange(n - 1), torch.arange(1, n)], 1)
        opts = dict(attributes={"X": X}, target_length=1.0, iterations=3, collapse="half_edge")
        free = remesh(v, f, **opts)
        assert float(_material_lengths(free).max()) > 2.0 * (4.0 / 3.0)
        out = remesh(v, f, material="X", material_stretch=2.0, **opts)
        assert_healthy(out.vertices, out.faces, closed=False)
        assert out.info["collapses"] > 0 and float(_material_lengths(out).max()) <= 2.0 * (4.0 / 3.0) + 1e-12

    def test_off_by_default_and_module_equals_function(self):
        X, f = _grid(8)
        v = X * torch.tensor([0.3, 1.0, 1.0], dtype=F64)
        opts = dict(target_length=1.0, iterations=2, relax_weight=0.0, collapse="half_edge")
        a = remesh(v, f, attributes={"X": X}, **opts)
        b = remesh(v, f, attributes={"X": X}, material=None, material_stretch=1.0, **opts)  # stretch unused
        assert torch.equal(a.vertices, b.vertices) and torch.equal(a.faces, b.faces)
        c = remesh(v, f, attributes={"X": X}, material="X", material_stretch=1.5, **opts)
        d = Remesher(material="X", material_stretch=1.5, **opts)(v, f, attributes={"X": X})
        assert torch.equal(c.vertices, d.vertices) and torch.equal(c.faces, d.faces) and c.info == d.info
        assert c.vertices.shape[0] > a.vertices.shape[0]

    def test_exempt_angle_lets_poor_stars_through(self):
        # every triangle of the 4x compressed grid has a smallest angle of atan(1/4) = 14.0°: one pass on it
        # with an exempt angle above that is the unguarded pass, below it the guarded one
        X, f = _grid(10)
        v = X * torch.tensor([0.25, 1.0, 1.0], dtype=F64)
        opts = dict(attributes={"X": X}, target_length=1.0, iterations=1, max_passes=1, relax_weight=0.0,
                    collapse="half_edge")
        free = remesh(v, f, **opts)
        guarded = remesh(v, f, material="X", material_stretch=1.0, **opts)
        assert guarded.info["collapses"] < free.info["collapses"]  # the guard matters here
        for angle, ref in ((20.0, free), (10.0, guarded)):
            out = remesh(v, f, material="X", material_stretch=1.0, material_exempt_angle=angle, **opts)
            assert torch.equal(out.faces, ref.faces) and torch.equal(out.vertices, ref.vertices)
        m = Remesher(material="X", material_stretch=1.0, material_exempt_angle=20.0,
                     **{k: w for k, w in opts.items() if k != "attributes"})
        assert torch.equal(m(v, f, attributes={"X": X}).faces, free.faces)

    @pytest.mark.parametrize("kwargs, err, match", [
        ({"material": "X", "material_exempt_angle": 60.0}, ValueError, "material_exempt_angle"),
        ({"material": "X", "material_exempt_angle": -1.0}, ValueError, "material_exempt_angle"),
        ({"material": "Y"}, ValueError, "not among the attributes"),
        ({"material": 3}, TypeError, "material"),
        ({"material": "X", "material_stretch": 0.0}, ValueError, "material_stretch"),
        ({"material": "X", "material_stretch": float("inf")}, ValueError, "material_stretch"),
        ({"material": "c"}, ValueError, r"shape \(12, k\)"),
    ])
    def test_bad_input(self, kwargs, err, match):
        with pytest.raises(err, match=match):
            remesh(V3, F3, attributes={"X": V3, "c": V3[:, 0]}, **kwargs)
        if kwargs.get("material") != "Y" and kwargs.get("material") != "c":
            with pytest.raises(err, match=match):
                Remesher(**kwargs)


# ------------------------------------------------------------------------------- differentiability
class TestGradients:
    @staticmethod
    def generic_mesh():
        # jittered, stretched icosphere: no symmetric ties, so a 1e-6 perturbation changes no decision
        g = torch.Generator().manual_seed(0)
        v, f = ts.icosphere(1, dtype=F64)
        v = v * torch.tensor([2.0, 1.0, 1.0], dtype=F64) + 0.05 * torch.randn(v.shape, generator=g, dtype=F64)
        return v, f

    def test_gradcheck_positions_and_attributes(self):
        v, f = self.generic_mesh()
        L = 0.8 * float(edge_lengths(v, f).mean())
        X = torch.randn(v.shape[0], 2, dtype=F64, generator=torch.Generator().manual_seed(1))
        ref = remesh(v, f, target_length=L, iterations=1, attributes={"X": X})
        assert min(ref.info["splits"], ref.info["collapses"], ref.info["flips"]) > 0

        def fn(x, a):
            out = remesh(x, f, target_length=L, iterations=1, attributes={"X": a})
            assert torch.equal(out.faces, ref.faces)  # the perturbation must not change a decision
            return out.vertices, out.attributes["X"]

        assert torch.autograd.gradcheck(fn, (v.clone().requires_grad_(), X.requires_grad_()), fast_mode=True)

    def test_gradcheck_through_projection_and_field_parameters(self):
        centers = torch.tensor([[0.0, 0.0, 0.0], [0.3, 0.1, 0.05]], dtype=F64)
        v, f = self.generic_mesh()
        v = ts.project(ts.BlobField(centers, radii=1.0), 0.4 * v, 0.0, iterations=8)
        L = 0.8 * float(edge_lengths(v, f).mean())
        ref = remesh(v, f, ts.BlobField(centers, radii=1.0), 0.0, target_length=L, iterations=1)
        assert min(ref.info["splits"], ref.info["collapses"], ref.info["flips"]) > 0

        def fn(x, c):
            out = remesh(x, f, ts.BlobField(c, radii=1.0), 0.0, target_length=L, iterations=1)
            assert torch.equal(out.faces, ref.faces)
            return out.vertices

        assert torch.autograd.gradcheck(fn, (v.clone().requires_grad_(), centers.clone().requires_grad_()),
                                        fast_mode=True)

    def test_gradcheck_relax_poor_with_gradient_interpolation(self):
        # relax='poor' evaluates the field's normal only at the movable rows; the one-ring attribute fit
        # ("gradient") still takes every vertex's normal: both stay differentiable in x, X and the field
        centers = torch.tensor([[0.0, 0.0, 0.0], [0.3, 0.1, 0.05]], dtype=F64)
        v, f = self.generic_mesh()
        v = ts.project(ts.BlobField(centers, radii=1.0), 0.4 * v, 0.0, iterations=8)
        X = torch.randn(v.shape[0], 2, dtype=F64, generator=torch.Generator().manual_seed(1))
        kw = dict(iterations=1, lo=1e-6, hi=1e6, flip=None, relax="poor", interpolation="gradient")
        ref = remesh(v, f, ts.BlobField(centers, radii=1.0), 0.0, attributes={"X": X}, **kw)
        moved = (ref.vertices != v).any(-1)
        assert 0 < int(moved.sum()) < v.shape[0]

        def fn(x, a, c):
            out = remesh(x, f, ts.BlobField(c, radii=1.0), 0.0, attributes={"X": a}, **kw)
            assert torch.equal(out.faces, ref.faces)
            return out.vertices, out.attributes["X"]

        assert torch.autograd.gradcheck(fn, (v.clone().requires_grad_(), X.clone().requires_grad_(),
                                             centers.clone().requires_grad_()), fast_mode=True)


class CountingField(torch.nn.Module):
    """The ellipsoid with its own ``value_and_grad`` (as a flow-map field has), recording the rows of each call."""

    def __init__(self):
        super().__init__()
        self.rows = []

    def forward(self, x, t):
        return ellipsoid(x, t)

    def value_and_grad(self, x, t):
        self.rows.append(x.shape[0])
        a = torch.tensor(AXES, dtype=x.dtype, device=x.device)
        return ellipsoid(x, t), -2.0 * x / a ** 2


class TestFieldEvaluations:
    """The field is the cost on a flow-map field (each evaluation integrates backward): the passes evaluate it
    where their result needs it, and the results are those of evaluating everywhere."""

    def test_relax_poor_evaluates_the_movable_rows_only(self):
        v, f = stretched_sphere(3)  # 642 vertices: the orientation sample (512) is not every vertex
        field = CountingField()
        out = remesh(v, f, field, 0.0, lo=1e-6, hi=1e6, flip=None, iterations=1, relax="poor")
        moved = int((out.vertices != v).any(-1).sum())
        assert 0 < moved < v.shape[0]
        assert max(field.rows) < v.shape[0], field.rows

    def test_split_without_grad_projects_each_midpoint_once(self):
        v, f = stretched_sphere(2)
        L = float(edge_lengths(v, f).mean())
        kw = dict(target_length=0.7 * L, lo=1e-6, flip=None, relax_weight=0.0, iterations=1)
        grad_field, plain_field = CountingField(), CountingField()
        with_grad = remesh(v.clone().requires_grad_(), f, grad_field, 0.0, **kw)
        with torch.no_grad():
            plain = remesh(v, f, plain_field, 0.0, **kw)
        assert plain.info["splits"] > 0
        assert torch.equal(plain.faces, with_grad.faces)
        assert torch.equal(plain.vertices, with_grad.vertices.detach())  # the guard's projection, same bits
        assert sum(plain_field.rows) < sum(grad_field.rows)

    def test_split_passes_project_the_stages_next_candidates_ahead(self, monkeypatch):
        # a split pass with few selected edges projects the highest-ranked other candidates too (one eq-11
        # call for many points costs about what it costs for few on a flow-map field), and the stage's later
        # passes take them from its memo: fewer field calls, the same result as projecting each pass's own
        import importlib

        rm = importlib.import_module("torchsurf.mesh.remesh")
        v, f = stretched_sphere(3)
        kw = dict(target_length=0.5 * float(edge_lengths(v, f).mean()), lo=1e-6, flip=None, relax_weight=0.0,
                  iterations=2)
        runs = {}
        for rows in (1024, 0):  # 0: each pass projects its selected edges only
            monkeypatch.setattr(rm, "_SPLIT_PROJECT_ROWS", rows)
            field = CountingField()
            runs[rows] = (remesh(v, f, field, 0.0, **kw), len(field.rows))
        (ahead, calls_ahead), (own, calls_own) = runs[1024], runs[0]
        assert ahead.info["splits"] > v.shape[0]
        assert torch.equal(ahead.vertices, own.vertices) and torch.equal(ahead.faces, own.faces) and ahead.info == own.info
        assert calls_ahead < calls_own, (calls_ahead, calls_own)

    @pytest.mark.parametrize("curvature, counted, never", [(None, "_field_kappa", "_field_normals"),
                                                           ("normals", "_field_normals", "_field_kappa")])
    def test_adaptive_targets_evaluate_the_curvature_of_moved_vertices_only(self, monkeypatch, curvature, counted,
                                                                           never):
        # the field's curvature (or, with "normals", its unit normal) is cached per vertex: after the first
        # iteration only new, merged and relaxed vertices are evaluated again (a flow map's jet is the cost
        # there), and "normals" never takes an order-2 jet
        import importlib

        rm = importlib.import_module("torchsurf.mesh.remesh")  # the module (the package exports the function)
        calls = []
        real = getattr(rm, counted)

        def counting(field, x, t):
            calls.append(x.shape[0])
            return real(field, x, t)

        monkeypatch.setattr(rm, counted, counting)
        monkeypatch.setattr(rm, never, lambda *a: pytest.fail(f"{never} with curvature={curvature!r}"))
        v, f = stretched_sphere(2)
        kw = dict(target_length=float(edge_lengths(v, f).mean()), adaptive=True, chord_error=0.01, iterations=3,
                  relax="poor", curvature=curvature)
        v, f = remesh(v, f, ellipsoid, 0.0, **kw)[:2]  # near its targets: the next call changes a part
        calls.clear()
        out = remesh(v, f, ellipsoid, 0.0, **kw)
        assert out.info["splits"] + out.info["collapses"] > 0
        assert_healthy(out.vertices, out.faces)
        assert calls[0] == v.shape[0] and len(calls) == 3
        assert 0 < max(calls[1:]) < v.shape[0] // 2, calls

    @pytest.mark.parametrize("collapse", ["half_edge", "midpoint"])
    def test_collapse_passes_skip_rejected_edges_whose_star_did_not_change(self, monkeypatch, collapse):
        # the stretched sphere's short edges across x may not collapse (the new edges along x would be too
        # long; ~10,000 rejections): a pass evaluates again only the rejected edges next to the previous
        # pass's collapses (here ~200 a pass, near the poles), and
        # the result is that of evaluating every candidate in every pass, rejection counts included
        import importlib

        rm = importlib.import_module("torchsurf.mesh.remesh")
        first = []  # per collapse pass, the rows of its first CSR expansion: the candidate edges it evaluates
        real_expand, real_collapse = rm._expand, rm._collapse3

        def expand(rowptr, order, r):
            if first and first[-1] is None:
                first[-1] = r.shape[0]
            return real_expand(rowptr, order, r)

        def collapse_pass(memory):
            def run(x, faces, attrs, tgt, ctx):
                if not memory:
                    ctx.collapse_memo = None
                first.append(None)
                return real_collapse(x, faces, attrs, tgt, ctx)
            return run

        monkeypatch.setattr(rm, "_expand", expand)
        v, f = stretched_sphere(4)
        kw = dict(target_length=1.5 * float(edge_lengths(v, f).mean()), iterations=1, collapse=collapse, flip=None,
                  attributes={"X": v, "c": torch.rand(v.shape[0], 3, generator=torch.Generator().manual_seed(0), dtype=F64)})
        counted = {}
        for memory in (True, False):
            first.clear()
            monkeypatch.setattr(rm, "_collapse3", collapse_pass(memory))
            counted[memory] = (remesh(v, f, ellipsoid, 0.0, **kw), sum(r or 0 for r in first), len(first))
        (memo, n_memo, p_memo), (plain, n_plain, p_plain) = counted[True], counted[False]
        assert plain.info["collapses"] > 0 and plain.info["collapses_rejected"] > 1000
        assert memo.info == plain.info and p_memo == p_plain > 1
        assert torch.equal(memo.faces, plain.faces) and torch.equal(memo.vertices, plain.vertices)
        assert all(torch.equal(memo.attributes[k], plain.attributes[k]) for k in plain.attributes)
        # the candidate edges the passes evaluate: measured 0.70 (half_edge) and 0.87 (midpoint) of evaluating
        # every candidate (the previous code: 1, it evaluated them all)
        assert n_memo < (0.8 if collapse == "half_edge" else 0.95) * n_plain, (n_memo, n_plain)
        assert_healthy(memo.vertices, memo.faces)

    @pytest.mark.parametrize("collapse", ["half_edge", "half_edge_first"])
    def test_half_edge_collapses_too_long_for_any_bound_are_rejected_before_their_star(self, monkeypatch, collapse):
        # the stretched sphere's short edges across x: a half-edge collapse would join the kept endpoint to
        # neighbours of the removed one far along x. Those are rejected from the one-ring alone; the result,
        # info included, is that of building every candidate's star, with fewer face rows
        import importlib

        rm = importlib.import_module("torchsurf.mesh.remesh")
        real_expand, real_collapse = rm._expand, rm._collapse3
        passes = []  # per collapse pass, the rows of each CSR expansion; the last two: the faces around a, b

        def expand(rowptr, order, r):
            out = real_expand(rowptr, order, r)
            passes[-1].append(out[0].shape[0])
            return out

        def collapse_pass(prefilter):
            def run(x, faces, attrs, tgt, ctx):
                ctx.collapse_prefilter = prefilter
                passes.append([])
                return real_collapse(x, faces, attrs, tgt, ctx)
            return run

        monkeypatch.setattr(rm, "_expand", expand)
        v, f = stretched_sphere(4)
        kw = dict(target_length=float(edge_lengths(v, f).mean()), iterations=2, collapse=collapse,
                  poor_collapse_angle=20.0, attributes={"X": v}, material="X")
        out = {}
        for prefilter in (True, False):
            passes.clear()
            monkeypatch.setattr(rm, "_collapse3", collapse_pass(prefilter))
            out[prefilter] = (remesh(v, f, ellipsoid, 0.0, **kw), sum(sum(p[-2:]) for p in passes if len(p) >= 3))
        (fast, n_fast), (full, n_full) = out[True], out[False]
        assert full.info["collapses"] > 0 and full.info["collapses_rejected"] > 1000
        assert fast.info == full.info
        assert torch.equal(fast.faces, full.faces) and torch.equal(fast.vertices, full.vertices)
        assert torch.equal(fast.attributes["X"], full.attributes["X"])
        # the face rows of the stars: measured 0.69 (half_edge) and 0.79 (half_edge_first, whose midpoint
        # rows are never rejected early) of building every candidate's star; on the Enright sheet with chord
        # targets, where nearly every rejection is the length bound, the T/2 remesh call is 1.2x faster
        assert n_fast < (0.8 if collapse == "half_edge" else 0.9) * n_full, (n_fast, n_full)
        assert_healthy(fast.vertices, fast.faces)

    def test_flip_passes_skip_edges_whose_corners_no_flip_touched(self, monkeypatch):
        # flips move no vertex: a later pass evaluates only the edges with a corner in an earlier flip, and
        # the result is that of evaluating every interior edge in every pass
        import importlib

        rm = importlib.import_module("torchsurf.mesh.remesh")
        rows = []
        real_angle, real_flip = rm._tri_min_angle, rm._flip3
        monkeypatch.setattr(rm, "_tri_min_angle", lambda p0, p1, p2: (rows.append(p0.shape[0]), real_angle(p0, p1, p2))[1])
        v, f = stretched_sphere(3)
        kw = dict(lo=1e-6, hi=1e6, iterations=1, relax_weight=0.0, attributes={"X": v})  # flips alone
        memo = remesh(v, f, ellipsoid, 0.0, **kw)
        n_memo = sum(rows)
        rows.clear()

        def every_edge(*args):
            args[4].flip_memo = None  # ctx
            return real_flip(*args)

        monkeypatch.setattr(rm, "_flip3", every_edge)
        plain = remesh(v, f, ellipsoid, 0.0, **kw)
        n_plain = sum(rows)
        assert plain.info["flips"] > 0
        assert memo.info == plain.info
        assert torch.equal(memo.faces, plain.faces) and torch.equal(memo.vertices, plain.vertices)
        assert torch.equal(memo.attributes["X"], plain.attributes["X"])
        # the angle rows of the flip passes: measured 0.45 of evaluating every edge (the previous code: 1)
        assert n_memo < 0.6 * n_plain, (n_memo, n_plain)
        assert_healthy(memo.vertices, memo.faces)


# -------------------------------------------------------------------------------- dtypes and errors
@pytest.mark.parametrize("opts", [dict(), dict(collapse="half_edge_first", interpolation="gradient")])
@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_dtypes(dtype, opts):
    v, f = stretched_sphere(2, dtype)
    out = remesh(v, f, ellipsoid, attributes={"X": v}, **opts)
    assert torch.isfinite(out.attributes["X"]).all()
    # X = x at the start: how far the carried X strays (measured max 0.092 linear, 0.012 with the options)
    assert float((out.attributes["X"] - out.vertices).norm(dim=-1).max()) < (0.02 if opts else 0.15)
    assert isinstance(out, RemeshResult)
    assert out.vertices.dtype == dtype and out.attributes["X"].dtype == dtype and out.faces.dtype == torch.long
    assert out.vertices.device == v.device
    assert_healthy(out.vertices, out.faces)
    assert min_angle_deg(out.vertices, out.faces) > 25.0


def test_module_equals_function():
    v, f = stretched_sphere(2)
    opts = dict(target_length=0.3, iterations=2, adaptive=True, flip="valence", relax_weight=0.3)
    a = remesh(v, f, ellipsoid, 0.5, {"X": v}, **opts)
    m = Remesher(**opts)
    b = m(v, f, ellipsoid, 0.5, {"X": v})
    assert torch.equal(a.vertices, b.vertices) and torch.equal(a.faces, b.faces)
    assert torch.equal(a.attributes["X"], b.attributes["X"]) and a.info == b.info
    assert len(list(m.parameters())) == 0
    c = Remesher(field=ellipsoid, **opts)(v, f, t=0.5, attributes={"X": v})
    assert torch.equal(a.vertices, c.vertices)


V3, F3 = ts.icosphere(0, dtype=F64)


@pytest.mark.parametrize("args, kwargs, err, match", [
    ((V3.float().long(), F3), {}, TypeError, "floating"),
    ((V3[:, :2], F3), {}, ValueError, r"\(V, 3\)"),
    ((V3, F3.double()), {}, TypeError, "integer"),
    ((V3, torch.tensor([[0, 1], [1, 2], [2, 0]])), {}, ValueError, r"\(V, 2\)"),
    ((V3, F3 + 20), {}, ValueError, "out of range"),
    ((V3, torch.cat([F3, F3[:1]])), {}, ValueError, "duplicate"),
    ((V3, torch.cat([F3[:1].flip(1), F3[1:]])), {}, ValueError, "oriented"),
    ((V3, F3), {"attributes": {"X": V3[:5]}}, ValueError, r"attributes\['X'\]"),
    ((V3, F3), {"attributes": {"X": torch.arange(12)}}, TypeError, "floating"),
    ((V3, F3), {"attributes": V3}, TypeError, "dict"),
    ((V3, F3), {"lo": 1.2}, ValueError, "lo"),
    ((V3, F3), {"hi": 0.9}, ValueError, "hi"),
    ((V3, F3), {"target_length": -1.0}, ValueError, "target_length"),
    ((V3, F3), {"iterations": -1}, ValueError, "iterations"),
    ((V3, F3), {"flip": "edge"}, ValueError, "flip"),
    ((V3, F3), {"adaptive": 1}, TypeError, "adaptive"),
    ((V3, F3), {"relax_weight": 1.5}, ValueError, "relax_weight"),
    ((V3, F3), {"relax": "some"}, ValueError, "relax"),
    ((V3, F3), {"collapse": "half"}, ValueError, "collapse"),
    ((V3, F3), {"collapse": None}, ValueError, "collapse"),
    ((V3, F3), {"split_attributes": "closest"}, ValueError, "split_attributes"),
    ((V3, F3), {"interpolation": "cubic"}, ValueError, "interpolation"),
    ((V3, F3), {"chord_error": 0.01}, ValueError, "adaptive=True"),
    ((V3, F3), {"gradation": 0.5}, ValueError, "adaptive=True"),
    ((V3, F3), {"adaptive": True, "chord_error": 0.0}, ValueError, "chord_error"),
    ((V3, F3), {"adaptive": True, "gradation": -1.0}, ValueError, "gradation"),
    ((V3, F3), {"adaptive": True, "chord_error": float("inf")}, ValueError, "chord_error"),
    ((V3, F3, circle), {}, ValueError, None),
])
def test_bad_input(args, kwargs, err, match):
    if len(args) == 3:  # a 2D field with 3D vertices: the field itself fails, not silently
        f2 = ts.BlobField(torch.zeros(1, 2, dtype=F64), radii=1.0)
        with pytest.raises(ValueError, match=r"\(V, 2\)"):
            remesh(V3, F3, f2)
        return
    with pytest.raises(err, match=match):
        remesh(*args, **kwargs)
    if not {"attributes"} & set(kwargs) and len(args) == 2 and kwargs:
        with pytest.raises(err, match=match):
            Remesher(**kwargs)


def test_unknown_option_raises():
    with pytest.raises(TypeError):
        Remesher(iteration=3)
    with pytest.raises(TypeError):
        remesh(V3, F3, iteration=3)


# ------------------------------------------------------------------------------------------ needles
def needle_patch():
    """A planar patch whose interior edge a-b (0.29 L) is the short side of two 13.2° needles; every
    half-edge collapse of it joins a vertex to a neighbour 1.435 L away, above ``hi · L = 4/3 L``."""
    P = torch.tensor([[0, 0], [0.29, 0], [0.145, 1.257], [0.145, -1.257], [-1.0, 0.63], [-1.0, -0.63], [1.29, 0.63],
                      [1.29, -0.63]], dtype=F64)
    v = torch.cat([P, torch.zeros(8, 1, dtype=F64)], 1)
    f = torch.tensor([[0, 1, 2], [1, 0, 3], [0, 2, 4], [0, 4, 5], [0, 5, 3], [1, 6, 2], [1, 7, 6], [1, 3, 7]])
    p = v[f]
    up = torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0])[:, 2] > 0
    return v, torch.where(up[:, None], f, f[:, [0, 2, 1]])


class TestPoorCollapse:
    OPTS = dict(target_length=1.0, iterations=2, relax_weight=0.0, collapse="half_edge")

    def test_needle_kept_by_the_long_edge_bound_alone(self):
        v, f = needle_patch()
        assert 13.0 < min_angle_deg(v, f) < 13.3
        kept = remesh(v, f, **self.OPTS)
        assert kept.info["collapses"] == 0 and min_angle_deg(kept.vertices, kept.faces) < 13.3
        fixed = remesh(v, f, poor_collapse_angle=15.0, **self.OPTS)
        assert fixed.info["collapses"] == 1 and fixed.info["splits"] > 0
        assert_healthy(fixed.vertices, fixed.faces, closed=False)
        assert min_angle_deg(fixed.vertices, fixed.faces) > 25.0  # measured 29.7°
        assert float(edge_lengths(fixed.vertices, fixed.faces).max()) <= 4.0 / 3.0  # the next split pass halves them
        # a bound too tight for the needle's collapse (1.435 L) keeps it, and one below hi is hi
        assert remesh(v, f, poor_collapse_angle=15.0, poor_collapse_hi=1.4, **self.OPTS).info["collapses"] == 0
        assert remesh(v, f, poor_collapse_angle=15.0, poor_collapse_hi=1.1, **self.OPTS).info["collapses"] == 0
        # an angle below the needle's keeps the old bound
        assert remesh(v, f, poor_collapse_angle=13.0, **self.OPTS).info["collapses"] == 0

    def test_off_by_default(self):
        v, f = stretched_sphere(2)
        a = remesh(v, f, ellipsoid, attributes={"X": v}, iterations=2)
        b = remesh(v, f, ellipsoid, attributes={"X": v}, iterations=2, poor_collapse_angle=0.0, poor_collapse_hi=3.0)
        assert torch.equal(a.faces, b.faces) and torch.equal(a.vertices, b.vertices)

    def test_module_equals_function(self):
        v, f = needle_patch()
        a = Remesher(poor_collapse_angle=15.0, **self.OPTS)(v, f)
        b = remesh(v, f, poor_collapse_angle=15.0, **self.OPTS)
        assert torch.equal(a.faces, b.faces) and torch.equal(a.vertices, b.vertices)

    @pytest.mark.parametrize("kw, match", [(dict(poor_collapse_angle=60.0), "poor_collapse_angle"),
                                           (dict(poor_collapse_angle=-1.0), "poor_collapse_angle"),
                                           (dict(poor_collapse_hi=1.0), "poor_collapse_hi"),
                                           (dict(poor_collapse_hi=float("inf")), "poor_collapse_hi")])
    def test_bad_input(self, kw, match):
        v, f = needle_patch()
        with pytest.raises(ValueError, match=match):
            remesh(v, f, **kw)
        with pytest.raises(ValueError, match=match):
            Remesher(**kw)


# ------------------------------------------------------------------------------------ repair rounds
class TestRepairRounds:
    """``repair_angle`` / ``repair_iterations``: more rounds only while some triangle is below the angle."""

    def test_extra_rounds_are_the_plain_rounds(self):
        v, f = stretched_sphere(2)  # min angle 19.8°: 27.3° after one round, 33.8° after two (measured)
        plain = [remesh(v, f, ellipsoid, attributes={"X": v}, iterations=k) for k in (1, 2, 4)]
        out = remesh(v, f, ellipsoid, attributes={"X": v}, iterations=1, repair_angle=30.0, repair_iterations=3)
        # one extra round lifts it above 30°, so it stops there: exactly the two-round remesh
        assert out.info["iterations"] == 2 and plain[1].info["iterations"] == 2
        assert torch.equal(out.faces, plain[1].faces) and torch.equal(out.vertices, plain[1].vertices)
        assert torch.equal(out.attributes["X"], plain[1].attributes["X"])
        assert min_angle_deg(out.vertices, out.faces) >= 30.0 > min_angle_deg(plain[0].vertices, plain[0].faces)
        # an angle no round reaches: every extra round runs, and no more
        most = remesh(v, f, ellipsoid, attributes={"X": v}, iterations=1, repair_angle=59.0, repair_iterations=3)
        assert most.info["iterations"] == 4
        assert torch.equal(most.faces, plain[2].faces) and torch.equal(most.vertices, plain[2].vertices)

    def test_a_good_mesh_gets_no_extra_round(self):
        v, f = stretched_sphere(2)
        a = remesh(v, f, ellipsoid, iterations=2)
        b = remesh(v, f, ellipsoid, iterations=2, repair_angle=20.0, repair_iterations=5)
        c = remesh(v, f, ellipsoid, iterations=2, repair_angle=None, repair_iterations=5)
        for o in (b, c):
            assert o.info["iterations"] == 2
            assert torch.equal(a.faces, o.faces) and torch.equal(a.vertices, o.vertices)
        # no iterations: the mesh is returned unchanged, repair or not
        z = remesh(v, f, ellipsoid, iterations=0, repair_angle=59.0, repair_iterations=2)
        assert z.info["iterations"] == 0 and torch.equal(z.vertices, v) and torch.equal(z.faces, f)

    def test_gradient_through_the_extra_rounds(self):
        v, f = stretched_sphere(1)
        v = v.clone().requires_grad_(True)
        out = remesh(v, f, ellipsoid, iterations=1, repair_angle=59.0, repair_iterations=1)
        assert out.info["iterations"] == 2
        (g,) = torch.autograd.grad(out.vertices.pow(2).sum(), v)
        assert torch.isfinite(g).all() and g.abs().sum() > 0

    def test_module_equals_function(self):
        v, f = stretched_sphere(2)
        kw = dict(iterations=1, repair_angle=30.0, repair_iterations=2)
        a, b = Remesher(**kw)(v, f, ellipsoid), remesh(v, f, ellipsoid, **kw)
        assert a.info["iterations"] == b.info["iterations"] == 2
        assert torch.equal(a.faces, b.faces) and torch.equal(a.vertices, b.vertices)
        assert "repair_angle=30.0" in repr(Remesher(**kw))

    @pytest.mark.parametrize("kw, match", [(dict(repair_angle=0.0), "repair_angle"),
                                           (dict(repair_angle=60.0), "repair_angle"),
                                           (dict(repair_angle=True), "repair_angle"),
                                           (dict(repair_angle=float("nan")), "repair_angle"),
                                           (dict(repair_iterations=-1), "repair_iterations"),
                                           (dict(repair_iterations=1.5), "repair_iterations")])
    def test_bad_input(self, kw, match):
        v, f = stretched_sphere(1)
        with pytest.raises(ValueError, match=match):
            remesh(v, f, **kw)
        with pytest.raises(ValueError, match=match):
            Remesher(**kw)

    def test_polyline_refuses_the_angle(self):
        th = torch.linspace(0, 2 * math.pi, 13, dtype=F64)[:-1]
        v = torch.stack([th.cos(), th.sin()], 1)
        e = torch.stack([torch.arange(12), torch.arange(1, 13) % 12], 1)
        with pytest.raises(ValueError, match="polyline"):
            remesh(v, e, circle, repair_angle=15.0, repair_iterations=1)
        assert remesh(v, e, circle, repair_iterations=1).info["iterations"] == 5  # no angle: the plain rounds


# ------------------------------------------------------------------------------ chord-error sizing
def sphere(x, t):
    return 1.0 - (x * x).sum(-1)


def _kappa_max_ellipsoid(p):
    """Largest principal curvature of the (3, 1, 1) ellipsoid at the points ``p`` (on it), from the field."""
    from torchsurf.mesh.remesh import _field_kappa
    return _field_kappa(ellipsoid, p, torch.zeros((), dtype=p.dtype))


class TestChordError:
    """``adaptive=True, chord_error=c``: targets ``sqrt(8 c L / |κ|)`` (the chord whose sagitta is ``c · L``),
    and ``gradation`` (a Lipschitz bound on the target along the mesh)."""

    OPTS = dict(iterations=4, relax_weight=0.0, collapse="half_edge")

    def test_above_the_spheres_sagitta_it_is_the_uniform_remesh(self):
        v, f = ts.icosphere(3, dtype=F64)
        L = float(edge_lengths(v, f).mean())
        plain = remesh(v, f, sphere, target_length=L, **self.OPTS)
        loose = remesh(v, f, sphere, target_length=L, adaptive=True, chord_error=2 * L / 8, **self.OPTS)
        assert torch.equal(plain.vertices, loose.vertices) and torch.equal(plain.faces, loose.faces)

    def test_the_volume_deficit_follows_the_chord_error(self):
        v, f = ts.icosphere(3, dtype=F64)
        L = float(edge_lengths(v, f).mean())
        exact = 4.0 / 3.0 * math.pi
        deficit, verts = [], []
        for c in (L / 8, L / 32):  # the sphere's own sagitta at L, then a quarter of it: targets L and L / 2
            out = remesh(v, f, sphere, target_length=L, adaptive=True, chord_error=c, **self.OPTS)
            assert_healthy(out.vertices, out.faces)
            deficit.append(exact - float(_signed_volume(out.vertices, out.faces, torch.zeros(3, dtype=F64))))
            verts.append(out.vertices.shape[0])
        assert deficit[1] > 0 and 2.5 < deficit[0] / deficit[1] < 6.0, deficit  # a quarter of the sagitta
        assert 2.5 < verts[1] / verts[0] < 6.0, verts

    def test_targets_shrink_as_the_root_of_the_curvature(self):
        v, f = stretched_sphere(3)
        L = float(edge_lengths(v, f).mean())
        out = remesh(v, f, ellipsoid, target_length=L, adaptive=True, chord_error=0.01, min_scale=0.05, **self.OPTS)
        assert_healthy(out.vertices, out.faces)
        e = edges_of(out.faces)
        mid = out.vertices[e].mean(1)
        le = edge_lengths(out.vertices, out.faces)
        tips, waist = le[mid[:, 0].abs() > 2.85].mean(), le[mid[:, 0].abs() < 0.5].mean()
        # |κ| = 3 at the tips and 1 at the waist (both below L's own sagitta bound there): ratio √3 = 1.73;
        # the 1 / (1 + |κ| L) rule would give (1 + 3 L) / (1 + L)
        assert 1.4 < float(waist / tips) < 2.1, float(waist / tips)
        sag = le ** 2 * _kappa_max_ellipsoid(mid / (mid / torch.tensor(AXES, dtype=F64)).norm(dim=1, keepdim=True)) / 8
        assert float(sag.quantile(0.95)) <= (4.0 / 3.0) ** 2 * 0.01 * L  # edges stay below hi · target

    def test_ellipse_polyline(self):
        ang = torch.linspace(0, 2 * math.pi, 201, dtype=F64)[:-1]
        v = torch.stack([3 * ang.cos(), ang.sin()], 1)
        f = torch.stack([torch.arange(200), torch.arange(200).roll(-1)], 1)
        field = lambda x, t: 1.0 - (x[..., 0] / 3) ** 2 - x[..., 1] ** 2
        out = remesh(v, f, field, target_length=0.3, adaptive=True, chord_error=0.002, min_scale=0.05)
        assert_healthy(out.vertices, out.faces)
        mid = out.vertices[out.faces].mean(1)[:, 0].abs()
        le = edge_lengths(out.vertices, out.faces)
        # |κ| = b/a² = 1/9 at the waist and a/b² = 3 at the tips: ratio √27 = 5.2
        assert 4.2 < float(le[mid < 0.5].mean() / le[mid > 2.9].mean()) < 6.2

    def test_gradation_is_a_lipschitz_bound(self):
        from torchsurf.mesh.remesh import _grade, _HalfEdges
        v, f = ts.icosphere(2, dtype=F64)
        e = _HalfEdges(f, v.shape[0]).edges
        g = torch.Generator().manual_seed(0)
        h = 0.05 + torch.rand(v.shape[0], generator=g, dtype=F64)
        out = _grade(h, v, e, 0.5)
        le = (v[e[:, 0]] - v[e[:, 1]]).norm(dim=1)
        assert (out <= h).all() and (out > 0).all()
        assert (out[e[:, 0]] <= out[e[:, 1]] + 0.5 * le + 1e-12).all()
        assert (out[e[:, 1]] <= out[e[:, 0]] + 0.5 * le + 1e-12).all()
        assert torch.equal(_grade(out, v, e, 0.5), out)  # a graded target is a fixed point
        assert out.min() == h.min()  # the smallest target is never touched

    def test_gradation_widens_the_fine_band(self):
        v, f = stretched_sphere(3)
        L = float(edge_lengths(v, f).mean())
        opts = dict(target_length=L, adaptive=True, chord_error=0.004, min_scale=0.05, **self.OPTS)
        free, graded = remesh(v, f, ellipsoid, **opts), remesh(v, f, ellipsoid, gradation=0.01, **opts)
        assert_healthy(graded.vertices, graded.faces)
        assert graded.vertices.shape[0] > free.vertices.shape[0]  # the limit only ever shortens targets
        assert min_angle_deg(graded.vertices, graded.faces) >= min_angle_deg(free.vertices, free.faces) - 1.0

    @pytest.mark.parametrize("curvature", [None, "normals", "mesh"])
    def test_module_equals_function(self, curvature):
        v, f = stretched_sphere(2)
        opts = dict(target_length=0.3, iterations=2, adaptive=True, chord_error=0.01, gradation=0.3, curvature=curvature)
        a = remesh(v, f, ellipsoid, 0.0, {"X": v}, **opts)
        b = Remesher(**opts)(v, f, ellipsoid, 0.0, {"X": v})
        assert torch.equal(a.vertices, b.vertices) and torch.equal(a.faces, b.faces) and a.info == b.info

    @pytest.mark.parametrize("curvature", [None, "normals"])
    @pytest.mark.parametrize("dtype", [torch.float32, F64])
    def test_dtypes(self, dtype, curvature):
        v, f = stretched_sphere(2, dtype)
        out = remesh(v, f, ellipsoid, target_length=0.3, adaptive=True, chord_error=0.01, gradation=0.3,
                     curvature=curvature)
        assert out.vertices.dtype == dtype and torch.isfinite(out.vertices).all() and out.info["splits"] > 0


# ------------------------------------------------------------------------------ where |κ| comes from
class TestCurvatureSource:
    """``curvature=``: the adaptive target's ``|κ|`` from the field's order-2 jet (``"field"``), a fit to the
    field's unit normals along the edges (``"normals"``, order 1) or the mesh alone (``"mesh"``)."""

    T0 = torch.zeros((), dtype=F64)

    @staticmethod
    def rm():
        import importlib
        return importlib.import_module("torchsurf.mesh.remesh")

    def test_registry(self):
        assert set(ts.mesh.CURVATURES) == {"field", "normals", "mesh"}

    def test_normals_fit_is_exact_on_a_sphere_and_a_circle(self):
        # the unit normal of a sphere of radius r is x / r: Δn = d / r along every chord, so the fit is exact
        rm = self.rm()
        v, f = ts.icosphere(3, dtype=F64)
        sph = lambda x, t: 0.25 - (x * x).sum(-1)
        v = 0.5 * v / v.norm(dim=-1, keepdim=True)
        k = rm._normals_kappa(v, f, rm._field_normals(sph, v, self.T0))
        assert torch.allclose(k, torch.full_like(k, 2.0), rtol=1e-12, atol=0)
        ang = torch.linspace(0, 2 * math.pi, 41, dtype=F64)[:-1]
        c = torch.stack([0.5 * ang.cos(), 0.5 * ang.sin()], 1)
        s = torch.stack([torch.arange(40), torch.arange(40).roll(-1)], 1)
        k2 = rm._normals_kappa(c, s, rm._field_normals(lambda x, t: 0.25 - (x * x).sum(-1), c, self.T0))
        assert torch.allclose(k2, torch.full_like(k2, 2.0), rtol=1e-12, atol=0)

    def test_normals_fit_converges_to_the_fields_curvature(self):
        # the (3, 1, 1) ellipsoid: |κ| from 1 to 3; halving the edges cuts the largest error ~3.4x (measured
        # 0.075, 0.022, 0.0062 at 642, 2562, 10242 vertices)
        rm = self.rm()
        err = []
        for sub in (3, 4):
            v, f = stretched_sphere(sub)
            exact = rm._field_kappa(ellipsoid, v, self.T0)
            fit = rm._normals_kappa(v, f, rm._field_normals(ellipsoid, v, self.T0))
            err.append(float(((fit - exact) / exact).abs().max()))
        assert err[1] < 0.03 and err[0] / err[1] > 2.5, err

    @pytest.mark.parametrize("curvature", [None, "normals"])
    def test_targets_shrink_as_the_root_of_the_curvature(self, curvature):
        v, f = stretched_sphere(3)
        L = float(edge_lengths(v, f).mean())
        out = remesh(v, f, ellipsoid, target_length=L, adaptive=True, chord_error=0.01, min_scale=0.05,
                     curvature=curvature, **TestChordError.OPTS)
        assert_healthy(out.vertices, out.faces)
        e = edges_of(out.faces)
        mid = out.vertices[e].mean(1)
        le = edge_lengths(out.vertices, out.faces)
        tips, waist = le[mid[:, 0].abs() > 2.85].mean(), le[mid[:, 0].abs() < 0.5].mean()
        assert 1.4 < float(waist / tips) < 2.1, float(waist / tips)  # √3 = 1.73 (TestChordError)

    def test_normals_on_an_ellipse_polyline(self):
        ang = torch.linspace(0, 2 * math.pi, 201, dtype=F64)[:-1]
        v = torch.stack([3 * ang.cos(), ang.sin()], 1)
        f = torch.stack([torch.arange(200), torch.arange(200).roll(-1)], 1)
        field = lambda x, t: 1.0 - (x[..., 0] / 3) ** 2 - x[..., 1] ** 2
        out = remesh(v, f, field, target_length=0.3, adaptive=True, chord_error=0.002, min_scale=0.05,
                     curvature="normals")
        assert_healthy(out.vertices, out.faces)
        mid = out.vertices[out.faces].mean(1)[:, 0].abs()
        le = edge_lengths(out.vertices, out.faces)
        assert 4.2 < float(le[mid < 0.5].mean() / le[mid > 2.9].mean()) < 6.2  # √27 = 5.2 (TestChordError)

    def test_defaults(self):
        # None: "field" with a field, "mesh" without one (the behaviour before the option)
        v, f = stretched_sphere(2)
        opts = dict(target_length=0.3, iterations=2, adaptive=True, chord_error=0.01)
        for field, name in ((ellipsoid, "field"), (None, "mesh")):
            a = remesh(v, f, field, 0.0, **opts)
            b = remesh(v, f, field, 0.0, curvature=name, **opts)
            assert torch.equal(a.vertices, b.vertices) and torch.equal(a.faces, b.faces) and a.info == b.info

    @pytest.mark.parametrize("kw, match", [(dict(curvature="hessian", adaptive=True), "curvature must be one of"),
                                           (dict(curvature=1, adaptive=True), "curvature must be one of"),
                                           (dict(curvature="normals"), "needs adaptive=True")])
    def test_bad_input(self, kw, match):
        v, f = stretched_sphere(1)
        with pytest.raises(ValueError, match=match):
            remesh(v, f, ellipsoid, **kw)
        with pytest.raises(ValueError, match=match):
            Remesher(**kw)

    @pytest.mark.parametrize("curvature", ["field", "normals"])
    def test_a_fields_curvature_without_a_field_raises(self, curvature):
        v, f = stretched_sphere(1)
        with pytest.raises(ValueError, match="evaluates the field"):
            remesh(v, f, adaptive=True, curvature=curvature)
        with pytest.raises(ValueError, match="evaluates the field"):
            Remesher(adaptive=True, curvature=curvature)(v, f)


class TestGivenGradients:
    """``gradients=``: the caller's ``∇f`` at the input vertices stands in for the field's evaluation there
    (the orientation sample and the first iteration's unit normals of ``curvature="normals"``)."""

    KW = dict(adaptive=True, chord_error=0.01, iterations=2, relax="poor")
    T0 = torch.zeros((), dtype=F64)

    @pytest.mark.parametrize("curvature", ["normals", "field"])
    def test_the_same_result_bit_for_bit_with_fewer_evaluations_at_the_input(self, curvature):
        v, f = stretched_sphere(3)  # 642 vertices: more than the orientation sample (512)
        X = v.clone()
        kw = dict(self.KW, target_length=float(edge_lengths(v, f).mean()), curvature=curvature)
        plain_field, given_field = CountingField(), CountingField()
        plain = remesh(v, f, plain_field, 0.0, {"X": X}, **kw)
        g = CountingField().value_and_grad(v, self.T0)[1]
        given = Remesher(**kw)(v, f, given_field, 0.0, {"X": X}, gradients=g)
        assert plain.info["splits"] + plain.info["collapses"] > 0
        assert torch.equal(plain.vertices, given.vertices) and torch.equal(plain.faces, given.faces)
        assert torch.equal(plain.attributes["X"], given.attributes["X"])
        assert plain.info == given.info
        # the orientation sample is skipped either way; "normals" also skips the first iteration's V rows
        assert 512 in plain_field.rows and 512 not in given_field.rows
        saved = sum(plain_field.rows) - sum(given_field.rows)
        assert saved == 512 + (v.shape[0] if curvature == "normals" else 0), (plain_field.rows, given_field.rows)

    def test_split_vertices_take_the_split_guards_gradient(self, monkeypatch):
        # with "normals", a split's new vertex keeps the unit normal of the guard's ∇f at its projected
        # position; with the input's gradients given and nothing else moving, the field's normals are never
        # evaluated, and the result is the one that evaluates them (the seeding switched off)
        import importlib

        from torchsurf.mesh.projection import field_value_and_grad

        rm = importlib.import_module("torchsurf.mesh.remesh")
        calls, real = [], rm._field_normals
        monkeypatch.setattr(rm, "_field_normals", lambda *a: calls.append(a[1].shape[0]) or real(*a))
        v, f = stretched_sphere(3)
        kw = dict(self.KW, target_length=float(edge_lengths(v, f).mean()), curvature="normals", lo=1e-6,
                  flip=None, relax_weight=0.0)
        field = CountingField()  # a module without parameters: no gradient can flow, the guard's bits are reused
        seeded = remesh(v, f, field, 0.0, gradients=field_value_and_grad(field, v, self.T0)[1], **kw)
        assert seeded.info["splits"] > 0 and calls == []
        monkeypatch.setitem(rm.CURVATURES, "normals", lambda D: rm._Curvature(D, rm._field_normals, rm._normals_kappa))
        ref = remesh(v, f, field, 0.0, **kw)
        assert calls[0] == v.shape[0] and len(calls) == 2 and 0 < calls[1] <= seeded.info["splits"], calls
        assert torch.equal(ref.vertices, seeded.vertices) and torch.equal(ref.faces, seeded.faces)

    def test_wrong_gradients_change_the_targets(self):
        # nothing checks them against the field: the normals of a sphere give that sphere's curvature
        v, f = stretched_sphere(2)
        kw = dict(self.KW, target_length=float(edge_lengths(v, f).mean()), curvature="normals", iterations=1)
        plain = remesh(v, f, ellipsoid, 0.0, **kw)
        other = remesh(v, f, ellipsoid, 0.0, gradients=-v * 100.0, **kw)
        assert plain.vertices.shape != other.vertices.shape or not torch.equal(plain.vertices, other.vertices)

    @pytest.mark.parametrize("bad, err, match", [
        ("g", TypeError, "gradients must be a torch.Tensor"),
        (torch.zeros(3, 3, dtype=F64), ValueError, "the vertices' shape"),
        (torch.zeros(162, 3, dtype=torch.long), ValueError, "floating"),
    ])
    def test_bad_input(self, bad, err, match):
        v, f = stretched_sphere(2)
        with pytest.raises(err, match=match):
            remesh(v, f, ellipsoid, 0.0, gradients=bad)

    def test_needs_a_field(self):
        v, f = stretched_sphere(1)
        with pytest.raises(ValueError, match="gradients needs a field"):
            remesh(v, f, gradients=torch.zeros_like(v))


def test_material_guard_scales_with_the_calls_target_not_the_adaptive_one():
    """With adaptive targets the material guard's bound stays ``material_stretch · hi · L`` with the call's
    ``L``: ``X`` lies on the start surface, meshed at about ``L``, whatever the targets are now. Targets all
    clamped at ``min_scale · L = L / 2`` equal a uniform remesh at ``L / 2`` whose stretch is doubled."""
    v, f = ts.icosphere(3, dtype=F64)
    X = v * torch.tensor([4.0, 1.0, 1.0], dtype=F64)  # long in the material along x
    L = float(edge_lengths(v, f).mean())
    opts = dict(attributes={"X": X}, iterations=3, relax_weight=0.0, collapse="half_edge", material="X", lo=0.7)
    adaptive = remesh(v, f, sphere, target_length=L, adaptive=True, chord_error=1e-6, min_scale=0.5,
                      material_stretch=2.0, **opts)
    same = remesh(v, f, sphere, target_length=L / 2, material_stretch=4.0, **opts)
    local = remesh(v, f, sphere, target_length=L / 2, material_stretch=2.0, **opts)
    assert torch.equal(adaptive.vertices, same.vertices) and torch.equal(adaptive.faces, same.faces)
    assert not torch.equal(adaptive.faces, local.faces) or adaptive.vertices.shape != local.vertices.shape
