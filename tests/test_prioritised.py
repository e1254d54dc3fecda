"""Prioritised least squares (the default ``curvature``) and the rank rule from precision (issue 15).

Field families under random rigid motions, 2D and 3D: the sparse ``blob_cluster``, dense clusters of 4–8
comparable blobs, SPH-like jittered particle blocks. Where the curvature rows determine the motion the
velocity is exact; the rank threshold follows the dtype; the closed form, the iterative solvers and the
NumPy oracle solve the same problem; gradients are finite everywhere and right where the rank is stable.
"""
import math

import numpy as np
import pytest
import torch
from hypothesis import HealthCheck, example, given, settings, strategies as st

import torchsurf as ts
from torchsurf import scenes
from torchsurf.linalg import RANK_FACTOR, prioritised_solve_cf, rank_threshold
from torchsurf.metrics import velocity_error
import oracle
from helpers import oracle_jet

F64 = torch.float64
SETTINGS = dict(deadline=None, suppress_health_check=[HealthCheck.too_slow])


def family_scene(family, dim, seed, dtype=F64, n=150):
    if family == "blob_cluster":
        base = scenes.blob_cluster(dim, dtype=dtype)
        inside = base.centers[0]
    elif family == "dense":
        base = scenes.dense_cluster(dim, n_blobs=4 + seed % 5, seed=seed, dtype=dtype)
        inside = base.centers.mean(0)
    else:  # a small SPH-like particle block: 6³ / 14² particles, blob radius 3-5 spacings
        base = scenes.particle_block(216 if dim == 3 else 196, dim, radius_spacings=3.0 + seed % 3, seed=seed,
                                     dtype=dtype)
        inside = base.centers.mean(0)
    motion = scenes.random_rigid_motion(base, seed, dim)
    x = scenes.zero_set_points(motion, 0.0, n, inside, seed=seed, rmax=3.0)  # t = 0: inside is unmoved
    return motion, x


@settings(max_examples=6, **SETTINGS)
@given(seed=st.integers(0, 10_000), dim=st.sampled_from([2, 3]),
       family=st.sampled_from(["blob_cluster", "dense", "particles"]))
@example(seed=3125, dim=3, family="dense")  # a point at λ_min/λ_max = 2e-9 with error 1.7e-8 (found by hypothesis)
def test_determined_points_are_exact(seed, dim, family):
    """Where the curvature rows determine the motion, the default curvature velocity is the rigid one: to
    1e-8 where they are well conditioned (λ_min/λ_max ≥ 1e-8, i.e. σ_min/σ_max ≥ 1e-4), and to 1e-6 at every
    determined point (the rows' round-off, ~1e-12 of their size, divided by σ_min/σ_max ≥ 1.5e-6)."""
    field, x = family_scene(family, dim, seed)
    vt = field.material_velocity(x, 0.0)
    v, info = ts.surface_velocity(field, x, 0.0, return_info=True)
    det = info["determined"]
    well = det & (info["rcond"] >= 1e-8)
    e = velocity_error(v, vt).nan_to_num(0.0)
    assert torch.isfinite(v).all()
    if det.any():
        assert e[det].max() < 1e-6, (family, dim, int(det.sum()))
    if well.any():
        assert e[well].max() < 1e-8, (family, dim, int(well.sum()))
    if family != "blob_cluster":  # bumpy fields: curvature decides (nearly) everywhere
        assert det.double().mean() > 0.5, float(det.double().mean())


@settings(max_examples=4, **SETTINGS)
@given(seed=st.integers(0, 10_000), dim=st.sampled_from([2, 3]))
def test_particle_blocks_are_exact_with_default_options(seed, dim):
    """Family 3 of the issue: the default options reach median ≤ 1e-10 and 90th percentile ≤ 1e-8."""
    field, x = family_scene("particles", dim, seed, n=200)
    e = velocity_error(ts.surface_velocity(field, x, 0.0), field.material_velocity(x, 0.0))
    e = e[~torch.isnan(e)]
    assert float(e.median()) <= 1e-10 and float(e.quantile(0.9)) <= 1e-8, (float(e.median()), float(e.quantile(0.9)))


@settings(max_examples=4, **SETTINGS)
@given(seed=st.integers(0, 10_000), dim=st.sampled_from([2, 3]))
def test_sparse_cluster_no_worse_than_the_weighted_sum(seed, dim):
    """Family 1: prioritised is no worse than the old weighted default at the median, 90th percentile and
    maximum over all points, and exact where the weighted sum was only near."""
    field, x = family_scene("blob_cluster", dim, seed, n=200)
    vt = field.material_velocity(x, 0.0)
    e_new = velocity_error(ts.surface_velocity(field, x, 0.0), vt)
    e_old = velocity_error(ts.surface_velocity(field, x, 0.0, total_weight=1e-4, tol=1e-6), vt)
    keep = ~torch.isnan(e_old)
    for q in (0.5, 0.9, 1.0):
        new, old = float(e_new[keep].quantile(q)), float(e_old[keep].quantile(q))
        assert new <= old * (1 + 1e-3) + 1e-9, (q, new, old)


@pytest.mark.parametrize("dim", [2, 3])
def test_agrees_with_numpy_oracle(dim):
    """The oracle's SVD/lstsq lexicographic solution, at points whose rank is unambiguous (every singular
    value of the curvature rows at least 10× away from the threshold)."""
    base = scenes.dense_cluster(dim, n_blobs=5, seed=1)
    vel = 0.4 * torch.randn(base.num_particles, dim, generator=torch.Generator().manual_seed(2), dtype=F64)
    field = ts.BlobField(base.centers, base.radii, base.weights, threshold=base.threshold, velocities=vel)
    x = scenes.zero_set_points(field, 0.0, 120, base.centers.mean(0), seed=3)
    ref, pinfo = oracle.prioritised_velocity(oracle_jet(field, x, 0.0), dim, return_info=True)
    clear = np.all((pinfo["sigma"] > 10 * pinfo["threshold"][:, None]) | (pinfo["sigma"] < 0.1 * pinfo["threshold"][:, None]), -1)
    assert clear.sum() >= 60
    v, info = ts.surface_velocity(field, x, 0.0, return_info=True)
    err = np.linalg.norm(v.numpy() - ref, axis=-1) / np.linalg.norm(ref, axis=-1)
    assert err[clear].max() < 1e-8, err[clear].max()
    # the same rank decisions
    k = dim - 1
    assert np.array_equal(info["rank"].numpy()[clear], (pinfo["sigma"] > pinfo["threshold"][:, None]).sum(-1)[clear])
    assert info["rank"].max() == k


def test_rank_threshold_follows_the_dtype():
    lam = torch.tensor([0.0, 0.5, 4.0], dtype=F64)
    t64, t32 = rank_threshold(lam), rank_threshold(lam.float())
    assert t64.dtype == F64 and t32.dtype == torch.float32
    assert torch.allclose(t64, RANK_FACTOR ** 2 * torch.finfo(F64).eps * torch.tensor([1.0, 1.0, 4.0], dtype=F64))
    assert (t32.double() > 1e8 * t64).all()  # float32's threshold is larger by eps32/eps64 ≈ 5e8


@pytest.mark.parametrize("dim", [2, 3])
def test_info_exposes_rank_rule(dim):
    field, x = family_scene("dense", dim, 4)
    _, info = ts.surface_velocity(field, x, 0.0, return_info=True)
    N, k = x.shape[0], dim - 1
    assert info["eigenvalues"].shape == (N, k) and info["threshold"].shape == (N,) and info["rcond"].shape == (N,)
    assert torch.equal(info["determined"], (info["eigenvalues"][:, 0] > info["threshold"]) & info["valid"])
    assert ((info["rcond"] >= 0) & (info["rcond"] <= 1)).all()
    # an absolute tol overrides the rule
    _, info2 = ts.surface_velocity(field, x, 0.0, return_info=True, tol=1e30)
    assert not info2["determined"].any()


@pytest.mark.parametrize("dim", [2, 3])
def test_float32_follows_float64_where_well_determined(dim):
    field64, x64 = family_scene("particles", dim, 7)
    field32 = scenes.random_rigid_motion(scenes.particle_block(216 if dim == 3 else 196, dim, radius_spacings=4.0, seed=7,
                                                               dtype=torch.float32), 7, dim)
    x32 = x64.float()
    v32, info = ts.surface_velocity(field32, x32, 0.0, return_info=True)
    assert v32.dtype == torch.float32 and torch.isfinite(v32).all()
    # float32's threshold is larger: fewer points count as determined, and those are accurate in float32
    det = info["determined"]
    e = velocity_error(v32.double(), field32.material_velocity(x32, 0.0).double())
    assert det.double().mean() > 0.3
    assert float(e[det].nan_to_num(0.0).median()) < 1e-3


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("solver", ["adam", "lbfgs"])
def test_iterative_solvers_solve_the_prioritised_problem(dim, solver):
    field, x = family_scene("blob_cluster", dim, 5)
    v0, info = ts.surface_velocity(field, x, 0.0, return_info=True)
    v = ts.surface_velocity(field, x, 0.0, solver=solver, steps=800 if solver == "adam" else 10)
    well = info["rcond"] > 1e-4  # Adam's step budget reaches the closed form where conditioning allows
    assert well.sum() > 3
    assert velocity_error(v, v0)[well].nan_to_num(0.0).max() < 1e-5


@pytest.mark.parametrize("dim", [2, 3])
def test_gradcheck_where_rank_is_stable(dim):
    """Both the fully determined (rank D−1) points and, in 3D, rank-one points (curvature fixes one direction,
    Total Velocity the other) are smooth functions of the points."""
    field, x = family_scene("blob_cluster", dim, 11, n=300)
    _, info = ts.surface_velocity(field, x, 0.0, return_info=True)
    lam, tau = info["eigenvalues"], info["threshold"]
    stable_full = lam[:, 0] > 1e3 * tau
    pick = [x[stable_full][:2]]
    if dim == 3:
        stable_r1 = (lam[:, 1] > 1e3 * tau) & (lam[:, 0] < 1e-3 * tau) & (lam[:, 1] - lam[:, 0] > 1e-6)
        pick.append(x[stable_r1][:2])
    pts = torch.cat(pick).clone().requires_grad_(True)
    assert pts.shape[0] >= 2
    assert torch.autograd.gradcheck(lambda y: ts.surface_velocity(field, y, 0.0), (pts,), eps=1e-7, atol=1e-5, rtol=1e-4)


def test_gradient_is_finite_at_switching_points():
    """Eigenvalues exactly at the threshold, a degenerate (isotropic) primary matrix, zero rows: the
    backward pass gives finite numbers everywhere."""
    tau = torch.tensor([1e-3, 1e-3, 1e-3, 1e-3], dtype=F64)
    N1 = torch.zeros(2, 2, 4, dtype=F64)
    N1[:, :, 0] = torch.tensor([[1e-3, 0.0], [0.0, 2.0]])  # λ_min exactly at τ
    N1[:, :, 1] = torch.eye(2) * 0.5  # isotropic: eigenvectors undefined
    N1[:, :, 2] = torch.tensor([[1e-3, 0.0], [0.0, 1e-3]])  # both at τ
    N1 = N1.requires_grad_(True)
    r1 = torch.randn(2, 4, dtype=F64, requires_grad=True)
    N2 = (torch.eye(2, dtype=F64)[:, :, None] * torch.tensor([1.0, 2.0, 3.0, 0.0], dtype=F64)).requires_grad_(True)
    r2 = torch.randn(2, 4, dtype=F64, requires_grad=True)
    a, info = prioritised_solve_cf(N1, r1, N2, r2, tau, tau)
    a.sum().backward()
    for t in (N1, r1, N2, r2):
        assert torch.isfinite(t.grad).all()
    assert torch.isfinite(a).all()


def test_prioritised_2x2_cases():
    """Rank 2: the primary solve; rank 1: primary along its direction, secondary across; rank 0: secondary."""
    N1 = torch.zeros(2, 2, 3, dtype=F64)
    N1[:, :, 0] = torch.tensor([[2.0, 0.0], [0.0, 1.0]])
    N1[:, :, 1] = torch.tensor([[0.5, 0.5], [0.5, 0.5]])  # rank 1 along (1, 1)/√2
    r1 = torch.stack([torch.tensor([2.0, 1.0]), torch.tensor([1.0, 1.0]), torch.tensor([0.0, 0.0])], -1).to(F64)
    N2 = torch.eye(2, dtype=F64)[:, :, None].repeat(1, 1, 3)
    r2 = torch.tensor([3.0, -1.0], dtype=F64)[:, None].repeat(1, 3)
    a, info = prioritised_solve_cf(N1, r1, N2, r2)
    assert torch.allclose(a[:, 0], torch.tensor([1.0, 1.0], dtype=F64))
    u = torch.tensor([1.0, 1.0], dtype=F64) / math.sqrt(2)
    w = torch.tensor([1.0, -1.0], dtype=F64) / math.sqrt(2)
    expect = u * (u @ torch.tensor([1.0, 1.0], dtype=F64)) / 1.0 + w * (w @ torch.tensor([3.0, -1.0], dtype=F64))
    assert torch.allclose(a[:, 1], expect)
    assert torch.allclose(a[:, 2], torch.tensor([3.0, -1.0], dtype=F64))
    assert info["rank"].tolist() == [2, 1, 0] and info["secondary_rank"].tolist() == [0, 1, 2]


@pytest.mark.parametrize("dim", [2, 3])
def test_isometric_keeps_the_determined_directions(dim):
    """Inside the isometric solve the curvature rows fix what they determine: those vertices get the per-vertex
    curvature velocity (exact to 1e-8 here, not only to the CG tolerance), and the median over all
    vertices is no worse than the unprioritised weighted sum."""
    base = scenes.dense_cluster(dim, n_blobs=5, seed=2)
    field = scenes.random_rigid_motion(base, 3, dim)
    v, f = ts.from_field(field, 0.0, resolution=14 if dim == 3 else 40)
    edges = ts.MeshTopology(f, num_vertices=v.shape[0]).edges
    vt = field.material_velocity(v, 0.0)
    vc, info = ts.surface_velocity(field, v, 0.0, return_info=True)
    det = info["determined"]
    assert det.double().mean() > 0.5
    vi = ts.surface_velocity(field, v, 0.0, method="isometric", edges=edges, prioritised=True)
    vw = ts.surface_velocity(field, v, 0.0, method="isometric", edges=edges)
    e, ew = velocity_error(vi, vt), velocity_error(vw, vt)
    assert (vi[det] - vc[det]).abs().max() < 1e-12
    assert e[det].max() < 1e-8
    assert float(e.median()) <= float(ew.median())


def test_isometric_prioritised_on_a_deforming_field():
    """Why ``prioritised`` is off by default for ``isometric``: three keyframed blobs that deform; the
    curvature rows are well determined but curvature is not carried by the material, and the fixed directions
    give velocities several times larger than the weighted global solve's."""
    times = torch.tensor([0.0, 0.5, 1.0], dtype=F64)
    c0 = torch.tensor([[0.0, 0.0, 0.0], [0.45, 0.1, 0.0], [0.1, 0.5, 0.2]], dtype=F64)
    shift = torch.tensor([[0.0, 0.0, 0.0], [0.25, -0.1, 0.05], [-0.1, 0.2, -0.15]], dtype=F64)
    centers = torch.stack([c0 + s * shift for s in (0.0, 0.5, 1.0)])
    field = ts.BlobField.from_keyframes(times, centers, radii=torch.tensor([0.6, 0.5, 0.55], dtype=F64),
                                        weights=torch.tensor([1.0, 0.8, 1.2], dtype=F64), threshold=0.3)
    v, f = ts.from_field(field, 0.25, resolution=12)
    edges = ts.MeshTopology(f, num_vertices=v.shape[0]).edges
    vw = ts.surface_velocity(field, v, 0.25, method="isometric", edges=edges)
    vp = ts.surface_velocity(field, v, 0.25, method="isometric", edges=edges, prioritised=True)
    assert torch.isfinite(vw).all() and torch.isfinite(vp).all()
    ratio = float(vp.norm(dim=-1).max() / vw.norm(dim=-1).max())
    assert ratio > 2.0, ratio


@pytest.mark.parametrize("dtype", [torch.float32, F64])
def test_absolute_tol_is_raised_to_the_round_off_floor(dtype):
    """``tol=0`` on a matrix that is singular to working precision: the closed form would divide by a
    determinant that is exactly zero (NaN). The floor ``16 ε λ_max`` treats that direction as free."""
    from torchsurf.linalg import rank_aware_solve_cf, roundoff_floor, sym_eigvalsh_cf

    u = torch.tensor([1.0, 3.0], dtype=F64) / math.sqrt(10.0)
    N1 = (16.0 * u[:, None] * u[None])[:, :, None].to(dtype)  # rank one: det is round-off (here 0)
    r1 = (16.0 * u * 0.5)[:, None].to(dtype)
    lam = sym_eigvalsh_cf(N1)
    assert float(lam[0].abs()) <= float(roundoff_floor(lam[-1]))
    zero = torch.zeros(1, dtype=dtype)
    for a in (prioritised_solve_cf(N1, r1, tau1=zero)[0], rank_aware_solve_cf(N1, r1, zero)[0],
              prioritised_solve_cf(N1, r1, torch.eye(2, dtype=dtype)[:, :, None], torch.zeros(2, 1, dtype=dtype),
                                   zero, zero)[0]):
        assert torch.isfinite(a).all()
        assert torch.allclose(a[:, 0].double(), 0.5 * u, atol=1e-5)  # the rank-one solution, minimal norm
    # the default rule is at or above the floor everywhere, so it never changes
    lam_max = torch.logspace(-12, 12, 25, dtype=dtype)
    assert (rank_threshold(lam_max) >= roundoff_floor(lam_max)).all()


def test_float32_tiny_tol_gives_no_nan_on_a_sparse_cluster():
    """Regression: ``tol=9e-8`` in float32 on the sparse blob cluster gave NaN velocities at 7 of 770
    vertices (eigenvalues 2e-7 against 15.8; ``benchmarks/float32_rows.py``)."""
    import copy
    field = scenes.random_rigid_motion(scenes.blob_cluster(), seed=2)
    x, _ = ts.from_field(field, 0.0, resolution=20)
    f32 = copy.deepcopy(field).float()
    v, info = ts.surface_velocity(f32, x.float(), 0.0, return_info=True, tol=9e-8)
    assert torch.isfinite(v).all() and torch.isfinite(info["objective"]).all()
    assert (info["threshold"] >= 9e-8).all()
