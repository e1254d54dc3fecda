"""One prepared GPU run (issue 17): velocity throughput, a 100k-vertex tracker step and the isometric solve,
float32 and float64, eager and compiled, on ``--device`` (default ``cuda``). Prints one JSON object with the
card's name. Nothing in the README is claimed for CUDA until this script has run on a GPU.

    python benchmarks/gpu.py [--device cuda] [--points 200000] [--tracker-vertices 100000] [--quick]

On a machine without CUDA it exits with status 2 and says so (``--device cpu`` runs the same measurements on
the CPU, e.g. to check the script itself: ``python benchmarks/gpu.py --device cpu --quick``). Timings use
``torch.cuda.synchronize`` around each timed region (events would not cover the host work), best of
``--repeat``; the compiled path is the sync-free one (``ts.checks(False)``, ``fullgraph=True``,
``dynamic=True``).
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(__file__))
import torchsurf as ts  # noqa: E402
from _machine import machine  # noqa: E402
from torchsurf import scenes  # noqa: E402


def _sync(device: torch.device) -> None:
    if device.type == "cuda":
        torch.cuda.synchronize(device)


def best_seconds(fn, device, repeat: int) -> float:
    fn()  # warm-up (allocator, kernels, compilation)
    _sync(device)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        _sync(device)
        best = min(best, time.perf_counter() - t0)
    return best


def velocity_rates(device, dtype, n: int, repeat: int, compiled: bool):
    base = scenes.particle_block(1000, 3, seed=0, dtype=torch.float64)
    field64 = scenes.random_rigid_motion(base, 0, 3)
    x = scenes.zero_set_points(field64, 0.0, n, base.centers.mean(0), seed=0, rmax=3.0)
    field = field64.to(device=device, dtype=dtype)
    x = x.to(device=device, dtype=dtype)
    out = {}
    for method in ("normal", "total", "curvature"):
        def call(y, method=method):
            return ts.surface_velocity(field, y, 0.0, method=method)
        fn = call
        if compiled:
            fn = torch.compile(call, fullgraph=True, dynamic=True)
        with torch.no_grad(), ts.checks(False):
            out[method] = n / best_seconds(lambda: fn(x), device, repeat)
    return out


def tracker_step(device, dtype, vertices: int, repeat: int):
    field64 = scenes.random_rigid_motion(scenes.blob_cluster(3), 0, 3)
    res = 8
    v, f = ts.from_field(field64, 0.0, resolution=res)
    while v.shape[0] < vertices and res < 512:  # the resolution giving at least the requested vertices
        res = int(res * (vertices / max(v.shape[0], 1)) ** 0.5) + 1
        v, f = ts.from_field(field64, 0.0, resolution=res)
    field = field64.to(device=device, dtype=dtype)
    v, f = v.to(device=device, dtype=dtype), f.to(device)
    tracker = ts.SurfaceTracker(field, method="curvature", fairing_iterations=10, progress=False)
    with torch.no_grad():
        sec = best_seconds(lambda: tracker(v, f, 0.0, 0.01, 1), device, repeat)
    return {"vertices": int(v.shape[0]), "resolution": res, "seconds_per_step": sec}


def isometric_solve(device, dtype, resolution: int, repeat: int):
    field64 = scenes.random_rigid_motion(scenes.blob_cluster(3), 0, 3)
    v, f = ts.from_field(field64, 0.0, resolution=resolution)
    edges = ts.MeshTopology(f, num_vertices=v.shape[0]).edges.to(device)
    field = field64.to(device=device, dtype=dtype)
    v = v.to(device=device, dtype=dtype)
    out = {}
    with torch.no_grad():
        vel, info = ts.surface_velocity(field, v, 0.0, method="isometric", edges=edges, return_info=True)
        out["seconds"] = best_seconds(lambda: ts.surface_velocity(field, v, 0.0, method="isometric", edges=edges),
                                      device, repeat)
        err = ts.metrics.velocity_error(vel.double().cpu(), field64.material_velocity(v.double().cpu(), 0.0))
    out.update(vertices=int(v.shape[0]), cg_iterations=int(info["cg_iterations"]),
               median_velocity_error=float(err.nanmedian()))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--device", default="cuda")
    ap.add_argument("--points", type=int, default=200_000)
    ap.add_argument("--tracker-vertices", type=int, default=100_000)
    ap.add_argument("--iso-resolution", type=int, default=70)
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--quick", action="store_true", help="small sizes, to check the script")
    args = ap.parse_args()
    if args.quick:
        args.points, args.tracker_vertices, args.iso_resolution, args.repeat = 2000, 2000, 16, 2
    device = torch.device(args.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        print(json.dumps({"error": "CUDA is not available on this machine; nothing was measured"}))
        sys.exit(2)
    out = {"machine": machine(), "device": str(device),
           "card": torch.cuda.get_device_name(device) if device.type == "cuda" else None, "results": {}}
    for dtype in (torch.float32, torch.float64):
        name = str(dtype).replace("torch.", "")
        r = {"velocity_eager": velocity_rates(device, dtype, args.points, args.repeat, compiled=False),
             "velocity_compiled": velocity_rates(device, dtype, args.points, args.repeat, compiled=True),
             "tracker_step": tracker_step(device, dtype, args.tracker_vertices, args.repeat),
             "isometric": isometric_solve(device, dtype, args.iso_resolution, args.repeat)}
        out["results"][name] = r
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
