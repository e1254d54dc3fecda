"""Velocity throughput: vertices per second of every method, of the NumPy oracle's Powell minimisation (the
paper's procedure), and of a plain field evaluation, on the same points, in one run.

    python benchmarks/velocity.py [--points 2000] [--powell-points 100] [--repeat 3] [--json]

The field is the 3-blob cluster of ``torchsurf.scenes`` with moving particles (float64), so the jet uses the
field's fast backend when one is registered; ``methods_autodiff`` is the generic torch.func path on the
same points. Prints one JSON object (``--json``) or a table.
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
from torchsurf.geometry.jet import JET_BACKENDS  # noqa: E402
from torchsurf.scenes import blob_cluster, zero_set_points  # noqa: E402
from tests import oracle  # noqa: E402  (the independent NumPy reference)


#: The per-point methods (isometric needs a mesh: benchmarks/isometric.py).
PER_POINT = ("normal", "total", "curvature")


def rate(fn, n: int, repeat: int) -> float:
    fn()  # warm-up (first-call costs of torch.func)
    best = float("inf")
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n / best


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=2000)
    ap.add_argument("--powell-points", type=int, default=100)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    torch.manual_seed(0)

    base = blob_cluster(3)
    vel = torch.tensor([[0.3, 0.0, 0.1], [-0.2, 0.4, 0.0], [0.0, -0.3, 0.2]], dtype=torch.float64)
    field = ts.BlobField(base.centers, base.radii, base.weights, threshold=base.threshold, velocities=vel)
    x = zero_set_points(field, 0.0, args.points, base.centers[0])
    n = x.shape[0]
    out = {"machine": machine(), "points": n, "dtype": "float64", "methods": {}}
    backend = getattr(field, "jet_backend", None)
    out["jet_backend"] = backend if backend in JET_BACKENDS else "autodiff"
    with torch.no_grad():
        out["field_eval"] = rate(lambda: field(x, 0.0), n, args.repeat)
        for m in PER_POINT:
            out["methods"][m] = rate(lambda: ts.surface_velocity(field, x, 0.0, method=m), n, args.repeat)
        if out["jet_backend"] != "autodiff":
            out["methods_autodiff"] = {
                m: rate(lambda: ts.surface_velocity(field, x, 0.0, method=m, backend="autodiff"), n, args.repeat)
                for m in PER_POINT}
    # The oracle: analytic NumPy jet + scipy Powell per point (as in the paper), on a subset of the points.
    xs = x[: args.powell_points].numpy()
    c, v = field.particles(0.0)
    cn, vn, rn, wn = c.numpy(), v.numpy(), field.radii.numpy(), field.weights.numpy()

    def powell():
        j = oracle.blob_jet(xs, cn, vn, rn, wn, field.threshold)
        oracle.powell_velocity(j, 3, "curvature", total_weight=ts.velocity.DEFAULT_TOTAL_WEIGHT)

    out["oracle_powell"] = rate(powell, xs.shape[0], 1)
    out["ratios"] = {"curvature_over_oracle_powell": out["methods"]["curvature"] / out["oracle_powell"],
                     "field_eval_over_curvature": out["field_eval"] / out["methods"]["curvature"]}
    if "methods_autodiff" in out:
        out["ratios"]["curvature_fast_over_autodiff"] = out["methods"]["curvature"] / out["methods_autodiff"]["curvature"]
    if args.json:
        print(json.dumps(out))
    else:
        print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
