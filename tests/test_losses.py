"""Losses (torchsurf.losses): Chamfer vs scipy's cKDTree, point-to-mesh vs trimesh, sampling, regularisers."""
import doctest
import math

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial import cKDTree

import torchsurf.losses as L
from torchsurf.losses import (ChamferDistance, EdgeLengthSpread, ImplicitResidual, LaplacianRegularizer,
                              MeshChamferDistance, NormalConsistency, PointToMeshDistance, chamfer_distance,
                              closest_point_on_mesh, edge_length_spread, implicit_residual, laplacian_regularizer,
                              mesh_chamfer_distance, nearest_neighbors, normal_consistency, point_to_mesh_distance,
                              sample_points_on_mesh)
from torchsurf import BlobField
from torchsurf.mesh import MeshTopology, icosphere

F64 = torch.float64


def rand(*shape, seed=0, dtype=F64):
    return torch.randn(*shape, generator=torch.Generator().manual_seed(seed), dtype=dtype)


def trimesh_closest(vertices, faces, points):
    """Reference: trimesh's closest point on each triangle (``trimesh.triangles.closest_point``, the routine
    behind ``trimesh.proximity.closest_point``), over every point × triangle pair (no rtree broad phase:
    rtree is not a dependency), then the nearest per point. Returns ``(closest (N, 3), distance (N,))``."""
    tri = vertices.detach().numpy()[faces.numpy()]
    pts = points.detach().numpy()
    N, F = pts.shape[0], tri.shape[0]
    cp = trimesh.triangles.closest_point(np.tile(tri, (N, 1, 1)), np.repeat(pts, F, axis=0)).reshape(N, F, 3)
    d = np.linalg.norm(cp - pts[:, None], axis=-1)
    k = d.argmin(1)
    return cp[np.arange(N), k], d[np.arange(N), k]


def kdtree_chamfer(x, y, squared=True):
    """Reference: per-point nearest distances by scipy's cKDTree (float64)."""
    x, y = x.detach().numpy(), y.detach().numpy()
    dxy, ixy = cKDTree(y).query(x)
    dyx, iyx = cKDTree(x).query(y)
    if squared:
        dxy, dyx = dxy ** 2, dyx ** 2
    return dxy, dyx, ixy, iyx


def tri_grid(n=6, jitter=0.0, seed=0):
    """Flat equilateral triangle grid in the z = 0 plane, (n+1)² vertices, consistently oriented (+z)."""
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    v = np.stack([i + 0.5 * j, j * math.sqrt(3) / 2, 0 * i], -1).reshape(-1, 3).astype(np.float64)
    idx = lambda a, b: a * (n + 1) + b  # noqa: E731
    f = []
    for a in range(n):
        for b in range(n):
            f += [[idx(a, b), idx(a + 1, b), idx(a, b + 1)], [idx(a + 1, b), idx(a + 1, b + 1), idx(a, b + 1)]]
    v = torch.tensor(v)
    if jitter:
        v = v + jitter * rand(*v.shape, seed=seed)
    interior = torch.tensor(((i > 0) & (i < n) & (j > 0) & (j < n)).reshape(-1))
    return v, torch.tensor(f), interior


def ngon(n=12, r=1.5, dtype=F64):
    a = torch.arange(n, dtype=dtype) * (2 * math.pi / n)
    v = r * torch.stack([a.cos(), a.sin()], -1)
    f = torch.stack([torch.arange(n), (torch.arange(n) + 1) % n], -1)
    return v, f


# ----------------------------------------------------------------------------------------------- chamfer
class TestChamfer:
    def test_matches_ckdtree(self):
        x, y = rand(300, 3, seed=1), rand(257, 3, seed=2) * 1.3 + 0.2
        dxy, dyx, ixy, iyx = kdtree_chamfer(x, y)
        assert abs(float(chamfer_distance(x, y)) - (dxy.mean() + dyx.mean())) < 1e-12
        assert abs(float(chamfer_distance(x, y, reduction="sum")) - (dxy.sum() + dyx.sum())) < 1e-12 * dxy.sum()
        ex, ey = kdtree_chamfer(x, y, squared=False)[:2]
        got = chamfer_distance(x, y, squared=False, weights=(0.3, 2.0))
        assert abs(float(got) - (0.3 * ex.mean() + 2.0 * ey.mean())) < 1e-12
        a, b = chamfer_distance(x, y, reduction="none")
        assert np.abs(a.numpy() - dxy).max() < 1e-12 and np.abs(b.numpy() - dyx).max() < 1e-12
        sq, idx = nearest_neighbors(x, y)
        assert np.array_equal(idx.numpy(), ixy) and np.abs(sq.numpy() - dxy).max() < 1e-12

    def test_2d_and_high_dim(self):
        for d in (2, 5):
            x, y = rand(80, d, seed=3), rand(90, d, seed=4)
            dxy, dyx = kdtree_chamfer(x, y)[:2]
            assert abs(float(chamfer_distance(x, y)) - (dxy.mean() + dyx.mean())) < 1e-12

    def test_chunked_equals_unchunked(self):
        x, y = rand(301, 3, seed=5), rand(177, 3, seed=6)
        full = chamfer_distance(x, y, reduction="none", chunk_size=10 ** 6)
        for cs in (7, 64):
            part = chamfer_distance(x, y, reduction="none", chunk_size=cs)
            assert torch.equal(full[0], part[0]) and torch.equal(full[1], part[1])
        assert torch.equal(nearest_neighbors(x, y, chunk_size=13)[1], nearest_neighbors(x, y, chunk_size=4096)[1])

    def test_batched_and_lists(self):
        x, y = rand(3, 40, 3, seed=7), rand(3, 50, 3, seed=8)
        per = torch.stack([chamfer_distance(x[b], y[b]) for b in range(3)])
        assert torch.allclose(chamfer_distance(x, y), per.mean(), rtol=0, atol=1e-14)
        assert torch.allclose(chamfer_distance(x, y, reduction="sum"),
                              torch.stack([chamfer_distance(x[b], y[b], reduction="sum") for b in range(3)]).sum())
        a, b = chamfer_distance(x, y, reduction="none")
        assert a.shape == (3, 40) and b.shape == (3, 50)
        xs, ys = [rand(n, 3, seed=n) for n in (10, 25, 7)], [rand(m, 3, seed=100 + m) for m in (30, 4, 12)]
        ref = torch.stack([chamfer_distance(p, q) for p, q in zip(xs, ys)]).mean()
        assert torch.allclose(chamfer_distance(xs, ys), ref, rtol=0, atol=1e-14)
        la, lb = chamfer_distance(xs, ys, reduction="none")
        assert [t.shape[0] for t in la] == [10, 25, 7] and [t.shape[0] for t in lb] == [30, 4, 12]

    @pytest.mark.parametrize("squared", [True, False])
    def test_gradcheck(self, squared):
        x = rand(12, 3, seed=9).requires_grad_()
        y = rand(9, 3, seed=10).requires_grad_()
        assert torch.autograd.gradcheck(lambda a, b: chamfer_distance(a, b, squared=squared, weights=(1.0, 0.5),
                                                                       chunk_size=4), (x, y))

    def test_gradient_equals_dense_min(self):
        x = rand(60, 3, seed=11).requires_grad_()
        y = rand(45, 3, seed=12).requires_grad_()
        g = torch.autograd.grad(chamfer_distance(x, y, chunk_size=8), (x, y))
        d = ((x[:, None] - y[None]) ** 2).sum(-1)
        ref = torch.autograd.grad(d.min(1).values.mean() + d.min(0).values.mean(), (x, y))
        assert all(torch.allclose(a, b, rtol=0, atol=1e-14) for a, b in zip(g, ref))

    def test_zero_distance_gradient_is_finite(self):
        x = rand(5, 3, seed=13).requires_grad_()
        (g,) = torch.autograd.grad(chamfer_distance(x, x.detach().clone(), squared=False), (x,))
        assert torch.isfinite(g).all()

    def test_float32(self):
        x, y = rand(200, 3, seed=16), rand(150, 3, seed=17)
        c32 = chamfer_distance(x.float(), y.float())
        assert c32.dtype == torch.float32 and abs(float(c32) - float(chamfer_distance(x, y))) < 1e-5

    def test_module_equals_function(self):
        x, y = rand(30, 3, seed=18), rand(20, 3, seed=19)
        m = ChamferDistance(squared=False, reduction="sum", weights=(2.0, 1.0), chunk_size=5)
        assert torch.equal(m(x, y), chamfer_distance(x, y, False, "sum", (2.0, 1.0), 5))

    def test_bad_inputs(self):
        x = rand(10, 3)
        cases = [
            (lambda: chamfer_distance(rand(10), x), "x"),
            (lambda: chamfer_distance(x, rand(10, 2)), "dimension"),
            (lambda: chamfer_distance(x, rand(0, 3)), "y"),
            (lambda: chamfer_distance(x, x, reduction="max"), "reduction"),
            (lambda: chamfer_distance(x, x, chunk_size=0), "chunk_size"),
            (lambda: chamfer_distance(x, x, weights=(1.0, -1.0)), "weights"),
            (lambda: chamfer_distance(rand(2, 10, 3), rand(3, 10, 3)), "batch"),
            (lambda: chamfer_distance(rand(2, 10, 3), x), "batched"),
            (lambda: chamfer_distance(x, torch.full((4, 3), float("nan"), dtype=F64)), "y"),
            (lambda: chamfer_distance([x], [x, x]), "same length"),
        ]
        for fn, word in cases:
            with pytest.raises(ValueError, match=word):
                fn()
        with pytest.raises(TypeError, match="x"):
            chamfer_distance(torch.zeros(4, 3, dtype=torch.long), x)


# ----------------------------------------------------------------------------------------------- sampling
def two_triangles():
    v = torch.tensor([[0.0, 0, 0], [3.0, 0, 0], [0.0, 3, 0], [5.0, 5, 1], [6.0, 5, 1], [5.0, 6, 1]], dtype=F64)
    return v, torch.tensor([[0, 1, 2], [3, 4, 5]])  # areas 4.5 and 0.5


class TestSampling:
    def test_area_weighted(self):
        v, f = two_triangles()
        n = 40000
        p, fi, bary = sample_points_on_mesh(v, f, n, generator=torch.Generator().manual_seed(123), return_faces=True)
        frac = float((fi == 0).double().mean())
        sigma = math.sqrt(0.9 * 0.1 / n)
        assert abs(frac - 0.9) < 4 * sigma, (frac, sigma)
        assert torch.equal(fi == 0, p[:, 2] == 0)  # the sample lies on its face
        # uniform inside the big triangle: mean at the centroid (1, 1), and the fraction in the corner
        # sub-triangle of a quarter of the area is 1/4
        big = p[fi == 0]
        se = 3 / math.sqrt(18 * big.shape[0])  # std of a coordinate of a uniform point in the triangle / sqrt(n)
        assert (big[:, :2].mean(0) - 1).abs().max() < 5 * se
        q = float(((big[:, 0] + big[:, 1]) < 1.5).double().mean())
        assert abs(q - 0.25) < 4 * math.sqrt(0.25 * 0.75 / big.shape[0])
        assert (bary >= 0).all() and torch.allclose(bary.sum(-1), torch.ones(n, dtype=F64))

    def test_reproducible(self):
        v, f = icosphere(1, dtype=F64)
        a = sample_points_on_mesh(v, f, 500, generator=torch.Generator().manual_seed(7))
        b = sample_points_on_mesh(v, f, 500, generator=torch.Generator().manual_seed(7))
        c = sample_points_on_mesh(v, f, 500, generator=torch.Generator().manual_seed(8))
        assert torch.equal(a, b) and not torch.equal(a, c)

    def test_on_surface_batched_and_differentiable(self):
        v, f = icosphere(2, dtype=F64)
        vb = torch.stack([v, 2 * v]).requires_grad_()
        p = sample_points_on_mesh(vb, f, 300, generator=torch.Generator().manual_seed(1))
        assert p.shape == (2, 300, 3)
        for b, s in enumerate((1.0, 2.0)):
            d = trimesh_closest(v, f, p[b].detach() / s)[1]
            assert d.max() < 1e-12
        (g,) = torch.autograd.grad(p.sum(), (vb,))
        assert torch.allclose(g.sum(), torch.tensor(2 * 300 * 3.0, dtype=F64))  # barycentric weights sum to 1

    def test_polyline_length_weighted(self):
        v = torch.tensor([[0.0, 0.0], [9.0, 0.0], [9.0, 1.0]], dtype=F64)
        p, fi, _ = sample_points_on_mesh(v, torch.tensor([[0, 1], [1, 2]]), 20000,
                                         generator=torch.Generator().manual_seed(2), return_faces=True)
        assert abs(float((fi == 0).double().mean()) - 0.9) < 4 * math.sqrt(0.09 / 20000)

    def test_bad_inputs(self):
        v, f = two_triangles()
        for fn, word in [(lambda: sample_points_on_mesh(v, f, 0), "n"),
                         (lambda: sample_points_on_mesh(v, f + 10, 5), "faces"),
                         (lambda: sample_points_on_mesh(v[:, :2], f, 5), "faces"),
                         (lambda: sample_points_on_mesh(v[None, None], f, 5), "vertices"),
                         (lambda: sample_points_on_mesh(torch.zeros(3, 3, dtype=F64), torch.tensor([[0, 1, 2]]), 5), "zero total area")]:
            with pytest.raises(ValueError, match=word):
                fn()
        with pytest.raises(TypeError, match="faces"):
            sample_points_on_mesh(v, f.double(), 5)


class TestMeshChamfer:
    def test_values_and_gradients(self):
        v, f = icosphere(2, dtype=F64)
        src = (0.9 * v).requires_grad_()
        tgt = v.clone().requires_grad_()
        g = torch.Generator().manual_seed(0)
        c = mesh_chamfer_distance(src, f, tgt, f, num_samples=3000, source_samples=3000, generator=g)
        assert 0.005 < c.item() < 0.03  # ≈ 2 · 0.1² plus sampling noise
        gs, gt = torch.autograd.grad(c, (src, tgt))
        assert gs.abs().sum() > 0 and gt.abs().sum() > 0
        same = mesh_chamfer_distance(v, f, v, f, num_samples=3000, source_samples=3000,
                                     generator=torch.Generator().manual_seed(0))
        assert same.item() < c.detach().item()

    def test_module_seed_reproducible_and_lists(self):
        v, f = icosphere(1, dtype=F64)
        m = MeshChamferDistance(num_samples=400, seed=3)
        a, b = m(v, f, 1.1 * v, f), m(v, f, 1.1 * v, f)
        assert torch.equal(a, b)
        ref = mesh_chamfer_distance(v, f, 1.1 * v, f, 400, generator=torch.Generator().manual_seed(3))
        assert torch.equal(a, ref)
        lst = mesh_chamfer_distance([v, 2 * v], f, [1.1 * v, 2.2 * v], f, 400, generator=torch.Generator().manual_seed(3))
        assert lst.dim() == 0 and float(lst) > float(a)
        bat = mesh_chamfer_distance(torch.stack([v, 2 * v]), f, torch.stack([1.1 * v, 2.2 * v]), f, 400,
                                    generator=torch.Generator().manual_seed(3))
        assert bat.dim() == 0 and float(bat) > 0


# ----------------------------------------------------------------------------------------------- point to mesh
class TestPointToMesh:
    def test_matches_trimesh_icosphere(self):
        v, f = icosphere(2, dtype=F64)
        v = v * torch.tensor([1.0, 0.8, 1.3], dtype=F64)  # not a sphere: distances depend on the faces
        g = torch.Generator().manual_seed(0)
        x = torch.randn(600, 3, generator=g, dtype=F64) * torch.rand(600, 1, generator=g, dtype=F64) * 2.5
        cp, dist = trimesh_closest(v, f, x)
        got = point_to_mesh_distance(x, v, f, reduction="none", chunk_size=64)
        err = np.abs(got.numpy() - dist).max()
        assert err < 1e-10, err
        q, d2, _ = closest_point_on_mesh(x, v, f)
        assert np.abs(q.numpy() - cp).max() < 1e-8  # closest points (unique for these random points)
        assert torch.allclose(d2, got ** 2, rtol=1e-13, atol=1e-15)

    def test_every_region_of_a_triangle(self):
        a, b, c = [0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.3, 1.5, 0.0]
        v = torch.tensor([a, b, c], dtype=F64)
        f = torch.tensor([[0, 1, 2]])
        x = torch.tensor([[-1, -1, .5], [3, -.5, -.2], [.2, 2.5, .3], [1, -1, .4], [-1, .7, .1], [1.6, 1.2, -.7],
                          [.7, .5, 1.0], [.7, .5, -1e-3]], dtype=F64)  # A, B, C, AB, AC, BC, face (both sides)
        dist = trimesh_closest(v, f, x)[1]
        got = point_to_mesh_distance(x, v, f, reduction="none")
        assert np.abs(got.numpy() - dist).max() < 1e-14
        assert torch.autograd.gradcheck(lambda p, w: point_to_mesh_distance(p, w, f, reduction="none"),
                                        (x.clone().requires_grad_(), v.clone().requires_grad_()))

    def test_gradcheck_mesh(self):
        v, f = icosphere(0, dtype=F64)
        v = (v + 0.05 * rand(*v.shape, seed=1)).requires_grad_()
        x = (1.7 * rand(15, 3, seed=2)).requires_grad_()
        for squared in (False, True):
            assert torch.autograd.gradcheck(lambda p, w: point_to_mesh_distance(p, w, f, squared=squared, chunk_size=4),
                                            (x, v))

    def test_chunked_batched_lists(self):
        v, f = icosphere(1, dtype=F64)
        x = 1.5 * rand(2, 100, 3, seed=3)
        vb = torch.stack([v, 1.2 * v])
        full = point_to_mesh_distance(x, vb, f, reduction="none", chunk_size=10 ** 5)
        assert torch.equal(full, point_to_mesh_distance(x, vb, f, reduction="none", chunk_size=3))
        assert torch.equal(full[1], point_to_mesh_distance(x[1], 1.2 * v, f, reduction="none"))
        shared = point_to_mesh_distance(x, v, f, reduction="none")  # one mesh for the whole batch
        assert torch.equal(shared[0], full[0])
        lst = point_to_mesh_distance([x[0], x[1, :30]], [v, 1.2 * v], f)
        ref = (full[0].mean() + full[1, :30].mean()) / 2
        assert torch.allclose(lst, ref, rtol=1e-14, atol=0)

    def test_polyline(self):
        v, f = ngon(16)
        x = 2 * rand(50, 2, seed=4)
        a, b = v[f[:, 0]], v[f[:, 1]]
        t = (((x[:, None] - a) * (b - a)).sum(-1) / ((b - a) ** 2).sum(-1)).clamp(0, 1)
        ref = (x[:, None] - (a + t[..., None] * (b - a))).norm(dim=-1).min(1).values
        assert torch.allclose(point_to_mesh_distance(x, v, f, reduction="none"), ref, rtol=0, atol=1e-14)

    def test_float32_module_and_errors(self):
        v, f = icosphere(2, dtype=F64)
        x = 1.5 * rand(100, 3, seed=5)
        d64 = point_to_mesh_distance(x, v, f)
        m = PointToMeshDistance(squared=True, reduction="sum", chunk_size=16)
        assert torch.equal(m(x, v, f), point_to_mesh_distance(x, v, f, True, "sum", 16))
        d32 = point_to_mesh_distance(x.float(), v.float(), f)
        assert d32.dtype == torch.float32 and abs(float(d32) - float(d64)) < 1e-5
        for fn, word in [(lambda: point_to_mesh_distance(x, v, f + 1000), "faces"),
                         (lambda: point_to_mesh_distance(x[:, :2], v, f), "dimension"),
                         (lambda: point_to_mesh_distance(rand(5), v, f), "points"),
                         (lambda: point_to_mesh_distance(x, v.float(), f), "dtype"),
                         (lambda: point_to_mesh_distance(x, v[:, :2], f), "faces"),
                         (lambda: point_to_mesh_distance(x, v, f, chunk_size=-1), "chunk_size")]:
            with pytest.raises(ValueError, match=word):
                fn()


class TestImplicitResidual:
    def test_sphere_values(self):
        field = lambda x, t: 1.0 - (x * x).sum(-1)  # noqa: E731
        x = rand(40, 3, seed=6)
        r = x.norm(dim=-1)
        assert torch.allclose(implicit_residual(field, x, 0.0, reduction="none"), (1 - r ** 2).abs(), rtol=1e-14)
        est = implicit_residual(field, x, 0.0, normalize=True, reduction="none")
        assert torch.allclose(est, (1 - r ** 2).abs() / (2 * r), rtol=1e-13)
        assert torch.allclose(implicit_residual(field, x, 0.0, squared=True), ((1 - r ** 2) ** 2).mean(), rtol=1e-14)
        assert implicit_residual(field, x.reshape(4, 10, 3), 0.0, reduction="none").shape == (4, 10)

    def test_gradients_blob_and_parameters(self):
        field = BlobField(torch.tensor([[0.0, 0, 0], [0.5, 0.1, 0]], dtype=F64), radii=torch.tensor([1.0, 0.8], dtype=F64))
        x = (0.2 * rand(6, 3, seed=7)).requires_grad_()  # inside the blobs' support, where ∇f ≠ 0
        assert torch.autograd.gradcheck(lambda p: implicit_residual(field, p, 0.0, normalize=True), (x,))

        class Sphere(torch.nn.Module):  # f = r² − |x|², a learnable radius
            def __init__(self):
                super().__init__()
                self.r = torch.nn.Parameter(torch.tensor(0.7, dtype=F64))

            def forward(self, x, t):
                return self.r ** 2 - (x * x).sum(-1)

        sphere = Sphere()
        y = rand(20, 3, seed=8)
        (g,) = torch.autograd.grad(implicit_residual(sphere, y, 0.0, normalize=True), (sphere.r,))
        n = y.norm(dim=-1)
        ref = (torch.sign(0.49 - n ** 2) * 0.7 / n).mean()  # d/dr of |r² − |x|²| / (2|x|)
        assert torch.allclose(g, ref, rtol=1e-12)

    def test_module_and_errors(self):
        field = lambda x, t: 1.0 - (x * x).sum(-1)  # noqa: E731
        x = rand(10, 3, seed=8)
        assert torch.equal(ImplicitResidual(normalize=True, reduction="sum")(field, x, 0.0),
                           implicit_residual(field, x, 0.0, normalize=True, reduction="sum"))
        blob = BlobField(torch.zeros(1, 3, dtype=F64), radii=1.0)
        with pytest.raises(ValueError, match="x"):
            implicit_residual(blob, rand(10, 2), 0.0)
        with pytest.raises(ValueError, match="reduction"):
            implicit_residual(field, x, 0.0, reduction="avg")
        with pytest.raises(ValueError, match="eps"):
            ImplicitResidual(eps=0.0)
        assert implicit_residual(field, x.float(), 0.0).dtype == torch.float32


# ----------------------------------------------------------------------------------------------- regularisers
class TestRegularizers:
    def test_flat_equilateral_grid(self):
        v, f, interior = tri_grid(6)
        assert float(normal_consistency(v, f)) < 1e-15
        assert float(edge_length_spread(v, f)) < 1e-15
        per = laplacian_regularizer(v, f, reduction="none")
        assert float(per[interior].abs().max()) < 1e-28 and float(per[~interior].max()) > 0.01

    def test_known_values_icosahedron(self):
        v, f = icosphere(0, dtype=F64)
        assert abs(float(normal_consistency(v, f)) - (1 - math.sqrt(5) / 3)) < 1e-14
        assert abs(float(laplacian_regularizer(v, f)) - (1 - 1 / math.sqrt(5)) ** 2) < 1e-14
        assert float(edge_length_spread(v, f)) < 1e-28

    def test_known_values_polyline_and_triangle(self):
        n, r = 12, 1.5
        v, f = ngon(n, r)
        c = math.cos(2 * math.pi / n)
        assert abs(float(laplacian_regularizer(v, f)) - (r * (1 - c)) ** 2) < 1e-14
        assert abs(float(normal_consistency(v, f)) - (1 - c)) < 1e-14
        assert float(edge_length_spread(v, f)) < 1e-28
        tri = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [0.0, 1, 0]], dtype=F64)
        ell = np.array([1.0, 1.0, math.sqrt(2)])
        assert abs(float(edge_length_spread(tri, torch.tensor([[0, 1, 2]]))) - ell.var() / ell.mean() ** 2) < 1e-15
        assert float(normal_consistency(tri, torch.tensor([[0, 1, 2]]))) == 0.0  # no adjacent pairs

    def test_increase_under_noise(self):
        v, f = icosphere(2, dtype=F64)
        noisy = v + 0.03 * rand(*v.shape, seed=9)
        for fn in (edge_length_spread, laplacian_regularizer, normal_consistency):
            assert float(fn(noisy, f)) > 1.2 * float(fn(v, f)), fn.__name__
        g, fg, _ = tri_grid(5)
        gn = tri_grid(5, jitter=0.05)[0]
        for fn in (edge_length_spread, laplacian_regularizer, normal_consistency):
            assert float(fn(gn, fg)) > float(fn(g, fg)) + 1e-4, fn.__name__

    def test_gradcheck_batched_topology(self):
        v, f = icosphere(0, dtype=F64)
        topo = MeshTopology(f, num_vertices=v.shape[0])
        vb = torch.stack([v, v + 0.1 * rand(*v.shape, seed=10)])
        for fn, mod in ((edge_length_spread, EdgeLengthSpread), (laplacian_regularizer, LaplacianRegularizer),
                        (normal_consistency, NormalConsistency)):
            x = (v + 0.05 * rand(*v.shape, seed=11)).requires_grad_()
            assert torch.autograd.gradcheck(lambda p: fn(p, topo), (x,)), fn.__name__
            per = torch.stack([fn(vb[b], f) for b in range(2)])
            assert torch.allclose(fn(vb, topo), per.mean(), rtol=1e-14, atol=1e-16), fn.__name__
            assert torch.allclose(fn(vb, f, reduction="sum"),
                                  torch.stack([fn(vb[b], f, reduction="sum") for b in range(2)]).sum(), rtol=1e-14)
            assert torch.equal(mod(reduction="sum")(vb, topo), fn(vb, topo, reduction="sum"))
            assert fn(v.float(), f).dtype == torch.float32

    def test_bad_inputs(self):
        v, f = icosphere(0, dtype=F64)
        for fn in (edge_length_spread, laplacian_regularizer, normal_consistency):
            with pytest.raises(ValueError, match="vertices"):
                fn(v[:, :1], f)
            with pytest.raises(ValueError, match="faces"):
                fn(v, f + 100)
            with pytest.raises(ValueError, match="vertices"):
                fn(v, MeshTopology(f[:5], num_vertices=20))
            with pytest.raises(ValueError, match="reduction"):
                fn(v, f, reduction="mean ")
            with pytest.raises(ValueError, match="triangle"):
                fn(v[:, :2], f)
            with pytest.raises(TypeError, match="faces"):
                fn(v, f.tolist())


def test_docstring_examples():
    from torchsurf.losses import chamfer, regularizers, sampling, surface
    glob = {"torch": torch, "icosphere": icosphere, "MeshTopology": MeshTopology}
    for mod in (chamfer, regularizers, sampling, surface):
        res = doctest.testmod(mod, extraglobs=glob, optionflags=doctest.NORMALIZE_WHITESPACE)
        assert res.failed == 0, mod.__name__


def test_public_api():
    for name in L.__all__:
        assert hasattr(L, name), name


# ------------------------------------------------------------------------------------------ strict options
def _public_losses():
    return sorted(n for n in L.__all__ if callable(getattr(L, n)))


@pytest.mark.parametrize("name", _public_losses())
def test_unknown_option_raises_and_lists_the_valid_ones(name):
    fn = getattr(L, name)
    with pytest.raises(TypeError, match=r"got an unknown option 'reductoin'.*valid options: \[") as e:
        fn(reductoin="sum")
    if "reduction" in str(e.value).split("valid options:")[1]:
        assert "did you mean 'reduction'?" in str(e.value)


def test_known_options_still_work_through_the_strict_wrapper():
    x, y = rand(20, 3, seed=1), rand(30, 3, seed=2)
    torch.testing.assert_close(chamfer_distance(x, y, reduction="sum", squared=False),
                               ChamferDistance(squared=False, reduction="sum")(x, y))
    with pytest.raises(TypeError, match="unknown option 'chunksize' .*did you mean 'chunk_size'"):
        ChamferDistance(chunksize=16)
    with pytest.raises(TypeError, match="unknown option 'num_sample' .*did you mean 'num_samples'"):
        v, f = icosphere(1, dtype=F64)
        mesh_chamfer_distance(v, f, v, f, num_sample=10)
