"""Where the Enright config's remesher loses its angles on the way back (issue 18): per step, the worst
triangles and what the remesher did and rejected.

The setup of ``benchmarks/remesh_attributes.py`` (exact flow, so the tracker plays no part; resolution 12
by default), with the remesher of ``configs/experiment/enright.yaml`` (half-edge collapses, no relaxation,
``X`` projected onto the start sphere). For every step from ``--from-step`` on it records the smallest
angle, the number of triangles below 10° split into needles (largest angle < 120°: one short edge) and
caps (a large angle: one long edge), the worst triangle's edge lengths over ``L`` and largest angle, the
edges above ``hi · L`` after the call and how many of them join points whose field normals point apart
(``long_edges_across``: edges across the sheet), and the remesh call's counts of splits / collapses / flips done and rejected (rejections are counted per
candidate and pass). Prints one JSON object.

    python benchmarks/enright_slivers.py [--resolution 12] [--steps 80] [--t1 3.0] [--from-step 50]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(__file__))
import torchsurf as ts  # noqa: E402
from _machine import machine  # noqa: E402
from remesh_attributes import BASE, start_mesh  # noqa: E402
from torchsurf.mesh.projection import field_value_and_grad  # noqa: E402

CONFIG = {**BASE, "collapse": "half_edge", "relax_weight": 0.0, "surface_attributes": {"X": 0.0}}
HI = 4.0 / 3.0  # remesh's default hi
COUNTS = ("splits", "collapses", "flips", "splits_rejected", "collapses_rejected", "flips_rejected")


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--resolution", type=int, default=12)
    p.add_argument("--steps", type=int, default=80)
    p.add_argument("--t1", type=float, default=3.0)
    p.add_argument("--from-step", type=int, default=50)
    a = p.parse_args()
    field = ts.fields.enright()
    v0, f0, L = start_mesh(field, a.resolution)
    x, f, X = v0.clone(), f0, v0.clone()
    rows = []
    with torch.no_grad():
        for k in range(a.steps):
            ta, tb = a.t1 * k / a.steps, a.t1 * (k + 1) / a.steps
            x = field.material_position(field.back_to_start(x, ta), tb)
            r = ts.mesh.remesh(x, f, field, tb, attributes={"X": X}, target_length=L, **CONFIG)
            x, f, X = r.vertices, r.faces, r.attributes["X"]
            if k + 1 < a.from_step:
                continue
            ang = ts.mesh.triangle_angles(x, f)
            mn, mx = ang.min(-1).values, ang.max(-1).values
            bad = mn < math.radians(10.0)
            p3 = x[f]
            el = torch.stack([(p3[:, 1] - p3[:, 2]).norm(dim=-1), (p3[:, 2] - p3[:, 0]).norm(dim=-1),
                              (p3[:, 0] - p3[:, 1]).norm(dim=-1)], 1) / L
            i = int(mn.argmin())
            # edges the next split pass wants (above hi·L) and those of them whose endpoints' field normals
            # point apart (dot < 0): edges across the sheet, whose projected midpoint lands on one side
            e = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
            long_ = (x[e[:, 0]] - x[e[:, 1]]).norm(dim=-1) > HI * L
            g = field_value_and_grad(field, x, torch.as_tensor(tb, dtype=x.dtype))[1]
            across = long_ & ((g[e[:, 0]] * g[e[:, 1]]).sum(-1) < 0)
            rows.append(dict(step=k + 1, t=tb, vertices=int(x.shape[0]), min_angle_deg=math.degrees(float(mn.min())),
                             below_10deg=int(bad.sum()), needles=int((bad & (mx < math.radians(120.0))).sum()),
                             caps=int((bad & (mx >= math.radians(120.0))).sum()),
                             worst_edges_over_L=sorted(float(e) for e in el[i]),
                             worst_largest_angle_deg=math.degrees(float(mx[i])),
                             long_edges=int(long_.sum()), long_edges_across=int(across.sum()),
                             **{c: int(r.info[c]) for c in COUNTS}))
            print(f"# {rows[-1]}", file=sys.stderr, flush=True)
    print(json.dumps({"machine": machine(), "setup": {"resolution": a.resolution, "vertices": int(v0.shape[0]),
                                                      "target_length": L, "steps": a.steps, "t1": a.t1,
                                                      "remesh": CONFIG}, "steps": rows}, indent=1))


if __name__ == "__main__":
    main()
