"""Where an inscribed mesh of the Enright sheet lacks volume, and what chord-error targets do to it (issue 18).

Prints one JSON object. Reads one mesh that ``python -m experiments.run experiment=enright`` saved
(``<run dir>/meshes/material_stepNNNN.ply``, at time ``--t``; its vertices lie on the exact surface) and the
run's start mesh (``material_step0000.ply``, the volume reference of ``volume_change``).

- ``deficit`` (and ``deficit_start`` for the start mesh): the mesh's volume minus the exact surface's, per
  face ``−∫ d dA`` with ``d = f / |∇f|`` (``f > 0`` inside; first order in the sagitta) by the 7-point rule
  of degree 3 on the face, as a percentage of the mesh's volume, summed in bins of ``|κ| L`` (``|κ|`` the
  largest principal curvature magnitude at the face's corners, ``L`` the run's target length). Negative:
  the faces lie inside the surface (where it is convex); positive: outside (concave).
- ``remesh``: the mesh remeshed once at ``--t`` with the Enright config's guarded remesher (material guard
  ``K = 2``, ``a = 20°``, ``poor_collapse_angle=15``, ``--iterations`` rounds) without and with
  ``adaptive=True, chord_error=c, gradation=0.5`` for each ``--chord-error c``: vertices, the volume change
  against the start mesh, and the min angle. ``X`` is the exact ``Φ(x; t → 0)``.

The start sphere's own sagitta at the anchor's resolution (28) is ``L / (8 r) = 0.0091 L``; a chord error above
it leaves the start mesh unchanged.

    python benchmarks/chord_sizing.py RUN_DIR [--step 80] [--t 1.5] [--chord-error 0.015 0.0088] [--iterations 2]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(__file__))
import torchsurf as ts  # noqa: E402
from _machine import machine  # noqa: E402
from torchsurf.mesh.remesh import _field_kappa, _signed_volume  # noqa: E402

# the 7-point rule of degree 3 on a triangle: centroid 27/60, edge midpoints 8/60, corners 3/60
BARY = torch.tensor([[1 / 3, 1 / 3, 1 / 3], [0.5, 0.5, 0.0], [0.0, 0.5, 0.5], [0.5, 0.0, 0.5],
                     [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]], dtype=torch.float64)
WEIGHTS = torch.tensor([27.0, 8.0, 8.0, 8.0, 3.0, 3.0, 3.0], dtype=torch.float64) / 60.0
BINS = (0.0, 0.1, 0.3, 0.6, 1.0, 2.0, math.inf)
GUARDED = dict(lo=0.8, hi=4.0 / 3.0, relax_weight=0.0, relax="touched", max_volume_change=1e-3, max_normal_change=60.0,
               collapse="half_edge", surface_attributes={"X": 0.0}, material="X", material_stretch=2.0,
               material_exempt_angle=20.0, poor_collapse_angle=15.0)


def load(path):
    import trimesh
    m = trimesh.load(path, process=False)
    return torch.tensor(m.vertices, dtype=torch.float64), torch.tensor(m.faces, dtype=torch.long)


def volume(x, f):
    return float(_signed_volume(x, f, x[f.reshape(-1)].mean(0)))


def deficit(field, x, f, t, L):
    tt = torch.tensor(t, dtype=x.dtype)
    p = x[f]
    area = 0.5 * torch.linalg.vector_norm(torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0]), dim=-1)
    q = torch.einsum("sk,fkd->fsd", BARY, p).reshape(-1, 3)
    val, g = field.value_and_grad(q, tt)
    d = (val / torch.linalg.vector_norm(g, dim=-1)).reshape(-1, BARY.shape[0])  # > 0: the face point is inside
    dv = -(area * (d * WEIGHTS).sum(1))
    vol = abs(volume(x, f))
    kl = _field_kappa(field, x, tt)[f].max(1).values * L
    rows = []
    for lo, hi in zip(BINS[:-1], BINS[1:]):
        s = (kl >= lo) & (kl < hi)
        rows.append({"kappa_L": [lo, hi], "faces": int(s.sum()), "area": float(area[s].sum()),
                     "deficit_percent": 100.0 * float(dv[s].sum()) / vol})
    return {"faces": int(f.shape[0]), "area": float(area.sum()), "deficit_percent": 100.0 * float(dv.sum()) / vol,
            "bins": rows}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("run_dir")
    p.add_argument("--step", type=int, default=80)
    p.add_argument("--t", type=float, default=1.5)
    p.add_argument("--chord-error", type=float, nargs="*", default=[0.015, 0.0088])
    p.add_argument("--iterations", type=int, default=2)
    a = p.parse_args()
    with open(os.path.join(a.run_dir, "metrics.json")) as fh:
        L = float(json.load(fh)["target_length"])
    field = ts.fields.enright()
    x0, f0 = load(os.path.join(a.run_dir, "meshes", "material_step0000.ply"))
    x, f = load(os.path.join(a.run_dir, "meshes", f"material_step{a.step:04d}.ply"))
    vol0 = volume(x0, f0)
    out = {"machine": machine(), "run_dir": a.run_dir, "t": a.t, "target_length": L,
           "deficit_start": deficit(field, x0, f0, 0.0, L), "deficit": deficit(field, x, f, a.t, L), "remesh": {}}
    X = field.back_to_start(x, a.t)
    for c in [None] + list(a.chord_error):
        extra = {} if c is None else {"adaptive": True, "chord_error": c, "gradation": 0.5}
        t0 = time.perf_counter()
        with torch.no_grad():
            r = ts.mesh.remesh(x, f, field, a.t, attributes={"X": X}, target_length=L, iterations=a.iterations,
                               **GUARDED, **extra)
        ang = ts.mesh.triangle_angles(r.vertices, r.faces).min(-1).values.rad2deg()
        out["remesh"]["uniform" if c is None else f"chord_error={c:g}"] = {
            "vertices": int(r.vertices.shape[0]), "volume_change_percent": 100.0 * (volume(r.vertices, r.faces) - vol0) / vol0,
            "min_angle_deg": float(ang.min()), "faces_below_15deg": int((ang < 15.0).sum()),
            "seconds": time.perf_counter() - t0}
        print(f"# {list(out['remesh'])[-1]}: {out['remesh'][list(out['remesh'])[-1]]}", file=sys.stderr, flush=True)
    out["volume_change_percent_input"] = 100.0 * (volume(x, f) - vol0) / vol0
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
