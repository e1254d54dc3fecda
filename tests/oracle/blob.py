"""Blob implicit field of the paper (eq 12) with hand-derived analytic derivatives.

Pure NumPy reference (no torch).  All arrays are float64.

Kernel of particle i (u = x - c_i, a_i = 1/sigma_i^2, s = 1 - a_i |u|^2):

    k      = w s^3                                              (s > 0, else 0)
    k_j    = -6 a w s^2 u_j
    k_jk   = 24 a^2 w s u_j u_k - 6 a w s^2 delta_jk
    k_jkl  = -48 a^3 w u_j u_k u_l
             + 24 a^2 w s (delta_jk u_l + delta_jl u_k + delta_kl u_j)

(using ds/dx_j = -2 a u_j).  The kernel is C^2 across r = 1; its third
derivative jumps there (it is taken as the one-sided interior value for s > 0
and zero for s <= 0).

Time derivatives: the kernel depends on x - c_i(t), so for any spatial
derivative D^m k_i,  d/dt D^m k_i = -(D^{m+1} k_i) . cdot_i.
"""
import numpy as np

__all__ = ["blob_jet"]


def blob_jet(x, centers, velocities, radii, weights, threshold):
    """Value, spatial derivatives up to third order and time derivatives of
    f(x) = sum_i w_i (1 - r_i^2)^3_+ - T,   r_i = |x - c_i| / sigma_i.

    Args:
        x: (N, D) evaluation points, D = 2 or 3.
        centers: (P, D) particle centres c_i at the current time.
        velocities: (P, D) particle velocities dc_i/dt (zeros for a static field).
        radii: (P,) support radii sigma_i.
        weights: (P,) weights w_i.
        threshold: float, iso-value T (the surface is f = 0, f > 0 inside).

    Returns:
        dict of float64 arrays:
            "f": (N,) field value,
            "grad": (N, D) df/dx_i,
            "hess": (N, D, D) d2f/dx_i dx_j,
            "third": (N, D, D, D) d3f/dx_i dx_j dx_k,
            "f_t": (N,) df/dt,
            "grad_t": (N, D) d/dt grad f,
            "hess_t": (N, D, D) d/dt hess f.
    """
    x = np.atleast_2d(np.asarray(x, dtype=np.float64))
    c = np.atleast_2d(np.asarray(centers, dtype=np.float64))
    cdot = np.atleast_2d(np.asarray(velocities, dtype=np.float64))
    sig = np.atleast_1d(np.asarray(radii, dtype=np.float64))
    w = np.atleast_1d(np.asarray(weights, dtype=np.float64))
    T = float(threshold)
    D = x.shape[-1]
    if c.shape[-1] != D or cdot.shape != c.shape:
        raise ValueError("centers/velocities must be (P, D) matching x")

    a = 1.0 / sig**2                                   # (P,)
    u = x[:, None, :] - c[None, :, :]                  # (N, P, D)
    s = 1.0 - a * np.einsum("npd,npd->np", u, u)       # (N, P)
    inside = s > 0.0
    s = np.where(inside, s, 0.0)
    we = np.where(inside, w, 0.0)                      # (N, P) weight, masked
    I = np.eye(D)

    # kernel and its derivatives, per (point, particle)
    k0 = we * s**3                                                    # (N,P)
    c1 = -6.0 * a * we * s**2                                         # (N,P)
    k1 = c1[..., None] * u                                            # (N,P,D)
    c2a = 24.0 * a**2 * we * s                                        # (N,P)
    uu = np.einsum("npj,npk->npjk", u, u)                             # (N,P,D,D)
    k2 = c2a[..., None, None] * uu + c1[..., None, None] * I          # (N,P,D,D)
    c3a = -48.0 * a**3 * we                                           # (N,P)
    uuu = np.einsum("npj,npk,npl->npjkl", u, u, u)                    # (N,P,D,D,D)
    sym = (np.einsum("jk,npl->npjkl", I, u)
           + np.einsum("jl,npk->npjkl", I, u)
           + np.einsum("kl,npj->npjkl", I, u))
    k3 = c3a[..., None, None, None] * uuu + c2a[..., None, None, None] * sym

    out = {
        "f": k0.sum(axis=1) - T,
        "grad": k1.sum(axis=1),
        "hess": k2.sum(axis=1),
        "third": k3.sum(axis=1),
        "f_t": -np.einsum("npl,pl->n", k1, cdot),
        "grad_t": -np.einsum("npjl,pl->nj", k2, cdot),
        "hess_t": -np.einsum("npjkl,pl->njk", k3, cdot),
    }
    return out
