"""The paper's surface-velocity estimator (eq 10), minimised with Powell's method.

Definitions (per point; q = grad f, M = hess f, g = |q|, n = q/g):
    v_n   = -f_t / g                           (eq 4, fixed normal component)
    T     = orthonormal tangent basis, (D, D-1)
    v(a)  = v_n n + T a,   a in R^(D-1)
    l     = g / ||M||_F                        (length scale)
    r_TV  = l T^T (grad_t + M v) / g           (D-1 Total-Velocity rows)
    3D:  r_K = l^3 (grad_K . v + K_t),  r_H = l^2 (grad_H . v + H_t)
    2D:  r_kappa = l^2 (grad_kappa . v + kappa_t)
    e("normal")    = 0                      (a = 0)
    e("total")     = sum r_TV^2
    e("curvature") = sum curvature rows^2 + total_weight * sum r_TV^2
"""
import numpy as np
from scipy.optimize import minimize

from .curvature import curvature_derivatives

__all__ = ["tangent_basis", "velocity_context", "velocity_rows",
           "velocity_objective", "powell_velocity"]

METHODS = ("normal", "total", "curvature")


def tangent_basis(n):
    """Orthonormal basis of the plane orthogonal to unit vectors n.

    Args:
        n: (N, D) unit normals, D = 2 or 3.
    Returns:
        (N, D, D-1) array T with T^T T = I and T^T n = 0 (columns are basis vectors).
    """
    n = np.asarray(n, dtype=np.float64)
    D = n.shape[-1]
    if D == 2:
        return np.stack([-n[:, 1], n[:, 0]], axis=-1)[:, :, None]
    if D != 3:
        raise ValueError("D must be 2 or 3")
    # helper axis: the coordinate axis least aligned with n
    e = np.eye(3)[np.argmin(np.abs(n), axis=-1)]                  # (N,3)
    t1 = e - np.einsum("ni,ni->n", e, n)[:, None] * n
    t1 = t1 / np.linalg.norm(t1, axis=-1, keepdims=True)
    t2 = np.cross(n, t1)
    return np.stack([t1, t2], axis=-1)


def velocity_context(jet, dim, method):
    """Per-point quantities the objective needs (computed once, then sliced per point).

    Args:
        jet: dict from blob_jet (N points, spatial dimension dim).
        dim: 2 or 3.
        method: "normal", "total" or "curvature".
    Returns:
        dict with "q" (N,D), "M" (N,D,D), "grad_t" (N,D), "g" (N,), "n" (N,D),
        "vn" (N,), "T" (N,D,D-1), "l" (N,), and for "curvature" the curvature
        space-time gradients ("grad_K","K_t","grad_H","H_t" in 3D;
        "grad_kappa","kappa_t" in 2D).
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}")
    q = np.asarray(jet["grad"], dtype=np.float64)
    if q.shape[-1] != dim:
        raise ValueError("jet dimension does not match dim")
    M = np.asarray(jet["hess"], dtype=np.float64)
    g = np.linalg.norm(q, axis=-1)
    n = q / g[:, None]
    ctx = {
        "q": q, "M": M, "grad_t": np.asarray(jet["grad_t"], dtype=np.float64),
        "g": g, "n": n, "vn": -np.asarray(jet["f_t"], dtype=np.float64) / g,
        "T": tangent_basis(n),
        "l": g / np.sqrt(np.einsum("nij,nij->n", M, M)),
    }
    if method == "curvature":
        ctx.update(curvature_derivatives(jet))
    return ctx


def _velocity(ctx, a):
    return ctx["vn"][:, None] * ctx["n"] + np.einsum("ndk,nk->nd", ctx["T"], a)


def _rows(ctx, dim, method, a, total_weight):
    a = np.asarray(a, dtype=np.float64).reshape(ctx["g"].shape[0], dim - 1)
    v = _velocity(ctx, a)
    N = v.shape[0]
    if method == "normal":
        return np.zeros((N, 0))
    l, g = ctx["l"], ctx["g"]
    w = ctx["grad_t"] + np.einsum("nij,nj->ni", ctx["M"], v)
    r_tv = (l / g)[:, None] * np.einsum("ndk,nd->nk", ctx["T"], w)      # (N, D-1)
    if method == "total":
        return r_tv
    if dim == 3:
        r_K = l**3 * (np.einsum("ni,ni->n", ctx["grad_K"], v) + ctx["K_t"])
        r_H = l**2 * (np.einsum("ni,ni->n", ctx["grad_H"], v) + ctx["H_t"])
        curv = np.stack([r_K, r_H], axis=-1)
    else:
        r_k = l**2 * (np.einsum("ni,ni->n", ctx["grad_kappa"], v) + ctx["kappa_t"])
        curv = r_k[:, None]
    return np.concatenate([curv, np.sqrt(total_weight) * r_tv], axis=-1)


def velocity_rows(jet, dim, method, a, total_weight=1.0):
    """Weighted residual rows r with e = sum r^2 (the total_weight enters as sqrt on the TV rows).

    Args:
        jet: dict from blob_jet.
        dim: 2 or 3.
        method: "normal", "total" or "curvature".
        a: (N, D-1) tangential coordinates in the basis tangent_basis(grad/|grad|).
        total_weight: float >= 0, weight of the TV rows for "curvature".
    Returns:
        (N, R) rows: R = 0 ("normal"), D-1 ("total"), (D-1) + (2 or 1) ("curvature":
        curvature rows first, then sqrt(total_weight) * TV rows).
    """
    return _rows(velocity_context(jet, dim, method), dim, method, a, total_weight)


def velocity_objective(jet, dim, method, a, total_weight=1.0):
    """Objective e of eq 10 per point, for tangential coordinates a.

    Args:
        jet: dict from blob_jet.
        dim: 2 or 3.
        method: "normal", "total" or "curvature".
        a: (N, D-1) tangential coordinates in the basis tangent_basis(grad/|grad|).
        total_weight: float, weight of the TV rows for "curvature".
    Returns:
        (N,) objective values (0 for "normal").
    """
    return np.sum(velocity_rows(jet, dim, method, a, total_weight) ** 2, axis=-1)


def _search_directions(fun, k, h=1e-3):
    """Powell's initial direction set: eigenvectors of the Hessian of e at a = 0 by central differences.

    e is quadratic in a, so these are its principal axes and Powell's line searches decouple; with the
    coordinate axes Powell needed ~1e4 iterations to reach 1e-3 at points with condition number 1e4.
    """
    H = np.zeros((k, k))
    I = np.eye(k) * h
    f0 = fun(np.zeros(k))
    for i in range(k):
        for j in range(k):
            H[i, j] = (fun(I[i] + I[j]) - fun(I[i] - I[j]) - fun(-I[i] + I[j]) + fun(-I[i] - I[j])) / (4 * h * h)
    if not np.all(np.isfinite(H)) or f0 != f0:
        return np.eye(k)
    _, vecs = np.linalg.eigh(0.5 * (H + H.T))
    return vecs.T


def powell_velocity(jet, dim, method, total_weight=1.0, xtol=1e-12, ftol=1e-14,
                    maxiter=10000, return_info=False):
    """Surface velocity by minimising e(a) of eq 10 with scipy's Powell method, per point.

    Args:
        jet: dict from blob_jet (N points).
        dim: 2 or 3.
        method: "normal" (v = v_n n), "total" or "curvature".
        total_weight: float, weight of the TV rows for "curvature".
        xtol, ftol, maxiter: Powell options.
        return_info: if True also return a dict with "a" (N, D-1) and "e" (N,).
    Returns:
        v: (N, D) velocity v_n n + T a*; (v, info) if return_info.
    """
    ctx = velocity_context(jet, dim, method)
    N = ctx["g"].shape[0]
    a_opt = np.zeros((N, dim - 1))
    e_opt = np.zeros(N)
    if method != "normal":
        opts = dict(xtol=xtol, ftol=ftol, maxiter=maxiter, maxfev=100 * maxiter)
        for i in range(N):
            ci = {k: val[i:i + 1] for k, val in ctx.items()}

            def fun(a, ci=ci):
                return float(np.sum(_rows(ci, dim, method, a[None, :], total_weight) ** 2))

            res = minimize(fun, np.zeros(dim - 1), method="Powell",
                           options=dict(opts, direc=_search_directions(fun, dim - 1)))
            a_opt[i] = np.atleast_1d(res.x)
            e_opt[i] = res.fun
    v = _velocity(ctx, a_opt)
    if return_info:
        return v, {"a": a_opt, "e": e_opt}
    return v
