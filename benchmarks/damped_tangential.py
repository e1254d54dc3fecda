"""How much tangential velocity the damped methods keep on the Enright deformation (issue 18).

At ``--n`` material points of LeVeque's field (material images of points on the start sphere, so on the
zero set) at each time of ``--times``, one ``surface_velocity`` call per method and damping. Prints one
JSON object: per time, the median of ``|v_tan| / |u_tan|`` (``v_tan = v − v_normal``, the part a method
adds to the normal velocity of eq 4; ``u_tan`` the exact material velocity's tangential part), the median
tangential error ``|v − u| / |u_tan|``, and for ``curvature`` the median eigenvalues of its rows'
``AᵀA`` (``info["eigenvalues"]``), which ``damping=μ`` scales by ``λ/(λ+μ)``.

    python benchmarks/damped_tangential.py [--n 3000] [--times 0.1,0.3,0.6]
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
from _machine import machine  # noqa: E402

RUNS = {"normal": ("normal", {}), "total": ("total", {}), "total_damping_1": ("total", {"damping": 1.0}),
        "curvature": ("curvature", {}), "curvature_damping_1": ("curvature", {"damping": 1.0}),
        "curvature_damping_10": ("curvature", {"damping": 10.0})}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--n", type=int, default=3000)
    p.add_argument("--times", default="0.1,0.3,0.6")
    p.add_argument("--threads", type=int, default=1)
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    field = ts.fields.enright()
    d = torch.randn(a.n, 3, generator=torch.Generator().manual_seed(0), dtype=torch.float64)
    X0 = field.initial.center + field.initial.radius * d / d.norm(dim=-1, keepdim=True)
    out = dict(machine=machine(), points=a.n, times={})
    for t in (float(s) for s in a.times.split(",")):
        x = field.material_position(X0, t)
        u = field.material_velocity(x, t)
        vn = ts.surface_velocity(field, x, t, method="normal")
        ut = (u - vn).norm(dim=-1)  # u and the normal velocity share the normal part
        row = {"material_tangential_speed_median": float(ut.median())}
        for name, (method, kw) in RUNS.items():
            v, info = ts.surface_velocity(field, x, t, method=method, return_info=True, **kw)
            r = {"kept_median": float(((v - vn).norm(dim=-1) / ut).median()),
                 "tangential_error_median": float(((v - u).norm(dim=-1) / ut).median())}
            if method == "curvature":
                r["eigenvalues_median"] = [float(e) for e in info["eigenvalues"].median(0).values]
            row[name] = r
        out["times"][str(t)] = row
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
