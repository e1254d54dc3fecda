"""Cost and accuracy of the global isometric solve against the per-vertex curvature solve, same mesh.

The rotation3 scene (three blobs on a circle about the origin, rotating about z), meshed by marching cubes
with ``--resolution`` cells per axis (70: 10 498 vertices); velocities at t = 0 against the exact rotation.
Prints one JSON object: seconds per solve (best of ``--repeat``) for ``curvature`` and ``isometric`` (cold,
with the default block-Jacobi preconditioner; cold with the opt-in two-level preconditioner,
``coarse_cell=8``; and warm-started from the previous solution), the ratios to ``curvature``, CG iterations
and the median relative velocity errors. ``--sweep`` adds the cold solve for several aggregation cells
``coarse_cell`` (in mean edge lengths).

    python benchmarks/isometric.py [--resolution 70] [--repeat 3] [--sweep]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(__file__))
import torchsurf as ts  # noqa: E402
from _machine import machine  # noqa: E402


def scene(resolution: int):
    ang = torch.tensor([0.0, 2 * math.pi / 3, 4 * math.pi / 3], dtype=torch.float64)
    c = torch.stack([0.5 * ang.cos(), 0.5 * ang.sin(), torch.zeros(3, dtype=torch.float64)], 1)
    blob = ts.BlobField(c, torch.tensor([0.9, 0.8, 0.85], dtype=torch.float64),
                        torch.tensor([1.0, 0.9, 1.1], dtype=torch.float64), threshold=0.3)
    field = ts.RigidMotion(blob, torch.tensor([0.0, 0.0, 2 * math.pi], dtype=torch.float64))
    v, f = ts.from_field(field, 0.0, resolution=resolution)
    return field, v, ts.MeshTopology(f, num_vertices=v.shape[0]).edges


def best(fn, repeat):
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return min(times), out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", type=int, default=70)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--sweep", action="store_true", help="also time coarse_cell in 4, 6, 8, 10, 12, 16")
    args = ap.parse_args()
    field, x, edges = scene(args.resolution)
    exact = field.material_velocity(x, 0.0)
    err = lambda v: float(((v - exact).norm(dim=-1) / exact.norm(dim=-1)).median())  # noqa: E731
    with torch.no_grad():
        t_c, v_c = best(lambda: ts.surface_velocity(field, x, 0.0, method="curvature"), args.repeat)
        t_i, (v_i, info) = best(lambda: ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges,
                                                            return_info=True), args.repeat)
        t_w, (v_w, info_w) = best(lambda: ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges,
                                                              return_info=True, a0=info["tangential"]), args.repeat)
        t_b, (v_b, info_b) = best(lambda: ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges,
                                                              return_info=True, coarse_cell=8), args.repeat)
        sweep = {}
        if args.sweep:
            for cell in (4, 6, 8, 10, 12, 16):
                t_s, (_, info_s) = best(lambda: ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges,
                                                                    return_info=True, coarse_cell=cell), args.repeat)
                sweep[str(cell)] = {"seconds": t_s, "ratio_over_curvature": t_s / t_c,
                                    "cg_iterations": int(info_s["cg_iterations"])}
    out = {"machine": machine(), "vertices": int(x.shape[0]), "edges": int(edges.shape[0]),
           "default_coarse_cell": ts.velocity.isometric.DEFAULT_COARSE_CELL,
           "seconds": {"curvature": t_c, "isometric": t_i, "isometric_two_level": t_b, "isometric_warm": t_w},
           "ratio_isometric_over_curvature": t_i / t_c, "ratio_two_level_over_curvature": t_b / t_c,
           "ratio_warm_over_curvature": t_w / t_c,
           "cg_iterations": {"cold": int(info["cg_iterations"]), "two_level": int(info_b["cg_iterations"]),
                             "warm": int(info_w["cg_iterations"])},
           "median_rel_velocity_error": {"curvature": err(v_c), "isometric": err(v_i), "isometric_two_level": err(v_b)}}
    if sweep:
        out["sweep_coarse_cell"] = sweep
    print(json.dumps(out))


if __name__ == "__main__":
    main()
