"""Cost and accuracy of the global isometric solve against the per-vertex curvature solve, same mesh.

The rotation3 scene (three blobs on a circle about the origin, rotating about z), meshed by marching cubes
with ``--resolution`` cells per axis (70: 10 498 vertices); velocities at t = 0 against the exact rotation.
Prints one JSON object: seconds per solve for ``curvature`` and for ``isometric`` cold with each
preconditioner (``multigrid``, the default; ``two_level``; ``block_jacobi``), warm-started from its own
solution (``isometric_warm``: no CG iteration, and no preconditioner built) and, the tracker's case, at the
next step (1/40 revolution later, the mesh moved with the material) warm-started from this step's velocity
as it stands (``isometric_next_step``) and carried with each vertex's frame as ``SurfaceTracker`` does
(``isometric_next_step_carried``, :func:`torchsurf.tracking.frame_transport`), the ratios to ``curvature``, CG iterations and the median
relative velocity errors. Every configuration runs once per round, ``--repeat`` rounds interleaved so that
a slow spell of the machine hits all of them; the best and the median round are reported. ``--sweep`` adds
the cold multigrid solve for several first aggregation cells ``coarse_cell`` (in mean edge lengths).

``--tracker`` adds the tracker's own case: ``SurfaceTracker(method="isometric")`` (RK4, 40 steps per revolution,
no fairing, speed guard off: at this resolution a step moves the outer vertices more than its 4 mean edge
lengths) for ``--tracker-steps`` steps, once per ``warm_start`` (``carried``, ``previous``, ``none``), with the
CG iterations of every solve, their mean, the wall time and the mean vertex error against the rigid map.

``--dtype float32`` (or ``--dtype float64 float32``) runs the solves in that precision: the mesh is built
once in float64 and cast, the field's parameters are cast, and the errors are against the exact rotation in
float64. With several dtypes the JSON has one object per dtype under ``"by_dtype"`` and the ratios of their
CG iterations to float64's. ``--tikhonov`` overrides the Tikhonov term (default: from the dtype,
:func:`torchsurf.velocity.isometric.default_tikhonov`); ``cg_status`` says how each solve stopped.

    python benchmarks/isometric.py [--resolution 70] [--repeat 10] [--sweep] [--tracker [--tracker-steps 8]]
                                   [--dtype float64 float32] [--tikhonov EPS]
"""
from __future__ import annotations

import argparse
import copy
import json
import math
import os
import statistics
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(__file__))
import torchsurf as ts  # noqa: E402
from _machine import machine  # noqa: E402


def scene(resolution: int):
    ang = torch.tensor([0.0, 2 * math.pi / 3, 4 * math.pi / 3], dtype=torch.float64)
    c = torch.stack([0.5 * ang.cos(), 0.5 * ang.sin(), torch.zeros(3, dtype=torch.float64)], 1)
    blob = ts.BlobField(c, torch.tensor([0.9, 0.8, 0.85], dtype=torch.float64),
                        torch.tensor([1.0, 0.9, 1.1], dtype=torch.float64), threshold=0.3)
    field = ts.RigidMotion(blob, torch.tensor([0.0, 0.0, 2 * math.pi], dtype=torch.float64))
    v, f = ts.from_field(field, 0.0, resolution=resolution)
    return field, v, ts.MeshTopology(f, num_vertices=v.shape[0])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--resolution", type=int, default=70)
    ap.add_argument("--repeat", type=int, default=10)
    ap.add_argument("--sweep", action="store_true", help="also time the multigrid with coarse_cell in 2.5, 3, 4, 6, 8")
    ap.add_argument("--tracker", action="store_true", help="also run the tracker once per warm_start")
    ap.add_argument("--tracker-steps", type=int, default=8)
    ap.add_argument("--dtype", nargs="+", default=["float64"], choices=["float64", "float32"])
    ap.add_argument("--tikhonov", type=float, default=None, help="Tikhonov term (default: from the dtype)")
    args = ap.parse_args()
    field64, x64, topo = scene(args.resolution)
    runs = {}
    for name in args.dtype:
        dtype = getattr(torch, name)
        field = field64 if dtype == torch.float64 else copy.deepcopy(field64).to(dtype)
        runs[name] = run(field, field64, x64, topo, dtype, args)
    if len(runs) == 1:
        out = {"machine": machine(), **next(iter(runs.values()))}
    else:
        out = {"machine": machine(), "by_dtype": runs}
        if "float64" in runs:
            base = runs["float64"]["cg_iterations"]
            out["cg_iterations_over_float64"] = {
                d: {n: (r["cg_iterations"][n] / base[n] if base[n] else None) for n in base}
                for d, r in runs.items() if d != "float64"}
    print(json.dumps(out))


def run(field, field64, x64, topo, dtype, args):
    """Every configuration in ``dtype`` (``field`` cast to it); errors against the exact rotation of the
    float64 mesh (``field64``)."""
    x = x64.to(dtype)
    edges = topo.edges
    exact = field64.material_velocity(x64, 0.0)
    err = lambda v: float(((v.double() - exact).norm(dim=-1) / exact.norm(dim=-1)).median())  # noqa: E731
    extra = {} if args.tikhonov is None else {"tikhonov": args.tikhonov}
    iso = lambda **kw: ts.surface_velocity(field, x, 0.0, method="isometric", edges=edges, return_info=True,  # noqa: E731
                                           **extra, **kw)
    with torch.no_grad():
        v_0, info_0 = iso()
        a0 = info_0["tangential"]
        # The tracker's case: the next step (40 per revolution) warm-started from this step's velocity.
        dt = 1.0 / 40.0
        x1_64 = field64.material_position(x64, dt)
        x1 = x1_64.to(dtype)
        exact1 = field64.material_velocity(x1_64, dt)
        step = lambda: ts.surface_velocity(field, x1, dt, method="isometric", edges=edges, return_info=True,  # noqa: E731
                                           v0=v_0, **extra)
        # What SurfaceTracker passes since it carries the previous velocity with each vertex's frame.
        v_carried = ts.tracking.frame_transport(v_0, x, x1, ts.tracking.vertex_corners(topo))
        step_carried = lambda: ts.surface_velocity(field, x1, dt, method="isometric", edges=edges,  # noqa: E731
                                                   return_info=True, v0=v_carried, **extra)
        runs = {"curvature": lambda: (ts.surface_velocity(field, x, 0.0, method="curvature"), None),
                "isometric": iso,
                "isometric_two_level": lambda: iso(preconditioner="two_level"),
                "isometric_block_jacobi": lambda: iso(preconditioner="block_jacobi"),
                "isometric_warm": lambda: iso(a0=a0),
                "isometric_next_step": step,
                "isometric_next_step_carried": step_carried}
        if args.sweep:
            for cell in (2.5, 3, 4, 6, 8):
                runs[f"isometric_coarse_cell_{cell}"] = lambda cell=cell: iso(coarse_cell=cell)
        times = {name: [] for name in runs}
        outs = {name: fn() for name, fn in runs.items()}  # warm-up, and the results
        for _ in range(args.repeat):
            for name, fn in runs.items():
                t0 = time.perf_counter()
                fn()
                times[name].append(time.perf_counter() - t0)
    best = {name: min(t) for name, t in times.items()} if args.repeat else {}
    med = {name: statistics.median(t) for name, t in times.items()} if args.repeat else {}
    out = {"dtype": str(dtype).replace("torch.", ""), "vertices": int(x.shape[0]), "edges": int(edges.shape[0]),
           "default_preconditioner": ts.velocity.isometric.DEFAULT_PRECONDITIONER, "rounds": args.repeat,
           "tikhonov": args.tikhonov if args.tikhonov is not None else ts.velocity.isometric.default_tikhonov(dtype),
           "rtol": ts.linalg.default_rtol(dtype),
           "seconds_best": best, "seconds_median": med,
           "ratio_over_curvature_best": {n: best[n] / best["curvature"] for n in best if n != "curvature"},
           "ratio_over_curvature_median": {n: med[n] / med["curvature"] for n in med if n != "curvature"},
           "cg_iterations": {n: int(o[1]["cg_iterations"]) for n, o in outs.items() if o[1] is not None},
           "cg_status": {n: o[1]["cg_status"] for n, o in outs.items() if o[1] is not None},
           "median_rel_velocity_error": {n: err(o[0]) for n, o in outs.items() if "next_step" not in n}}
    for n in ("isometric_next_step", "isometric_next_step_carried"):
        out["median_rel_velocity_error"][n] = float(((outs[n][0].double() - exact1).norm(dim=-1)
                                                     / exact1.norm(dim=-1)).median())
    if args.tracker:
        out["tracker"] = tracker_runs(field, x, topo, args.tracker_steps)
    return out


def tracker_runs(field, x, topo, steps: int):
    """The tracker with each warm start: CG iterations per solve (counted through ``pcg``), their mean, seconds
    and the mean vertex error over the bounding-box diagonal after ``steps`` steps of 1/40 revolution."""
    iso = ts.velocity.isometric
    its, pcg = [], iso.pcg

    def counting_pcg(*a, **k):
        res = pcg(*a, **k)
        its.append(res[1])
        return res

    diag = float((x.max(0).values - x.min(0).values).norm())
    exact = field.material_position(x, steps / 40.0)
    out = {}
    iso.pcg = counting_pcg
    try:
        for ws in ("carried", "previous", "none"):
            its.clear()
            tr = ts.SurfaceTracker(field, method="isometric", fairing_iterations=0, max_displacement=None,
                                   warm_start=ws, progress=False)
            t0 = time.perf_counter()
            with torch.no_grad():
                traj = tr(x, topo.faces, 0.0, steps / 40.0, steps)
            out[ws] = {"seconds": time.perf_counter() - t0, "cg_iterations": list(its),
                       "mean_cg_iterations": sum(its) / len(its),
                       "mean_error_over_diagonal": float((traj[-1] - exact).norm(dim=-1).mean()) / diag}
    finally:
        iso.pcg = pcg
    return out


if __name__ == "__main__":
    main()
