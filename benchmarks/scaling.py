"""Particle-count scaling of one curvature-velocity evaluation, with peak memory.

10 000 points near the surface of a ball of 1 000 or 100 000 moving particles at the same density
(the scenes of ``benchmarks/jet.py``), ``ts.surface_velocity(method="curvature")`` with the closed-form
blob jet and its neighbour grid. Each particle count runs in a fresh subprocess so that its peak resident
memory (``ru_maxrss``) is its own. Prints one JSON object.

    python benchmarks/scaling.py [--points 10000] [--particles 1000 100000] [--repeat 3]
"""
from __future__ import annotations

import argparse
import json
import os
import resource
import subprocess
import sys
import time

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))


def child(points: int, particles: int, repeat: int) -> dict:
    import torchsurf as ts
    from jet import scene, surface_points

    field, r = scene(particles, torch.float64)
    x = surface_points(points, r, torch.float64)
    base_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    with torch.no_grad():
        v = ts.surface_velocity(field, x, 0.0, method="curvature")  # warm-up
        best = float("inf")
        for _ in range(repeat):
            t0 = time.perf_counter()
            v = ts.surface_velocity(field, x, 0.0, method="curvature")
            best = min(best, time.perf_counter() - t0)
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"particles": particles, "points": points, "seconds": best, "points_per_second": points / best,
            "peak_rss_mib": peak / 1024, "rss_before_solve_mib": base_rss / 1024,
            "finite": bool(torch.isfinite(v).all())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=10_000)
    ap.add_argument("--particles", type=int, nargs="+", default=[1_000, 100_000])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--child", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args.child:
        print(json.dumps(child(args.points, args.particles[0], args.repeat)))
        return
    from _machine import machine

    runs = []
    for P in args.particles:
        out = subprocess.run([sys.executable, __file__, "--child", "--points", str(args.points), "--particles", str(P),
                              "--repeat", str(args.repeat)], check=True, capture_output=True, text=True)
        runs.append(json.loads(out.stdout.strip().splitlines()[-1]))
    res = {"machine": machine(), "runs": runs}
    if len(runs) >= 2:
        res["time_ratio_last_over_first"] = runs[-1]["seconds"] / runs[0]["seconds"]
    print(json.dumps(res))


if __name__ == "__main__":
    main()
