"""How much the remesher's attribute interpolation costs the material position ``X`` (issue 18, Enright test).

Prints one JSON object. The start mesh is set up like ``experiments/enright.py``: ``ts.from_field`` of
``ts.fields.enright()`` at ``t = 0`` on the sphere's box padded by 0.01 (``--resolution`` cells per axis,
default 12: ~520 vertices), eq-11 projection, one ``remesh(relax="all", iterations=2)`` to the start mesh's
mean edge ``L``. Every vertex carries ``X`` (its start position) as an attribute; the material error at
``t`` is ``|x − Φ(X; 0 → t)|`` (``field.material_position``), reported as rms and max divided by the
sphere's diameter 0.3, after ``--steps`` steps (default 12) from 0 to ``--t1`` (default 0.45) with a
remesh after every step (target ``L``, ``iterations=2``; the experiment's ``relax="touched"`` unless the
variant says otherwise).

- ``exact_flow``: the vertices are moved by the exact flow, ``x ← Φ(Φ⁻¹(x; t_k); t_{k+1})``
  (``field.back_to_start`` then ``material_position``), so every bit of material error above the
  ``none`` row comes from the remesher. Rows: ``none`` (no remesh), the default remesh, one operation at
  a time (``only_split``: ``lo → 0``, no flips, no relaxation; ``only_collapse``: ``hi → ∞``, no flips, no
  relaxation; ``only_flip``; ``only_relax``: ``relax="all"``, nothing else) and the attribute options
  (``collapse="half_edge"`` / ``"half_edge_first"``, ``split_attributes="projected"``,
  ``interpolation="gradient"``, ``relax``,
  ``relax_weight``, ``surface_attributes={"X": 0.0}``: ``X`` projected back onto the start sphere, ``adaptive``,
  ``material="X"`` with ``material_stretch`` 1-4: the material guard of collapses and flips; ``_exempt15`` /
  ``_exempt20``: with ``material_exempt_angle``; ``_jacobian``: ``interpolation="jacobian"`` with the exact
  ``J = ∂X/∂x`` of the flow map at every step).
  Besides the
  error: its component along the surface normal at ``x`` (``normal_rms``), how far ``X`` left the start
  sphere (``X_off_sphere_rms``, ``| |X − c| − r |``), the smallest triangle angle over all steps, the
  vertex count at the end, the enclosed volume's change against the start mesh and the operation counts.
  ``--steps 40 --t1 1.5`` runs to T/2, ``--steps 80 --t1 3.0`` to T; with a step count divisible by 4 each
  row also has ``quarters``: errors, volume change, vertices and the min angle (so far, over the quarter
  just ended, and in the mesh then) at 1/4, 1/2, 3/4 of the span; ``min_angle_deg_last_quarter`` and
  ``min_angle_deg_end`` are the last quarter's and the final mesh's.
- ``tracker`` (``--tracker``): the measurement of the issue, ``SurfaceTracker(method="material")``
  without remeshing, with the default remesher and with ``collapse="half_edge_first",
  interpolation="gradient"`` (``--tracker-rows`` picks others; a ``_jacobian`` row advances ``J`` in the
  tracker, ``material_jacobian="J"``);
  about 20-25 s per row on a 2-core machine at resolution 12.

    python benchmarks/remesh_attributes.py [--resolution 12] [--steps 12] [--t1 0.45] [--tracker [--tracker-rows NAME ...]]
        [--all | --only NAME ...]

Without ``--all`` / ``--only`` only the rows of ``DEFAULT_ROWS`` run (about 2 minutes on a 2-core machine).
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
from torchsurf.geometry.flow_map_jet import flow_map_variations  # noqa: E402
from torchsurf.mesh.projection import field_value_and_grad  # noqa: E402
from torchsurf.mesh.remesh import _signed_volume  # noqa: E402

F64 = torch.float64
DIAMETER = 0.3
#: lo → 0 and hi → ∞ switch splits and collapses off; relax_weight 0 switches relaxation off
_OFF = dict(lo=1e-9, hi=1e9, flip=None, relax_weight=0.0)
BASE = dict(iterations=2, relax="touched")
VARIANTS = {
    "none": None,
    "default": BASE,
    "default_relax_all": {**BASE, "relax": "all"},
    "only_split": {**BASE, **_OFF, "hi": 4.0 / 3.0},
    "only_split_projected": {**BASE, **_OFF, "hi": 4.0 / 3.0, "split_attributes": "projected"},
    "only_collapse": {**BASE, **_OFF, "lo": 0.8},
    "only_collapse_half_edge": {**BASE, **_OFF, "lo": 0.8, "collapse": "half_edge"},
    "only_flip": {**BASE, **_OFF, "flip": "delaunay"},
    "only_relax": {**BASE, **_OFF, "relax_weight": 0.5, "relax": "all"},
    "half_edge": {**BASE, "collapse": "half_edge"},
    "projected": {**BASE, "split_attributes": "projected"},
    "half_edge_projected": {**BASE, "collapse": "half_edge", "split_attributes": "projected"},
    "half_edge_no_relax": {**BASE, "collapse": "half_edge", "relax_weight": 0.0},
    "half_edge_relax_0.25": {**BASE, "collapse": "half_edge", "relax_weight": 0.25},
    "only_split_gradient": {**BASE, **_OFF, "hi": 4.0 / 3.0, "interpolation": "gradient"},
    "only_relax_gradient": {**BASE, **_OFF, "relax_weight": 0.5, "relax": "all", "interpolation": "gradient"},
    "gradient": {**BASE, "interpolation": "gradient"},
    "half_edge_gradient": {**BASE, "collapse": "half_edge", "interpolation": "gradient"},
    "half_edge_gradient_relax_0.25": {**BASE, "collapse": "half_edge", "interpolation": "gradient", "relax_weight": 0.25},
    "half_edge_gradient_relax_all": {**BASE, "collapse": "half_edge", "interpolation": "gradient", "relax": "all"},
    "half_edge_first": {**BASE, "collapse": "half_edge_first"},
    "half_edge_first_gradient": {**BASE, "collapse": "half_edge_first", "interpolation": "gradient"},
    # X kept on the start sphere (surface_attributes), with and without relaxation / adaptive targets
    "surface": {**BASE, "surface_attributes": {"X": 0.0}},
    "surface_sliver25": {**BASE, "sliver_angle": 25.0, "surface_attributes": {"X": 0.0}},
    "half_edge_no_relax_surface": {**BASE, "collapse": "half_edge", "relax_weight": 0.0, "surface_attributes": {"X": 0.0}},
    "half_edge_no_relax_surface_vol1e-4": {**BASE, "collapse": "half_edge", "relax_weight": 0.0, "max_volume_change": 1e-4,
                                           "surface_attributes": {"X": 0.0}},
    "half_edge_no_relax_surface_vol1e-5": {**BASE, "collapse": "half_edge", "relax_weight": 0.0, "max_volume_change": 1e-5,
                                           "surface_attributes": {"X": 0.0}},
    "surface_vol1e-5": {**BASE, "max_volume_change": 1e-5, "surface_attributes": {"X": 0.0}},
    "half_edge_poor_surface": {**BASE, "collapse": "half_edge", "relax": "poor", "surface_attributes": {"X": 0.0}},
    "half_edge_no_relax_surface_it4": {**BASE, "collapse": "half_edge", "relax_weight": 0.0, "iterations": 4,
                                       "surface_attributes": {"X": 0.0}},
    "half_edge_first_no_relax_surface": {**BASE, "collapse": "half_edge_first", "relax_weight": 0.0,
                                         "surface_attributes": {"X": 0.0}},
    # the material guard: collapses and flips may not join points further apart in X than K · hi · L
    **{f"half_edge_no_relax_surface_material{k:g}": {**BASE, "collapse": "half_edge", "relax_weight": 0.0,
                                                     "surface_attributes": {"X": 0.0}, "material": "X",
                                                     "material_stretch": float(k)} for k in (1, 2, 3, 4)},
    **{f"half_edge_no_relax_surface_material{k:g}_exempt{a:g}": {
        **BASE, "collapse": "half_edge", "relax_weight": 0.0, "surface_attributes": {"X": 0.0}, "material": "X",
        "material_stretch": float(k), "material_exempt_angle": float(a)} for k in (2, 3) for a in (15, 20)},
    # X from its Jacobian J = ∂X/∂x (interpolation="jacobian"): exact J here (autograd through the flow map,
    # every step), the tracker rows advance it (SurfaceTracker(material_jacobian="J"))
    **{f"{base}_jacobian": {**opts, "interpolation": "jacobian", "jacobians": {"X": "J"}}
       for base, opts in (("half_edge_no_relax_surface", {**BASE, "collapse": "half_edge", "relax_weight": 0.0,
                                                          "surface_attributes": {"X": 0.0}}),
                          ("half_edge_no_relax_surface_material2_exempt20", {
                              **BASE, "collapse": "half_edge", "relax_weight": 0.0, "surface_attributes": {"X": 0.0},
                              "material": "X", "material_stretch": 2.0, "material_exempt_angle": 20.0}))},
    "half_edge_no_relax_gradient": {**BASE, "collapse": "half_edge", "relax_weight": 0.0, "interpolation": "gradient"},
    "adaptive": {**BASE, "adaptive": True},
    "half_edge_no_relax_adaptive": {**BASE, "collapse": "half_edge", "relax_weight": 0.0, "adaptive": True},
    "half_edge_no_relax_adaptive_surface": {**BASE, "collapse": "half_edge", "relax_weight": 0.0, "adaptive": True,
                                            "surface_attributes": {"X": 0.0}},
}

#: rows run without --all / --only (about 2 minutes on a 2-core machine)
DEFAULT_ROWS = ("none", "default", "only_split", "only_collapse", "only_flip", "only_relax",
                "half_edge_first_gradient")


def start_mesh(field, resolution):
    c = torch.tensor([0.35, 0.35, 0.35], dtype=F64)
    box = torch.stack([c - 0.16, c + 0.16])
    v, f = ts.from_field(field, 0.0, resolution=resolution, bounds=box, project_iterations=5, dtype=F64)
    e = ts.MeshTopology(f, num_vertices=v.shape[0]).edges
    L = float((v[e[:, 0]] - v[e[:, 1]]).norm(dim=-1).mean())
    out = ts.mesh.remesh(v, f, field, 0.0, target_length=L, iterations=2, relax="all")
    return out.vertices, out.faces, L


def errors(field, x, X, t):
    with torch.no_grad():
        d = x - field.material_position(X, t)
        err = d.norm(dim=-1)
        g = field_value_and_grad(field, x, torch.as_tensor(t, dtype=x.dtype))[1]
        nrm = (d * g).sum(-1) / g.norm(dim=-1).clamp_min(1e-300)
        off = ((X - field.initial.center).norm(dim=-1) - field.initial.radius).abs()
    rms = lambda a: float(a.pow(2).mean().sqrt()) / DIAMETER  # noqa: E731
    return {"rms": rms(err), "max": float(err.max()) / DIAMETER, "normal_rms": rms(nrm), "X_off_sphere_rms": rms(off)}


def exact_jacobian(field, x, t):
    """``∂Φ⁻¹(x; t → 0)/∂x`` ``(V, 3, 3)``: the variational equations along the field's own RK4 steps (what its
    ``"flow_map"`` jet carries, :func:`torchsurf.geometry.flow_map_jet.flow_map_variations`)."""
    _, flow_jet, s_t, s_0, steps = field.integration(torch.as_tensor(t, dtype=x.dtype, device=x.device))
    return flow_map_variations(flow_jet, x, s_t, s_0, steps, 1)[1]


def uses_jacobian(opts):
    return opts is not None and opts.get("interpolation") == "jacobian"


def exact_flow(field, v0, f0, L, opts, steps, t1):
    x, f, X = v0.clone(), f0, v0.clone()
    ops = {"splits": 0, "collapses": 0, "flips": 0}
    amin = amin_q = math.inf
    vol0 = float(_signed_volume(v0, f0, v0.mean(0)))
    quarters = []
    t0 = time.perf_counter()
    with torch.no_grad():
        for k in range(steps):
            ta, tb = t1 * k / steps, t1 * (k + 1) / steps
            x = field.material_position(field.back_to_start(x, ta), tb)
            if opts is not None:
                attrs = {"X": X, "J": exact_jacobian(field, x, tb)} if uses_jacobian(opts) else {"X": X}
                r = ts.mesh.remesh(x, f, field, tb, attributes=attrs, target_length=L, **opts)
                x, f, X = r.vertices, r.faces, r.attributes["X"]
                for key in ops:
                    ops[key] += r.info[key]
            ang = math.degrees(float(ts.mesh.min_triangle_angle(x, f)))
            amin, amin_q = min(amin, ang), min(amin_q, ang)
            if steps % 4 == 0 and (k + 1) % (steps // 4) == 0 and k + 1 < steps:  # T/4, T/2, 3T/4 of the span
                q = errors(field, x, X, tb)
                quarters.append(dict(t=tb, rms=q["rms"], max=q["max"], min_angle_deg_so_far=amin,
                                     min_angle_deg_this_quarter=amin_q, min_angle_deg_now=ang,
                                     volume_change=(float(_signed_volume(x, f, v0.mean(0))) - vol0) / vol0,
                                     vertices=int(x.shape[0])))
                amin_q = math.inf
    out = errors(field, x, X, t1)
    out.update(min_angle_deg=amin, min_angle_deg_last_quarter=amin_q if quarters else None,
               min_angle_deg_end=math.degrees(float(ts.mesh.min_triangle_angle(x, f))) if x.shape[0] else None,
               vertices=int(x.shape[0]), seconds=time.perf_counter() - t0,
               volume_change=(float(_signed_volume(x, f, v0.mean(0))) - vol0) / vol0, **ops)
    if quarters:
        out["quarters"] = quarters
    return out


def tracker_run(field, v0, f0, L, opts, steps, t1):
    remesher = ts.mesh.Remesher(target_length=L, **opts) if opts is not None else None
    extra = {"remesh": remesher, "remesh_every": 1} if remesher is not None else {}
    attrs = {"X": v0.clone()}
    if uses_jacobian(opts):  # J = ∂X/∂x advanced by the tracker with the known velocity
        extra["material_jacobian"] = "J"
        attrs["J"] = torch.eye(3, dtype=v0.dtype).expand(v0.shape[0], 3, 3).clone()
    tr = ts.SurfaceTracker(field, method="material", fairing_iterations=0, progress=False, **extra)
    t0 = time.perf_counter()
    with torch.no_grad():
        res = tr.track(v0, f0, 0.0, t1, steps, attributes=attrs)
    out = errors(field, res.vertices, res.attributes["X"], t1)
    out.update(min_angle_deg=math.degrees(float(ts.mesh.min_triangle_angle(res.vertices, res.faces))),
               vertices=int(res.vertices.shape[0]), seconds=time.perf_counter() - t0)
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--resolution", type=int, default=12)
    p.add_argument("--steps", type=int, default=12)
    p.add_argument("--t1", type=float, default=0.45)
    p.add_argument("--tracker", action="store_true", help="also run SurfaceTracker(method='material') rows")
    p.add_argument("--tracker-rows", nargs="*", default=["none", "default", "half_edge_first_gradient"],
                   help="variants of the tracker rows (default: none default half_edge_first_gradient)")
    p.add_argument("--all", action="store_true", help="every exact_flow row (about 10 minutes)")
    p.add_argument("--only", nargs="*", default=None, help="exact_flow rows to run (default: DEFAULT_ROWS)")
    a = p.parse_args()
    torch.manual_seed(0)
    field = ts.fields.enright()
    v0, f0, L = start_mesh(field, a.resolution)
    result = {"machine": machine(), "setup": {"resolution": a.resolution, "vertices": int(v0.shape[0]),
                                              "target_length": L, "steps": a.steps, "t1": a.t1,
                                              "start_min_angle_deg": math.degrees(float(ts.mesh.min_triangle_angle(v0, f0)))},
              "variants": {k: v for k, v in VARIANTS.items()}, "exact_flow": {}}
    for name, opts in VARIANTS.items():
        if (a.only and name not in a.only) or (not a.only and not a.all and name not in DEFAULT_ROWS):
            continue
        result["exact_flow"][name] = exact_flow(field, v0, f0, L, opts, a.steps, a.t1)
        print(f"# {name}: {result['exact_flow'][name]}", file=sys.stderr, flush=True)
    if a.tracker:
        result["tracker"] = {}
        for name in a.tracker_rows:
            result["tracker"][name] = tracker_run(field, v0, f0, L, VARIANTS[name], a.steps, a.t1)
            print(f"# tracker {name}: {result['tracker'][name]}", file=sys.stderr, flush=True)
    print(json.dumps(result, indent=1))


if __name__ == "__main__":
    main()
