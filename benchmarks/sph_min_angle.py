"""Why the medium SPH run loses its minimum angle late in the run: the zero set at the tracking edge length.

For keyframe ``--frame`` of ``experiment=sph_stairs_medium`` (``--keyframes``: its cached
``keyframes.npz``; the field and the target edge length as in ``benchmarks/repair.py``):

- ``resolutions``: vertices, components (smallest sizes) and Euler characteristic of ``from_field`` at
  several resolutions around the tracking one (the topology is resolved when these agree);
- ``remesh``: the re-extraction at ``--resolution`` remeshed with the experiment's options and variants
  (min angle, triangles below 10°, their components' sizes, their shortest edge in target lengths, and
  ``|∇f|`` at their centroids over the median ``|∇f|`` of the vertices).

Prints one JSON object per line.

    python benchmarks/sph_min_angle.py --keyframes PATH [--frame 16] [--resolution 55]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))

F64 = torch.float64


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--keyframes", required=True)
    p.add_argument("--frame", type=int, default=16)
    p.add_argument("--resolution", type=int, default=55)
    p.add_argument("--resolutions", type=int, nargs="*", default=[54, 55, 56, 60, 80])
    args = p.parse_args()
    torch.set_num_threads(1)
    import torchsurf as ts
    from torchsurf.mesh.projection import field_value_and_grad
    from torchsurf.sim import GridKeyframedBlobField, ParticleKeyframes
    from repair import REMESH

    kf = ParticleKeyframes.load(args.keyframes)
    field = GridKeyframedBlobField.from_field(kf.to_field(radius_factor=4.0, dtype=F64))
    v0, f0 = ts.from_field(field, float(kf.times[0]), resolution=24, project_iterations=5, dtype=F64)
    target = float(ts.MeshTopology(f0, vertices=v0).edge_lengths(v0).mean())
    t = float(kf.times[args.frame])
    tt = torch.tensor(t, dtype=F64)
    for res in args.resolutions:
        v, f = ts.from_field(field, t, resolution=res, project_iterations=5, dtype=F64)
        nc, lab = ts.mesh.connected_components(f)
        print(json.dumps({"frame": args.frame, "resolution": res, "vertices": int(v.shape[0]), "components": nc,
                          "smallest_components": sorted(torch.bincount(lab[lab >= 0]).tolist())[:4],
                          "euler": ts.mesh.euler_characteristic(f)}), flush=True)
    v, f = ts.from_field(field, t, resolution=args.resolution, project_iterations=5, dtype=F64)
    variants = (("default", {}), ("iterations_10", {"iterations": 10}), ("no_volume_guard", {"max_volume_change": None}),
                ("sliver_angle_0", {"sliver_angle": 0.0}), ("hi_2", {"hi": 2.0}), ("lo_0.5", {"lo": 0.5}))
    for name, opts in variants:
        r = ts.mesh.remesh(v, f, field, t, None, target_length=target, **dict(REMESH, **opts))
        rv, rf = r.vertices.detach(), r.faces
        ang = ts.mesh.triangle_angles(rv, rf).min(-1).values * 180 / math.pi
        _, lab = ts.mesh.connected_components(rf)
        sizes = torch.bincount(lab[lab >= 0])
        bad = torch.nonzero(ang < 10).flatten()
        e = torch.stack([(rv[rf[:, i]] - rv[rf[:, (i + 1) % 3]]).norm(dim=-1) for i in range(3)], 1) / target
        _, g = field_value_and_grad(field, rv[rf[bad]].mean(1), tt)
        _, gv = field_value_and_grad(field, rv, tt)
        print(json.dumps({"frame": args.frame, "resolution": args.resolution, "remesh": name,
                          "min_angle_deg": round(float(ang.min()), 2), "under_10deg": int(bad.numel()),
                          "their_component_sizes": sizes[lab[rf[bad, 0]]].tolist(),
                          "their_shortest_edge_per_target": [round(float(x), 3) for x in e[bad].min(1).values],
                          "their_grad_over_median": [round(float(x), 2) for x in g.norm(dim=-1) / gv.norm(dim=-1).median()],
                          "collapses_rejected": r.info["collapses_rejected"]}), flush=True)


if __name__ == "__main__":
    main()
