"""The global as-isometric-as-possible velocity solve (issue 6, method="isometric")."""
import math
import warnings

import pytest
import torch
from hypothesis import HealthCheck, given, settings, strategies as st

import torchsurf as ts
from torchsurf.testing import blob_cluster
from torchsurf.linalg import AggregationMultigrid, TwoLevel, galerkin_start
from torchsurf.velocity.isometric import (PRECONDITIONERS, isometric_matvec, isometric_operator,
                                         register_preconditioner, tangent_plane_modes)

F64 = torch.float64


def rotation3(dim=3, resolution=20, omega=2 * math.pi):
    """Three blobs on a circle about the origin, rotating about the viewing axis (the paper's Fig 4)."""
    ang = torch.tensor([0.0, 2 * math.pi / 3, 4 * math.pi / 3], dtype=F64)
    c = torch.stack([0.5 * ang.cos(), 0.5 * ang.sin(), torch.zeros(3, dtype=F64)], 1)[:, :dim]
    blob = ts.BlobField(c, torch.tensor([0.9, 0.8, 0.85], dtype=F64), torch.tensor([1.0, 0.9, 1.1], dtype=F64),
                        threshold=0.3)
    w = torch.tensor([0.0, 0.0, omega], dtype=F64) if dim == 3 else torch.tensor(omega, dtype=F64)
    field = ts.RigidMotion(blob, w, torch.zeros(dim, dtype=F64), torch.zeros(dim, dtype=F64))
    v, f = ts.from_field(field, 0.0, resolution=resolution)
    return field, v, f


def rel(v, ref):
    return (v - ref).norm(dim=-1) / ref.norm(dim=-1)


@pytest.mark.parametrize("dim", [2, 3])
def test_rigid_rotation_is_recovered(dim):
    field, x, f = rotation3(dim, resolution=20 if dim == 3 else 48)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    exact = field.material_velocity(x, 0.0)
    v, info = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, return_info=True)
    v_curv = ts.surface_velocity(field, x, 0.0, method="curvature")
    assert torch.isfinite(v).all() and info["determined"].all()
    assert float(info["cg_relative_residual"]) <= 1e-10
    assert rel(v, exact).median() < 1e-6
    assert rel(v, exact).median() < 1e-3 * rel(v_curv, exact).median()
    assert info["edge_residual"].abs().max() < 1e-6


def test_translation_exact_and_module_equals_function():
    blob = blob_cluster(3)
    u = torch.tensor([0.3, -0.2, 0.5], dtype=F64)
    field = ts.RigidMotion(blob, torch.zeros(3, dtype=F64), u)
    x, f = ts.from_field(field, 0.0, resolution=14)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    v = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges)
    assert rel(v, u.expand_as(v)).max() < 1e-8
    est = ts.VelocityEstimator(method="isometric", edges=edges)
    assert torch.equal(est(field, x, 0.0), v)


def test_edge_rows_alone_recover_a_rigid_rotation_in_3d_from_the_order_1_jet():
    """``curvature_weight=0``: the edge rows and eq 2 alone fix a rigid motion of a (generic) closed surface;
    the method reads the order-1 jet only (so the solve cannot be using curvature)."""
    field, x, f = rotation3(3, resolution=20)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    exact = field.material_velocity(x, 0.0)
    assert ts.velocity.jet_order("isometric", curvature_weight=0.0) == 1
    assert ts.velocity.jet_order("isometric", curvature_weight=0.0, total_weight=1.0) == 2
    j1 = ts.jet(field, x, 0.0, order=1)
    v, info = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, curvature_weight=0.0,
                                  return_info=True, jet=j1)
    assert rel(v, exact).median() < 1e-6 and rel(v, exact).max() < 1e-5
    assert info["edge_residual"].abs().max() < 1e-6
    v_normal = ts.surface_velocity(field, x, 0.0, method="normal")
    assert rel(v_normal, exact).median() > 0.5  # the tangential part is what the edge rows supply
    est = ts.VelocityEstimator(method="isometric", edges=edges, curvature_weight=0.0)
    assert torch.equal(est(field, x, 0.0), ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges,
                                                              curvature_weight=0.0))


# derandomized: a CI run on 2026-12-23 drew seed=255, where the median error is 2.0e-5: the default Tikhonov
# term's bias on a nearly free mode of that shape (the test below); the same examples every run keep CI's
# verdict about the change under test
@settings(max_examples=5, deadline=None, suppress_health_check=[HealthCheck.too_slow], derandomize=True)
@given(seed=st.integers(0, 10_000), family=st.sampled_from(["dense", "particles"]))
def test_edge_rows_alone_follow_random_rigid_motions_in_3d(seed, family):
    """Random rigid motions of dense blob clusters and particle blocks (3D meshes of 200-450 vertices): the
    edge rows and eq 2 alone give the rigid velocity (measured: median relative error 2e-8 to 2e-6, largest
    1e-5, over 12 seeds), where the normal velocity is off by its whole tangential part."""
    base = (ts.scenes.dense_cluster(3, n_blobs=4 + seed % 5, seed=seed) if family == "dense"
            else ts.scenes.particle_block(216, 3, radius_spacings=3.0 + seed % 3, seed=seed))
    motion = ts.scenes.random_rigid_motion(base, seed, 3)
    x, f = ts.from_field(motion, 0.0, resolution=14)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    exact = motion.material_velocity(x, 0.0)
    v = ts.surface_velocity(motion, x, 0.0, method="isometric", edges=edges, curvature_weight=0.0)
    assert torch.isfinite(v).all()
    e = rel(v, exact)
    assert e.median() < 1e-5 and e.max() < 1e-4, (float(e.median()), float(e.max()))
    assert rel(ts.surface_velocity(motion, x, 0.0, method="normal"), exact).median() > 1e-2


def test_the_soft_shape_ci_drew_is_held_back_by_the_tikhonov_term_alone():
    """The draw ``seed=255, family="dense"`` (a CI run, 2026-12-23) misses the test above's median 1e-5
    (2.0e-5). Its shape has a nearly free tangential mode, and the error is the bias of the default
    ``ε = 1e-10`` along it: linear in ``ε`` (measured 2.03e-5 at 1e-10, 2.03e-8 at 1e-13), with CG converged
    in both, so the rows themselves hold the rigid motion."""
    seed = 255
    motion = ts.scenes.random_rigid_motion(ts.scenes.dense_cluster(3, n_blobs=4 + seed % 5, seed=seed), seed, 3)
    x, f = ts.from_field(motion, 0.0, resolution=14)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    exact = motion.material_velocity(x, 0.0)
    err = {}
    for eps in (1e-10, 1e-13):
        v, info = ts.surface_velocity(motion, x, 0.0, method="isometric", edges=edges, curvature_weight=0.0,
                                      tikhonov=eps, return_info=True)
        assert info["cg_status"] == "converged"
        err[eps] = rel(v, exact).median()
    assert err[1e-13] < 1e-7
    assert 300.0 < err[1e-10] / err[1e-13] < 3000.0  # the bias scales with ε (1000x)


def test_edge_rows_alone_leave_a_closed_polyline_free_to_slide():
    """In 2D a closed polygon with its edge lengths kept is flexible, and eq 2 leaves the slide along the
    curve nearly free: the edge rows alone do not recover a rotation there (documented on the option); the
    curvature rows do (test_rigid_rotation_is_recovered)."""
    field, x, f = rotation3(2, resolution=48)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    exact = field.material_velocity(x, 0.0)
    v = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, curvature_weight=0.0)
    assert torch.isfinite(v).all()
    assert rel(v, exact).median() > 0.1


def test_warm_start_reduces_iterations():
    field, x, f = rotation3(3, resolution=16)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    _, info = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, return_info=True)
    _, warm = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, return_info=True,
                                  a0=info["tangential"])
    assert int(warm["cg_iterations"]) < int(info["cg_iterations"]) // 4


def test_converged_warm_start_builds_no_preconditioner():
    """The preconditioner is built on its first use: a warm start that already meets rtol builds none."""
    field, x, f = rotation3(3, resolution=16)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    built = []
    multigrid = PRECONDITIONERS["multigrid"]
    register_preconditioner("counting_multigrid", cell=multigrid.default_cell)(
        lambda *a: built.append(1) or multigrid.build(*a))
    _, info = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, return_info=True,
                                  preconditioner="counting_multigrid")
    assert len(built) == 1 and int(info["cg_iterations"]) > 0
    _, warm = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, return_info=True,
                                  a0=info["tangential"], preconditioner="counting_multigrid")
    assert int(warm["cg_iterations"]) == 0 and len(built) == 1
    assert float(warm["cg_relative_residual"]) <= 1e-10


def test_sparse_operator_is_the_normal_matrix():
    """The assembled sparse K equals the matrix-free operator (which the backward differentiates)."""
    g = torch.Generator().manual_seed(0)
    V, E, k = 7, 12, 2
    B = torch.randn(V, k, k, generator=g, dtype=F64)
    B = B @ B.transpose(1, 2)
    edges = torch.randint(0, V, (E, 2), generator=g)
    edges = edges[edges[:, 0] != edges[:, 1]]
    gi, gj = torch.randn(edges.shape[0], k, generator=g, dtype=F64), torch.randn(edges.shape[0], k, generator=g, dtype=F64)
    K = isometric_operator(B, gi, gj, edges, 3.0)[1].to_dense()
    a = torch.randn(V, k, generator=g, dtype=F64)
    # Component-major order: vertex v, component r is row r·V + v.
    assert torch.allclose((K @ a.T.reshape(-1)).reshape(k, V).T, isometric_matvec(B, gi, gj, edges, 3.0, a), atol=1e-12)
    assert torch.allclose(K, K.T)


@pytest.mark.parametrize("resolution", [24, 60])
def test_translating_sphere_has_no_spurious_spin(resolution):
    """A lone blob is a sphere: the tangential rotations about its centre keep every edge length, so they
    are exact null modes of the data, held only by the Tikhonov term ε, and round-off decides the solution
    along them. CG deflates them (solves along them exactly, keeps every search direction K-orthogonal to
    them), so no preconditioner can leave an uncontrolled spin there and all three return the same answer.
    Measured: spin 3.1e-7 (582 vertices) and 9.5e-8 (3558 vertices, two multigrid levels), the three
    preconditioners within 1.9e-8 and 6e-10 of each other. Before the deflation the multigrid left 1.6e-4
    on the larger mesh (and 1.5 % without any global modes), which is what the bounds guard against."""
    u = torch.tensor([2.0, 0.0, 0.0], dtype=F64)
    field = ts.RigidMotion(ts.BlobField(torch.tensor([[-1.0, 0.0, 0.0]], dtype=F64), radii=1.0),
                           torch.zeros(3, dtype=F64), u)
    x, f = ts.from_field(field, 0.0, resolution=resolution)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    vs = [ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, preconditioner=pre)
          for pre in ("multigrid", "two_level", "block_jacobi")]
    for v in vs:
        assert rel(v, u.expand_as(v)).max() < 1e-6
    for v in vs[1:]:
        assert (v - vs[0]).norm(dim=-1).max() < 1e-7 * u.norm()


def _random_operator(x, edges, dim, seed=2):
    """A random SPD operator with this mesh's structure, its diagonal blocks and random unit normals."""
    g = torch.Generator().manual_seed(seed)
    V, k = x.shape[0], dim - 1
    nrm = torch.randn(V, dim, generator=g, dtype=F64)
    nrm = nrm / nrm.norm(dim=-1, keepdim=True)
    B = torch.randn(V, k, k, generator=g, dtype=F64)
    B = B @ B.transpose(1, 2) + 1e-3 * torch.eye(k, dtype=F64)
    gi, gj = (torch.randn(edges.shape[0], k, generator=g, dtype=F64) for _ in range(2))
    diag, K = isometric_operator(B, gi, gj, edges, 2.0)
    return diag, K, nrm


@pytest.mark.parametrize("dim", [2, 3])
def test_coarse_correction_is_the_galerkin_operator_and_cuts_iterations(dim):
    """The two-level preconditioner's coarse matrix is PᵀKP, and it solves the same system in fewer CG
    iterations than block Jacobi alone."""
    field, x, f = rotation3(dim, resolution=24 if dim == 3 else 200)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    v0, i0 = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, preconditioner="block_jacobi",
                                 return_info=True)
    v1, i1 = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, preconditioner="two_level",
                                 return_info=True)
    assert float(i1["cg_relative_residual"]) <= 1e-10
    assert int(i1["cg_iterations"]) < int(i0["cg_iterations"])
    assert (v1 - v0).norm(dim=-1).max() < 1e-6 * v0.norm(dim=-1).max()
    # The Galerkin property on a random SPD system of this mesh's size and structure.
    V, k = x.shape[0], dim - 1
    diag, K, nrm = _random_operator(x, edges, dim)
    h = float((x[edges[:, 0]] - x[edges[:, 1]]).norm(dim=-1).mean())
    pre = TwoLevel(diag, K, x, tangent_plane_modes(x, nrm), 5 * h)
    assert pre.coarse is not None
    _, PT, Ainv = pre.coarse
    Pd, Kd = pre.prolongation.to_dense(), K.to_dense()
    assert torch.allclose(PT.to_dense(), Pd.T)
    Ac = Pd.T @ Kd @ Pd
    kept = Pd.abs().sum(0) > 0  # dropped (dependent) modes are zero columns
    assert torch.allclose(torch.linalg.inv(Ainv)[kept][:, kept], Ac[kept][:, kept], rtol=1e-9, atol=1e-9)
    # M⁻¹ is symmetric positive definite (CG needs it).
    n = k * V
    M = torch.stack([pre(e.reshape(k, V)).reshape(-1) for e in torch.eye(n, dtype=F64)[:: max(1, n // 60)]])
    cols = torch.arange(n)[:: max(1, n // 60)]
    assert torch.allclose(M[:, cols], M[:, cols].T, atol=1e-10)
    ref = torch.linalg.inv(diag)  # M⁻¹ = D⁻¹ + P (PᵀKP)⁻¹ Pᵀ, D the diagonal blocks, component-major
    Dinv = torch.zeros(k, V, k, V, dtype=F64)
    Dinv[:, torch.arange(V), :, torch.arange(V)] = ref
    Mref = Dinv.reshape(n, n) + Pd @ Ainv @ Pd.T
    assert torch.allclose(M, Mref[:: max(1, n // 60)], atol=1e-10)
    assert torch.linalg.eigvalsh(0.5 * (M[:, cols] + M[:, cols].T)).min() > 0


@pytest.mark.filterwarnings("ignore:pcg. no convergence:RuntimeWarning")  # block Jacobi on the 2D polyline
@pytest.mark.parametrize("dim", [2, 3])
def test_multigrid_is_spd_galerkin_and_cuts_iterations(dim):
    """The V-cycle is a symmetric positive definite operator (CG needs it), its levels are Galerkin
    (K_{l+1} = Pᵀ K_l P), there is more than one coarse level on a larger mesh, and it solves the same
    system in fewer iterations than the two-level and block-Jacobi preconditioners."""
    field, x, f = rotation3(dim, resolution=40 if dim == 3 else 1200)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    out = {pre: ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, preconditioner=pre,
                                    return_info=True) for pre in ("multigrid", "two_level", "block_jacobi")}
    its = {pre: int(info["cg_iterations"]) for pre, (_, info) in out.items()}
    assert its["multigrid"] < its["two_level"] < its["block_jacobi"], its
    # (Block Jacobi does not converge in max_iter on the 2D polyline of 3.5k vertices: compare with two-level.)
    (v_mg, i_mg), (v_tl, i_tl) = out["multigrid"], out["two_level"]
    assert float(i_mg["cg_relative_residual"]) <= 1e-10 and float(i_tl["cg_relative_residual"]) <= 1e-10
    assert (v_mg - v_tl).norm(dim=-1).max() < 1e-7 * v_tl.norm(dim=-1).max()

    diag, K, nrm = _random_operator(x, edges, dim)
    V, k = x.shape[0], dim - 1
    h = float((x[edges[:, 0]] - x[edges[:, 1]]).norm(dim=-1).mean())
    pre = AggregationMultigrid(diag, K, x, tangent_plane_modes(x, nrm), 3 * h, max_coarse=60 if dim == 2 else 600,
                               omega=2.0 / 3.0)
    assert len(pre.levels) >= 2
    Kl = K.to_dense()
    for lvl, (Kcsr, S, PT, PKP, n) in enumerate(pre.levels):
        assert torch.allclose(Kcsr.to_dense(), Kl, rtol=1e-10, atol=1e-10 * Kl.abs().max())
        Pd = PKP.to_dense()[:n]
        assert torch.allclose(PKP.to_dense()[n:], Kl @ Pd, atol=1e-10 * Kl.abs().max())
        assert torch.allclose(PT.to_dense(), Pd.T)
        Kl = Pd.T @ Kl @ Pd
    kept = Kl.diagonal() > 0  # dropped modes are zero columns; the solver gives them an identity row
    Lc = pre.coarse_factor
    assert torch.allclose((Lc @ Lc.T)[kept][:, kept], Kl[kept][:, kept], rtol=1e-8, atol=1e-8)
    n = k * V
    cols = torch.arange(n)[:: max(1, n // 80)]
    E = torch.eye(n, dtype=F64)[cols]
    M = torch.stack([pre(e.reshape(k, V)).reshape(-1) for e in E])  # rows: M⁻¹ e_c
    assert torch.allclose(M[:, cols], M[:, cols].T, atol=1e-10 * M.abs().max())
    assert torch.linalg.eigvalsh(M[:, cols]).min() > 0


def test_multigrid_on_a_tiny_mesh_is_exact_coarse():
    """Fewer coarse unknowns than max_coarse at the first level: one dense coarse level; a mesh of one
    aggregate still solves."""
    _, field, x, edges = _tiny()
    diag, K, nrm = _random_operator(x, edges, 3)
    h = float((x[edges[:, 0]] - x[edges[:, 1]]).norm(dim=-1).mean())
    modes = tangent_plane_modes(x, nrm)
    assert len(AggregationMultigrid(diag, K, x, modes, 3 * h, omega=2.0 / 3.0).levels) == 1
    assert len(AggregationMultigrid(diag, K, x, modes, 1e3 * h, omega=2.0 / 3.0).levels) == 1  # one aggregate
    v = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, coarse_cell=1e3)
    ref = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, preconditioner="block_jacobi")
    assert (v - ref).norm(dim=-1).max() < 1e-7 * ref.norm(dim=-1).max()


def _tiny():
    """The asymmetric cluster meshed coarsely (62 vertices). A near-spherical mesh would not do: rotations
    about its centre are tangential and keep edge lengths, so the system is nearly singular there."""
    blob = blob_cluster(3)
    field = ts.RigidMotion(blob, torch.tensor([0.3, -0.2, 0.9], dtype=F64))
    x, f = ts.from_field(field, 0.0, resolution=6)
    return blob, field, x, ts.MeshTopology(f, num_vertices=x.shape[0]).edges


def test_gradcheck_points_implicit_differentiation():
    _, field, x, edges = _tiny()
    x = x.clone().requires_grad_(True)
    fn = lambda y: ts.surface_velocity(field, y, 0.0, method="isometric", edges=edges, rtol=1e-13)  # noqa: E731
    assert torch.autograd.gradcheck(fn, (x,), eps=1e-6, atol=1e-5, rtol=1e-4, fast_mode=True)


def test_gradcheck_field_parameters():
    blob, field, x, edges = _tiny()
    w0 = field.angular_velocity.clone().requires_grad_(True)
    c0 = blob.centers.clone().requires_grad_(True)

    def fn(w, c):
        f = ts.RigidMotion(ts.BlobField(c, blob.radii, blob.weights, threshold=blob.threshold), w)
        return ts.surface_velocity(f, x, 0.0, method="isometric", edges=edges, rtol=1e-13)

    assert torch.autograd.gradcheck(fn, (w0, c0), eps=1e-6, atol=1e-5, rtol=1e-4, fast_mode=True)


def test_gradcheck_through_a_multilevel_hierarchy():
    """The implicit backward with the default multigrid on a mesh large enough for two coarse levels."""
    field, x, f = rotation3(3, resolution=40)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    diag, K, nrm = _random_operator(x, edges, 3)
    h = float((x[edges[:, 0]] - x[edges[:, 1]]).norm(dim=-1).mean())
    assert len(AggregationMultigrid(diag, K, x, tangent_plane_modes(x, nrm), 3 * h, omega=2.0 / 3.0).levels) >= 2  # this mesh's size does give two levels
    w0 = field.angular_velocity.clone().requires_grad_(True)

    def fn(w):
        g = ts.RigidMotion(field.field, w)
        return ts.surface_velocity(g, x, 0.0, method="isometric", edges=edges, rtol=1e-13)[::97]

    assert torch.autograd.gradcheck(fn, (w0,), eps=1e-6, atol=1e-5, rtol=1e-4, fast_mode=True)


def test_bad_input():
    field, x, f = rotation3(3, resolution=10)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    with pytest.raises(ValueError, match="edges"):
        ts.surface_velocity(field, x, 0.0, method="isometric")
    with pytest.raises(ValueError, match="out of range"):
        ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges + x.shape[0])
    with pytest.raises(ValueError, match="edges"):
        ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges[:, :1])
    with pytest.raises(TypeError, match="edges"):
        ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges.double())
    with pytest.raises(ValueError, match="solver"):
        ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, solver="lstsq")
    with pytest.raises(ValueError, match="isometry_weight"):
        ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, isometry_weight=-1.0)
    with pytest.raises(ValueError, match="preconditioner"):
        ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, preconditioner="amg")
    with pytest.raises(ValueError, match="curvature_weight"):
        ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, curvature_weight=-1.0)
    with pytest.raises(ValueError, match="curvature_weight"):
        ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, curvature_weight=0.0, prioritised=True)
    with pytest.raises(ValueError, match="coarse_cell"):
        ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, coarse_cell=0.0)
    with pytest.raises(ValueError, match="v0 must have shape"):
        ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, v0=x[None, :-1])
    with pytest.raises(ValueError, match="a0 must have shape"):
        ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, a0=torch.zeros(2, x.shape[0], 3, dtype=F64))


def _projected_start(K, rhs, starts):
    """torchsurf.linalg.galerkin_start on (V, k) fields, in K's component-major (k, V) layout."""
    mv = lambda a: torch.mv(K, a.reshape(-1)).reshape(a.shape)  # noqa: E731
    return galerkin_start(mv, rhs.t(), starts.transpose(-1, -2)).t()


def _energy_error(K, a, exact):
    e = (a - exact).t().reshape(-1)
    return float(e @ torch.mv(K, e))


def test_projected_start_is_the_energy_optimal_combination():
    """The warm start is the candidates' combination closest to the solution in K's energy norm: no worse
    than any candidate or its best multiple; exact when the solution is a combination, also when the
    candidates are nearly parallel (the QR's point); zero candidates give zero."""
    field, x, f = rotation3(3, resolution=12)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    diag, K, _ = _random_operator(x, edges, 3)
    V, n = x.shape[0], K.shape[0]
    g = torch.Generator().manual_seed(5)
    exact = torch.linalg.solve(K.to_dense(), torch.randn(n, generator=g, dtype=F64)).reshape(2, V).t()
    rhs = torch.mv(K, exact.t().reshape(-1)).reshape(2, V).t()
    cands = exact + 0.3 * torch.randn(3, V, 2, generator=g, dtype=F64)
    start = _projected_start(K, rhs, cands)
    assert start.shape == (V, 2) and start.dtype == F64
    best = min(_energy_error(K, c, exact) for c in cands)
    assert _energy_error(K, start, exact) <= best
    one = _projected_start(K, rhs, cands[0])  # a single candidate: its best multiple
    s = float((cands[0].t().reshape(-1) @ rhs.t().reshape(-1))
              / (cands[0].t().reshape(-1) @ torch.mv(K, cands[0].t().reshape(-1))))
    assert torch.allclose(one, s * cands[0], rtol=1e-10, atol=1e-12)
    near = torch.stack([exact + 1e-9 * cands[1], exact - 1e-9 * cands[1], cands[0]])  # nearly parallel; mean: exact
    err = _projected_start(K, rhs, near) - exact
    assert err.norm() < 1e-12 * exact.norm(), float(err.norm() / exact.norm())
    assert torch.equal(_projected_start(K, rhs, torch.zeros(2, V, 2, dtype=F64)), torch.zeros(V, 2, dtype=F64))


def test_stacked_warm_starts_converge_to_the_cold_answer():
    """``v0`` as a stack of candidates (what SurfaceTracker passes) starts closer and ends at the same answer."""
    field, x, f = rotation3(3, resolution=16)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    v, info = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, return_info=True)
    g = torch.Generator().manual_seed(1)
    cands = torch.stack([v + 0.1 * torch.randn(v.shape, generator=g, dtype=F64), 0.5 * v, torch.zeros_like(v)])
    w, winfo = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, return_info=True, v0=cands)
    assert int(winfo["cg_iterations"]) < int(info["cg_iterations"])
    assert (w - v).norm(dim=-1).max() < 1e-7 * v.norm(dim=-1).max()


def test_invalid_vertices_get_zero_and_stay_finite():
    """A vertex where |∇f| = 0 (here: moved outside every blob) gets v = 0; its edges are dropped."""
    field, x, f = rotation3(3, resolution=10)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    x = x.clone()
    x[0] = torch.tensor([9.0, 9.0, 9.0], dtype=F64)
    v, info = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, return_info=True)
    assert torch.isfinite(v).all() and (v[0] == 0).all()
    assert not info["valid"][0] and not info["determined"][0]


# --- float32 (issue 17: tolerances from the dtype) ----------------------------------------------------

def test_options_are_explicit_and_tolerances_follow_the_dtype():
    """No ``**_`` swallowing options; the default rtol and Tikhonov term derive from the dtype and stay
    1e-10 in float64."""
    import inspect
    from torchsurf.linalg import default_rtol
    from torchsurf.velocity.isometric import default_tikhonov, isometric_solve
    kinds = {p.kind for p in inspect.signature(isometric_solve).parameters.values()}
    assert inspect.Parameter.VAR_KEYWORD not in kinds
    assert type(PRECONDITIONERS) is type(ts.METHODS)  # the one registry type  # noqa: E721
    assert {"multigrid", "two_level", "block_jacobi"} <= set(PRECONDITIONERS)
    field, x, f = rotation3(3, resolution=8)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    with pytest.raises(TypeError, match="isometry_wieght"):
        ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, isometry_wieght=5.0)
    with pytest.raises(ValueError, match="did you mean 'multigrid'"):
        ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, preconditioner="multigird")
    assert default_rtol(F64) == 1e-10 and default_tikhonov(F64) == 1e-10
    eps32 = torch.finfo(torch.float32).eps
    assert default_rtol(torch.float32) == pytest.approx(10 * eps32)
    assert default_tikhonov(torch.float32) == pytest.approx(eps32 / 100)


def _float32(field):
    import copy
    return copy.deepcopy(field).float()


def test_edge_rows_alone_in_float32():
    """``curvature_weight=0`` in float32 on the 3D rotation3 scene: float32 output, converged CG, the rigid
    velocity to float32 accuracy (measured: median 3.8e-6, largest 8.5e-5; float64 2.1e-8)."""
    field, x, f = rotation3(3, resolution=20)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    exact = field.material_velocity(x, 0.0)
    v, info = ts.surface_velocity(_float32(field), x.float(), 0.0, method="isometric", edges=edges,
                                  curvature_weight=0.0, return_info=True)
    assert v.dtype == torch.float32 and torch.isfinite(v).all() and info["cg_status"] != "max_iter"
    e = rel(v.double(), exact)
    assert e.median() < 5e-5 and e.max() < 1e-3, (float(e.median()), float(e.max()))


def test_float32_rotation_converges_in_few_iterations_and_is_accurate():
    """rotation3 in float32: CG stops at its tolerance or the attainable accuracy in at most twice the
    float64 iterations (not at max_iter), with the median velocity error of the exact rotation below 1e-5
    (``benchmarks/isometric.py --dtype float32`` measures the 10.5k-vertex case)."""
    field, x, f = rotation3(3, resolution=20)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    exact = field.material_velocity(x, 0.0)
    _, i64 = ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, return_info=True)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no max_iter warning
        v, info = ts.surface_velocity(_float32(field), x.float(), 0.0, method="isometric", edges=edges,
                                      return_info=True)
    assert v.dtype == torch.float32 and torch.isfinite(v).all()
    assert info["cg_status"] in ("converged", "attainable")
    assert int(info["cg_iterations"]) <= 2 * int(i64["cg_iterations"])
    assert rel(v.double(), exact).median() < 1e-5


@pytest.mark.parametrize("preconditioner", ["multigrid", "two_level", "block_jacobi"])
def test_translating_sphere_in_float32(preconditioner):
    """The translating sphere in float32: its three rotations are held by ε = 1.2e-9 of the diagonal, below
    float32's round-off (the assembled operator's smallest eigenvalues came out −2.7e-7), so PCG used to
    stop with ``breakdown`` at a relative residual of 3e-4 and a velocity 1.5 off (of 2). The rotations
    are now projected out as null modes: converged, every velocity within 1e-5, and a finite gradient."""
    u = torch.tensor([2.0, 0.0, 0.0])
    field = ts.RigidMotion(ts.BlobField(torch.tensor([[-1.0, 0.0, 0.0]]), radii=1.0), torch.zeros(3), u)
    x, f = ts.from_field(field, 0.0, resolution=16, dtype=torch.float32)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    xg = x.clone().requires_grad_(True)
    v, info = ts.surface_velocity(field, xg, 0.0, method="isometric", edges=edges, preconditioner=preconditioner,
                                  return_info=True)
    assert v.dtype == torch.float32
    assert info["cg_status"] in ("converged", "attainable") and info["null_modes"] == 3
    assert rel(v.double(), u.double().expand_as(v)).max() < 1e-5
    v.square().sum().backward()
    assert torch.isfinite(xg.grad).all()
    # float64 keeps its deflation (the same modes are far above its round-off).
    _, i64 = ts.surface_velocity(field.double(), x.double(), 0.0, method="isometric", edges=edges, return_info=True)
    assert i64["null_modes"] == 0 and i64["cg_status"] == "converged"


def deforming_blobs(dtype):
    """Three blobs moving apart and around between keyframes (C¹ Hermite): a deforming, not rigid, surface."""
    times = torch.tensor([0.0, 0.5, 1.0], dtype=dtype)
    c0 = torch.tensor([[-0.35, 0.0, 0.0], [0.35, 0.05, 0.0], [0.0, 0.4, 0.1]], dtype=dtype)
    shift = torch.tensor([[0.15, 0.1, 0.0], [-0.1, 0.15, 0.05], [0.05, -0.2, 0.1]], dtype=dtype)
    centers = torch.stack([c0, c0 + shift, c0 + 1.5 * shift * torch.tensor([1.0, -1.0, 1.0], dtype=dtype)])
    return ts.BlobField.from_keyframes(times, centers, radii=torch.tensor([0.6, 0.55, 0.5], dtype=dtype),
                                       threshold=0.3, learnable=True)


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_tracker_on_a_deforming_scene_and_its_backward(dtype):
    """The isometric tracker on a deforming keyframed field runs forward and backward without error or
    warning (float32 used to die with ZeroDivisionError in the PCG's ``rz_new / rz``): finite trajectory
    and gradients in the input dtype, the vertices on the surface at the end, and no vertex moving farther
    than half the mesh's diagonal while the blob centres move at most 0.24."""
    v, f = ts.from_field(deforming_blobs(F64), 0.0, resolution=10)
    field = deforming_blobs(dtype)
    tracker = ts.SurfaceTracker(field, method="isometric", progress=False)
    with warnings.catch_warnings():
        warnings.simplefilter("error", RuntimeWarning)  # no max_iter or grad f = 0 warning, forward or backward
        traj = tracker(v.to(dtype), f, 0.0, 0.4, 4)
        traj[-1].square().sum().backward()
    grads = [p.grad for p in field.parameters() if p.grad is not None]
    assert traj.dtype == dtype and torch.isfinite(traj).all()
    assert grads and all(g.dtype == dtype and torch.isfinite(g).all() for g in grads)
    with torch.no_grad():
        assert field(traj[-1], 0.4).abs().max() < 1e-4  # |f| (threshold 0.3): on the surface
        diagonal = float((v.max(0).values - v.min(0).values).norm())
        assert (traj[-1] - traj[0]).norm(dim=-1).max() < 0.5 * diagonal  # float32 measured 0.60 of 1.85


@pytest.mark.parametrize("dim", [2, 3])
def test_no_vertices_gives_empty_velocity(dim):
    # An empty mesh used to fail in the global rotations' lever-arm scale (max() of an empty tensor).
    centers = torch.tensor([[0.0] * dim, [0.8] + [0.2] * (dim - 1)], dtype=torch.float64)
    w = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64) if dim == 3 else 0.5
    field = ts.RigidMotion(ts.BlobField(centers, radii=0.7), angular_velocity=w)
    x = torch.zeros(0, dim, dtype=torch.float64, requires_grad=True)
    v, info = ts.surface_velocity(field, x, 0.1, method="isometric", edges=torch.zeros(0, 2, dtype=torch.long),
                                  return_info=True)
    assert v.shape == (0, dim) and v.dtype == torch.float64
    assert info["determined"].shape == (0,)
    v.sum().backward()
    assert x.grad is not None and x.grad.shape == (0, dim)
