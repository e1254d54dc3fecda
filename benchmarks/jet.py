"""Jet throughput: the closed-form "blob" backend vs the generic "autodiff" backend vs plain evaluation.

Prints one JSON object. Scenes (σ = 1, unit weights, T = 0.5, moving particles):

- ``p3``: the paper's Fig 4 scene, 3 particles on a circle of radius 0.5 about the origin, rotating;
- ``p1k`` / ``p100k``: 1 000 / 100 000 particles filling a ball on a jittered lattice of spacing 0.5 σ
  (the same particle density, so every surface point sees about the same number of particles), moving
  with a rigid rotation.

Query points lie near the iso-surface (inside the particles' supports), the points a tracker asks for.
For each scene: points/s of ``JET_BACKENDS["blob"]``, ``JET_BACKENDS["autodiff"]`` and of the field's
own ``forward`` (value only; the dense all-particles sum of ``blob_value``, chunked over points so that
it fits in memory), all on the same points, best of ``--repeat`` timed runs after a warm-up run.

Usage: ``python benchmarks/jet.py [--dtype float64|float32] [--threads N] [--repeat R] [--quick]``.
"""
from __future__ import annotations

import argparse
import json
import math
import os
import platform
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from torchsurf.fields import BlobField  # noqa: E402
from torchsurf.geometry import JET_BACKENDS, UniformGrid  # noqa: E402
from torchsurf.geometry import blob_jet  # noqa: E402


def scene(P: int, dtype, seed: int = 0):
    g = torch.Generator().manual_seed(seed)
    if P == 3:
        ang = torch.tensor([0.0, 2 * math.pi / 3, 4 * math.pi / 3], dtype=torch.float64)
        centers = torch.stack([0.5 * ang.cos(), 0.5 * ang.sin(), torch.zeros(3, dtype=torch.float64)], 1)
        surface_r = 0.9  # the three-blob union's surface lies around r ≈ 0.5..1.0
    else:
        h = 0.5
        R = h * (3 * P / (4 * math.pi)) ** (1 / 3)  # ball of radius R holds ≈ P lattice sites
        n = int(math.ceil(R / h)) + 1
        ax = torch.arange(-n, n + 1, dtype=torch.float64) * h
        lattice = torch.cartesian_prod(ax, ax, ax)
        lattice = lattice[torch.argsort(lattice.norm(dim=1))][:P]
        centers = lattice + 0.1 * h * torch.randn(P, 3, generator=g, dtype=torch.float64)
        surface_r = float(lattice.norm(dim=1).max())
    omega = torch.tensor([0.0, 0.0, 1.0], dtype=torch.float64)
    vel = torch.linalg.cross(omega.expand_as(centers), centers)
    field = BlobField(centers.to(dtype), radii=1.0, velocities=vel.to(dtype))
    return field, surface_r


def surface_points(N: int, r: float, dtype, seed: int = 1):
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(N, 3, generator=g, dtype=torch.float64)
    d = d / d.norm(dim=1, keepdim=True)
    rr = r + 0.2 * (torch.rand(N, 1, generator=g, dtype=torch.float64) - 0.5)
    return (d * rr).to(dtype)


def best_time(fn, repeat: int) -> float:
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def chunked(fn, x, chunk):
    return lambda: [fn(x[i:i + chunk]) for i in range(0, x.shape[0], chunk)]


def main(argv=None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--dtype", default="float64", choices=["float64", "float32"])
    ap.add_argument("--threads", type=int, default=None, help="torch.set_num_threads (default: torch's)")
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--quick", action="store_true", help="fewer points (smoke test)")
    args = ap.parse_args(argv)
    if args.threads:
        torch.set_num_threads(args.threads)
    dtype = getattr(torch, args.dtype)
    q = 10 if args.quick else 1
    # (particles, points for blob, points for plain, points for autodiff): the slow dense paths get fewer
    # points (their time per point does not depend on N); every count is a prefix of the same point set.
    configs = [(3, 20000 // q, 20000 // q, 2000 // q), (1000, 20000 // q, 20000 // q, 200 // q),
               (100_000, 20000 // q, 500 // q, 8 // min(q, 4))]
    out = {
        "benchmark": "jet points/s: blob backend vs autodiff backend vs plain field evaluation",
        "command": "python benchmarks/jet.py " + " ".join(sys.argv[1:] if argv is None else argv),
        "machine": {
            "platform": platform.platform(), "processor": platform.processor() or platform.machine(),
            "python": platform.python_version(), "cpu_count": os.cpu_count(), "torch": torch.__version__,
            "torch_threads": torch.get_num_threads(),
            "loadavg_1min_at_start": round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None,
        },
        "dtype": args.dtype,
        "blob_options": {k: v for k, v in blob_jet.OPTIONS.items()},
        "scenes": {},
    }
    for P, n_fast, n_plain, n_ad in configs:
        field, r = scene(P, dtype)
        x = surface_points(n_fast, r, dtype)
        t = torch.tensor(0.0, dtype=dtype)
        c, _ = field.particles(t)
        idx, mask = UniformGrid(c, field.radii).query(x[:2000])
        res = {"particles": P, "points_blob": n_fast, "points_plain": n_plain, "points_autodiff": n_ad,
               "mean_neighbours_per_point": round(float(mask.sum(1).double().mean()), 2),
               "max_neighbours_per_point": int(mask.sum(1).max())}
        plain_chunk = max(1, (1 << 22) // P)
        with torch.no_grad():
            tp = best_time(chunked(lambda xs: field(xs, t), x[:n_plain], plain_chunk), args.repeat)
        tb = best_time(lambda: JET_BACKENDS["blob"](field, x, t), args.repeat)
        xa = x[:n_ad]
        ad_chunk = max(1, (1 << 17) // P)
        ta = best_time(chunked(lambda xs: JET_BACKENDS["autodiff"](field, xs, t), xa, ad_chunk),
                       max(1, args.repeat if P < 100_000 else 1))
        res.update(plain_points_per_s=n_plain / tp, blob_points_per_s=n_fast / tb, autodiff_points_per_s=n_ad / ta)
        res["ratio_blob_over_autodiff"] = res["blob_points_per_s"] / res["autodiff_points_per_s"]
        res["ratio_blob_over_plain"] = res["blob_points_per_s"] / res["plain_points_per_s"]
        out["scenes"][f"p{P if P < 1000 else str(P // 1000) + 'k'}"] = {
            k: (float(f"{v:.4g}") if isinstance(v, float) else v) for k, v in res.items()}
    out["machine"]["loadavg_1min_at_end"] = round(os.getloadavg()[0], 2) if hasattr(os, "getloadavg") else None
    print(json.dumps(out, indent=1))
    return out


if __name__ == "__main__":
    main()
