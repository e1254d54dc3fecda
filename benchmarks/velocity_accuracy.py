"""Velocity accuracy per field family under random rigid motions, against the exact material velocity.

Families (3D and 2D): ``blob_cluster`` (sparse overlaps, large exactly spherical regions), ``dense``
(4–8 strongly overlapping blobs of comparable radii), ``particles_1k`` / ``particles_10k`` (SPH-like
jittered lattices, blob radius 3–5 spacings, threshold half the interior value), ``keyframes`` (a 1k-particle
block moved rigidly, given as ``BlobField.from_keyframes`` at a time between keyframes; the Hermite
interpolation is rigid only to its interpolation error, reported as ``rigidity_residual``).

For each family and setting: the fraction of points marked determined, and the median, 90th percentile and
maximum relative velocity error ``|v − v*|/|v*|`` at all points and at determined points (those of the
default ``curvature`` call). Settings: ``normal``, ``total``, ``curvature`` (the default: prioritised
least squares, rank rule from the dtype), ``curvature_weighted_old`` (the weighted sum with the old
defaults, ``total_weight=1e-4, tol=1e-6``), ``paper`` (plain sum), and ``isometric`` on a marching-cubes
mesh of the same scene (its own vertices, so its row has its own point set). ``--float32`` repeats
families ``blob_cluster`` and ``particles_1k`` in float32. ``conditioning`` (3D and 2D ``dense``): the
fraction of points whose curvature rows the NumPy oracle finds well conditioned (smallest singular value of
the dimensionless rows above 1e-5, by ``numpy.linalg.svd``), and the worst ``curvature`` error there.

    python benchmarks/velocity_accuracy.py --json [--seeds 4] [--points 400] [--float32] [--quick]
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "tests"))
import torchsurf as ts  # noqa: E402
from _machine import machine  # noqa: E402
from torchsurf import scenes  # noqa: E402
from torchsurf.metrics import error_summary, velocity_error  # noqa: E402

SETTINGS = {
    "normal": ("normal", {}),
    "total": ("total", {}),
    "curvature": ("curvature", {}),
    "curvature_weighted_old": ("curvature", {"total_weight": 1e-4, "tol": 1e-6}),
    "paper": ("paper", {}),
}


def scene(family: str, dim: int, seed: int, dtype):
    """``(field, t, inside point, reference velocity function, extra)`` for one family and seed."""
    extra = {}
    if family == "blob_cluster":
        base = scenes.blob_cluster(dim, dtype=dtype)
    elif family == "dense":
        base = scenes.dense_cluster(dim, n_blobs=4 + seed % 5, seed=seed, dtype=dtype)
    elif family.startswith("particles") or family == "keyframes":
        n = 10_000 if family == "particles_10k" else 1000
        base = scenes.particle_block(n, dim, radius_spacings=(3.0, 4.0, 5.0, 4.0)[seed % 4], seed=seed, dtype=dtype)
    else:
        raise ValueError(family)
    motion = scenes.random_rigid_motion(base, seed, dim)
    inside0 = base.centers.mean(0) if family != "blob_cluster" else base.centers[0]
    if family == "keyframes":
        times = torch.linspace(0.0, 1.0, 9, dtype=dtype)
        field = scenes.keyframed_rigid(base, motion, times)
        t = 0.5625  # midway between two keyframes
        with torch.no_grad():
            c, cv = field.particles(torch.tensor(t, dtype=dtype))
            vr = motion.material_velocity(c, t)
            extra["rigidity_residual"] = float((cv - vr).norm(dim=-1).max() / vr.norm(dim=-1).max())
        inside = motion.material_position(inside0[None], t)[0]
        return field, t, inside, (lambda x: motion.material_velocity(x, t)), extra
    t = 0.0
    return motion, t, motion.material_position(inside0[None], t)[0], (lambda x: motion.material_velocity(x, t)), extra


def oracle_well_conditioned(field, x, t, dim):
    """Points whose curvature rows the NumPy oracle finds well conditioned (σ_min > 1e-5)."""
    import oracle
    from helpers import oracle_jet

    jet_np = oracle_jet(field, x, t)
    k = dim - 1
    C = 2 if dim == 3 else 1
    N = x.shape[0]
    r0 = oracle.velocity_rows(jet_np, dim, "curvature", np.zeros((N, k)), total_weight=0.0)[:, :C]
    A = np.stack([oracle.velocity_rows(jet_np, dim, "curvature", np.eye(k)[i][None].repeat(N, 0), total_weight=0.0)[:, :C]
                  - r0 for i in range(k)], axis=-1)  # (N, C, k)
    s = np.linalg.svd(A, compute_uv=False)
    return torch.from_numpy(s[:, -1] > 1e-5)


def run_family(family: str, dim: int, seeds: int, points: int, dtype, iso_resolution: int, with_isometric: bool):
    rows = {k: [] for k in list(SETTINGS) + (["isometric"] if with_isometric else [])}
    rows_det = {k: [] for k in SETTINGS}
    det_frac, extra_all, cond = [], [], []
    for seed in range(seeds):
        field, t, inside, v_ref, extra = scene(family, dim, seed, dtype)
        extra_all.append(extra)
        x = scenes.zero_set_points(field, t, points, inside, seed=seed, rmax=3.0)
        vt = v_ref(x)
        j = ts.jet(field, x, t)
        _, info = ts.surface_velocity(field, x, t, method="curvature", jet=j, return_info=True)
        det = info["determined"]
        det_frac.append(float(det.double().mean()))
        for name, (method, opts) in SETTINGS.items():
            v = ts.surface_velocity(field, x, t, method=method, jet=j, **opts)
            e = velocity_error(v, vt)
            rows[name].append(e)
            rows_det[name].append(e[det])
        if family == "dense" and dtype == torch.float64:
            # t = 0: the moved field equals its inner BlobField, which the oracle evaluates
            well = oracle_well_conditioned(field.field, x, t, dim)
            e = rows["curvature"][-1]
            cond.append({"oracle_well_conditioned_fraction": float(well.double().mean()),
                         "marked_determined_among_them": float(det[well].double().mean()) if well.any() else None,
                         "max_error_among_them": float(e[well].max()) if well.any() else None})
        if with_isometric:
            v_m, f_m = ts.from_field(field, t, resolution=iso_resolution)
            edges = ts.MeshTopology(f_m, num_vertices=v_m.shape[0]).edges
            v = ts.surface_velocity(field, v_m, t, method="isometric", edges=edges)
            rows["isometric"].append(velocity_error(v, v_ref(v_m)))
    out = {"determined_fraction": det_frac}
    for name in rows:
        out[name] = {"all": error_summary(torch.cat(rows[name]))}
        if name in rows_det:
            out[name]["determined"] = error_summary(torch.cat(rows_det[name]))
    if any(extra_all):
        out["extra"] = extra_all
    if cond:
        out["conditioning"] = cond
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--points", type=int, default=400)
    ap.add_argument("--iso-resolution", type=int, default=28)
    ap.add_argument("--float32", action="store_true", help="also families blob_cluster and particles_1k in float32")
    ap.add_argument("--quick", action="store_true", help="2 seeds, 150 points, no 10k particles")
    ap.add_argument("--json", action="store_true", help="print one JSON object (the default output)")
    args = ap.parse_args()
    if args.quick:
        args.seeds, args.points = 2, 150
    families = ["blob_cluster", "dense", "particles_1k", "particles_10k", "keyframes"]
    if args.quick:
        families.remove("particles_10k")
    out = {"machine": machine(), "seeds": args.seeds, "points": args.points, "float64": {}, "float32": {}}
    start = time.perf_counter()
    for dim in (3, 2):
        for fam in families:
            out["float64"][f"{fam}_{dim}d"] = run_family(fam, dim, args.seeds, args.points, torch.float64,
                                                         args.iso_resolution, with_isometric=True)
    if args.float32:
        for dim in (3, 2):
            for fam in ("blob_cluster", "particles_1k"):
                out["float32"][f"{fam}_{dim}d"] = run_family(fam, dim, args.seeds, args.points, torch.float32,
                                                             args.iso_resolution, with_isometric=False)
    out["wall_seconds"] = round(time.perf_counter() - start, 1)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
