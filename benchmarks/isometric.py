"""Cost and accuracy of the global isometric solve against the per-vertex curvature solve, same mesh.

The rotation3 scene (three blobs on a circle about the origin, rotating about z), meshed by marching cubes
with ``--resolution`` cells per axis (70: 10 498 vertices); velocities at t = 0 against the exact rotation.
Prints one JSON object: seconds per solve for ``curvature`` and for ``isometric`` cold with each
preconditioner (``multigrid``, the default; ``two_level``; ``block_jacobi``), warm-started from its own
solution (``isometric_warm``: no CG iteration, and no preconditioner built) and, the tracker's case, at the
next step (1/40 revolution later, the mesh moved with the material) warm-started from this step's velocity
(``isometric_next_step``), the ratios to ``curvature``, CG iterations and the median
relative velocity errors. Every configuration runs once per round, ``--repeat`` rounds interleaved so that
a slow spell of the machine hits all of them; the best and the median round are reported. ``--sweep`` adds
the cold multigrid solve for several first aggregation cells ``coarse_cell`` (in mean edge lengths).

    python benchmarks/isometric.py [--resolution 70] [--repeat 10] [--sweep]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import statistics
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


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", type=int, default=70)
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--sweep", action="store_true", help="also time the multigrid with coarse_cell in 2.5, 3, 4, 6, 8")
    args = ap.parse_args()
    field, x, edges = scene(args.resolution)
    exact = field.material_velocity(x, 0.0)
    err = lambda v: float(((v - exact).norm(dim=-1) / exact.norm(dim=-1)).median())  # noqa: E731
    iso = lambda **kw: ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, return_info=True, **kw)  # noqa: E731
    with torch.no_grad():
        v_0, info_0 = iso()
        a0 = info_0["tangential"]
        # The tracker's case: the next step (40 per revolution) warm-started from this step's velocity.
        dt = 1.0 / 40.0
        x1 = field.material_position(x, dt)
        exact1 = field.material_velocity(x1, dt)
        step = lambda: ts.surface_velocity(field, x1, dt, method="isometric", edges=edges, return_info=True, v0=v_0)  # noqa: E731
        runs = {"curvature": lambda: (ts.surface_velocity(field, x, 0.0, method="curvature"), None),
                "isometric": iso,
                "isometric_two_level": lambda: iso(preconditioner="two_level"),
                "isometric_block_jacobi": lambda: iso(preconditioner="block_jacobi"),
                "isometric_warm": lambda: iso(a0=a0),
                "isometric_next_step": step}
        if args.sweep:
            for cell in (2.5, 3, 4, 6, 8):
                runs[f"isometric_coarse_cell_{cell}"] = lambda cell=cell: iso(coarse_cell=cell)
        times = {name: [] for name in runs}
        outs = {name: fn() for name, fn in runs.items()}  # warm-up, and the results
        for _ in range(args.repeat):
            for name, fn in runs.items():
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
    best = {name: min(t) for name, t in times.items()}
    med = {name: statistics.median(t) for name, t in times.items()}
    out = {"machine": machine(), "vertices": int(x.shape[0]), "edges": int(edges.shape[0]),
           "default_preconditioner": ts.velocity.isometric.DEFAULT_PRECONDITIONER, "rounds": args.repeat,
           "seconds_best": best, "seconds_median": med,
           "ratio_over_curvature_best": {n: best[n] / best["curvature"] for n in runs if n != "curvature"},
           "ratio_over_curvature_median": {n: med[n] / med["curvature"] for n in runs if n != "curvature"},
           "cg_iterations": {n: int(o[1]["cg_iterations"]) for n, o in outs.items() if o[1] is not None},
           "median_rel_velocity_error": {n: err(o[0]) for n, o in outs.items() if n != "isometric_next_step"}}
    out["median_rel_velocity_error"]["isometric_next_step"] = float(
        ((outs["isometric_next_step"][0] - exact1).norm(dim=-1) / exact1.norm(dim=-1)).median())
    print(json.dumps(out))


if __name__ == "__main__":
    main()
