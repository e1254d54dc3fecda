"""torch.compile against eager: steady-state velocity throughput of the sync-free path, float32 and float64.

    python benchmarks/compile.py [--points 2000] [--method curvature] [--repeat 5] [--calls 5]

The field is the 3-blob cluster of ``torchsurf.scenes`` with moving particles (the scene of
``benchmarks/velocity.py``), blob backend, value checks off (``ts.checks(False)``: no host sync, so the
whole ``surface_velocity`` compiles to one graph, ``fullgraph=True``) and dynamic point counts
(``dynamic=True``: the compiled graph is reused for other sizes; the run checks that a second size does
not recompile). Reported: points per second (best of ``--repeat`` rounds of ``--calls`` calls, eager and
compiled rounds alternating) of eager and compiled in each dtype, the first-call compilation time, the number of graphs compiled and the
largest difference from eager. Prints one JSON object.
"""
from __future__ import annotations

import argparse
import json
import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.join(os.path.dirname(__file__), ".."))
import torchsurf as ts  # noqa: E402
from _machine import machine  # noqa: E402
from torchsurf.scenes import blob_cluster, zero_set_points  # noqa: E402


def rates(fns, n: int, repeat: int, calls: int):
    """Points per second of each function, best of ``repeat`` rounds; the rounds of the functions alternate
    (the machine may be shared: alternating puts the same load on each)."""
    for fn in fns:
        fn()
    best = [float("inf")] * len(fns)
    for _ in range(repeat):
        for i, fn in enumerate(fns):
            t0 = time.perf_counter()
            for _ in range(calls):
                fn()
            best[i] = min(best[i], (time.perf_counter() - t0) / calls)
    return [n / b for b in best]


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--method", default="curvature", choices=["normal", "total", "curvature"])
    ap.add_argument("--repeat", type=int, default=5)
    ap.add_argument("--calls", type=int, default=5)
    args = ap.parse_args()
    import torch._dynamo
    from torch._dynamo.utils import counters

    base = blob_cluster(3)
    vel = torch.tensor([[0.3, 0.0, 0.1], [-0.2, 0.4, 0.0], [0.0, -0.3, 0.2]], dtype=torch.float64)
    field64 = ts.BlobField(base.centers, base.radii, base.weights, threshold=base.threshold, velocities=vel)
    x64 = zero_set_points(field64, 0.0, args.points, base.centers[0])
    out = {"machine": machine(), "torch": torch.__version__, "points": int(x64.shape[0]), "method": args.method,
           "threads": torch.get_num_threads(), "dtypes": {}}
    for dtype in (torch.float32, torch.float64):
        field = ts.BlobField(base.centers.to(dtype), base.radii.to(dtype), base.weights.to(dtype),
                             threshold=base.threshold, velocities=vel.to(dtype))
        x = x64.to(dtype).clone()
        t = torch.tensor(0.1, dtype=dtype)

        def eager(x, t):
            return ts.surface_velocity(field, x, t, method=args.method)

        torch._dynamo.reset()
        counters.clear()
        compiled = torch.compile(eager, fullgraph=True, dynamic=True)
        with torch.no_grad(), ts.checks(False):
            t0 = time.perf_counter()
            vc = compiled(x, t)
            compile_s = time.perf_counter() - t0
            ve = eager(x, t)
            x2 = x[: max(1, x.shape[0] * 2 // 3)].clone()  # another size: must reuse the graph
            diff2 = float((compiled(x2, t) - eager(x2, t)).abs().max())
            r_eager, r_comp = rates([lambda: eager(x, t), lambda: compiled(x, t)], x.shape[0], args.repeat, args.calls)
        out["dtypes"][str(dtype).replace("torch.", "")] = {
            "eager_points_per_s": r_eager, "compiled_points_per_s": r_comp, "compiled_over_eager": r_comp / r_eager,
            "first_call_s": compile_s, "graphs": int(counters["stats"]["unique_graphs"]),
            "graph_breaks": int(sum(counters["graph_break"].values())),
            "max_abs_diff": float((vc - ve).abs().max()), "max_abs_diff_other_size": diff2}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
