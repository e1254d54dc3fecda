"""Where one remesh call spends its time, per pass, on a saved Enright mesh; and what the collapse and flip
passes' memory of the previous pass saves (issue 18).

Prints one JSON object. Reads a mesh that ``python -m experiments.run experiment=enright ... save_meshes=true``
saved (``<run dir>/meshes/<method>_stepNNNN.ply``, at time ``--t``; the target length is the run's, from its
``metrics.json``), moves it one step of ``--dt`` along the
exact velocity and projects it (what a tracker step leaves the remesher), then times one ``remesh`` call with
the settings of the ``isometric`` chord-target runs in docs/deforming.md (``iterations=3``, ``relax="poor"``,
``relax_weight=1``, half-edge collapses; ``adaptive=True, chord_error=0.015, gradation=0.5`` unless
``--uniform``) in two arms, alternating call by call:

- ``memo``: the library as it is (a collapse pass skips the edges the previous pass rejected whose
  endpoints share no face with a vertex that pass changed; a flip pass skips the edges the previous pass
  left whose four corners no flip touched);
- ``every_candidate``: every pass evaluates every candidate again (the code before 2026-12-24);
- ``no_prefilter``: the library without the half-edge collapses' length pre-check (a collapse that would
  join the kept endpoint to a neighbour of the removed one beyond the largest bound is rejected before its
  star is built; session 33), i.e. session 32's code.

``--curvature`` sets the adaptive target's source (``remesh(curvature=...)``; default the field's own).

For each arm: the best wall time of the call and of each pass (split, collapse, flip, relax, the field's
curvature); ``bitwise_equal`` says whether the arms gave the same mesh, attributes and info.

    python benchmarks/remesh_passes.py RUN_DIR/meshes/isometric_step0040.ply --t 1.5 [--dt 0.0375] [--repeat 3] [--curvature normals]
"""
from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from pathlib import Path

import torch

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

import torchsurf as ts  # noqa: E402
from _machine import machine  # noqa: E402

RM = importlib.import_module("torchsurf.mesh.remesh")  # the module (the package exports the function)
PASSES = ("_split3", "_collapse3", "_flip3", "_relax3", "_field_kappa", "_field_normals")


def main():
    p = argparse.ArgumentParser()
    p.add_argument("mesh")
    p.add_argument("--t", type=float, required=True)
    p.add_argument("--dt", type=float, default=3.0 / 80)
    p.add_argument("--max-step", type=float, default=0.04)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--uniform", action="store_true", help="uniform targets instead of chord-error ones")
    p.add_argument("--curvature", default=None, help="the adaptive target's |κ| source (default: the field's)")
    p.add_argument("--target-length", type=float, default=None,
                   help="the run's target length L (default: target_length of the run's metrics.json)")
    a = p.parse_args()
    torch.set_num_threads(a.threads)
    import trimesh

    m = trimesh.load(a.mesh, process=False)
    field = ts.fields.enright(max_step=a.max_step)
    x = torch.tensor(m.vertices, dtype=torch.float64)
    f = torch.tensor(m.faces, dtype=torch.long)
    with torch.no_grad():
        x = ts.project(field, x + a.dt * field.material_velocity(x, a.t), a.t + a.dt, iterations=2)
    L = a.target_length
    if L is None:  # the run's L (its start mesh's mean edge), not this mesh's: chord targets refine the rims
        L = float(json.loads((Path(a.mesh).resolve().parents[1] / "metrics.json").read_text())["target_length"])
    opts = dict(target_length=L, lo=0.8, hi=4.0 / 3.0, iterations=3, relax="poor", relax_weight=1.0,
                max_volume_change=1e-3, collapse="half_edge")
    if not a.uniform:
        opts.update(adaptive=True, chord_error=0.015, gradation=0.5, curvature=a.curvature)
    real = {n: getattr(RM, n) for n in PASSES}
    clock = {}

    def timed(name):
        def run(*args, **kw):
            t0 = time.perf_counter()
            out = real[name](*args, **kw)
            clock[name] = clock.get(name, 0.0) + time.perf_counter() - t0
            return out
        return run

    def every_candidate(name):
        def run(*args, **kw):
            ctx = args[4]  # no memory of the previous pass
            ctx.collapse_memo = ctx.flip_memo = None
            return timed(name)(*args, **kw)
        return run

    def no_prefilter(name):
        def run(*args, **kw):
            args[4].collapse_prefilter = False
            return timed(name)(*args, **kw)
        return run

    arms = {"memo": {n: timed(n) for n in PASSES},
            "every_candidate": {**{n: timed(n) for n in PASSES}, "_collapse3": every_candidate("_collapse3"),
                                "_flip3": every_candidate("_flip3")},
            "no_prefilter": {**{n: timed(n) for n in PASSES}, "_collapse3": no_prefilter("_collapse3")}}
    best = {k: {"call": float("inf")} for k in arms}
    results = {}
    with torch.no_grad():
        for _ in range(a.repeat + 1):
            for arm, patch in arms.items():
                for n, fn in patch.items():
                    setattr(RM, n, fn)
                clock.clear()
                t0 = time.perf_counter()
                results[arm] = RM.remesh(x, f, field, a.t + a.dt, attributes={"X": x}, **opts)
                wall = time.perf_counter() - t0
                if wall < best[arm]["call"]:
                    best[arm] = {"call": wall, **{n.strip("_"): s for n, s in clock.items()}}
    for n, fn in real.items():
        setattr(RM, n, fn)
    r0 = results["memo"]
    equal = all(torch.equal(r0.vertices, r1.vertices) and torch.equal(r0.faces, r1.faces) and r0.info == r1.info
                and torch.equal(r0.attributes["X"], r1.attributes["X"]) for r1 in results.values())
    out = dict(machine=machine(), mesh=a.mesh, t=a.t + a.dt, target_length=L, vertices_in=int(x.shape[0]),
               vertices_out=int(r0.vertices.shape[0]), targets="uniform" if a.uniform else f"chord 0.015, gradation 0.5, curvature {a.curvature or 'field'}",
               info={k: r0.info[k] for k in ("splits", "collapses", "flips", "collapses_rejected")},
               seconds=best, call_speedup=best["every_candidate"]["call"] / best["memo"]["call"],
               collapse_speedup=best["every_candidate"]["collapse3"] / best["memo"]["collapse3"],
               flip_speedup=best["every_candidate"]["flip3"] / best["memo"]["flip3"],
               prefilter_call_speedup=best["no_prefilter"]["call"] / best["memo"]["call"],
               prefilter_collapse_speedup=best["no_prefilter"]["collapse3"] / best["memo"]["collapse3"],
               bitwise_equal=bool(equal))
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
