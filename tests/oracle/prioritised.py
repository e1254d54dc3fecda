"""Prioritised (lexicographic) least squares of the curvature method, in NumPy (SVD and lstsq).

Per point: the curvature rows r_C(a) = A_C a - b_C decide every direction of the tangent plane in which
their singular values exceed the rank threshold; the Total-Velocity rows decide the rest (their least-squares
solution restricted to the curvature rows' numerical null space). The threshold is the library's documented
rule, sigma > c sqrt(eps) max(1, sigma_max) with c = 100, eps of float64 -- applied here to the singular
values computed by numpy.linalg.svd, independently of torchsurf's closed form.
"""
import numpy as np

from .velocity import _rows, _velocity, velocity_context

__all__ = ["linear_rows", "prioritised_velocity"]

RANK_FACTOR = 100.0


def linear_rows(ctx, dim, method, total_weight=1.0):
    """The rows of eq 10 as A a - b: A (N, R, k), b (N, R), by evaluating the (affine) rows at a = 0, e_i."""
    N, k = ctx["g"].shape[0], dim - 1
    r0 = _rows(ctx, dim, method, np.zeros((N, k)), total_weight)
    A = np.stack([_rows(ctx, dim, method, np.tile(np.eye(k)[i], (N, 1)), total_weight) - r0 for i in range(k)], -1)
    return A, -r0


def prioritised_velocity(jet, dim, return_info=False):
    """Velocities (N, D) of the prioritised curvature method; with return_info also "sigma" (N, k), the
    curvature rows' singular values, and "threshold" (N,) (in singular-value units)."""
    ctx = velocity_context(jet, dim, "curvature")
    A, b = linear_rows(ctx, dim, "curvature", total_weight=1.0)
    C = 2 if dim == 3 else 1
    Ac, bc, At, bt = A[:, :C], b[:, :C], A[:, C:], b[:, C:]
    N, k = A.shape[0], dim - 1
    a = np.zeros((N, k))
    sig = np.zeros((N, k))
    thr = np.zeros(N)
    eps = np.finfo(np.float64).eps
    for i in range(N):
        U, s, Vt = np.linalg.svd(Ac[i], full_matrices=True)
        s_full = np.zeros(k)
        s_full[: s.shape[0]] = s
        sig[i] = s_full
        thr[i] = RANK_FACTOR * np.sqrt(eps) * max(1.0, s_full.max())
        det = s_full > thr[i]
        Vd, Vf = Vt[det].T, Vt[~det].T  # (k, r), (k, k - r)
        a_d = Vd @ ((U[:, : det.sum()].T @ bc[i]) / s_full[det]) if det.any() else np.zeros(k)
        if Vf.shape[1]:
            z, *_ = np.linalg.lstsq(At[i] @ Vf, bt[i] - At[i] @ a_d, rcond=RANK_FACTOR * np.sqrt(eps))
            a[i] = a_d + Vf @ z
        else:
            a[i] = a_d
    v = _velocity(ctx, a)
    if return_info:
        return v, {"a": a, "sigma": sig, "threshold": thr}
    return v
