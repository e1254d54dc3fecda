"""A short demo: velocities on a rotating cluster of blobs, per method, against the exact material velocity.

    python -m experiments.demo [--points 200] [--seed 0]

Prints, for each method, the median and maximum relative error of the surface velocity at points on the
zero set, and the same at the points where the curvature conditions determine the tangential velocity.

Documented result (defaults; asserted by ``tests/test_experiments.py::test_demo_documented_result``):
curvature invariance with ``total_weight=0`` is exact where it is determined (median relative error below
1e-10 there; measured 1e-15 level), while ``normal`` and ``total``, which do not see the rotation, are off by
more than 10 % in the median over all points.
"""
from __future__ import annotations

import argparse
import json

import torch

import torchsurf as ts
from torchsurf.testing import blob_cluster, cluster_inside, random_rigid_motion, zero_set_points


def demo(points: int = 200, seed: int = 0, verbose: bool = True) -> dict:
    """Run the demo; returns ``{label: {"median", "max", "median_determined"}}`` (and prints it)."""
    say = print if verbose else (lambda *a, **k: None)
    field = random_rigid_motion(blob_cluster(3), seed=seed)
    x = zero_set_points(field, 0.0, points, cluster_inside(field), seed=seed)
    exact = field.material_velocity(x, 0.0)
    jet = ts.jet(field, x, 0.0)  # one jet serves every method
    _, info = ts.surface_velocity(field, x, 0.0, method="curvature", total_weight=0.0, jet=jet, return_info=True)
    det = info["determined"]
    say(f"{points} points on a rotating 3-blob cluster, omega={field.angular_velocity.tolist()}; "
          f"curvature determines the tangential velocity at {int(det.sum())} of them")
    say(f"{'method':32s} {'median rel err':>15s} {'max rel err':>12s} {'median at det.':>15s}")
    report = {}
    for name, opts in [("normal", {}), ("total", {}), ("curvature", {}), ("curvature", {"total_weight": 0.0})]:
        with torch.no_grad():
            v = ts.surface_velocity(field, x, 0.0, method=name, jet=jet, **opts)
        err = (v - exact).norm(dim=-1) / exact.norm(dim=-1)
        label = name + "".join(f" {k}={val:g}" for k, val in opts.items())
        report[label] = {"median": float(err.median()), "max": float(err.max()), "median_determined": float(err[det].median())}
        say(f"{label:32s} {err.median():15.3e} {err.max():12.3e} {err[det].median():15.3e}")
    say("velocity of the first 3 points (x, exact, curvature total_weight=0):")
    v = ts.surface_velocity(field, x[det][:3], 0.0, method="curvature", total_weight=0.0)
    for xi, ei, vi in zip(x[det][:3].tolist(), exact[det][:3].tolist(), v.tolist()):
        say("  ", [round(c, 4) for c in xi], [round(c, 6) for c in ei], [round(c, 6) for c in vi])
    say(json.dumps(report))
    return report


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--points", type=int, default=200)
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args()
    demo(args.points, args.seed)


if __name__ == "__main__":
    main()
