# FlowMapField: (a) the field's own error against a 4x finer RK4 integration at zero-set points, (b) jet
# cost per point of the "flow_map" backend vs the generic "autodiff" backend (2D and 3D), (c) one
# SurfaceTracker(method="normal") step on ~141 vertices of the 2D single vortex with each backend, (d)
# "layout": the order-1 derivatives (value_and_grad: projection, remesh; the order-1 jet: eq 4, edge rows)
# the order-2 jet (the remesher's curvature targets, Total Velocity) and the order-3 jet (the curvature rows)
# on the Enright field at T/2 with the channels-first RK4 against the batched (N, D, ...) one, same process, (e) "memo": the order-1 jet with FlowMapField(memo=True)
# holding every point asked for, none of them, and without a memo.
# Prints one JSON object. Usage: python benchmarks/flow_map.py [--quick] [--threads N]
from __future__ import annotations

import argparse
import inspect
import json
import math
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torchsurf as ts  # noqa: E402
from torchsurf.geometry.jet import JET_BACKENDS  # noqa: E402
from torchsurf.geometry.flow_map_jet import flow_map_derivatives  # noqa: E402
from _machine import machine  # noqa: E402

F64 = torch.float64


def sphere_points(field, n, seed=0):
    g = torch.Generator().manual_seed(seed)
    d = torch.randn(n, field.dim, generator=g, dtype=F64)
    return field.initial.center + field.initial.radius * d / d.norm(dim=-1, keepdim=True)


def field_error(make, times, max_steps, n):
    # Zero-set points at t: material images of points on the initial sphere, by a 16x finer forward flow.
    # The error of the field with step h is |f_h - f_{h/4}| / |grad f_{h/4}| (a length) at those points.
    ref = make(max_step=min(max_steps) / 16)
    X0 = sphere_points(ref, n)
    diameter = 2 * ref.initial.radius
    rows = []
    for t in times:
        x = ref.material_position(X0, t)
        for h in max_steps:
            fine = make(max_step=h / 4)
            a, b = make(max_step=h)(x, t), fine(x, t)
            g = ts.jet(fine, x, t).grad_norm
            e = (a - b).abs() / g
            rows.append(dict(t=t, max_step=h, steps=make(max_step=h).steps(torch.tensor(t, dtype=F64)),
                             max_abs=float(e.max()), rms_abs=float(e.pow(2).mean().sqrt()),
                             max_rel_diameter=float(e.max() / diameter),
                             ref_residual=float((b.abs() / g).max())))
    return rows


def best_time(fn, repeat):
    fn()
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return best


def jet_cost(make, t, substeps, n_fast, n_generic, repeat):
    field = make(substeps=substeps)
    tt = torch.tensor(t, dtype=F64)
    out = dict(t=t, substeps=substeps)
    arms = (("flow_map", n_fast, JET_BACKENDS["flow_map"]), ("flow_map_small", n_generic, JET_BACKENDS["flow_map"]),
            ("autodiff", n_generic, JET_BACKENDS["autodiff"]),
            # order 1 (f, grad, f_t: eq 4 and the projection) and f alone, on the n_fast points
            ("order1", n_fast, lambda fl, x, t: flow_map_derivatives(fl, x, t, order=1)),
            ("value_only", n_fast, lambda fl, x, t: fl(x, t)))
    for name, n, backend in arms:
        x = 0.25 + 0.5 * torch.rand(n, field.dim, generator=torch.Generator().manual_seed(1), dtype=F64)
        with torch.no_grad():
            sec = best_time(lambda: backend(field, x, tt), repeat if name != "autodiff" else 1)
        out[name] = dict(points=n, seconds=sec, us_per_point=1e6 * sec / n)
    out["speedup_same_points"] = out["autodiff"]["us_per_point"] / out["flow_map_small"]["us_per_point"]
    return out


class PlainField(torch.nn.Module):
    # The same field seen only through f(x, t): no jet backend, no value_and_grad, as before this branch
    # (jets and projection gradients by torch.func through the integrator).
    def __init__(self, field):
        super().__init__()
        self.field, self.dim = field, field.dim

    def forward(self, x, t):
        return self.field(x, t)


def tracker_step(substeps, resolution, t0, dt):
    field = ts.fields.single_vortex(substeps=substeps)
    v, e = ts.from_field(field, t0, resolution=resolution, bounds=torch.stack(field.bounds(t0)))
    out = dict(vertices=int(v.shape[0]), substeps=substeps, t0=t0, dt=dt, integrator="rk4", method="normal")
    trajs = {}
    arms = (("before_plain_field", PlainField(field), "auto"),
            ("autodiff_jet_fast_projection", field, "autodiff"),
            ("after", field, "auto"))
    for name, fld, backend in arms:
        tracker = ts.SurfaceTracker(fld, method="normal", integrator="rk4", progress=False, backend=backend)
        t_start = time.perf_counter()
        trajs[name] = tracker(v, e, t0, t0 + dt, steps=1)
        out[name + "_seconds"] = time.perf_counter() - t_start
    out["speedup"] = out["before_plain_field_seconds"] / out["after_seconds"]
    out["max_vertex_difference"] = float((trajs["before_plain_field"][-1] - trajs["after"][-1]).abs().max())
    return out


def without_channels_first(field):
    # The same field with its velocity jet seen only through (N, D) inputs: the batched (N, D, D) RK4.
    integration = field.integration

    def plain(t):
        vel, jet, *rest = integration(t)
        return (vel, lambda y, s, order: jet(y, s, order), *rest)

    field.integration = plain
    return field


def layout(n, t, repeat):
    tt = torch.tensor(t, dtype=F64)
    x = 0.2 + 0.4 * torch.rand(n, 3, generator=torch.Generator().manual_seed(2), dtype=F64)
    fields = {"channels_first": ts.fields.enright(), "batched": without_channels_first(ts.fields.enright())}
    out = dict(points=n, t=t, steps=fields["batched"].steps(tt), repeat=repeat)
    calls = {"value_and_grad": lambda fl: fl.value_and_grad(x, tt),
             "order1_jet": lambda fl: flow_map_derivatives(fl, x, tt, order=1),
             "order2_jet": lambda fl: flow_map_derivatives(fl, x, tt, order=2),
             "order3_jet": lambda fl: flow_map_derivatives(fl, x, tt, order=3)}
    # the two arms alternate, call by call, so that a change of the machine's speed hits both (timings on
    # the shared 2-core machine move by 20 % between runs)
    times = {(a, k): [] for a in fields for k in calls}
    with torch.no_grad():
        for _ in range(repeat + 1):
            for k, call in calls.items():
                for a, fl in fields.items():
                    t0 = time.perf_counter()
                    call(fl)
                    times[a, k].append(time.perf_counter() - t0)
        vals = {a: {f"order{o}_{k}": v for o in (1, 2, 3) for k, v in flow_map_derivatives(fl, x, tt, order=o).items()}
                for a, fl in fields.items()}
    for (a, k), ts_ in times.items():
        out[f"{a}_{k}_seconds"] = min(ts_[1:])  # the first call of each warms up
    for k in calls:
        out[k + "_speedup"] = out[f"batched_{k}_seconds"] / out[f"channels_first_{k}_seconds"]
        ratios = sorted(b / c for b, c in zip(times["batched", k][1:], times["channels_first", k][1:]))
        out[k + "_speedup_median_pair"] = ratios[len(ratios) // 2]
    out["bitwise_equal"] = all(torch.equal(vals["batched"][k], vals["channels_first"][k]) for k in vals["batched"])
    return out


def memo(n, t, repeat):
    """The order-1 jet with time derivatives (eq 4, the estimators) at ``n`` Enright points at ``t``: no memo,
    a memo that holds every point (stored by ``value_and_grad``, as the tracker's zero-gradient check does),
    and a memo that holds none of them (its cost on a miss: the lookup and the stored copies)."""
    tt = torch.tensor(t, dtype=F64)
    gen = torch.Generator().manual_seed(3)
    x = 0.2 + 0.4 * torch.rand(n, 3, generator=gen, dtype=F64)
    plain, stored, missing = ts.fields.enright(), ts.fields.enright(memo=True), ts.fields.enright(memo=True)
    out = dict(points=n, t=t, steps=plain.steps(tt), repeat=repeat)
    times = {k: [] for k in ("plain", "hit", "miss")}
    with torch.no_grad():
        stored.value_and_grad(x, tt)
        for _ in range(repeat + 1):  # the arms alternate, call by call
            fresh = 0.2 + 0.4 * torch.rand(n, 3, generator=gen, dtype=F64)
            missing.value_and_grad(fresh, tt)  # the memo holds points, none of them the ones asked for
            other = 0.2 + 0.4 * torch.rand(n, 3, generator=gen, dtype=F64)  # new points every time
            y = x + 0.0 * fresh  # the same bits, a new tensor
            for k, call in (("plain", lambda: flow_map_derivatives(plain, x, tt, order=1)),
                            ("hit", lambda: flow_map_derivatives(stored, y, tt, order=1)),
                            ("miss", lambda: flow_map_derivatives(missing, other, tt, order=1))):
                t0 = time.perf_counter()
                call()
                times[k].append(time.perf_counter() - t0)
        ref, got = flow_map_derivatives(plain, x, tt, order=1), flow_map_derivatives(stored, x, tt, order=1)
    for k, v in times.items():
        out[f"{k}_seconds"] = min(v[1:])  # the first call of each warms up
    out["hit_speedup"] = out["plain_seconds"] / out["hit_seconds"]
    out["miss_overhead"] = out["miss_seconds"] / out["plain_seconds"]
    out["bitwise_equal"] = all(torch.equal(ref[k], got[k]) for k in ref)
    return out


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--quick", action="store_true")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--parts", default="error,jet,tracker,layout,memo",
                   help="comma-separated subset of error,jet,tracker,layout,memo")
    a = p.parse_args()
    parts = set(a.parts.split(","))
    torch.set_num_threads(a.threads)
    n = 50 if a.quick else 400
    default = inspect.signature(ts.FlowMapField).parameters["max_step"].default
    res = dict(machine=machine(), default_max_step=default)
    if "error" in parts:
        steps = [default] if a.quick else [2 * default, default, default / 2]
        res["field_error_enright"] = field_error(ts.fields.enright, [1.5] if a.quick else [0.75, 1.5, 3.0], steps, n)
        res["field_error_single_vortex_T8"] = field_error(ts.fields.single_vortex, [4.0] if a.quick else [2.0, 4.0, 8.0],
                                                          steps, n)
    if "jet" in parts:
        n_fast, n_generic = (141, 10) if a.quick else (1000, 20)
        res["jet_cost"] = {
            "2d_single_vortex": jet_cost(ts.fields.single_vortex, 1.0, 24, n_fast, n_generic, a.repeat),
            "3d_enright": jet_cost(ts.fields.enright, 0.75, 24, n_fast, n_generic, a.repeat),
        }
    if "tracker" in parts:
        res["tracker_step"] = tracker_step(24, 120, 0.0, 0.05)  # 140 vertices on the initial disc
    if "layout" in parts:  # the Enright mesh at T/2: 12,500 vertices with uniform targets, 24,000 with chord targets
        sizes = (141, 2000) if a.quick else (141, 2000, 12500, 24000)
        res["layout"] = [layout(m, 1.5, a.repeat) for m in sizes]
    if "memo" in parts:  # FlowMapField(memo=True) at the Enright mesh's sizes
        res["memo"] = [memo(m, 1.5, a.repeat) for m in ((2000,) if a.quick else (2000, 24000))]
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
