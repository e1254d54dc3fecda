"""Closest point on a mesh, blocked all-pairs search against the uniform-grid broad phase (issue 19).

The topology-repair case: the old mesh is the marching-cubes mesh (``ts.mesh.from_field``) of a 3-blob
field with ``F`` faces; the query points are the ``V'`` vertices of a re-extraction of a slightly perturbed
field (one centre moved by 0.01, the sphere-like blobs have radius ~0.5), at a resolution chosen so that
``V' ≈ F``. float64. ``closest_point_on_mesh(x, v, f, search=...)`` is timed for ``search="grid"`` (all
``V'`` points, best of ``--repeat``) and ``search="brute"``. The brute search costs the same for every point
(each is compared with every face), so for the large sizes it is timed once on the first ``n`` points,
``n = min(V', --brute-pairs / F)``, and scaled by ``V' / n`` (``brute_extrapolated: true``); the first size
extrapolates from a fifth of its points and also times them all, which checks that scaling. Grid and brute results on the timed points are compared
bit for bit (``same``). A second table times both searches on small meshes (all points, best of 5) for
the ``search="auto"`` threshold. Prints one JSON object.

    python benchmarks/closest_point.py [--sizes 5000 20000 80000] [--threads 1] [--repeat 3]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys
import time

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
sys.path.insert(0, os.path.dirname(HERE))
from _machine import machine, timed  # noqa: E402

F64 = torch.float64
CENTERS = [[0.0, 0.0, 0.0], [0.9, 0.1, 0.0], [0.3, 0.8, 0.2]]
RADII = [1.2, 1.0, 0.9]
#: marching cubes of this field: about 2.8 res² faces and 1.4 res² vertices (measured at res 44 and 88)
FACES_PER_RES2, VERTS_PER_RES2 = 2.8, 1.4


def mesh(res: int, shift: float = 0.0):
    import torchsurf as ts

    c = torch.tensor(CENTERS, dtype=F64)
    c[1, 0] += shift
    return ts.mesh.from_field(ts.BlobField(c, torch.tensor(RADII, dtype=F64)), resolution=res)


def scene(n: int):
    """Old mesh with about ``n`` faces, new vertices (perturbed re-extraction) about ``n``."""
    v, f = mesh(max(4, round(math.sqrt(n / FACES_PER_RES2))))
    x, _ = mesh(max(4, round(math.sqrt(n / VERTS_PER_RES2))), shift=0.01)
    return x, v, f


def same(a, b) -> bool:
    return all(torch.equal(p, q) for p, q in zip(a, b))


def large(n: int, repeat: int, brute_pairs: float, full_brute: bool) -> dict:
    from torchsurf.losses import closest_point_on_mesh

    x, v, f = scene(n)
    N, F = x.shape[0], f.shape[0]
    tg, og = timed(lambda: closest_point_on_mesh(x, v, f, search="grid"), repeat)
    m = min(N, max(1, int(brute_pairs // F)))
    if full_brute:  # extrapolate from a fifth of the points, and time them all to check that
        m = min(m, max(1, N // 5))
    t0 = time.perf_counter()
    ob = closest_point_on_mesh(x[:m], v, f, search="brute")
    tb_sub = time.perf_counter() - t0
    tb = tb_sub * N / m
    row = {"V_query": N, "F": F, "V_old": v.shape[0], "grid_s": tg, "brute_s": tb,
           "brute_extrapolated": m < N, "brute_points_timed": m, "brute_timed_s": tb_sub,
           "brute_over_grid": tb / tg, "same": same([o[:m] for o in og], ob),
           "max_distance": float(og[1].max().sqrt())}
    if full_brute and m < N:
        t0 = time.perf_counter()
        ob = closest_point_on_mesh(x, v, f, search="brute")
        row["brute_full_s"] = time.perf_counter() - t0
        row["brute_full_over_extrapolated"] = row["brute_full_s"] / tb
        row["same_full"] = same(og, ob)
    return row


def small(res: int) -> dict:
    from torchsurf.losses import closest_point_on_mesh

    v, f = mesh(res)
    x, _ = mesh(res + 1, shift=0.01)
    tg, og = timed(lambda: closest_point_on_mesh(x, v, f, search="grid"), 5)
    tb, ob = timed(lambda: closest_point_on_mesh(x, v, f, search="brute"), 5)
    return {"V_query": x.shape[0], "F": f.shape[0], "pairs": x.shape[0] * f.shape[0], "grid_s": tg, "brute_s": tb,
            "brute_over_grid": tb / tg, "same": same(og, ob)}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--sizes", type=int, nargs="+", default=[5_000, 20_000, 80_000])
    ap.add_argument("--small-res", type=int, nargs="+", default=[8, 12, 16, 24])
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--brute-pairs", type=float, default=3e7, help="point-face pairs the brute timing may use")
    args = ap.parse_args()
    torch.set_num_threads(args.threads)
    from torchsurf.losses.surface import _GRID_MIN_PAIRS

    t0 = time.perf_counter()
    res = {"machine": machine(), "dtype": "float64", "grid_min_pairs_auto": _GRID_MIN_PAIRS,
           "large": [large(n, args.repeat, args.brute_pairs, full_brute=(i == 0)) for i, n in enumerate(args.sizes)],
           "small": [small(r) for r in args.small_res]}
    res["total_s"] = time.perf_counter() - t0
    print(json.dumps(res, indent=1))


if __name__ == "__main__":
    main()
