"""SurfaceTracker: vertex error per method, speed-guard/loss counters, mesh quality, and time/peak memory per step.

Prints one JSON object.

- ``accuracy``: vertex error |x(T) − x*(T)| against ``RigidMotion.material_position`` (mean/max, absolute and
  relative to the start mesh's bounding-box diagonal), for a rigid translation (the asymmetric
  ``torchsurf.testing.blob_cluster`` moved one unit) and the paper's rotation scene (Fig 4: three blobs on a
  circle about the origin, rotating about the viewing axis at one turn per unit time; after a quarter and
  after a whole turn), per method, with 0 and 10 fairing passes; with
  the speed guard's fallback count, vertices lost where ∇f = 0, min triangle angle before/after and the
  number of inverted faces (face normal against −∇f) at the end.
- ``step``: wall time and peak RSS (``resource.getrusage``, each configuration in its own subprocess, so the
  peak belongs to it) of one RK4 tracker step on a ~10k-vertex mesh of the rotation scene
  (``from_field`` resolution 80), ``method="curvature"``, with 10 and with 0 fairing passes, without and with
  autograd (gradient of the step w.r.t. the angular velocity, backward included).
- ``guard``: the speed guard on (``max_displacement=4``) and off, per method (total, curvature,
  isometric; no fairing, RK4), on the 2D rotating ``blob_cluster(2)`` (one turn per unit time,
  ``from_field`` resolution 40, 40 steps per turn, one turn) and on the 3D scene where Total Velocity blows
  up (``random_rigid_motion(blob_cluster(), 0)``, resolution 8, t = 0 → 0.2 in 2 steps): replacements,
  vertices lost where ∇f = 0, largest and median vertex error. This is what ``SurfaceTracker``'s
  ``max_displacement="auto"`` default rests on. ``--guard-only`` runs only this part (about 10 s).

    python benchmarks/tracker.py [--quick] [--resolution 80] [--guard-only]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import resource
import subprocess
import sys
import time

import torch

sys.path.insert(0, os.path.dirname(__file__))
import torchsurf as ts  # noqa: E402
from _machine import machine  # noqa: E402
from torchsurf.fairing import laplacian_fairing  # noqa: E402
from torchsurf.mesh import field_value_and_grad, from_field, min_triangle_angle  # noqa: E402
from torchsurf.testing import blob_cluster, random_rigid_motion  # noqa: E402

F64 = torch.float64


def rotation_scene(resolution: int, omega=None):
    ang = torch.tensor([0.0, 2 * math.pi / 3, 4 * math.pi / 3], dtype=F64)
    c = torch.stack([0.35 * ang.cos(), 0.35 * ang.sin(), torch.zeros(3, dtype=F64)], 1)
    w = omega if omega is not None else torch.tensor([0.0, 0.0, 2 * math.pi], dtype=F64)
    field = ts.RigidMotion(ts.BlobField(c, radii=1.0), w)
    v, f = from_field(field, 0.0, resolution=resolution)
    return field, v, f


def translation_scene(resolution: int):
    u = torch.tensor([0.6, -0.48, 0.64], dtype=F64)
    field = ts.RigidMotion(blob_cluster(), torch.zeros(3, dtype=F64), linear_velocity=u)
    v, f = from_field(field, 0.0, resolution=resolution)
    return field, v, f


def inverted_faces(field, x, faces, t) -> int:
    p = x[faces]
    nf = torch.linalg.cross(p[:, 1] - p[:, 0], p[:, 2] - p[:, 0], dim=-1)
    _, g = field_value_and_grad(field, p.mean(1), torch.as_tensor(t, dtype=x.dtype))
    return int(((nf * g).sum(1) > 0).sum())  # outward face normal along +∇f (which points inside): inverted


def accuracy(quick: bool) -> list:
    res = 10 if quick else 16
    rows = []
    n = 24 if quick else 48  # steps per unit time (one turn of the rotation scene)
    scenes = [("translation", translation_scene, 1.0, n // 3, False),
              ("rotation", rotation_scene, 0.25, n // 4, True),  # a quarter turn: material ≠ start position
              ("rotation", rotation_scene, 1.0, n, True)]  # a whole turn: ideal = start position (Fig 4)
    for name, make, t1, steps, smooth in scenes:
        field, v, f = make(res)
        if smooth:  # the marching-cubes mesh has slivers (min angle < 0.1 deg): even it out first
            v = laplacian_fairing(v, f, field, 0.0, iterations=10)
        diag = float((v.max(0).values - v.min(0).values).norm())
        exact = field.material_position(v, t1)
        for method in ("normal", "total", "curvature"):
            for fair in (0, 10):
                tracker = ts.SurfaceTracker(field, method=method, fairing_iterations=fair, integrator="rk4", progress=False)
                t0 = time.perf_counter()
                with torch.no_grad():
                    x = tracker(v, f, 0.0, t1, steps)[-1]
                el = time.perf_counter() - t0
                e = (x - exact).norm(dim=1)
                rows.append({"scene": name, "method": method, "fairing": fair, "vertices": int(v.shape[0]),
                             "steps": steps, "t1": t1, "resolution": res,
                             "err_mean": float(e.mean()), "err_max": float(e.max()),
                             "err_mean_rel": float(e.mean()) / diag, "err_max_rel": float(e.max()) / diag,
                             "fallback_total": int(tracker.info["fallback"].sum()),
                             "zero_gradient_end": int(tracker.info["zero_gradient"][-1]),
                             "min_angle_deg_before": math.degrees(float(min_triangle_angle(v, f))),
                             "min_angle_deg_after": math.degrees(float(min_triangle_angle(x, f))),
                             "inverted_faces_after": inverted_faces(field, x, f, t1),
                             "max_abs_f_after": float(field(x, t1).abs().max()), "seconds": el})
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return rows


def speed_guard() -> list:
    """The speed guard on and off per method on the two scenes of the module docstring."""
    import warnings
    rows = []
    f2 = ts.RigidMotion(blob_cluster(2), torch.tensor(2 * math.pi, dtype=F64))
    v2, s2 = from_field(f2, 0.0, resolution=40)
    f3 = random_rigid_motion(blob_cluster(), 0)
    v3, s3 = from_field(f3, 0.0, resolution=8)
    for name, field, v, f, t1, steps in (("rotation2d_40_per_turn", f2, v2, s2, 1.0, 40),
                                         ("blowup3d_dt0.1", f3, v3, s3, 0.2, 2)):
        exact = field.material_position(v, t1)
        for method in ("total", "curvature", "isometric"):
            for md in (None, 4.0):
                tr = ts.SurfaceTracker(field, method=method, fairing_iterations=0, integrator="rk4", progress=False,
                                       max_displacement=md)
                with warnings.catch_warnings(), torch.no_grad():
                    warnings.simplefilter("ignore")
                    x = tr(v, f, 0.0, t1, steps)[-1]
                e = (x - exact).norm(dim=1)
                rows.append({"scene": name, "vertices": int(v.shape[0]), "steps": steps, "method": method,
                             "max_displacement": md, "replaced": int(tr.info["fallback"].sum()),
                             "lost_zero_gradient": int(tr.info["zero_gradient"][-1]),
                             "err_max": float(e.max()), "err_median": float(e.median())})
                print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
    return rows


def one_step(resolution: int, fairing: int, grad: bool) -> dict:
    """Run in a subprocess: one RK4 step (after building the mesh), its wall time and the process's peak RSS."""
    w = torch.tensor([0.0, 0.0, 2 * math.pi], dtype=F64, requires_grad=grad)
    field, v, f = rotation_scene(resolution, w)
    topo = ts.MeshTopology(f, vertices=v)
    rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    tracker = ts.SurfaceTracker(field, method="curvature", fairing_iterations=fairing, integrator="rk4", progress=False)
    t0 = time.perf_counter()
    with torch.set_grad_enabled(grad):
        x = tracker(v, topo, 0.0, 1.0 / 48, 1)[-1]
        if grad:
            (gw,) = torch.autograd.grad(x.square().sum(), w)
    el = time.perf_counter() - t0
    rss1 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return {"vertices": int(v.shape[0]), "resolution": resolution, "fairing": fairing, "autograd": grad,
            "seconds": el, "peak_rss_mib": rss1 / 1024, "rss_before_step_mib": rss0 / 1024,
            "peak_increase_mib": (rss1 - rss0) / 1024,
            "min_angle_deg_before": math.degrees(float(min_triangle_angle(v, f))),
            "min_angle_deg_after": math.degrees(float(min_triangle_angle(x.detach(), f))),
            "fallback": int(tracker.info["fallback"].sum()), "zero_gradient": int(tracker.info["zero_gradient"].sum())}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--quick", action="store_true", help="coarser meshes, fewer steps")
    ap.add_argument("--resolution", type=int, default=80, help="from_field resolution of the step benchmark")
    ap.add_argument("--no-grad-step", action="store_true", help="skip the autograd step configurations")
    ap.add_argument("--no-step", action="store_true", help="skip the ~10k-vertex step benchmark")
    ap.add_argument("--guard-only", action="store_true", help="only the speed-guard comparison")
    ap.add_argument("--_step", nargs=3, type=int, help=argparse.SUPPRESS)
    args = ap.parse_args()
    if args._step:
        print(json.dumps(one_step(*args._step[:2], bool(args._step[2]))))
        return
    if args.guard_only:
        print(json.dumps({"machine": machine(), "guard": speed_guard()}, indent=1))
        return
    out = {"machine": machine(), "accuracy": accuracy(args.quick), "guard": speed_guard(), "step": []}
    res = 30 if args.quick else args.resolution
    for grad in (() if args.no_step else (0,) if args.no_grad_step else (0, 1)):
        for fair in (10, 0):
            r = subprocess.run([sys.executable, __file__, "--_step", str(res), str(fair), str(grad)],
                               capture_output=True, text=True, check=True)
            out["step"].append(json.loads(r.stdout.strip().splitlines()[-1]))
            print(json.dumps(out["step"][-1]), file=sys.stderr, flush=True)
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
