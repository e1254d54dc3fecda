"""Why `curvature` in float32 falls back to Total Velocity on blob scenes: the rows' size against float32's
round-off, and what a lower rank threshold would give.

Per scene (rigid motions of blob fields, whose exact material velocity is known; the vertices from
``ts.from_field``), the curvature rows' normal matrix ``AᵀA`` in float64: its singular values
``σ_max``, ``σ_min`` (quantiles over the vertices); float32's round-off in the same matrix,
``√‖AᵀA₃₂ − AᵀA₆₄‖`` (the same points, the field cast to float32), on the scale of ``σ``; then the velocity
error (``|v − v*| / max |v*|``) of ``method="curvature"`` in float64, of ``total`` in float64, of
``curvature`` in float32 with the rank rule, and in float32 with an absolute threshold ``tol = s²`` for
several ``s`` (a singular value counts when it exceeds ``s``), with the fraction of vertices determined.
Prints one JSON object.

    python benchmarks/float32_rows.py [--quick]
"""
from __future__ import annotations

import argparse
import copy
import json
import os
import sys
import warnings

import torch

sys.path.insert(0, os.path.dirname(__file__))
import torchsurf as ts  # noqa: E402
from _machine import machine  # noqa: E402
from torchsurf.velocity.frame import surface_frame  # noqa: E402
from torchsurf.velocity.system import assemble  # noqa: E402

F64 = torch.float64
QUANTILES = (0.1, 0.5, 0.9, 1.0)


def scenes(quick: bool):
    om = torch.tensor([0.0, 0.3, 1.0], dtype=F64)
    yield "dense_cluster (README quick start), random rigid", ts.scenes.random_rigid_motion(
        ts.scenes.dense_cluster(n_blobs=6, seed=0), seed=1), 24
    yield "one blob, rotating about an off-centre pivot", ts.RigidMotion(
        ts.BlobField(torch.zeros(1, 3, dtype=F64), radii=1.0), om, pivot=torch.tensor([0.3, 0.0, 0.0], dtype=F64)), 16
    if not quick:
        yield "blob_cluster (sparse overlaps), random rigid", ts.scenes.random_rigid_motion(ts.scenes.blob_cluster(), seed=2), 20
        yield "particle_block 1000, rotating", ts.RigidMotion(ts.scenes.particle_block(n_particles=1000), om), 20


def normal_matrix(field, x):
    j = ts.jet(field, x, 0.0, order=3)
    A = assemble(j, surface_frame(j), {"curvature": 1.0}).A
    return A.transpose(1, 2) @ A


def q(v):
    v = v[torch.isfinite(v)]
    return {f"q{int(p * 100)}": float(v.quantile(p)) for p in QUANTILES} if v.numel() else {}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--quick", action="store_true", help="the first two scenes only")
    a = p.parse_args()
    warnings.simplefilter("ignore")
    out = []
    for name, f64, res in scenes(a.quick):
        x, _ = ts.from_field(f64, 0.0, resolution=res)
        x = x[:1500]
        f32 = copy.deepcopy(f64).float()
        N64 = normal_matrix(f64, x)
        N32 = normal_matrix(f32, x.float()).double()
        e64 = torch.linalg.eigvalsh(N64)
        row = {"scene": name, "vertices": int(x.shape[0]),
               "sigma_max_f64": q(e64[:, -1].clamp_min(0).sqrt()), "sigma_min_f64": q(e64[:, 0].clamp_min(0).sqrt()),
               "roundoff_f32": q((N64 - N32).flatten(1).norm(dim=1).sqrt())}
        ex = f64.material_velocity(x, 0.0)
        scale = ex.norm(dim=1).max()
        runs = [("curvature_f64", f64, F64, {}), ("total_f64", f64, F64, "total"), ("curvature_f32_rule", f32, torch.float32, {})]
        runs += [(f"curvature_f32_tol_s{s:g}", f32, torch.float32, {"tol": s * s}) for s in (1e-2, 1e-3, 3e-4, 1e-4)]
        errs = {}
        for label, field, dt, opts in runs:
            if opts == "total":
                v = ts.surface_velocity(field, x.to(dt), 0.0, method="total")
                det = torch.zeros(x.shape[0], dtype=torch.bool)
            else:
                v, info = ts.surface_velocity(field, x.to(dt), 0.0, return_info=True, **opts)
                det = info["determined"]
            err = (v.double() - ex).norm(dim=1) / scale
            errs[label] = {"determined": float(det.double().mean()), "median": float(err.median()),
                           "p90": float(err.quantile(0.9)), "max": float(err.max())}
        row["velocity_error"] = errs
        out.append(row)
        print(f"# {name} done", file=sys.stderr, flush=True)
    print(json.dumps({"machine": machine(), "scenes": out}, indent=1))


if __name__ == "__main__":
    main()
