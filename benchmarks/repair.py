"""One forced topology repair on a frame of the medium SPH run, stage by stage (issue 19).

The scene is ``experiment=sph_stairs_medium`` (3072 SPlisHSPlasH particles, 30 frames at 25 fps): its
keyframes are loaded from ``--keyframes`` (a ``keyframes.npz`` cache of the experiment) or simulated once
into ``--cache-dir`` through the experiment's own config (about 20 s). The field is the experiment's
(:class:`torchsurf.sim.GridKeyframedBlobField`, blob radius 4 particle radii, float64). The input mesh of
the repair stands for the tracked mesh at keyframe ``--frame``: the zero set extracted at the resolution
whose cells match the experiment's target edge length (the mean edge of the resolution-24 start mesh) and
remeshed with the experiment's remesher options (5 iterations), so it has the tracked meshes' size
(about 4.6k vertices at frame 16).

Timed (best of ``--repeat``, after one warm-up):

- ``repair``: ``TopologyRepair(force=True, mode="global", max_resolution=192)`` with one attribute (what
  the experiment calls every frame);
- its stages: ``detect`` (``detect_topology_events(check_field=False)``: the mesh's own geometric check),
  ``extract`` (``from_field`` at the repair's resolution, with the 5 projection iterations),
  ``extract_grid_values`` (sampling the field on that grid, the part of ``extract`` that depended on the
  grid size), ``transfer`` (closest-point attribute transfer onto the new vertices);
- ``remesh_after``: the experiment's remesh of the re-extracted mesh (``topology.remesh_iterations: 5``),
  which its "repair" time includes.

Run it on two checkouts to compare (``PYTHONPATH`` picks the library; ``torchsurf_path`` in the output says
which one ran). Prints one JSON object.

    python benchmarks/repair.py [--keyframes PATH | --cache-dir DIR] [--frame 16] [--repeat 2]
"""
from __future__ import annotations

import argparse
import json
import math
import os
import sys

import torch

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)

F64 = torch.float64
REMESH = dict(lo=0.8, hi=4.0 / 3.0, iterations=5, flip="delaunay", relax_weight=0.5, relax="all",
              project_iterations=3, sliver_angle=10.0, max_volume_change=1e-3)  # configs/experiment/sph_stairs_large.yaml


def keyframes(args):
    from torchsurf.sim import ParticleKeyframes

    if args.keyframes:
        return ParticleKeyframes.load(args.keyframes)
    from pathlib import Path

    from hydra import compose, initialize_config_dir

    root = Path(HERE).parent
    sys.path.insert(0, str(root))
    from experiments.sph_stairs import keyframes_for

    with initialize_config_dir(config_dir=str(root / "configs"), version_base="1.3"):
        cfg = compose(config_name="config", overrides=["experiment=sph_stairs_medium",
                                                       f"experiment.cache_dir={args.cache_dir}"])
    return keyframes_for(cfg, Path(args.cache_dir))


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--keyframes", default=None, help="keyframes.npz of experiment=sph_stairs_medium")
    p.add_argument("--cache-dir", default="outputs/sph_cache", help="where to simulate it when --keyframes is not given")
    p.add_argument("--frame", type=int, default=16)
    p.add_argument("--repeat", type=int, default=2)
    p.add_argument("--threads", type=int, default=1)
    args = p.parse_args()
    torch.set_num_threads(args.threads)
    import torchsurf as ts
    from torchsurf.sim import GridKeyframedBlobField
    from _machine import machine, timed

    kf = keyframes(args)
    field = GridKeyframedBlobField.from_field(kf.to_field(radius_factor=4.0, dtype=F64))
    t0, t = float(kf.times[0]), float(kf.times[args.frame])
    v0, f0 = ts.from_field(field, t0, resolution=24, project_iterations=5, dtype=F64)
    target = float(ts.MeshTopology(f0, vertices=v0).edge_lengths(v0).mean())
    box = ts.mesh.field_bounds(field, t)
    res_in = int(round(float((box[1] - box[0]).max()) / target))
    v, f = ts.from_field(field, t, resolution=res_in, project_iterations=5, dtype=F64)
    r = ts.mesh.remesh(v, f, field, t, None, target_length=target, **REMESH)
    v, f = r.vertices.detach(), r.faces
    attrs = {"color": torch.rand(v.shape[0], 3, dtype=F64, generator=torch.Generator().manual_seed(0))}

    # the repair's own resolution choice (topology_change._field_mesh: cubic cells of median edge / 1.02)
    from torchsurf.mesh.topology_change import _EDGE_PER_CELL, _edge_lengths, _region_bounds

    h = float(_edge_lengths(v, f).median()) / _EDGE_PER_CELL
    cube = _region_bounds(v, field, torch.as_tensor(t, dtype=F64), None, h)
    res = int(min(max(math.ceil(float(cube[1, 0] - cube[0, 0]) / h), 4), 192))

    rep = ts.mesh.TopologyRepair(force=True, mode="global", contact_tolerance=0.25, max_resolution=192)
    out = {"machine": machine(), "torchsurf_path": os.path.dirname(ts.__file__), "frame": args.frame, "t": t,
           "particles": kf.num_particles, "input_vertices": int(v.shape[0]), "input_faces": int(f.shape[0]),
           "repair_resolution": res, "grid_nodes": (res + 3) ** 3}
    s, (nv, nf, na, events) = timed(lambda: rep(v, f, field, t, attrs), args.repeat)
    out.update(repair_seconds=s, output_vertices=int(nv.shape[0]), events=int(events))
    out["detect_seconds"], _ = timed(lambda: ts.mesh.detect_topology_events(v, f, check_field=False), args.repeat)
    out["extract_seconds"], (xv, xf) = timed(
        lambda: ts.from_field(field, t, resolution=res, bounds=cube, project_iterations=5, dtype=F64), args.repeat)
    from torchsurf.mesh.extraction import _grid_values

    n = res + 3
    spacing = (cube[1] - cube[0]) / res
    lo, hi = cube[0] - spacing, cube[1] + spacing
    axes = [torch.linspace(float(lo[i]), float(hi[i]), n, dtype=F64) for i in range(3)]
    out["extract_grid_values_seconds"], _ = timed(lambda: _grid_values(field, axes, torch.as_tensor(t, dtype=F64)),
                                                  args.repeat)
    out["transfer_seconds"], _ = timed(lambda: ts.mesh.transfer_attributes(v, f, attrs, xv), args.repeat)
    out["remesh_after_seconds"], r2 = timed(
        lambda: ts.mesh.remesh(nv, nf, field, t, na, target_length=target, **REMESH), args.repeat)
    out["repair_plus_remesh_seconds"] = out["repair_seconds"] + out["remesh_after_seconds"]
    out["output_min_angle_deg"] = math.degrees(float(ts.mesh.triangle_angles(r2.vertices, r2.faces).min()))
    out["extracted_vertices_checksum"] = float(xv.sum())
    try:
        out["load_average"] = os.getloadavg()
    except OSError:
        pass
    print(json.dumps(out, indent=1))


if __name__ == "__main__":
    main()
