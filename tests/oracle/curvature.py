"""Curvatures of level sets of f (paper eq 9) and their space-time gradients,
differentiated by hand (paper appendix A style: chain rule through q = grad f and
M = hess f).

Sign convention: f is positive inside; a sphere/circle has positive curvature.
With g = |q|, L = tr M, Q = q^T M q, Q2 = q^T M^2 q, F = tr(M^2):

    S     = L/g - Q/g^3                       (= div(q/|q|))
    H     = -S/2                              (3D mean curvature)
    kappa = -S                                (2D curvature)
    K     = (L^2 - F)/(2 g^2) + (Q2 - L Q)/g^4  (3D Gaussian curvature, eq 9)

Partial derivatives (M treated as symmetric; they are contracted only with
symmetric tensors: hess, third[..., k], hess_t):

    dS/dq = -L q/g^3 - 2 M q/g^3 + 3 Q q/g^5
    dS/dM = I/g - q q^T/g^3
    dK/dq = -(L^2 - F) q/g^4 + (2 M^2 q - 2 L M q)/g^4 - 4 (Q2 - L Q) q/g^6
    dK/dM = (L I - M)/g^2 + (q (Mq)^T + (Mq) q^T - Q I - L q q^T)/g^4

Space-time gradient of C(q, M):
    dC/dx_k = dC/dq . hess[:, k] + dC/dM : third[:, :, k]
    dC/dt   = dC/dq . grad_t     + dC/dM : hess_t
"""
import numpy as np

__all__ = [
    "mean_curvature",
    "gaussian_curvature",
    "curvature_2d",
    "curvature_partials",
    "curvature_derivatives",
]


def _scalars(grad, hess):
    q = np.asarray(grad, dtype=np.float64)
    M = np.asarray(hess, dtype=np.float64)
    g2 = np.einsum("ni,ni->n", q, q)
    g = np.sqrt(g2)
    L = np.einsum("nii->n", M)
    Mq = np.einsum("nij,nj->ni", M, q)
    Q = np.einsum("ni,ni->n", q, Mq)
    return q, M, g, g2, L, Mq, Q


def _S_partials(grad, hess):
    """S = L/g - Q/g^3 and its partials dS/dq (N,D), dS/dM (N,D,D)."""
    q, M, g, g2, L, Mq, Q = _scalars(grad, hess)
    D = q.shape[-1]
    g3 = g2 * g
    g5 = g3 * g2
    S = L / g - Q / g3
    dS_dq = (-L / g3)[:, None] * q - (2.0 / g3)[:, None] * Mq + (3.0 * Q / g5)[:, None] * q
    dS_dM = (1.0 / g)[:, None, None] * np.eye(D) - (1.0 / g3)[:, None, None] * np.einsum("ni,nj->nij", q, q)
    return S, dS_dq, dS_dM


def _K_partials(grad, hess):
    """K of eq 9 and its partials dK/dq (N,3), dK/dM (N,3,3)."""
    q, M, g, g2, L, Mq, Q = _scalars(grad, hess)
    D = q.shape[-1]
    M2 = np.einsum("nij,njk->nik", M, M)
    M2q = np.einsum("nij,nj->ni", M2, q)
    Q2 = np.einsum("ni,ni->n", q, M2q)
    F = np.einsum("nij,nij->n", M, M)  # tr(M^2) for symmetric M (= tr(M M))
    g4 = g2 * g2
    g6 = g4 * g2
    K = (L**2 - F) / (2.0 * g2) + (Q2 - L * Q) / g4
    dK_dq = ((-(L**2 - F) / g4)[:, None] * q
             + (2.0 / g4)[:, None] * (M2q - L[:, None] * Mq)
             - (4.0 * (Q2 - L * Q) / g6)[:, None] * q)
    I = np.eye(D)
    qq = np.einsum("ni,nj->nij", q, q)
    qMq = np.einsum("ni,nj->nij", q, Mq)
    dK_dM = ((1.0 / g2)[:, None, None] * (L[:, None, None] * I - M)
             + (1.0 / g4)[:, None, None] * (qMq + np.swapaxes(qMq, 1, 2)
                                            - Q[:, None, None] * I
                                            - L[:, None, None] * qq))
    return K, dK_dq, dK_dM


def mean_curvature(grad, hess):
    """3D mean curvature H = -1/2 (tr M/|q| - q^T M q/|q|^3) (positive for spheres, f > 0 inside).

    Args:
        grad: (N, 3) gradient q of f.
        hess: (N, 3, 3) Hessian M of f.
    Returns:
        (N,) mean curvature H (1/r on a sphere of radius r).
    """
    S, _, _ = _S_partials(grad, hess)
    return -0.5 * S


def gaussian_curvature(grad, hess):
    """3D Gaussian curvature of eq 9 (invariant under f -> -f).

    Args:
        grad: (N, 3) gradient q of f.
        hess: (N, 3, 3) Hessian M of f.
    Returns:
        (N,) Gaussian curvature K (1/r^2 on a sphere of radius r).
    """
    K, _, _ = _K_partials(grad, hess)
    return K


def curvature_2d(grad, hess):
    """2D curvature kappa = -(tr M/|q| - q^T M q/|q|^3) (positive for circles, f > 0 inside).

    Args:
        grad: (N, 2) gradient q of f.
        hess: (N, 2, 2) Hessian M of f.
    Returns:
        (N,) curvature kappa (1/r on a circle of radius r).
    """
    S, _, _ = _S_partials(grad, hess)
    return -S


def curvature_partials(grad, hess):
    """Curvatures and their explicit partial derivatives w.r.t. q = grad f and M = hess f.

    Args:
        grad: (N, D) gradient, D = 2 or 3.
        hess: (N, D, D) Hessian (symmetric).
    Returns:
        dict. D == 3: {"K", "dK_dq", "dK_dM", "H", "dH_dq", "dH_dM"};
        D == 2: {"kappa", "dkappa_dq", "dkappa_dM"}. Values (N,), dC_dq (N, D),
        dC_dM (N, D, D) (symmetric).
    """
    D = np.shape(grad)[-1]
    S, dS_dq, dS_dM = _S_partials(grad, hess)
    if D == 3:
        K, dK_dq, dK_dM = _K_partials(grad, hess)
        return {"K": K, "dK_dq": dK_dq, "dK_dM": dK_dM,
                "H": -0.5 * S, "dH_dq": -0.5 * dS_dq, "dH_dM": -0.5 * dS_dM}
    if D == 2:
        return {"kappa": -S, "dkappa_dq": -dS_dq, "dkappa_dM": -dS_dM}
    raise ValueError("D must be 2 or 3")


def _spacetime(dC_dq, dC_dM, jet):
    grad_C = (np.einsum("ni,nik->nk", dC_dq, jet["hess"])
              + np.einsum("nij,nijk->nk", dC_dM, jet["third"]))
    C_t = (np.einsum("ni,ni->n", dC_dq, jet["grad_t"])
           + np.einsum("nij,nij->n", dC_dM, jet["hess_t"]))
    return grad_C, C_t


def curvature_derivatives(jet):
    """Curvatures and their space-time gradients, by the chain rule through (q, M).

    Args:
        jet: dict as returned by blob_jet, with "grad" (N,D), "hess" (N,D,D),
            "third" (N,D,D,D), "grad_t" (N,D), "hess_t" (N,D,D); D = 2 or 3.
    Returns:
        D == 3: {"K": (N,), "H": (N,), "grad_K": (N,3), "K_t": (N,),
                 "grad_H": (N,3), "H_t": (N,)}
        D == 2: {"kappa": (N,), "grad_kappa": (N,2), "kappa_t": (N,)}
    """
    p = curvature_partials(jet["grad"], jet["hess"])
    D = np.shape(jet["grad"])[-1]
    if D == 3:
        gK, Kt = _spacetime(p["dK_dq"], p["dK_dM"], jet)
        gH, Ht = _spacetime(p["dH_dq"], p["dH_dM"], jet)
        return {"K": p["K"], "H": p["H"], "grad_K": gK, "K_t": Kt,
                "grad_H": gH, "H_t": Ht}
    gk, kt = _spacetime(p["dkappa_dq"], p["dkappa_dM"], jet)
    return {"kappa": p["kappa"], "grad_kappa": gk, "kappa_t": kt}
