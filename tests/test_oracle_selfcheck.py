"""The NumPy oracle (tests/oracle) checked against itself: its hand-derived derivatives against finite
differences of its own lower-order outputs, and its curvatures against spheres and circles.

Finite differences are 4th-order central (Richardson) stencils, h = 1e-3 in space and time. Their
truncation error is about h⁴ f⁽⁵⁾/30 ~ 1e-11 of the derivative's scale here and the rounding error about
1e-13 of it, so the tolerance below is 1e-8 relative with the floor stated next to each check. Points are
kept 0.02 (in s = 1 − r²) away from every particle's support boundary, where the third derivative jumps.
"""
from __future__ import annotations

import ast
import pathlib
import re
import subprocess
import sys

import numpy as np
import pytest

import oracle
from oracle import blob_jet, curvature_derivatives, curvature_partials
from helpers import rel_err

ORACLE_DIR = pathlib.Path(oracle.__file__).parent
H_FD = 1e-3
RTOL = 1e-8
#: Floors of the relative error, as a fraction of the largest |reference| of the compared array.
FLOOR = 1e-6


def fd4(fn, x, h=H_FD, axis_last=True):
    """4th-order central difference of ``fn`` in each coordinate of ``x`` (N, D): result (N, ..., D)."""
    D = x.shape[-1]
    cols = []
    for i in range(D):
        e = np.zeros_like(x)
        e[..., i] = h
        cols.append((8 * (fn(x + e) - fn(x - e)) - (fn(x + 2 * e) - fn(x - 2 * e))) / (12 * h))
    return np.stack(cols, axis=-1)


def fd4_t(fn, t, h=H_FD):
    return (8 * (fn(t + h) - fn(t - h)) - (fn(t + 2 * h) - fn(t - 2 * h))) / (12 * h)


def check_close(a, b, name, rtol=RTOL, floor_frac=FLOOR):
    b = np.asarray(b)
    floor = floor_frac * max(float(np.abs(b).max()), 1e-300)
    err = rel_err(a, b, floor).max()
    assert err < rtol, f"{name}: max rel err {err:.3e} (floor {floor:.3e}) >= {rtol:.1e}"


def random_cluster(rng, dim, num):
    c = rng.uniform(-0.3, 0.3, (num, dim))
    return dict(centers=c, velocities=rng.uniform(-0.5, 0.5, (num, dim)), radii=rng.uniform(0.8, 1.3, num),
                weights=rng.uniform(0.7, 1.3, num), threshold=0.5)


def random_points(rng, p, n, margin=0.02, min_grad=None):
    """Points in the cluster's region, at least ``margin`` (in s) from every support boundary."""
    dim = p["centers"].shape[1]
    x = rng.uniform(-1.0, 1.0, (4 * n, dim))
    u = x[:, None, :] - p["centers"][None]
    s = 1.0 - (u ** 2).sum(-1) / p["radii"] ** 2
    keep = (np.abs(s) > margin).all(1) & (s > 0).any(1)
    if min_grad is not None:
        keep &= np.linalg.norm(blob_jet(x, **p)["grad"], axis=-1) > min_grad
    x = x[keep][:n]
    assert len(x) >= n // 2
    return x


def moved(p, t):
    """Cluster parameters at time t (particles in uniform motion from p's centres at t = 0)."""
    q = dict(p)
    q["centers"] = p["centers"] + p["velocities"] * t
    return q


# --------------------------------------------------------------------------------------------- purity
def test_oracle_imports_no_torch_source():
    files = sorted(ORACLE_DIR.glob("*.py"))
    assert files
    for path in files:
        tree = ast.parse(path.read_text())
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            for name in names:
                root = name.split(".")[0]
                assert root not in ("torch", "torchsurf", "kornia", "functorch"), f"{path.name} imports {name}"
        # And the plain grep, which also catches imports hidden in strings (importlib, exec).
        assert not re.search(r"(^|[;\s])(import|from)\s+torch|import_module\(\s*['\"]torch", path.read_text(), re.M), \
            f"{path.name} imports torch"


def test_oracle_imports_no_torch_runtime():
    code = ("import sys; sys.path.insert(0, %r); import oracle; "
            "bad = [m for m in sys.modules if m.split('.')[0] in ('torch', 'torchsurf')]; "
            "assert not bad, bad" % str(ORACLE_DIR.parent))
    subprocess.run([sys.executable, "-c", code], check=True, timeout=60)


# ------------------------------------------------------------------------------------- blob_jet vs FD
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_blob_jet_spatial_derivatives_match_fd(dim, seed):
    rng = np.random.default_rng(seed)
    p = random_cluster(rng, dim, num=1 + seed * 2)
    x = random_points(rng, p, 40)
    j = blob_jet(x, **p)
    check_close(j["grad"], fd4(lambda y: blob_jet(y, **p)["f"], x), "grad vs FD(f)")
    check_close(j["hess"], fd4(lambda y: blob_jet(y, **p)["grad"], x), "hess vs FD(grad)")
    check_close(j["third"], fd4(lambda y: blob_jet(y, **p)["hess"], x), "third vs FD(hess)")
    # Directly from f: the 4th-order stencil applied twice (rounding ~ eps|f|/h², truncation ~ h⁴ f⁽⁶⁾;
    # measured up to 1.2e-7 on entries near the floor).
    fn = lambda y: blob_jet(y, **p)["f"]  # noqa: E731
    check_close(j["hess"], fd4(lambda y: fd4(fn, y), x), "hess vs FD(FD(f))", rtol=1e-6)
    # Symmetry of the derivative tensors.
    np.testing.assert_allclose(j["hess"], np.swapaxes(j["hess"], 1, 2), rtol=0, atol=1e-13)
    for perm in [(0, 2, 1, 3), (0, 3, 2, 1), (0, 1, 3, 2)]:
        np.testing.assert_allclose(j["third"], j["third"].transpose(perm), rtol=0, atol=1e-12)


@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", [0, 1])
def test_blob_jet_time_derivatives_match_fd(dim, seed):
    rng = np.random.default_rng(10 + seed)
    p = random_cluster(rng, dim, num=3)
    t = 0.2
    x = random_points(rng, moved(p, t), 40, margin=0.05)  # margin covers the ±2h motion of the stencil
    j = blob_jet(x, **moved(p, t))
    for key in ("f", "grad", "hess"):
        fd = fd4_t(lambda tt: blob_jet(x, **moved(p, tt))[key], t)
        check_close(j[key + "_t"], fd, f"{key}_t vs FD_t({key})")


def test_blob_jet_outside_support_is_constant():
    p = random_cluster(np.random.default_rng(3), 3, 2)
    x = np.array([[5.0, 0.0, 0.0], [0.0, -4.0, 3.0]])
    j = blob_jet(x, **p)
    np.testing.assert_array_equal(j["f"], -0.5)
    for key in ("grad", "hess", "third", "f_t", "grad_t", "hess_t"):
        np.testing.assert_array_equal(j[key], 0.0)


def test_blob_jet_eq12_value():
    rng = np.random.default_rng(4)
    p = random_cluster(rng, 3, 4)
    x = rng.uniform(-1.2, 1.2, (30, 3))
    ref = np.zeros(len(x))
    for c, s, w in zip(p["centers"], p["radii"], p["weights"]):
        r2 = ((x - c) ** 2).sum(-1) / s ** 2
        ref += np.where(r2 < 1, w * (1 - r2) ** 3, 0.0)
    np.testing.assert_allclose(blob_jet(x, **p)["f"], ref - p["threshold"], rtol=0, atol=1e-14)


# ----------------------------------------------------------------------------- curvatures vs FD / exact
@pytest.mark.parametrize("dim", [2, 3])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_curvature_derivatives_match_fd(dim, seed):
    rng = np.random.default_rng(20 + seed)
    p = random_cluster(rng, dim, num=2 + seed)
    t = -0.1
    x = random_points(rng, moved(p, t), 30, margin=0.05, min_grad=0.3)
    names = ("K", "H") if dim == 3 else ("kappa",)

    def curv(y, tt, name):
        return curvature_derivatives(blob_jet(y, **moved(p, tt)))[name]

    d = curvature_derivatives(blob_jet(x, **moved(p, t)))
    # Curvatures are rational in (q, M) with large high derivatives: the 4th-order stencil's truncation
    # error at h = 1e-3 is up to 6e-7 here (it falls 16x per halving of h, so it is truncation, not a
    # wrong formula); at h = 2.5e-4 truncation and rounding meet near 1e-8.
    h = 2.5e-4
    for name in names:
        check_close(d["grad_" + name], fd4(lambda y: curv(y, t, name), x, h), f"grad_{name} vs FD", rtol=5e-8)
        check_close(d[name + "_t"], fd4_t(lambda tt: curv(x, tt, name), t, h), f"{name}_t vs FD_t", rtol=5e-8)


def test_curvature_fd_error_is_fourth_order():
    """The FD residual of grad_K shrinks like h⁴, so the oracle's ∇K is the derivative of its K."""
    rng = np.random.default_rng(20)
    p = random_cluster(rng, 3, num=2)
    x = random_points(rng, p, 30, margin=0.05, min_grad=0.3)
    ref = curvature_derivatives(blob_jet(x, **p))["grad_K"]
    K = lambda y: curvature_derivatives(blob_jet(y, **p))["K"]  # noqa: E731
    e1 = np.abs(fd4(K, x, 2e-3) - ref).max()
    e2 = np.abs(fd4(K, x, 1e-3) - ref).max()
    assert 12 < e1 / e2 < 20, (e1, e2)


@pytest.mark.parametrize("dim", [2, 3])
def test_curvature_partials_match_fd(dim):
    rng = np.random.default_rng(30 + dim)
    n = 20
    q = rng.standard_normal((n, dim))
    A = rng.standard_normal((n, dim, dim))
    M = A + np.swapaxes(A, 1, 2)
    p = curvature_partials(q, M)
    names = ("K", "H") if dim == 3 else ("kappa",)
    for name in names:
        check_close(p["d%s_dq" % name], fd4(lambda qq: curvature_partials(qq, M)[name], q), f"d{name}/dq")
        # dC/dM against directional differences along symmetric directions E.
        B = rng.standard_normal((n, dim, dim))
        E = B + np.swapaxes(B, 1, 2)
        fd = fd4_t(lambda s: curvature_partials(q, M + s * E)[name], 0.0)
        check_close(np.einsum("nij,nij->n", p["d%s_dM" % name], E), fd, f"d{name}/dM")
        np.testing.assert_allclose(p["d%s_dM" % name], np.swapaxes(p["d%s_dM" % name], 1, 2), atol=1e-14)


@pytest.mark.parametrize("dim", [2, 3])
def test_sphere_and_circle_curvatures(dim):
    """A lone blob's level set through a point at distance r from its centre is a sphere/circle of
    radius r: H = 1/r, K = 1/r², κ = 1/r, and ∇H = −r̂/r², ∇K = −2r̂/r³, ∇κ = −r̂/r²; a blob moving with
    velocity v has C_t = −∇C·v."""
    rng = np.random.default_rng(40 + dim)
    c = rng.uniform(-1, 1, (1, dim))
    v = rng.uniform(-1, 1, (1, dim))
    sigma = 1.7
    p = dict(centers=c, velocities=v, radii=np.array([sigma]), weights=np.array([1.3]), threshold=0.5)
    dirs = rng.standard_normal((25, dim))
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    r = rng.uniform(0.1, 0.9, (25, 1)) * sigma
    x = c + r * dirs
    d = curvature_derivatives(blob_jet(x, **p))
    r = r[:, 0]
    if dim == 3:
        expect = {"H": 1 / r, "K": 1 / r ** 2,
                  "grad_H": -dirs / r[:, None] ** 2, "grad_K": -2 * dirs / r[:, None] ** 3}
        for name in ("H", "K"):
            expect[name + "_t"] = -(expect["grad_" + name] * v).sum(-1)
    else:
        expect = {"kappa": 1 / r, "grad_kappa": -dirs / r[:, None] ** 2}
        expect["kappa_t"] = -(expect["grad_kappa"] * v).sum(-1)
    for name, ref in expect.items():
        check_close(d[name], ref, name, rtol=1e-11)
    j = blob_jet(x, **p)
    if dim == 3:
        np.testing.assert_allclose(oracle.mean_curvature(j["grad"], j["hess"]), 1 / r, rtol=1e-12)
        np.testing.assert_allclose(oracle.gaussian_curvature(j["grad"], j["hess"]), 1 / r ** 2, rtol=1e-12)
    else:
        np.testing.assert_allclose(oracle.curvature_2d(j["grad"], j["hess"]), 1 / r, rtol=1e-12)
