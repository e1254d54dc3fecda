"""Per split: how well each interpolation gives a new vertex its material position ``X`` (issue 18, Enright).

Prints one JSON object. The Enright sphere (``benchmarks/remesh_attributes.py``'s start mesh at
``--resolution``) is carried by the exact flow for ``--steps`` steps of ``1.5 / 40`` with a remesh after each
(``half_edge_no_relax_surface_material2_exempt20``), then one step more. On that mesh every edge longer than
``hi · L`` (the edges the next remesh splits) is split at its projected midpoint ``q``, and the new ``X`` is
compared with the exact ``Φ⁻¹(q)`` (after the projection onto the start sphere, as the Enright config does),
in units of the sphere's diameter. ``X`` and ``J = ∂X/∂x`` at the edge's endpoints are exact (flow map and
autograd), so only the interpolation differs:

- ``linear``: the endpoints' average;
- ``hermite_chord``: plus ``(J_a − J_b) d / 8`` (the cubic Hermite midpoint of the chord, no offset term);
- ``gradient_formula``: ``½ Σ_k w_k J_k (q − x_k)`` (``interpolation="gradient"``'s correction and limiter, with
  these ``J`` in place of its fit);
- ``jacobian``: ``½ Σ_k w_k J_k (m − x_k) + J̄ (q − m)`` (``interpolation="jacobian"``).

The last two call the remesher's own interpolation (``torchsurf.mesh.remesh._interp_at``).

    python benchmarks/split_interpolation.py [--resolution 12] [--steps 19]
"""
from __future__ import annotations

import argparse
import json
import os
import sys

import torch

sys.path.insert(0, os.path.dirname(__file__))
import torchsurf as ts  # noqa: E402
from _machine import machine  # noqa: E402
from remesh_attributes import DIAMETER, VARIANTS, exact_jacobian, start_mesh  # noqa: E402
from torchsurf.mesh.projection import project  # noqa: E402
from torchsurf.mesh.remesh import _Carried, _interp_at  # noqa: E402


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--resolution", type=int, default=12)
    p.add_argument("--steps", type=int, default=19, help="remeshed steps of 1.5/40 before the measured one")
    a = p.parse_args()
    field = ts.fields.enright()
    v0, f0, L = start_mesh(field, a.resolution)
    opts = VARIANTS["half_edge_no_relax_surface_material2_exempt20"]
    x, f, dt = v0.clone(), f0, 1.5 / 40
    with torch.no_grad():
        for k in range(a.steps):
            x = field.material_position(field.back_to_start(x, k * dt), (k + 1) * dt)
            r = ts.mesh.remesh(x, f, field, (k + 1) * dt, attributes={"X": field.back_to_start(x, (k + 1) * dt)},
                               target_length=L, **opts)
            x, f = r.vertices, r.faces
        t = (a.steps + 1) * dt
        x = field.material_position(field.back_to_start(x, a.steps * dt), t)
        X = field.back_to_start(x, t)
    J = exact_jacobian(field, x, t).detach()
    e = ts.MeshTopology(f, num_vertices=x.shape[0]).edges
    d = x[e[:, 1]] - x[e[:, 0]]
    sel = torch.linalg.vector_norm(d, dim=-1) > opts.get("hi", 4.0 / 3.0) * L
    ea, eb, d = e[sel, 0], e[sel, 1], d[sel]
    with torch.no_grad():
        m = 0.5 * (x[ea] + x[eb])
        q = project(field, m, torch.tensor(t, dtype=x.dtype), iterations=5)
        exact = field.back_to_start(q, t)
    mv = lambda A, y: (A @ y[:, :, None]).squeeze(-1)  # noqa: E731
    idx, w = torch.stack([ea, eb], 1), torch.full((ea.shape[0], 2), 0.5, dtype=x.dtype)
    lib = lambda grads: _interp_at({"X": X}, grads, idx, w, q, x)["X"]  # noqa: E731  the remesher's own code
    lin = lib(None)
    rows = {"linear": lin,
            "hermite_chord": lin + mv(J[ea] - J[eb], d) / 8,
            "gradient_formula": lib({"X": J}),  # interpolation="gradient"'s correction (and limiter), with J
            "jacobian": lib(_Carried({"X": J}))}
    c, rad = field.initial.center, field.initial.radius
    out = {"machine": machine(), "setup": {"resolution": a.resolution, "t": t, "target_length": L,
                                           "vertices": int(x.shape[0]), "edges_split": int(sel.sum()),
                                           "median_norm_J": float(torch.linalg.matrix_norm(J).median())},
           "error_of_new_X": {}}
    for name, val in rows.items():
        on_sphere = c + rad * (val - c) / torch.linalg.vector_norm(val - c, dim=-1, keepdim=True)
        err = torch.linalg.vector_norm(on_sphere - exact, dim=-1) / DIAMETER
        out["error_of_new_X"][name] = {"rms": float(err.pow(2).mean().sqrt()), "max": float(err.max())}
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
