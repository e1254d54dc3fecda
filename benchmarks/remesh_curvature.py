"""Where the remesher's adaptive target takes ``|κ|`` from (``remesh(curvature=...)``, issue 18): the cost of
each source and how far its targets are from the field's own curvature.

Prints one JSON object with two parts.

- ``ellipsoid``: the (3, 1, 1) ellipsoid meshed as a stretched icosphere at 162-10,242 vertices; the largest
  and median relative error of ``|κ|`` from ``"normals"`` (a least-squares shape operator fitted to the
  field's unit normals along the edges) and ``"mesh"`` (cotangent Laplacian and angle defect) against the
  field's principal curvatures (``"field"``, from its Hessian).
- ``enright`` (with a mesh): a mesh saved by an Enright run at time ``--t`` (e.g. the chord-target
  ``isometric`` run's T/2 mesh of docs/deforming.md); the best wall time of each source at every vertex
  (``"field"``: the flow map's order-2 jet; ``"normals"``: its order-1 value and gradient plus the fit;
  ``"mesh"``: no field), and the chord targets ``sqrt(8 · chord_error · L / |κ|)`` (clamped to
  ``[min_scale · L, L]``, ``chord_error=0.015``, the run's ``L``) each source gives, as ratios to the
  field's: quantiles and the share within 15 %.

    python benchmarks/remesh_curvature.py [RUN_DIR/meshes/isometric_step0040.ply --t 1.5] [--repeat 3]
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
import torchsurf as ts  # noqa: E402
from _machine import best_times, machine  # noqa: E402

RM = importlib.import_module("torchsurf.mesh.remesh")  # the module (the package exports the function)
F64 = torch.float64


def ellipsoid(x, t):
    return 1.0 - ((x / torch.tensor([3.0, 1.0, 1.0], dtype=x.dtype)) ** 2).sum(-1)


def errors(k, exact):
    r = ((k - exact) / exact).abs()
    return {"max": float(r.max()), "median": float(r.median())}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("mesh", nargs="?", default=None)
    p.add_argument("--t", type=float, default=1.5)
    p.add_argument("--max-step", type=float, default=0.04)
    p.add_argument("--chord-error", type=float, default=0.015)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    t0 = torch.zeros((), dtype=F64)
    out = {"machine": machine(), "ellipsoid": []}
    for sub in (2, 3, 4, 5):
        v, f = ts.icosphere(sub, dtype=F64)
        v = v * torch.tensor([3.0, 1.0, 1.0], dtype=F64)
        exact = RM._field_kappa(ellipsoid, v, t0)
        fit = RM._normals_kappa(v, f, RM._field_normals(ellipsoid, v, t0))
        out["ellipsoid"].append({"vertices": int(v.shape[0]), "normals": errors(fit, exact),
                                 "mesh": errors(RM._mesh_kappa(v, f), exact)})
    if a.mesh is not None:
        import trimesh

        m = trimesh.load(a.mesh, process=False)
        field = ts.fields.enright(max_step=a.max_step)
        x = torch.tensor(m.vertices, dtype=F64)
        f = torch.tensor(m.faces, dtype=torch.long)
        t = torch.tensor(a.t, dtype=F64)
        L = float(json.loads((Path(a.mesh).resolve().parents[1] / "metrics.json").read_text())["target_length"])
        kap = {}
        fns = {"field": lambda: kap.__setitem__("field", RM._field_kappa(field, x, t)),
               "normals": lambda: kap.__setitem__("normals", RM._normals_kappa(x, f, RM._field_normals(field, x, t))),
               "mesh": lambda: kap.__setitem__("mesh", RM._mesh_kappa(x, f))}
        with torch.no_grad():
            best = best_times(fns, a.repeat)
        h = {k: RM._adaptive_target(torch.where(torch.isfinite(v), v, torch.zeros_like(v)), L, 1.0, 0.2, a.chord_error)
             for k, v in kap.items()}
        q = torch.tensor([0.01, 0.5, 0.99], dtype=F64)
        out["enright"] = {"mesh": a.mesh, "t": a.t, "vertices": int(x.shape[0]), "target_length": L,
                          "seconds": best, "field_over_normals": best["field"] / best["normals"]}
        for k in ("normals", "mesh"):
            r = h[k] / h["field"]
            out["enright"][k + "_target_ratio"] = {
                "p01_p50_p99": [float(v) for v in r.quantile(q)],
                "within_15_percent": float(((r > 0.85) & (r < 1.15)).double().mean())}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
