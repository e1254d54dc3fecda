"""The isometric solve with and without its curvature rows on the Enright field (issue 18).

``method="isometric"`` reads the order-3 jet for its curvature rows; ``curvature_weight=0`` leaves the edge
rows and eq 2 alone and reads the order-1 jet. This measures, on one mesh, what each costs per call and how
close each velocity is to the material's.

The mesh: :func:`torchsurf.from_field` of the Enright sphere at ``t = 0`` (``--resolution`` cells across
its box), carried to ``--t`` by the exact forward flow (``field.material_position``), so its vertices are
material points on the zero set (to the RK4 error) and the material velocity at each is known.

Prints one JSON object: the machine, the mesh size, and per variant (``normal``, ``isometric``,
``isometric_edge_rows``) the best wall time of ``--repeat`` ``surface_velocity`` calls (rounds
interleaved; each call computes its own jet), the jet order, and the velocity error against the material
velocity ``|v − u| / |u|`` (median, 90th percentile). ``ratio_isometric_over_edge_rows`` compares the two
isometric calls within this run.

    python benchmarks/isometric_edge_rows.py [--resolution 20] [--t 0.75] [--repeat 3] [--threads 1]
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import torchsurf as ts  # noqa: E402
from _machine import best_times, machine  # noqa: E402

F64 = torch.float64


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--resolution", type=int, default=20)
    p.add_argument("--t", type=float, default=0.75)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    field = ts.fields.enright()
    c, r = torch.tensor([0.35, 0.35, 0.35], dtype=F64), 0.15 + 0.01
    v0, f = ts.from_field(field, 0.0, resolution=a.resolution, bounds=torch.stack([c - r, c + r]))
    x = field.material_position(v0, a.t)
    edges = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    u = field.material_velocity(x, a.t)
    variants = {"normal": dict(method="normal"),
                "isometric": dict(method="isometric", edges=edges),
                "isometric_edge_rows": dict(method="isometric", edges=edges, curvature_weight=0.0)}
    calls = {k: (lambda kw=kw: ts.surface_velocity(field, x, a.t, **kw)) for k, kw in variants.items()}
    out = dict(machine=machine(), resolution=a.resolution, t=a.t, vertices=int(x.shape[0]),
               edges=int(edges.shape[0]), variants={})
    vel = {k: fn() for k, fn in calls.items()}  # the results
    best = best_times(calls, a.repeat)
    for k, kw in variants.items():
        e = torch.linalg.vector_norm(vel[k] - u, dim=-1) / torch.linalg.vector_norm(u, dim=-1)
        opts = {n: v for n, v in kw.items() if n not in ("method", "edges")}
        out["variants"][k] = dict(seconds=best[k], jet_order=ts.velocity.jet_order(kw["method"], **opts),
                                  error_vs_material_median=float(e.median()),
                                  error_vs_material_p90=float(torch.quantile(e, 0.9)),
                                  finite=bool(torch.isfinite(vel[k]).all()))
    out["ratio_isometric_over_edge_rows"] = best["isometric"] / best["isometric_edge_rows"]
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
