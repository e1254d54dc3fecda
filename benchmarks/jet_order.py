"""Jet order per method (issue 18): what ``jet(..., order=1 | 2)`` saves, and what it saves a tracker step.

Prints one JSON object:

- ``jet``: the cost of ``ts.jet(field, x, t, order=k)`` for k = 1, 2, 3, in µs per point (best of
  ``--repeat`` calls), for the flow-map field :func:`~torchsurf.fields.enright` (``"flow_map"`` backend;
  points: material images at ``--t`` of points on the initial sphere, on the zero set; also per point and
  RK4 step) and for two blob fields (``"blob"`` backend, zero-set points: ``scenes.dense_cluster``, 6
  blobs, and ``scenes.particle_block(1000)``, 1000 particles on the uniform-grid path), with
  whether each lower-order jet's entries equal the full jet's bit for bit.
- ``velocity``: one ``surface_velocity`` call per method on the Enright points, computing the method's own
  jet order (``jet_order``) against passing the full jet.
- ``tracker_step``: one RK4 tracker step (``t → t + dt``, the speed guard on; 10 fairing passes, the
  default, and none: each pass projects along the flow map) of ``method="normal"`` and ``"material"`` on a marching-cubes mesh of the Enright sphere carried
  to ``t`` by the flow map, before (every velocity evaluation computes the full jet, as before this change)
  and after (the order-1 jet), and whether the two steps give the same vertices bit for bit.

Every timing is the best of ``--repeat`` calls, the rounds of the variants it compares interleaved.

    python benchmarks/jet_order.py [--n 1000] [--t 0.75] [--dt 0.01] [--repeat 3] [--resolution 16] [--threads 1]
"""
from __future__ import annotations

import argparse
import contextlib
import json
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(__file__))
sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))
import torchsurf as ts  # noqa: E402
import torchsurf.velocity.estimator as estimator  # noqa: E402
from _machine import best_times, machine  # noqa: E402
from torchsurf.geometry.jet import ORDER_KEYS  # noqa: E402

F64 = torch.float64


@contextlib.contextmanager
def full_jet_everywhere():
    """Every method computes the order-3 jet, as before ``jet(order=)`` existed."""
    prop, rows = ts.SurfaceTracker.jet_order, estimator._rows_jet_order
    ts.SurfaceTracker.jet_order = property(lambda self: 3)
    estimator._rows_jet_order = lambda rows, solver: 3
    try:
        yield
    finally:
        ts.SurfaceTracker.jet_order, estimator._rows_jet_order = prop, rows


def jet_costs(field, x, t, repeat, steps=None):
    n = x.shape[0]
    full = ts.jet(field, x, t)
    sec = best_times({k: (lambda k=k: ts.jet(field, x, t, order=k)) for k in (1, 2, 3)}, repeat)
    out = {}
    for order in (1, 2, 3):
        row = dict(us_per_point=1e6 * sec[order] / n)
        if steps:
            row["us_per_point_and_step"] = 1e6 * sec[order] / (n * steps)
        if order < 3:
            low = ts.jet(field, x, t, order=order)
            row["entries_equal_full_jet"] = all(torch.equal(getattr(low, k), getattr(full, k))
                                                for k in ORDER_KEYS[order])
            row["speedup_vs_order_3"] = sec[3] / sec[order]
        out[str(order)] = row
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=1000)
    p.add_argument("--t", type=float, default=0.75, help="time of the Enright points (T/4 = 0.75)")
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--resolution", type=int, default=16, help="from_field resolution of the tracker's mesh "
                   "(the Enright experiment's: 28)")
    p.add_argument("--dt", type=float, default=0.01, help="the tracker step (the Enright experiment's: 0.01)")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--methods", default="normal,material,total,curvature")
    a = p.parse_args()
    torch.set_num_threads(a.threads)

    field = ts.fields.enright()
    g = torch.Generator().manual_seed(0)
    d = torch.randn(a.n, 3, generator=g, dtype=F64)
    X0 = field.initial.center + field.initial.radius * d / d.norm(dim=-1, keepdim=True)
    t = torch.tensor(a.t, dtype=F64)
    x = field.material_position(X0, t)
    steps = int(field.steps(t))
    out = dict(machine=machine(), n=a.n, t=a.t, rk4_steps=steps, jet={}, velocity={}, tracker_step={})
    out["jet"]["enright_flow_map"] = jet_costs(field, x, t, a.repeat, steps)

    for name, blobs, scale in (("dense_cluster_blob", ts.scenes.dense_cluster(3), 0.5),  # 6 blobs
                               ("particle_block_blob", ts.scenes.particle_block(1000), 0.3)):  # 1000: the grid
        xb = ts.project(blobs, scale * torch.randn(a.n, 3, generator=torch.Generator().manual_seed(1), dtype=F64), 0.0)
        out["jet"][name] = jet_costs(blobs, xb, torch.tensor(0.0, dtype=F64), a.repeat)

    for m in a.methods.split(","):
        sec = best_times(dict(own=lambda: ts.surface_velocity(field, x, t, method=m),
                              full=lambda: ts.surface_velocity(field, x, t, method=m, jet=ts.jet(field, x, t))),
                         a.repeat)
        same = torch.equal(ts.surface_velocity(field, x, t, method=m),
                           ts.surface_velocity(field, x, t, method=m, jet=ts.jet(field, x, t)))
        out["velocity"][m] = dict(jet_order=ts.velocity.jet_order(m), seconds_own_order=sec["own"],
                                  seconds_full_jet=sec["full"], speedup=sec["full"] / sec["own"], bit_identical=same)

    # The tracker's mesh: marching cubes of the sphere at t = 0 (the Enright experiment's box), carried to
    # t_start by the flow map (on the zero set to the RK4 error), then one step of the experiment's dt.
    c = field.initial.center.to(F64)
    r = field.initial.radius + 0.01
    v0, f0 = ts.from_field(field, 0.0, resolution=a.resolution, bounds=torch.stack([c - r, c + r]))
    t_start, dt = a.t, a.dt
    v0 = field.material_position(v0, t_start)
    out["tracker_step"].update(vertices=int(v0.shape[0]), t_start=t_start, dt=dt,
                               rk4_steps_at_start=int(field.steps(torch.tensor(t_start, dtype=F64))))
    for fairing in (10, 0):
        for m in ("normal", "material"):
            tracker = ts.SurfaceTracker(field, method=m, fairing_iterations=fairing, check_surface=None)

            def step():
                with torch.no_grad():
                    return tracker.track(v0, f0, t_start, t_start + dt, 1).vertices

            def before():
                with full_jet_everywhere():
                    return step()

            sec = best_times(dict(before=before, after=step), a.repeat)
            out["tracker_step"][f"{m}, fairing_iterations={fairing}"] = dict(
                jet_order=tracker.jet_order, seconds_full_jet=sec["before"], seconds_own_order=sec["after"],
                speedup=sec["before"] / sec["after"], bit_identical=torch.equal(before(), step()))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
