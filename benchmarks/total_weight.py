"""How the weight of the Total-Velocity rows in ``method="curvature"`` changes the error under rotation.

Random rigid motions (rotation + translation, random pivot) of an asymmetric 3-blob cluster; velocities at
points on the zero set against ``RigidMotion.material_velocity``. Prints one JSON object with the median
relative error per setting and seed. This is the measurement behind ``DEFAULT_TOTAL_WEIGHT``.

    python benchmarks/total_weight.py [--points 400] [--seeds 4]
"""
from __future__ import annotations

import argparse
import json
import os
import sys

sys.path.insert(0, os.path.dirname(__file__))
import torchsurf as ts  # noqa: E402
from _machine import machine  # noqa: E402
from torchsurf.metrics import velocity_error  # noqa: E402
from torchsurf.scenes import blob_cluster, cluster_inside, random_rigid_motion, zero_set_points  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__)
    ap.add_argument("--points", type=int, default=400)
    ap.add_argument("--seeds", type=int, default=4)
    ap.add_argument("--dim", type=int, default=3)
    args = ap.parse_args()
    settings = [("normal", None), ("total", None)] + [("curvature", w) for w in (0.0, 1e-5, 1e-4, 1e-3, 1e-2, 1e-1, 1.0)]
    out = {"machine": machine(), "points": args.points, "dim": args.dim, "median_rel_error": {},
           "median_rel_error_at_determined": {}, "determined_fraction": []}
    for seed in range(args.seeds):
        field = random_rigid_motion(blob_cluster(args.dim), seed, args.dim)
        x = zero_set_points(field, 0.0, args.points, cluster_inside(field), seed=seed)
        vt = field.material_velocity(x, 0.0)
        j = ts.jet(field, x, 0.0)
        _, info = ts.surface_velocity(field, x, 0.0, method="curvature", jet=j, return_info=True)
        det = info["determined"]  # where the curvature rows alone fix the tangential velocity
        out["determined_fraction"].append(float(det.double().mean()))
        for m, w in settings:
            opts = {} if w is None else {"total_weight": w}
            v = ts.surface_velocity(field, x, 0.0, method=m, jet=j, **opts)
            e = velocity_error(v, vt)
            key = m if w is None else f"curvature(total_weight={w:g})"
            out["median_rel_error"].setdefault(key, []).append(float(e.nanmedian()))
            out["median_rel_error_at_determined"].setdefault(key, []).append(float(e[det].nanmedian()))
    out["mean_of_medians"] = {k: sum(v) / len(v) for k, v in out["median_rel_error"].items()}
    out["mean_of_medians_at_determined"] = {k: sum(v) / len(v) for k, v in out["median_rel_error_at_determined"].items()}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
