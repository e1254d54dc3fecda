"""torchsurf.linalg through its public names: PCG (guards, deflation, Galerkin starts), the CSR helpers,
and the aggregation multigrid / two-level / block-Jacobi preconditioners on generic SPD block operators."""
import warnings

import pytest
import torch
from hypothesis import given, settings, strategies as st

from torchsurf.linalg import (AggregationMultigrid, BlockJacobi, CoarseSolveError, Deflation, LazyPreconditioner,
                              PCGResult, TwoLevel, block_csr, csr_diagonal_blocks, csr_int32, csr_tensor,
                              default_rtol, deflation, galerkin_start, orthonormalise_groups, pcg, vstack_csr,
                              voxel_aggregates)

F64 = torch.float64


def spd(n, seed, dtype=F64, cond=1e3):
    """A random SPD matrix with eigenvalues log-spaced in [1/cond, 1]."""
    g = torch.Generator().manual_seed(seed)
    Q = torch.linalg.qr(torch.randn(n, n, generator=g, dtype=F64))[0]
    lam = torch.logspace(-torch.log10(torch.tensor(cond)).item(), 0, n, dtype=F64)
    return ((Q * lam) @ Q.T).to(dtype), g


def matvec(K):
    return lambda a: (K @ a.reshape(-1)).reshape(a.shape)


# --- PCG ------------------------------------------------------------------------------------------------

@settings(max_examples=10, deadline=None)
@given(n=st.integers(2, 40), seed=st.integers(0, 10_000), k=st.sampled_from([1, 2, 3]))
def test_pcg_matches_torch_solve_on_random_spd_systems(n, seed, k):
    """Any shape of unknowns ((k, n) here), float64, plain and Jacobi-preconditioned."""
    K, g = spd(k * n, seed)
    b = torch.randn(k, n, generator=g, dtype=F64)
    ref = torch.linalg.solve(K, b.reshape(-1)).reshape(k, n)
    dinv = 1.0 / K.diagonal()
    for pre in (None, lambda r: (dinv * r.reshape(-1)).reshape(r.shape)):
        out = pcg(matvec(K), b, pre, rtol=1e-12)
        assert isinstance(out, PCGResult) and out.status == "converged" and out.relative_residual <= 1e-12
        assert out.x.shape == b.shape and out.x.dtype == F64
        assert (out.x - ref).norm() <= 1e-8 * ref.norm()  # condition number 1e3 times rtol, with margin
        assert out.iterations <= 3 * k * n


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_pcg_dtypes_default_rtol_and_warm_start(dtype):
    K, g = spd(50, 1, dtype)
    b = torch.randn(50, generator=g, dtype=F64).to(dtype)
    out = pcg(matvec(K), b)
    ref = torch.linalg.solve(K.double(), b.double())
    assert out.x.dtype == dtype and out.status in ("converged", "attainable")
    assert out.relative_residual <= default_rtol(dtype) or out.status == "attainable"
    assert (out.x.double() - ref).norm() < (1e3 * default_rtol(dtype) * 10) * ref.norm()
    if out.status == "converged":  # starting from the answer: nothing to do
        warm = pcg(matvec(K), b, x0=out.x)
        assert warm.iterations == 0 and warm.status == "converged"
    zero = pcg(matvec(K), torch.zeros_like(b))
    assert zero.iterations == 0 and torch.equal(zero.x, torch.zeros_like(b))


def test_default_rtol_follows_the_dtype():
    assert default_rtol(torch.float64) == 1e-10
    assert default_rtol(torch.float32) == pytest.approx(10 * torch.finfo(torch.float32).eps)
    assert default_rtol(torch.float16) > default_rtol(torch.float32) > default_rtol(torch.float64)


def test_pcg_stops_at_the_attainable_accuracy_in_float32():
    """An rtol far below float32's precision: PCG stops at the attainable accuracy (no max_iter, no
    warning) with the solution as accurate as the dtype allows."""
    K, g = spd(200, 2, torch.float32, cond=1e3)
    b = torch.randn(200, generator=g).float()
    ref = torch.linalg.solve(K.double(), b.double())
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        out = pcg(matvec(K), b, rtol=1e-14, max_iter=5000)
    assert out.status in ("attainable", "stagnated", "breakdown"), out
    assert out.iterations < 5000
    assert (out.x.double() - ref).norm() < 1e-3 * ref.norm()


def test_pcg_does_not_divide_by_zero_or_negative_curvature():
    """An indefinite operator (pᵀKp ≤ 0) and a preconditioner that returns zeros ((r, z) = 0) stop with
    status 'breakdown' instead of raising ZeroDivisionError or returning non-finite values."""
    K = torch.diag(torch.tensor([1.0, -1.0, 2.0], dtype=F64))
    out = pcg(matvec(K), torch.tensor([0.0, 1.0, 0.0], dtype=F64))
    assert out.status == "breakdown" and torch.isfinite(out.x).all()
    K, g = spd(10, 3)
    out = pcg(matvec(K), torch.randn(10, generator=g, dtype=F64), lambda r: torch.zeros_like(r))
    assert out.status == "breakdown" and out.iterations == 0 and torch.isfinite(out.x).all()


def test_pcg_warns_once_when_max_iter_is_reached():
    K, g = spd(100, 4, cond=1e6)
    b = torch.randn(100, generator=g, dtype=F64)
    with pytest.warns(RuntimeWarning, match="max_iter=5") as rec:
        out = pcg(matvec(K), b, max_iter=5)
    assert len([w for w in rec if "max_iter" in str(w.message)]) == 1
    assert out.status == "max_iter" and out.iterations == 5


def test_pcg_bad_input():
    K, g = spd(5, 5)
    b = torch.randn(5, generator=g, dtype=F64)
    with pytest.raises(ValueError, match="x0"):
        pcg(matvec(K), b, x0=torch.zeros(4, dtype=F64))
    with pytest.raises(TypeError, match="rhs"):
        pcg(matvec(K), torch.ones(5, dtype=torch.long))
    with pytest.raises(ValueError, match="rtol"):
        pcg(matvec(K), b, rtol=-1.0)
    with pytest.raises(ValueError, match="max_iter"):
        pcg(matvec(K), b, max_iter=-1)


def test_deflated_pcg_solves_along_a_near_null_mode():
    """pcg with a deflation subspace W: along a mode of eigenvalue 1e-10, which the residual cannot see,
    plain PCG stops at rtol with that component of the solution wrong; deflated PCG solves it exactly.
    (Moved from tests/test_isometric.py; W built by torchsurf.linalg.deflation.)"""
    g = torch.Generator().manual_seed(3)
    n = 60
    Q = torch.linalg.qr(torch.randn(n, n, generator=g, dtype=F64))[0]
    lam = torch.logspace(-2, 0, n, dtype=F64)
    lam[0] = 1e-10
    K = (Q * lam) @ Q.T
    x_true = torch.randn(n, generator=g, dtype=F64)
    b = K @ x_true  # consistent data, as the isometric rows are: the null mode's part of b is tiny
    mv = matvec(K)
    defl = deflation(Q[:, :1].T.reshape(1, 1, n), mv)
    assert isinstance(defl, Deflation)
    assert torch.allclose(defl.Einv, torch.linalg.inv(Q[:, :1].T @ K @ Q[:, :1]), rtol=1e-6)
    x, _, res, _ = pcg(mv, b.reshape(1, n), rtol=1e-10, deflation=defl)
    assert res <= 1e-10
    assert (x.reshape(-1) - x_true).norm() < 1e-5 * x_true.norm()
    x0, _, res0, _ = pcg(mv, b.reshape(1, n), rtol=1e-10)
    assert res0 <= 1e-10 and (x0.reshape(-1) - x_true).norm() > 1e-2 * x_true.norm()
    # A W with no energy in floating point gives no deflation; an empty one too.
    assert deflation(torch.zeros(1, 1, n, dtype=F64), mv) is None
    assert deflation(torch.zeros(0, 1, n, dtype=F64), mv) is None


def test_deflation_projects_modes_at_round_off_level_in_float32():
    """Modes held only by a regularisation below the dtype's resolution (a sphere's rigid rotations in
    float32, Tikhonov 1e-9 of the diagonal): their computed energy is round-off, possibly negative, so
    :func:`deflation` classes them as null and :func:`pcg` solves on their orthogonal complement (the
    minimal-norm solution) instead of breaking down or dividing by round-off."""
    g = torch.Generator().manual_seed(5)
    n = 90
    Q = torch.linalg.qr(torch.randn(n, n, generator=g, dtype=F64))[0]
    lam = torch.linspace(0.5, 70.0, n, dtype=F64)
    lam[:3] = 1e-9 * 30.0
    K32 = ((Q * lam) @ Q.T).float()
    x_true = torch.randn(n, generator=g, dtype=F64)
    x_true -= Q[:, :3] @ (Q[:, :3].T @ x_true)  # no part along the null modes
    b = (K32.double() @ x_true).float()
    mv = lambda v: K32 @ v  # noqa: E731
    W = Q[:, :3].T.float().contiguous()
    d = deflation(W, mv)
    assert d.N is not None and d.N.shape == (3, n) and d.W.shape == (0, n)
    assert torch.allclose(d.N @ d.N.T, torch.eye(3), atol=1e-5)  # orthonormal, spanning W
    assert torch.allclose((d.N.T @ d.N) @ W.T, W.T, atol=1e-5)
    res = pcg(mv, b, deflation=d)
    assert res.status == "converged", res
    assert (res.x.double() - x_true).norm() < 1e-4 * x_true.norm()
    # In float64 the same modes (energy 3e-8, far above float64's round-off) are deflated, not projected.
    d64 = deflation(Q[:, :3].T.contiguous(), lambda v: ((Q * lam) @ Q.T) @ v)
    assert d64.N is None and d64.W.shape == (3, n)
    # A mixed subspace: the null modes projected, a genuine mode deflated.
    dm = deflation(Q[:, [0, 1, 2, 40]].T.float().contiguous(), mv)
    assert dm.N.shape == (3, n) and dm.W.shape == (1, n)
    assert float(torch.linalg.inv(dm.Einv)) == pytest.approx(float(lam[40]), rel=1e-4)
    res = pcg(mv, b, deflation=dm)
    assert res.status == "converged" and (res.x.double() - x_true).norm() < 1e-4 * x_true.norm()


def test_galerkin_start_is_energy_optimal():
    K, g = spd(30, 6)
    x_true = torch.randn(30, generator=g, dtype=F64)
    b = K @ x_true
    energy = lambda a: float((a - x_true) @ K @ (a - x_true))  # noqa: E731
    cands = x_true + 0.3 * torch.randn(3, 30, generator=g, dtype=F64)
    start = galerkin_start(matvec(K), b, cands)
    assert start.shape == b.shape and energy(start) <= min(energy(c) for c in cands)
    exact = galerkin_start(matvec(K), b, torch.stack([cands[0], x_true - cands[0]]))  # spans the answer
    assert (exact - x_true).norm() < 1e-12 * x_true.norm()
    assert torch.equal(galerkin_start(matvec(K), b, torch.zeros(2, 30, dtype=F64)), torch.zeros(30, dtype=F64))
    with pytest.raises(ValueError, match="starts"):
        galerkin_start(matvec(K), b, torch.zeros(2, 29, dtype=F64))


def test_lazy_preconditioner_builds_once_on_first_use():
    built = []
    M = LazyPreconditioner(lambda: built.append(1) or (lambda r: 2 * r))
    assert not M.built and not built
    K, g = spd(10, 7)
    b = torch.randn(10, generator=g, dtype=F64)
    assert pcg(matvec(K), b, M, x0=torch.linalg.solve(K, b)).iterations == 0 and not built  # converged start
    pcg(matvec(K), b, M)
    assert M.built and built == [1]


# --- Sparse helpers -------------------------------------------------------------------------------------

def test_block_csr_matches_dense_with_repeated_blocks():
    """Blocks in any order, repeated positions summed, rectangular blocks (the prolongations)."""
    g = torch.Generator().manual_seed(1)
    R, C, p, q, B = 5, 4, 2, 3, 17
    brow, bcol = torch.randint(0, R, (B,), generator=g), torch.randint(0, C, (B,), generator=g)
    bval = torch.randn(B, p, q, generator=g, dtype=F64)
    dense = torch.zeros(R, p, C, q, dtype=F64)
    for b in range(B):  # the slow obvious reference
        dense[brow[b], :, bcol[b], :] += bval[b]
    ref = dense.permute(1, 0, 3, 2).reshape(p * R, q * C)  # component-major rows and columns
    assert torch.allclose(block_csr(brow, bcol, bval, R, C).to_dense(), ref, atol=1e-14)
    x = torch.randn(q * C, generator=g, dtype=F64)
    assert torch.allclose(torch.mv(block_csr(brow, bcol, bval, R, C), x), ref @ x, atol=1e-13)
    order = torch.sort(brow, stable=True).indices  # the same blocks, presorted: no sort inside
    assert torch.equal(block_csr(brow[order], bcol[order], bval[order], R, C, rows_sorted=True).to_dense(),
                       block_csr(brow, bcol, bval, R, C).to_dense())
    with pytest.raises(ValueError, match="bval"):
        block_csr(brow, bcol, bval[:, 0], R, C)


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_csr_helpers_match_dense(dtype):
    g = torch.Generator().manual_seed(2)
    n, m = 6, 2
    brow, bcol = torch.randint(0, n, (20,), generator=g), torch.randint(0, n, (20,), generator=g)
    bval = torch.randn(20, m, m, generator=g, dtype=F64).to(dtype)
    M = block_csr(brow, bcol, bval, n, n)
    D = M.to_dense()
    assert D.dtype == dtype
    # Diagonal blocks: entry (q·n + a, q'·n + a) is block a's (q, q').
    ref = torch.stack([D[a::n, a::n] for a in range(n)])
    assert torch.allclose(csr_diagonal_blocks(M, n, m), ref)
    with pytest.raises(ValueError, match="csr_diagonal_blocks"):
        csr_diagonal_blocks(M, n + 1, m)
    # int32 indices, same matrix; [A; B] stacked.
    M64 = D.to_sparse_csr()
    assert M64.crow_indices().dtype == torch.int64
    M32 = csr_int32(M64)
    assert M32.crow_indices().dtype == torch.int32 and torch.equal(M32.to_dense(), D)
    S = vstack_csr(M64, (2 * D[:3]).to_sparse_csr())
    assert torch.equal(S.to_dense(), torch.cat([D, 2 * D[:3]]))
    with pytest.raises(ValueError, match="columns"):
        vstack_csr(M64, D[:, :3].to_sparse_csr())
    E = csr_tensor(torch.tensor([0, 2]), torch.tensor([1, 1]), torch.tensor([1.0, 2.0], dtype=dtype), (1, 2))
    assert torch.equal(torch.mv(E, torch.tensor([0.0, 1.0], dtype=dtype)), torch.tensor([3.0], dtype=dtype))


# --- Multigrid --------------------------------------------------------------------------------------------

def grid_operator(side, seed=0, k=2, shift=1e-4, dtype=F64):
    """A generic SPD block operator on a side × side grid of nodes: ``Σ_e (e_i − e_j)(e_i − e_j)ᵀ ⊗ C_e``
    with random SPD ``k×k`` couplings ``C_e`` plus ``shift·I``, so its near-null space is the constant
    fields (``B`` = identity blocks at every node, pyamg's case). Returns (diag, K, points, B)."""
    g = torch.Generator().manual_seed(seed)
    ij = torch.stack(torch.meshgrid(torch.arange(side), torch.arange(side), indexing="ij"), -1).reshape(-1, 2)
    n = side * side
    idx = torch.arange(n).reshape(side, side)
    edges = torch.cat([torch.stack([idx[:-1].reshape(-1), idx[1:].reshape(-1)], 1),
                       torch.stack([idx[:, :-1].reshape(-1), idx[:, 1:].reshape(-1)], 1)])
    A = torch.randn(edges.shape[0], k, k, generator=g, dtype=F64)
    C = A @ A.transpose(1, 2) + 0.1 * torch.eye(k, dtype=F64)
    diag = shift * torch.eye(k, dtype=F64).expand(n, k, k).clone()
    diag.index_add_(0, edges[:, 0], C).index_add_(0, edges[:, 1], C)
    ar = torch.arange(n)
    K = block_csr(torch.cat([ar, edges[:, 0], edges[:, 1]]), torch.cat([ar, edges[:, 1], edges[:, 0]]),
                  torch.cat([diag, -C, -C]).to(dtype), n, n)
    B = torch.eye(k, dtype=dtype).expand(n, k, k).clone()
    return diag.to(dtype), K, ij.to(dtype), B


def apply_columns(M, k, n, dtype=F64):
    """``M⁻¹`` as a dense matrix, column by column ((k, n) residuals, component-major)."""
    return torch.stack([M(e.reshape(k, n)).reshape(-1) for e in torch.eye(k * n, dtype=dtype)], 1)


def test_multigrid_reduces_iterations_and_is_spd_and_galerkin():
    diag, K, pts, B = grid_operator(40)
    n, k = diag.shape[0], diag.shape[1]
    g = torch.Generator().manual_seed(9)
    b = torch.randn(k, n, generator=g, dtype=F64)
    mv = lambda a: torch.mv(K, a.reshape(-1)).reshape(a.shape)  # noqa: E731
    mg = AggregationMultigrid(diag, K, pts, B, cell=3.0, max_coarse=40)
    assert len(mg.levels) >= 2  # a real hierarchy
    its = {name: pcg(mv, b, M, rtol=1e-10) for name, M in
           (("multigrid", mg), ("two_level", TwoLevel(diag, K, pts, B, cell=6.0, max_coarse=400)),
            ("block_jacobi", BlockJacobi(diag)))}
    assert all(r.status == "converged" for r in its.values()), its
    assert its["multigrid"].iterations < its["two_level"].iterations < its["block_jacobi"].iterations, \
        {n_: r.iterations for n_, r in its.items()}
    ref = torch.linalg.solve(K.to_dense(), b.reshape(-1)).reshape(k, n)
    assert (its["multigrid"].x - ref).norm() < 1e-6 * ref.norm()
    # Galerkin levels: K_{l+1} = Pᵀ K_l P; the stored [P; K P] and Pᵀ agree.
    Kl = K.to_dense()
    for Kcsr, S, PT, PKP, rows in mg.levels:
        assert torch.allclose(Kcsr.to_dense(), Kl, atol=1e-10 * Kl.abs().max())
        P = PKP.to_dense()[:rows]
        assert torch.allclose(PKP.to_dense()[rows:], Kl @ P, atol=1e-10 * Kl.abs().max())
        assert torch.allclose(PT.to_dense(), P.T)
        Kl = P.T @ Kl @ P
    # The fixed near-null space is represented exactly on the coarse space of the first level.
    P1 = mg.levels[0][3].to_dense()[:mg.levels[0][4]]
    Bf = B.permute(1, 0, 2).reshape(k * n, -1)  # component-major rows
    assert torch.allclose(P1 @ (P1.T @ Bf), Bf, atol=1e-10)


def test_multigrid_cycle_is_symmetric_positive_definite_and_modes_may_be_callable():
    diag, K, pts, B = grid_operator(10, seed=1)
    n, k = diag.shape[0], diag.shape[1]
    mg = AggregationMultigrid(diag, K, pts, B, cell=2.0, max_coarse=8)
    assert len(mg.levels) >= 2
    M = apply_columns(mg, k, n)
    assert torch.allclose(M, M.T, atol=1e-10 * M.abs().max())
    assert torch.linalg.eigvalsh(0.5 * (M + M.T)).min() > 0
    calls = []
    mg2 = AggregationMultigrid(diag, K, pts, lambda agg, A, cell: calls.append(A) or B, cell=2.0, max_coarse=8)
    r = torch.randn(k, n, generator=torch.Generator().manual_seed(3), dtype=F64)
    assert calls and torch.allclose(mg2(r), mg(r), atol=1e-12)
    tl = TwoLevel(diag, K, pts, B, cell=3.0)
    Mt = apply_columns(tl, k, n)
    assert tl.coarse is not None and torch.allclose(Mt, Mt.T, atol=1e-10 * Mt.abs().max())
    assert torch.linalg.eigvalsh(0.5 * (Mt + Mt.T)).min() > 0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_preconditioners_follow_the_dtype(dtype):
    diag, K, pts, B = grid_operator(12, seed=2, dtype=dtype)
    r = torch.randn(2, diag.shape[0], generator=torch.Generator().manual_seed(0), dtype=F64).to(dtype)
    for M in (AggregationMultigrid(diag, K, pts, B, cell=2.0, max_coarse=20), TwoLevel(diag, K, pts, B, cell=3.0),
              BlockJacobi(diag)):
        z = M(r)
        assert z.dtype == dtype and z.shape == r.shape and torch.isfinite(z).all()
    mv = lambda a: torch.mv(K, a.reshape(-1)).reshape(a.shape)  # noqa: E731
    out = pcg(mv, r, AggregationMultigrid(diag, K, pts, B, cell=2.0, max_coarse=20))
    assert out.status in ("converged", "attainable") and out.x.dtype == dtype


def test_multigrid_bad_input_and_singular_coarse_matrix():
    diag, K, pts, B = grid_operator(6)
    with pytest.raises(ValueError, match="modes"):
        AggregationMultigrid(diag, K, pts, B[:, :1], cell=2.0)
    with pytest.raises(TypeError, match="modes"):
        AggregationMultigrid(diag, K, pts, "rigid", cell=2.0)
    with pytest.raises(ValueError, match="points"):
        AggregationMultigrid(diag, K, pts[:-1], B, cell=2.0)
    with pytest.raises(ValueError, match="cell"):
        AggregationMultigrid(diag, K, pts, B, cell=0.0)
    with pytest.raises(ValueError, match="K must be"):
        TwoLevel(diag, K.to_dense()[:-1].to_sparse_csr(), pts, B, cell=2.0)
    with pytest.raises(ValueError, match="diag"):
        BlockJacobi(diag[:, 0])
    with pytest.raises(ValueError, match="cell"):
        voxel_aggregates(pts, 0.0)
    # A zero operator: the coarse matrix is singular.
    Z = block_csr(torch.arange(36), torch.arange(36), torch.zeros(36, 2, 2, dtype=F64), 36, 36)
    with pytest.raises(CoarseSolveError):
        AggregationMultigrid(diag, Z, pts, B, cell=2.0, max_coarse=1000, omega=0.5)


def test_voxel_aggregates_and_group_orthonormalisation():
    pts = torch.tensor([[0.0, 0.0], [0.9, 0.1], [1.1, 0.0], [2.5, 2.5]], dtype=F64)
    agg = voxel_aggregates(pts, 1.0)
    assert agg.tolist() == [0, 0, 1, 2]
    g = torch.Generator().manual_seed(4)
    C = torch.randn(4, 2, 2, generator=g, dtype=F64)
    C[3, :, 1] = C[3, :, 0]  # group 2 has one member with two equal modes: one is dropped
    Q, keep = orthonormalise_groups(C, agg, 3)
    assert keep.sum(-1).tolist() == [2, 2, 1]  # (kept columns are eigen-directions of G where one is dropped)
    for a in range(3):
        G = sum(Q[i].T @ Q[i] for i in range(4) if agg[i] == a)
        ref = torch.diag(keep[a].to(F64))
        assert torch.allclose(G, ref, atol=1e-12)
