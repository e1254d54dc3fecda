"""Mesh extraction, eq-11 projection, topology, validation, quality and I/O (torchsurf.mesh)."""
import math

import numpy as np
import pytest
import torch
import trimesh
from hypothesis import given, settings, strategies as st

from torchsurf import BlobField, RigidMotion
from torchsurf.mesh import (MeshTopology, field_bounds, from_field, icosphere, load_mesh,
                            min_triangle_angle, project, save_mesh, triangle_angles)

F64 = torch.float64
R_SURF = math.sqrt(1.0 - 0.5 ** (1.0 / 3.0))  # lone unit blob, threshold 0.5


def sphere_blob(dtype=F64, dim=3):
    return BlobField(torch.zeros(1, dim, dtype=dtype), radii=1.0)


def two_blobs(dtype=F64):
    return BlobField(torch.tensor([[0.0, 0.0, 0.0], [0.4, 0.1, 0.0]], dtype=dtype), radii=1.0)


# ----------------------------------------------------------------------------------------------- projection
class TestProject:
    def test_converges_to_sphere(self):
        torch.manual_seed(0)
        d = torch.nn.functional.normalize(torch.randn(50, 3, dtype=F64), dim=1)
        x = d * torch.empty(50, 1, dtype=F64).uniform_(0.3, 0.6)
        y = project(sphere_blob(), x, 0.0, iterations=6)
        assert torch.allclose(y.norm(dim=1), torch.full((50,), R_SURF, dtype=F64), atol=1e-12)
        assert torch.allclose(torch.nn.functional.normalize(y, dim=1), d, atol=1e-12)  # moves along ∇f

    @settings(max_examples=25, deadline=None)
    @given(st.floats(0.65, 1.45), st.floats(0.1, 10.0), st.floats(-1, 1), st.floats(-1, 1), st.floats(-1, 1),
           st.floats(-5, 5))
    def test_property_scaled_blob(self, rel, sigma, a, b, c, shift):
        # a blob of any size and place; start anywhere on a ray between 0.65 and 1.45 surface radii
        d = torch.tensor([[a, b, c + 1e-3]], dtype=F64)
        center = torch.tensor([[shift, -shift, 0.5 * shift]], dtype=F64)
        field = BlobField(center, radii=sigma)
        x = center + rel * R_SURF * sigma * d / d.norm()
        y = project(field, x, 0.0, iterations=10)
        assert float((y - center).norm() / sigma - R_SURF) == pytest.approx(0.0, abs=1e-9)

    @pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
    def test_shape_dtype(self, dtype):
        x = torch.rand(7, 3, dtype=dtype) * 0.3 + 0.2
        y = project(sphere_blob(dtype), x, 0.0)
        assert y.shape == (7, 3) and y.dtype == dtype

    def test_zero_iterations_identity(self):
        x = torch.rand(4, 3, dtype=F64)
        assert torch.equal(project(sphere_blob(), x, 0.0, iterations=0), x)

    def test_outside_support_left_in_place(self):
        x = torch.tensor([[3.0, 0.0, 0.0], [0.4, 0.0, 0.0]], dtype=F64)
        y = project(sphere_blob(), x, 0.0, iterations=3)
        assert torch.isfinite(y).all() and torch.equal(y[0], x[0])

    def test_2d(self):
        x = torch.tensor([[0.3, 0.1], [-0.2, 0.5]], dtype=F64)
        y = project(sphere_blob(dim=2), x, 0.0, iterations=8)
        assert torch.allclose(y.norm(dim=1), torch.full((2,), R_SURF, dtype=F64), atol=1e-12)

    def test_max_step(self):
        y = project(sphere_blob(), torch.tensor([[0.05, 0.0, 0.0]], dtype=F64), 0.0, iterations=1, max_step=0.01)
        assert float((y[0, 0] - 0.05).abs()) <= 0.01 + 1e-15

    @pytest.mark.parametrize("x, err, match", [
        (torch.zeros(3, 4, dtype=F64), ValueError, "shape"),
        (torch.zeros(3, dtype=F64), ValueError, "shape"),
        (torch.zeros(3, 3, dtype=torch.long), TypeError, "floating"),
        (torch.tensor([[float("nan"), 0.0, 0.0]], dtype=F64), ValueError, "finite"),
        (torch.zeros(3, 2, dtype=F64), ValueError, r"\(N, 3\)"),
    ])
    def test_bad_input(self, x, err, match):
        with pytest.raises(err, match=match):
            project(sphere_blob(), x, 0.0)

    def test_bad_iterations(self):
        with pytest.raises(ValueError, match="iterations"):
            project(sphere_blob(), torch.zeros(1, 3, dtype=F64), 0.0, iterations=-1)

    def test_gradcheck_points_and_field(self):
        x = torch.tensor([[0.3, 0.1, 0.05], [-0.1, 0.45, 0.1], [0.1, -0.2, -0.4]], dtype=F64, requires_grad=True)
        c = torch.tensor([[0.0, 0.0, 0.0], [0.3, 0.1, 0.0]], dtype=F64, requires_grad=True)

        def fn(x, c):
            return project(BlobField(c, radii=1.0), x, 0.0, iterations=2)

        assert torch.autograd.gradcheck(fn, (x, c))

    def test_gradcheck_time_through_moving_field(self):
        blob = sphere_blob()
        w = torch.tensor([0.0, 0.0, 1.0], dtype=F64, requires_grad=True)
        x = torch.tensor([[0.5, 0.1, 0.0], [0.0, 0.35, 0.2]], dtype=F64)

        def fn(w):
            return project(RigidMotion(blob, w, pivot=torch.tensor([0.1, 0.0, 0.0], dtype=F64)), x, 0.3, iterations=2)

        assert torch.autograd.gradcheck(fn, (w,))


# ----------------------------------------------------------------------------------------------- extraction
class TestFromField:
    def test_sphere_3d(self):
        v, f = from_field(sphere_blob(), 0.0, resolution=12)
        assert v.dtype == F64 and f.dtype == torch.long and v.shape[1] == 3 and f.shape[1] == 3
        assert torch.allclose(v.norm(dim=1), torch.full((v.shape[0],), R_SURF, dtype=F64), atol=1e-10)
        m = trimesh.Trimesh(v.numpy(), f.numpy(), process=False)
        assert m.is_watertight and m.is_winding_consistent and m.volume > 0  # outward faces
        assert abs(m.volume - 4 / 3 * math.pi * R_SURF ** 3) < 0.1 * m.volume  # inscribed polyhedron
        MeshTopology(f, vertices=v)  # a valid manifold mesh

    def test_raw_marching_cubes_off_surface(self):
        field = two_blobs()
        v0, _ = from_field(field, 0.0, resolution=10, project_iterations=0)
        v1, _ = from_field(field, 0.0, resolution=10)
        assert float(field(v0, 0.0).abs().max()) > 1e-4 > 1e-10 > float(field(v1, 0.0).abs().max())

    def test_2d_contour(self):
        field = BlobField(torch.tensor([[0.0, 0.0], [0.5, 0.0]], dtype=F64), radii=1.0)
        v, s = from_field(field, 0.0, resolution=16)
        assert v.shape[1] == 2 and s.shape[1] == 2
        topo = MeshTopology(s, vertices=v)
        assert bool((topo.valence == 2).all())  # one closed polyline
        assert float(field(v, 0.0).abs().max()) < 1e-10

    def test_moving_and_rigid_bounds(self):
        blob = BlobField(torch.zeros(1, 3, dtype=F64), radii=1.0, velocities=torch.tensor([[2.0, 0, 0]], dtype=F64))
        b = field_bounds(blob, 1.0)
        assert torch.allclose(b, torch.tensor([[1.0, -1, -1], [3.0, 1, 1]], dtype=F64))
        rig = RigidMotion(BlobField(torch.tensor([[1.0, 0, 0]], dtype=F64), radii=1.0),
                          torch.tensor([0, 0, math.pi / 2], dtype=F64))
        v, _ = from_field(rig, 1.0, resolution=10)
        assert torch.allclose(v.mean(0), torch.tensor([0.0, 1.0, 0.0], dtype=F64), atol=1e-2)

    def test_from_field_uses_field_bounds(self):
        class Ball(torch.nn.Module):  # not a library field: only the bounds protocol is shared
            dim = 3

            def forward(self, x, t):
                return 0.09 - ((x - 2.0) ** 2).sum(-1)

            def bounds(self, t):
                return torch.full((3,), 1.5, dtype=F64), torch.full((3,), 2.5, dtype=F64)

        v, _ = from_field(Ball(), 0.0, resolution=10)
        assert torch.allclose((v - 2.0).norm(dim=1), torch.full((v.shape[0],), 0.3, dtype=F64), atol=1e-10)
        b = field_bounds(RigidMotion(Ball(), torch.tensor([0.0, 0.0, math.pi / 2], dtype=F64)), 1.0)
        # the box [1.5, 2.5]^3 turned a quarter about z: x in [-2.5, -1.5], y in [1.5, 2.5]
        assert torch.allclose(b, torch.tensor([[-2.5, 1.5, 1.5], [-1.5, 2.5, 2.5]], dtype=F64), atol=1e-12)
        v, _ = from_field(RigidMotion(Ball(), torch.tensor([0.0, 0.0, math.pi / 2], dtype=F64)), 1.0, resolution=10)
        assert torch.allclose(v.mean(0), torch.tensor([-2.0, 2.0, 2.0], dtype=F64), atol=1e-2)

    @pytest.mark.parametrize("bad, err, match", [
        (lambda x, t: (0.25 - (x * x).sum(-1))[:, None], ValueError, r"shape \(N,\) = \(\d+,\).*got \(\d+, 1\)"),
        (lambda x, t: 0.25 - x * x, ValueError, r"shape \(N,\) = \(\d+,\).*got \(\d+, 3\)"),
        (lambda x, t: (0.25 - (x * x).sum(-1)).sum(), ValueError, r"shape \(N,\).*got \(\)"),
        (lambda x, t: (0.25 - (x * x).sum(-1)).numpy(), TypeError, r"torch.Tensor of shape \(N,\).*numpy.ndarray"),
    ], ids=["N1", "N3", "scalar", "numpy"])
    def test_bad_field_output(self, bad, err, match):
        box = torch.tensor([[-1.0, -1, -1], [1.0, 1, 1]], dtype=F64)
        with pytest.raises(err, match=match):
            from_field(bad, 0.0, resolution=6, bounds=box)

    def test_plain_function_needs_bounds(self):
        def field(x, t):
            return 0.25 - (x * x).sum(-1)

        with pytest.raises(ValueError, match=r"bounds \(2, D\) are required for a field without a bounds\(t\)"):
            from_field(field, 0.0, resolution=8)
        assert field_bounds(field) is None
        box = torch.tensor([[-1.0, -1, -1], [1.0, 1, 1]], dtype=F64)
        v, f = from_field(field, 0.0, resolution=10, bounds=box)
        assert torch.allclose(v.norm(dim=1), torch.full((v.shape[0],), 0.5, dtype=F64), atol=1e-10)

    @pytest.mark.parametrize("kwargs, match", [
        (dict(resolution=1), "resolution"),
        (dict(bounds=torch.tensor([[1.0, 1, 1], [-1.0, -1, -1]])), "max > min"),
        (dict(bounds=torch.zeros(3, 3)), "bounds must have shape"),
        (dict(bounds=torch.tensor([[-1.0, -1], [1.0, 1]])), "bounds must have shape"),
        (dict(bounds=torch.tensor([[2.0, 2, 2], [3.0, 3, 3]], dtype=F64)), "no zero crossing"),
    ])
    def test_bad_input(self, kwargs, match):
        with pytest.raises(ValueError, match=match):
            from_field(sphere_blob(), 0.0, **kwargs)


def test_icosphere():
    v, f = icosphere(2, radius=2.0, center=[1.0, 0.0, 0.0], dtype=F64)
    assert v.shape == (162, 3) and f.shape == (320, 3) and v.dtype == F64
    assert torch.allclose((v - torch.tensor([1.0, 0, 0], dtype=F64)).norm(dim=1), torch.full((162,), 2.0, dtype=F64))
    with pytest.raises(ValueError, match="radius"):
        icosphere(1, radius=-1.0)
    with pytest.raises(ValueError, match="center"):
        icosphere(1, center=[0.0, 0.0])


# ----------------------------------------------------------------------------------------------- topology
class TestTopology:
    def test_against_trimesh(self):
        v, f = icosphere(2, dtype=F64)
        topo = MeshTopology(f, vertices=v)
        m = trimesh.Trimesh(v.numpy(), f.numpy(), process=False)
        assert topo.edges.shape == (len(m.edges_unique), 2)
        assert set(map(tuple, topo.edges.tolist())) == set(map(tuple, np.sort(m.edges_unique, axis=1).tolist()))
        assert topo.neighbors.shape == (162, 6) and topo.neighbor_mask.dtype == torch.bool
        for i in (0, 17, 161):
            ring = set(topo.neighbors[i][topo.neighbor_mask[i]].tolist())
            assert ring == set(m.vertex_neighbors[i])
        assert int(topo.valence.sum()) == 2 * topo.edges.shape[0]
        # neighbor_edges points at the edge joining i and its neighbour
        e = topo.edges[topo.neighbor_edges]  # (V, K, 2)
        i = torch.arange(162).unsqueeze(1).expand_as(topo.neighbors)
        ok = ((e[..., 0] == i) & (e[..., 1] == topo.neighbors)) | ((e[..., 1] == i) & (e[..., 0] == topo.neighbors))
        assert bool(ok[topo.neighbor_mask].all())
        assert np.allclose(np.sort(topo.initial_edge_lengths.numpy()), np.sort(np.asarray(m.edges_unique_length)))
        assert not bool(topo.boundary_edges.any())

    def test_padding_and_boundary(self):
        faces = torch.tensor([[0, 1, 2], [0, 2, 3]])
        topo = MeshTopology(faces, num_vertices=5)  # vertex 4 unreferenced
        assert topo.neighbors.shape == (5, 3)
        assert topo.valence.tolist() == [3, 2, 3, 2, 0]
        assert torch.equal(topo.neighbors[4], torch.full((3,), 4))  # padding holds the vertex itself
        assert int(topo.boundary_edges.sum()) == 4 and topo.initial_edge_lengths is None
        assert topo.initial_vertices is None

    def test_initial_vertices_and_one_ring_rest_lengths(self):
        v, f = icosphere(1, dtype=F64)
        topo = MeshTopology(f, vertices=v.clone().requires_grad_(True))
        assert torch.equal(topo.initial_vertices, v) and not topo.initial_vertices.requires_grad
        per_edge = topo.one_ring_rest_lengths(topo.initial_edge_lengths)
        assert per_edge.shape == topo.neighbors.shape
        assert torch.allclose(per_edge[topo.neighbor_mask], (v[topo.neighbors] - v[:, None]).norm(dim=-1)[topo.neighbor_mask])
        slots = torch.rand(topo.neighbors.shape, dtype=F64)
        assert torch.equal(topo.one_ring_rest_lengths(slots), torch.where(topo.neighbor_mask, slots, torch.zeros(())))
        with pytest.raises(ValueError, match=r"\(E,\)"):
            topo.one_ring_rest_lengths(torch.ones(7, dtype=F64))

    def test_polyline(self):
        seg = torch.tensor([[0, 1], [1, 2], [2, 3]])
        topo = MeshTopology(seg, vertices=torch.tensor([[0.0, 0], [1, 0], [1, 1], [0, 1]]))
        assert topo.is_polyline and topo.valence.tolist() == [1, 2, 2, 1]
        assert torch.allclose(topo.initial_edge_lengths, torch.ones(3))

    @pytest.mark.parametrize("faces, V, match", [
        (torch.tensor([[0, 1, 5]]), 4, "out of range"),
        (torch.tensor([[0, 1, -1]]), 4, "out of range"),
        (torch.tensor([[0, 1, 1], [0, 1, 2]]), 4, "degenerate"),
        (torch.tensor([[0, 1, 2], [2, 0, 1]]), 4, "duplicate"),
        (torch.tensor([[0, 1, 2], [0, 1, 3], [0, 1, 4]]), 5, "non-manifold edge"),
        (torch.tensor([[0, 1], [0, 2], [0, 3]]), 4, "non-manifold vertices"),
        (torch.zeros(0, 3, dtype=torch.long), 4, "empty"),
        (torch.zeros(2, 4, dtype=torch.long), 4, "shape"),
    ])
    def test_invalid_faces(self, faces, V, match):
        with pytest.raises(ValueError, match=match):
            MeshTopology(faces, num_vertices=V)

    def test_bow_tie_vertex_rejected(self):
        # two triangles that meet only at vertex 0: every edge is manifold, the vertex is not
        with pytest.raises(ValueError, match=r"bow-tie\) vertices.*vertex 0 in 2 fans"):
            MeshTopology(torch.tensor([[0, 1, 2], [0, 3, 4]]), num_vertices=5)
        # two closed spheres glued at one vertex: each fan is a closed cycle, still two fans
        v, f = icosphere(1, dtype=F64)
        g = f + v.shape[0]
        g[g == v.shape[0]] = 0
        with pytest.raises(ValueError, match="bow-tie"):
            MeshTopology(torch.cat([f, g]), vertices=torch.cat([v, v + 3.0]))
        # manifold meshes with and without boundary pass: a closed sphere, an annulus, a single triangle
        MeshTopology(f, vertices=v)
        ring = trimesh.creation.annulus(0.5, 1.0, height=0.1)
        MeshTopology(torch.as_tensor(np.asarray(ring.faces)), num_vertices=len(ring.vertices))
        MeshTopology(torch.tensor([[0, 1, 2]]), num_vertices=3)

    @settings(max_examples=25, deadline=None)
    @given(st.integers(0, 2 ** 31 - 1), st.floats(0.0, 0.6), st.booleans())
    def test_fans_per_vertex_match_a_per_vertex_search(self, seed, drop, glue):
        # random face subsets of a sphere (holes, strips, isolated triangles), optionally glued to a copy at
        # one vertex: the fan count of every vertex against a plain search over the faces around it
        from torchsurf.mesh.topology import _fans_per_vertex
        v, f = icosphere(1, dtype=F64)
        a = f.numpy().astype(np.int64)
        rng = np.random.default_rng(seed)
        V = v.shape[0]
        if glue:
            b = a + V
            b[b == V] = 0
            a, V = np.concatenate([a, b]), 2 * V
        a = a[rng.random(a.shape[0]) >= drop]
        expected = np.zeros(V, dtype=np.int64)
        for vert in range(V):
            around = [i for i in range(a.shape[0]) if vert in a[i]]
            seen = set()
            for start in around:
                if start in seen:
                    continue
                expected[vert] += 1
                stack = [start]
                while stack:
                    i = stack.pop()
                    if i in seen:
                        continue
                    seen.add(i)
                    # faces around vert sharing an edge (vert, w) with face i
                    others = set(a[i]) - {vert}
                    stack += [j for j in around if j not in seen and len(set(a[j]) & others) > 0]
        assert np.array_equal(_fans_per_vertex(a, V), expected)

    def test_two_column_faces_on_3d_mesh(self):
        v, f = icosphere(1, dtype=F64)
        with pytest.raises(ValueError, match=r"2 columns .*3D mesh needs triangles \(F, 3\)"):
            MeshTopology(f[:, :2], vertices=v)
        with pytest.raises(ValueError, match=r"2 columns"):
            save_mesh("/nonexistent/never_written.ply", v, f[:, :2])

    def test_invalid_types_and_vertices(self):
        with pytest.raises(TypeError, match="integer"):
            MeshTopology(torch.tensor([[0.0, 1.0, 2.0]]), num_vertices=3)
        with pytest.raises(ValueError, match="finite"):
            MeshTopology(torch.tensor([[0, 1, 2]]), vertices=torch.tensor([[0.0, 0, 0], [1, 0, 0], [float("inf"), 0, 0]]))
        with pytest.raises(ValueError, match="empty"):
            MeshTopology(torch.tensor([[0, 1, 2]]), vertices=torch.zeros(0, 3))
        with pytest.raises(ValueError, match="num_vertices"):
            MeshTopology(torch.tensor([[0, 1, 2]]))
        with pytest.raises(ValueError, match="3D vertices"):
            MeshTopology(torch.tensor([[0, 1, 2]]), vertices=torch.zeros(3, 2))


# ----------------------------------------------------------------------------------------------- quality, I/O
def test_triangle_angles_match_trimesh():
    v, f = from_field(two_blobs(), 0.0, resolution=8)
    ours = triangle_angles(v, f)
    ref = trimesh.triangles.angles(v[f].numpy())
    assert np.allclose(ours.numpy(), ref, atol=1e-10)
    assert torch.allclose(ours.sum(1), torch.full((f.shape[0],), math.pi, dtype=F64))
    assert float(min_triangle_angle(v, f)) == pytest.approx(float(ref.min()))


def test_ply_roundtrip_with_colours(tmp_path):
    v, f = icosphere(1, dtype=F64)
    colors = torch.rand(v.shape[0], 3)
    path = str(tmp_path / "mesh.ply")
    save_mesh(path, v, f, colors=colors)
    v2, f2, c2, attrs = load_mesh(path, dtype=F64)
    assert torch.equal(v2, v) and torch.equal(f2, f) and attrs == {}
    assert c2.shape == (v.shape[0], 4) and torch.allclose(c2[:, :3].float(), (colors * 255).round() / 255, atol=1e-6)
    with pytest.raises(ValueError, match="colors"):
        save_mesh(path, v, f, colors=torch.rand(3, 3))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        save_mesh(path, v, f, colors=torch.full((v.shape[0], 3), 2.0))


@settings(max_examples=10, deadline=None)
@given(st.integers(0, 2 ** 31 - 1), st.floats(1e-12, 1e6))
def test_ply_float64_roundtrip_is_exact(tmp_path_factory, seed, scale):
    # positions with all 53 bits of mantissa in use: a float32 store would move them by ~1e-8 relative
    g = torch.Generator().manual_seed(seed)
    v, f = icosphere(1, dtype=F64)
    v = (v + 1e-3 * torch.randn(v.shape, generator=g, dtype=F64)) * scale
    path = str(tmp_path_factory.mktemp("ply") / "m.ply")
    save_mesh(path, v, f)
    m = load_mesh(path, dtype=F64)
    assert torch.equal(m.vertices, v) and torch.equal(m.faces, f) and m.colors is None
    assert not torch.equal(v.float().double(), v)  # the test would catch a float32 store


def test_ply_attributes_roundtrip(tmp_path):
    v, f = icosphere(1, dtype=F64)
    g = torch.Generator().manual_seed(3)
    vel = torch.randn(v.shape, generator=g, dtype=F64)
    err = torch.rand(v.shape[0], generator=g, dtype=F64)
    extra = torch.arange(v.shape[0], dtype=F64) / 7
    colors = torch.randint(0, 256, (v.shape[0], 4), generator=g, dtype=torch.uint8)
    path = tmp_path / "attrs.ply"
    save_mesh(str(path), v, f, colors=colors, velocity=vel, error=err, attributes={"speed_bound": extra})
    m = load_mesh(str(path), dtype=F64)
    assert set(m.attributes) == {"velocity", "error", "speed_bound"}
    assert torch.equal(m.attributes["velocity"], vel) and torch.equal(m.attributes["error"], err)
    assert torch.equal(m.attributes["speed_bound"], extra)
    assert torch.equal((m.colors * 255).round().to(torch.uint8), colors)
    # the file stays a PLY that trimesh reads, with the property names other tools look for
    raw = trimesh.load(str(path), process=False)
    assert raw.visual.kind == "vertex" and np.array_equal(raw.vertices, v.numpy())
    assert {"vx", "vy", "vz", "error", "red", "green", "blue", "alpha"} <= set(raw.metadata["_ply_raw"]["vertex"]["data"].dtype.names)
    # float32 loads follow the requested dtype
    assert load_mesh(str(path), dtype=torch.float32).attributes["velocity"].dtype == torch.float32


def test_save_mesh_bad_attributes(tmp_path):
    v, f = icosphere(0, dtype=F64)
    path = str(tmp_path / "m.ply")
    with pytest.raises(ValueError, match=r"velocity must have shape \(V, 3\)"):
        save_mesh(path, v, f, velocity=torch.zeros(12, 2, dtype=F64))
    with pytest.raises(ValueError, match=r"error must have shape \(V,\)"):
        save_mesh(path, v, f, error=torch.zeros(11, dtype=F64))
    with pytest.raises(TypeError, match="velocity must be a torch.Tensor"):
        save_mesh(path, v, f, velocity=np.zeros((12, 3)))
    with pytest.raises(ValueError, match="attribute name 'vx'"):
        save_mesh(path, v, f, attributes={"vx": torch.zeros(12, dtype=F64)})
    with pytest.raises(ValueError, match="only be written to .ply"):
        save_mesh(str(tmp_path / "m.obj"), v, f, error=torch.zeros(12, dtype=F64))




class _NoGridValues:
    """The same field without ``grid_values``: from_field evaluates it node by node (the old path)."""

    def __init__(self, field):
        self.field, self.dim = field, field.dim

    def __call__(self, x, t):
        return self.field(x, t)


@pytest.mark.parametrize("dtype", [torch.float64, torch.float32])
def test_from_field_blob_grid_values_same_mesh_as_pointwise(dtype):
    # the scatter path (BlobField.grid_values) against one field evaluation per node
    g = torch.Generator().manual_seed(3)
    c = torch.rand(40, 3, generator=g, dtype=torch.float64).to(dtype) * 0.8
    r = (0.2 + 0.1 * torch.rand(40, generator=g, dtype=torch.float64)).to(dtype)
    field = BlobField(c, radii=r, weights=torch.linspace(0.8, 1.2, 40, dtype=dtype), threshold=0.4)
    box = field_bounds(field, 0.0)
    for res, pit in ((12, 0), (20, 0), (20, 5)):
        v_fast, f_fast = from_field(field, 0.0, resolution=res, project_iterations=pit)
        v_old, f_old = from_field(_NoGridValues(field), 0.0, resolution=res, bounds=box, project_iterations=pit)
        assert torch.equal(f_fast, f_old)
        tol = 1e-12 if dtype == torch.float64 else 1e-5
        assert torch.allclose(v_fast, v_old, rtol=0, atol=tol), float((v_fast - v_old).abs().max())


def test_blob_grid_values_match_the_field():
    from torchsurf.fields import KeyframedBlobField
    from torchsurf.sim import GridKeyframedBlobField

    g = torch.Generator().manual_seed(5)
    for D in (2, 3):
        c = torch.rand(30, D, generator=g, dtype=torch.float64)
        mask = torch.ones(30, dtype=torch.bool)
        mask[::4] = False  # padding particles contribute nothing
        fields = [BlobField(c, radii=0.25, mask=mask, velocities=torch.ones(30, D, dtype=torch.float64))]
        if D == 3:
            kc = torch.stack([c, c + 0.1, c + 0.3])
            kt = torch.tensor([0.0, 0.5, 1.0], dtype=torch.float64)
            fields += [KeyframedBlobField(kt, kc, radii=0.3), GridKeyframedBlobField(kt, kc, radii=0.3)]
        for field in fields:
            # axes that cut some supports off at the box's edge, with unequal spacings
            axes = [torch.linspace(-0.1, 1.0 + 0.1 * d, 17 + 3 * d, dtype=torch.float64) for d in range(D)]
            x = torch.stack(torch.meshgrid(*axes, indexing="ij"), -1)
            got = field.grid_values(axes, 0.3)
            assert got.shape == x.shape[:-1]
            assert torch.allclose(got, field(x, 0.3), rtol=0, atol=1e-13)
            assert float(got.max()) > 0.0  # the test sees some inside
    batch = BlobField(torch.rand(2, 5, 3, dtype=torch.float64), radii=0.3)
    with pytest.raises(ValueError, match="batch"):
        batch.grid_values([torch.linspace(0, 1, 4, dtype=torch.float64)] * 3)
    with pytest.raises(ValueError, match="axes"):
        fields[0].grid_values([torch.linspace(0, 1, 4, dtype=torch.float64)] * 2)


@pytest.mark.parametrize("dtype", [torch.bfloat16, torch.float16])
def test_from_field_half_precision_dtype(dtype):
    # numpy has no bfloat16: the grid values go to marching cubes as float64 (was: "unsupported ScalarType")
    v, f = from_field(lambda x, t: 1.0 - (x * x).sum(-1), 0.0, resolution=8, dim=3, dtype=dtype,
                      bounds=torch.tensor([[-1.5] * 3, [1.5] * 3]))
    assert v.dtype == dtype and f.dtype == torch.long and f.shape[1] == 3 and f.shape[0] > 100
    r = v.double().norm(dim=-1)
    # projected onto the unit sphere in that precision (bfloat16: eps 7.8e-3)
    assert (r - 1.0).abs().max() < 4 * torch.finfo(dtype).eps
