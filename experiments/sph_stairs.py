"""Fig 9: the surface of a viscous SPH fluid (SPlisHSPlasH) sliding down a staircase, tracked per method.

The simulation runs once (in a child process, see :func:`torchsurf.sim.simulate`) and its particle
keyframes are cached in a compressed ``.npz``; later runs reuse the cache. The field is
``KeyframedBlobField`` with σ = ``radius_factor`` particle radii (see :mod:`torchsurf.sim.keyframes`).
The start mesh is the zero set at the first keyframe; every configured method tracks it over
``track_frames`` frames (``substeps`` tracker steps per frame) with the configured fairing.

Per method, ``metrics.json`` records per frame: NaN count, minimum triangle angle, fraction of triangles
under 10°, distance of the vertices from the zero set (first order, ``|f|/|∇f|``), enclosed-volume drift,
the number of vertices where the speed guard fell back to the normal velocity, and seconds per frame.
PLY meshes per frame carry velocity and a checker colour of the start positions.

Standalone (tiny): ``python -m experiments.sph_stairs --out outputs/sph_stairs_tiny``.
Through Hydra: ``python -m experiments.run experiment=sph_stairs`` once ``experiments.run`` lists the module.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Dict

import torch
from omegaconf import DictConfig, OmegaConf

import torchsurf as ts
from torchsurf.mesh.projection import field_value_and_grad
from torchsurf.sim import ParticleKeyframes, simulate, write_stairs_scene

from .common import (bbox_diagonal, checker_colors, dtype_of, make_tracker, method_iter, method_names, render_meshes,
                     save_ply, write_metrics)

SCENE_KEYS = ("viscosity", "particle_radius", "num_steps", "step_width", "step_height", "depth", "fluid_size",
              "initial_velocity", "map_resolution", "floor")


def keyframes_for(cfg: DictConfig, out_dir: Path) -> ParticleKeyframes:
    """The cached keyframes of ``cfg.experiment`` (simulated once when the cache file is missing)."""
    e = cfg.experiment
    cache = Path(str(e.cache)) if e.get("cache") else out_dir / "keyframes.npz"
    if cache.is_file():
        return ParticleKeyframes.load(cache)
    params = {k: (list(e.scene[k]) if OmegaConf.is_list(e.scene[k]) else e.scene[k]) for k in SCENE_KEYS
              if k in e.scene}
    scene = write_stairs_scene(cache.parent / "scene", frames=int(e.frames), fps=float(e.fps), **params)
    return simulate(scene, cache, frames=int(e.frames), fps=float(e.fps), timeout=float(e.get("timeout", 600)))


def signed_volume(v: torch.Tensor, f: torch.Tensor) -> float:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float((a * torch.linalg.cross(b, c)).sum() / 6.0)


def frame_metrics(field, v: torch.Tensor, f: torch.Tensor, t: float) -> Dict[str, float]:
    nan = int((~torch.isfinite(v)).any(-1).sum())
    good = torch.isfinite(v).all(-1)
    ang = ts.mesh.triangle_angles(v, f).min(-1).values
    ang = ang[torch.isfinite(ang)]
    with torch.no_grad():
        val, g = field_value_and_grad(field, v[good], torch.as_tensor(t, dtype=v.dtype))
        dist = val.abs() / torch.linalg.vector_norm(g, dim=-1).clamp_min(1e-300)
    return {"t": t, "nan_vertices": nan,
            "min_angle_deg": math.degrees(float(ang.min())) if ang.numel() else float("nan"),
            "fraction_under_10deg": float((ang < math.radians(10.0)).double().mean()) if ang.numel() else float("nan"),
            "mean_distance": float(dist.mean()), "max_distance": float(dist.max()),
            "volume": signed_volume(v, f)}


def run(cfg: DictConfig, out_dir: Path) -> Dict:
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    e, dtype = cfg.experiment, dtype_of(cfg)
    kf = keyframes_for(cfg, out_dir)
    field = kf.to_field(radius_factor=float(e.radius_factor), dtype=dtype)
    n_track = min(int(e.track_frames), kf.times.shape[0] - 1)
    times = [float(t) for t in kf.times[: n_track + 1]]
    t0, t1 = times[0], times[-1]
    v0, f = ts.from_field(field, t0, resolution=int(cfg.mesh.resolution),
                          project_iterations=int(cfg.mesh.project_iterations), dtype=dtype)
    diag = bbox_diagonal(v0)
    colors = checker_colors(v0, diag / 8.0)
    steps = n_track * int(e.substeps)
    metrics: Dict = {"experiment": str(e.name), "num_particles": kf.num_particles,
                     "particle_radius": kf.particle_radius, "radius_factor": float(e.radius_factor),
                     "threshold": field.threshold, "num_vertices": int(v0.shape[0]), "num_faces": int(f.shape[0]),
                     "keyframe_times": times, "tracker_steps": steps, "simulation": kf.meta, "methods": {}}
    start = frame_metrics(field, v0, f, t0)
    metrics["start"] = start
    if cfg.save_meshes:
        save_ply(out_dir / "start.ply", v0, f, colors)
    ends = {}
    for name in method_iter(method_names(cfg), cfg):
        tracker = make_tracker(cfg, field, name)
        t_start = time.perf_counter()
        with torch.no_grad():
            traj = tracker(v0, f, t0, t1, steps).detach()
        wall = time.perf_counter() - t_start
        per = [frame_metrics(field, traj[k * int(e.substeps)], f, t0 + k * (t1 - t0) / n_track)
               for k in range(n_track + 1)]
        fallback = tracker.info.get("fallback")
        m = {"frames": per, "seconds_per_frame": wall / n_track, "wall_seconds": wall,
             "nan_vertices": max(p["nan_vertices"] for p in per),
             "min_angle_deg": min(p["min_angle_deg"] for p in per),
             "max_fraction_under_10deg": max(p["fraction_under_10deg"] for p in per),
             "max_distance": max(p["max_distance"] for p in per),
             "mean_distance": sum(p["mean_distance"] for p in per) / len(per),
             "volume_drift_rel": (per[-1]["volume"] - start["volume"]) / abs(start["volume"]),
             "speed_guard_fallbacks": [int(x) for x in fallback.tolist()] if isinstance(fallback, torch.Tensor)
             else fallback}
        metrics["methods"][name] = m
        ends[name] = traj[-1]
        if cfg.save_meshes:
            for k in range(n_track + 1):
                x = traj[k * int(e.substeps)]
                tk = t0 + k * (t1 - t0) / n_track
                with torch.no_grad():
                    vel = tracker.velocity(x, tk)
                save_ply(out_dir / f"{name}_frame{k:03d}.ply", x, f, colors, velocity=vel)
    if cfg.render and ends:
        panels = [{"v": v0, "f": f, "colors": colors, "title": f"start t={t0:.3g}"}]
        panels += [{"v": ends[n], "f": f, "colors": colors, "title": f"{n}: t={t1:.3g}"} for n in ends]
        render_meshes(out_dir / "fig9_stairs.png", panels, e.view, ncols=len(panels), suptitle="SPH staircase")
    return write_metrics(out_dir, cfg, metrics)


def _tiny_cfg(out: Path) -> DictConfig:
    root = Path(__file__).resolve().parents[1] / "configs"
    from hydra import compose, initialize_config_dir

    with initialize_config_dir(config_dir=str(root), version_base="1.3"):
        return compose(config_name="config", overrides=["experiment=sph_stairs", "progress=false",
                                                        "experiment.track_frames=2", "experiment.frames=4",
                                                        "mesh.resolution=16", "render=false",
                                                        f"experiment.cache={out / 'keyframes.npz'}"])


if __name__ == "__main__":
    import argparse
    import json

    from .common import setup

    parser = argparse.ArgumentParser(description="tiny sph_stairs run without experiments.run")
    parser.add_argument("--out", default="outputs/sph_stairs_tiny")
    args = parser.parse_args()
    out = Path(args.out).resolve()
    cfg = _tiny_cfg(out)
    setup(cfg)
    result = run(cfg, out)
    print(json.dumps({n: {k: m[k] for k in ("nan_vertices", "min_angle_deg", "max_distance", "volume_drift_rel",
                                            "seconds_per_frame")} for n, m in result["methods"].items()}, indent=1))
