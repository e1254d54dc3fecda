"""Fig 9: the surface of a viscous SPH fluid (SPlisHSPlasH) sliding down a staircase, tracked per method.

The simulation runs once (in a child process, see :func:`torchsurf.sim.simulate`) and its particle
keyframes are cached in a compressed ``.npz``: ``experiment.cache`` when set, otherwise
``<experiment.cache_dir>/<key>/keyframes.npz`` with ``key`` a hash of the scene parameters, frames and fps,
so a rerun with the same scene (in any run directory) tracks without simulating again. The field is
``KeyframedBlobField`` with σ = ``radius_factor`` particle radii (see :mod:`torchsurf.sim.keyframes`).
The start mesh is the zero set at the first keyframe; every configured method tracks it over
``track_frames`` frames (``substeps`` tracker steps per frame) with the configured fairing.

Per method, ``metrics.json`` records per frame: NaN count, minimum triangle angle, fraction of triangles
under 10°, distance of the vertices from the zero set (first order, ``|f|/|∇f|``), enclosed volume and its
drift (against the start and against the zero set re-meshed at that frame), the number of vertices where
the speed guard fell back to the normal velocity, and seconds per frame.
Outputs: ``meshes/<method>_frameNNN.ply`` (per-vertex checker colour of the start positions, velocity
vx, vy, vz), ``frames/frame_NNN.png`` (the methods side by side, fixed axes), ``fig9_stairs.gif`` (the
PNG sequence through imageio), ``fig9_stairs.png`` (start and every method's last frame), ``metrics.json``.

Through Hydra: ``python -m experiments.run experiment=sph_stairs``.
Standalone (tiny): ``python -m experiments.sph_stairs --out outputs/sph_stairs_tiny``.
"""
from __future__ import annotations

import hashlib
import json
import math
import time
from pathlib import Path
from typing import Dict, List, Sequence

import torch
from omegaconf import DictConfig, OmegaConf

import torchsurf as ts
from torchsurf.mesh.projection import field_value_and_grad
from torchsurf.sim import ParticleKeyframes, simulate, write_stairs_scene
from torchsurf.sim.splishsplash import DEFAULT_THREADS, PIN

from torchsurf.metrics import bbox_diagonal

from .config import device_of, dtype_of, fairing_iterations, method_names
from .output import current_run, log, save_ply
from .render import ax3d, checker_colors, method_label, render_meshes, robust_limits
from .rigid import method_iter, track

SCENE_KEYS = ("viscosity", "particle_radius", "num_steps", "step_width", "step_height", "depth", "fluid_size",
              "initial_velocity", "map_resolution", "floor")


def scene_params(cfg: DictConfig) -> Dict:
    e = cfg.experiment
    return {k: (list(e.scene[k]) if OmegaConf.is_list(e.scene[k]) else e.scene[k]) for k in SCENE_KEYS
            if k in e.scene}


def cache_path(cfg: DictConfig, out_dir: Path) -> Path:
    """``experiment.cache`` if set; else ``<cache_dir>/<hash of scene, frames, fps, engine pin, engine
    threads>/keyframes.npz`` (``cache_dir`` null: ``<out_dir>/keyframes.npz``)."""
    e = cfg.experiment
    if e.get("cache"):
        return Path(str(e.cache)).resolve()
    if not e.get("cache_dir"):
        return Path(out_dir).resolve() / "keyframes.npz"
    key = {"scene": scene_params(cfg), "frames": int(e.frames), "fps": float(e.fps), "engine": PIN,
           "threads": engine_threads(cfg)}
    digest = hashlib.sha1(json.dumps(key, sort_keys=True).encode()).hexdigest()[:12]
    return Path(str(e.cache_dir)).resolve() / f"stairs_{digest}" / "keyframes.npz"


def engine_threads(cfg: DictConfig):
    """``experiment.threads``: the engine's OpenMP threads (default 1: deterministic, see
    :func:`torchsurf.sim.simulate`); ``null`` lets the engine use every core (runs then differ)."""
    th = cfg.experiment.get("threads", DEFAULT_THREADS)
    return None if th is None else int(th)


def keyframes_for(cfg: DictConfig, out_dir: Path) -> ParticleKeyframes:
    """The cached keyframes of ``cfg.experiment`` (simulated once when the cache file is missing)."""
    e = cfg.experiment
    cache = cache_path(cfg, out_dir)
    if cache.is_file():
        kf = ParticleKeyframes.load(cache)
        kf.meta = dict(kf.meta, cache_file=str(cache), cache_hit=True)
        return kf
    scene = write_stairs_scene(cache.parent / "scene", frames=int(e.frames), fps=float(e.fps), **scene_params(cfg))
    kf = simulate(scene, cache, frames=int(e.frames), fps=float(e.fps), timeout=float(e.get("timeout", 600)),
                  threads=engine_threads(cfg))
    kf.meta = dict(kf.meta, cache_file=str(cache), cache_hit=False)
    return kf


def signed_volume(v: torch.Tensor, f: torch.Tensor) -> float:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float((a * torch.linalg.cross(b, c)).sum() / 6.0)


def frame_metrics(field, v: torch.Tensor, f: torch.Tensor, t: float) -> Dict[str, float]:
    nan = int((~torch.isfinite(v)).any(-1).sum())
    good = torch.isfinite(v).all(-1)
    ang = ts.mesh.triangle_angles(v, f).min(-1).values
    ang = ang[torch.isfinite(ang)]
    with torch.no_grad():
        val, g = field_value_and_grad(field, v[good], torch.as_tensor(t, dtype=v.dtype, device=v.device))
        dist = val.abs() / torch.linalg.vector_norm(g, dim=-1).clamp_min(torch.finfo(v.dtype).tiny)
    return {"t": t, "nan_vertices": nan,
            "min_angle_deg": math.degrees(float(ang.min())) if ang.numel() else float("nan"),
            "fraction_under_10deg": float((ang < math.radians(10.0)).double().mean()) if ang.numel() else float("nan"),
            "mean_distance": float(dist.mean()), "max_distance": float(dist.max()),
            "volume": signed_volume(v, f)}


def render_frame(path: Path, panels: Sequence[Dict], view, lim, suptitle: str = "", dpi: int = 90) -> None:
    """One PNG: ``panels`` (dicts ``v``, ``f``, ``colors``, ``title``) side by side with fixed axis limits
    ``lim`` (so a sequence of frames does not jump); every frame has the same pixel size (for the GIF)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    fig = plt.figure(figsize=(3.0 * len(panels), 3.2))
    for i, p in enumerate(panels):
        ax = ax3d(fig, (1, len(panels), i + 1), p["title"], view, lim)
        v, f = p["v"].cpu().numpy(), p["f"].cpu().numpy()
        fc = p["colors"].cpu().numpy()[f].mean(1)
        ax.add_collection3d(Poly3DCollection(v[f], facecolors=fc, edgecolors=(0, 0, 0, 0.15), linewidths=0.2))
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    fig.subplots_adjust(left=0.0, right=1.0, bottom=0.0, top=0.85, wspace=0.0)
    fig.savefig(path, dpi=dpi)
    plt.close(fig)


def axis_limits(vs: Sequence[torch.Tensor], ref: Sequence[torch.Tensor] = ()) -> List:
    """Fixed axes for every frame: the reference meshes ``ref`` (the start) whole, the tracked vertices
    ``vs`` up to their 1 %…99 % quantiles (:func:`experiments.render.robust_limits`)."""
    return robust_limits(list(ref) or list(vs), list(vs))


def write_gif(path: Path, pngs: Sequence[Path], fps: float) -> None:
    import imageio.v2 as imageio

    imageio.mimsave(path, [imageio.imread(p) for p in pngs], duration=1000.0 / fps, loop=0)


def run(cfg: DictConfig, out_dir: Path) -> Dict:
    out = current_run(out_dir, cfg)
    out_dir = out.out_dir
    e, dtype, device = cfg.experiment, dtype_of(cfg), device_of(cfg)
    t_sim = time.perf_counter()
    out.at("sph_stairs: simulation (or its cache)")
    kf = keyframes_for(cfg, out_dir)
    sim_wall = time.perf_counter() - t_sim
    field = kf.to_field(radius_factor=float(e.radius_factor), dtype=dtype, device=device)
    n_track = min(int(e.track_frames), kf.times.shape[0] - 1)
    if n_track < 1:
        raise ValueError(f"experiment.track_frames must be >= 1, got {int(e.track_frames)}")
    sub = int(e.substeps)
    times = [float(t) for t in kf.times[: n_track + 1]]
    t0, t1 = times[0], times[-1]
    frame_t = [t0 + k * (t1 - t0) / n_track for k in range(n_track + 1)]
    res, pit = int(cfg.mesh.resolution), int(cfg.mesh.project_iterations)
    v0, f = ts.from_field(field, t0, resolution=res, project_iterations=pit, dtype=dtype, device=device)
    diag = bbox_diagonal(v0)
    colors = checker_colors(v0, diag / 8.0)
    steps = n_track * sub
    # The zero set re-meshed at every frame: its volume is the reference of the tracked meshes' volume.
    out.at("sph_stairs: the zero set re-meshed at every frame")
    ref_volume = [signed_volume(*ts.from_field(field, t, resolution=res, project_iterations=pit, dtype=dtype,
                                               device=device)) for t in frame_t]
    metrics = out.metrics
    metrics.update({"experiment": str(e.name), "dtype": str(dtype).replace("torch.", ""), "device": str(device), "num_particles": kf.num_particles,
                     "particle_radius": kf.particle_radius, "radius_factor": float(e.radius_factor),
                     "threshold": field.threshold, "num_vertices": int(v0.shape[0]), "num_faces": int(f.shape[0]),
                     "keyframe_times": times, "frame_times": frame_t, "tracker_steps": steps,
                     "zero_set_volume": ref_volume, "simulation": kf.meta, "simulation_or_cache_seconds": sim_wall,
                     "methods": {}})
    start = frame_metrics(field, v0, f, t0)
    metrics["start"] = start
    out.checkpoint.restore_metrics(metrics)  # a resumed run: the metrics of the finished methods
    mesh_dir = out_dir / "meshes"
    if cfg.save_meshes:
        mesh_dir.mkdir(exist_ok=True)
        save_ply(out_dir / "start.ply", v0, f, colors)
    trajs: Dict[str, torch.Tensor] = {}
    for name in method_iter(method_names(cfg), cfg):
        out.at(f"sph_stairs: {name}, tracking {steps} steps")
        done = out.checkpoint.done(name)
        if done is not None:  # finished before the run was resumed: its metrics are restored
            trajs[name] = done["frames"]
            continue
        res, _, wall, tracker = track(cfg, field, name, v0, f, t1, steps, t0=t0, save_every=sub, out=out, unit=name,
                                      callback=out.step_callback(f"sph_stairs: {name}", steps, every=1))
        frames = torch.stack([fr.vertices for fr in res.frames]).detach()  # every frame: every `sub` steps
        per = [frame_metrics(field, frames[k], f, frame_t[k]) for k in range(n_track + 1)]
        for k, p in enumerate(per):
            p["volume_drift_rel"] = (p["volume"] - start["volume"]) / abs(start["volume"])
            p["volume_error_rel_vs_zero_set"] = (p["volume"] - ref_volume[k]) / abs(ref_volume[k])
        fallback = tracker.info.get("fallback")
        fallback = [int(x) for x in fallback.tolist()] if isinstance(fallback, torch.Tensor) else fallback
        m = {"frames": per, "seconds_per_frame": wall / n_track, "wall_seconds": wall,
             "fairing_iterations": fairing_iterations(cfg, name),
             "nan_vertices": max(p["nan_vertices"] for p in per),
             "min_angle_deg": min(p["min_angle_deg"] for p in per),
             "final_min_angle_deg": per[-1]["min_angle_deg"],
             "max_fraction_under_10deg": max(p["fraction_under_10deg"] for p in per),
             "final_fraction_under_10deg": per[-1]["fraction_under_10deg"],
             "max_distance": max(p["max_distance"] for p in per),
             "mean_distance": sum(p["mean_distance"] for p in per) / len(per),
             "volume_drift_rel": per[-1]["volume_drift_rel"],
             "volume_error_rel_vs_zero_set": per[-1]["volume_error_rel_vs_zero_set"],
             "speed_guard_fallbacks": fallback,
             "speed_guard_fallbacks_total": sum(fallback) if isinstance(fallback, list) else None,
             # vertices with a doubtful velocity (speed guard, or determined but ill-conditioned): the
             # paper's "wrong local solutions", excluded from the fairing's anchors (SurfaceTracker.suspect_rcond)
             "suspect_vertices": [int(x) for x in tracker.info["suspect"].tolist()],
             "suspect_vertices_total": int(tracker.info["suspect"].sum())}
        metrics["methods"][name] = m
        log.info("sph_stairs: %s done in %.1f s: min angle %.3g°, volume error vs zero set %.3g, NaN vertices %d",
                 name, wall, m["min_angle_deg"], m["volume_error_rel_vs_zero_set"], m["nan_vertices"])
        trajs[name] = frames
        if cfg.save_meshes:
            for k in range(n_track + 1):
                with torch.no_grad():
                    vel = tracker.velocity(frames[k], frame_t[k])
                save_ply(mesh_dir / f"{name}_frame{k:03d}.ply", frames[k], f, colors, velocity=vel)
        out.checkpoint.finish(name, {"frames": frames})
    if cfg.render and trajs:
        view = e.view
        out.at("sph_stairs: rendering")
        lim = axis_limits([tr.reshape(-1, 3) for tr in trajs.values()], ref=[v0])
        frame_dir = out_dir / "frames"
        frame_dir.mkdir(exist_ok=True)
        pngs = []
        for k in range(n_track + 1):
            panels = [{"v": trajs[n][k], "f": f, "colors": colors,
                       "title": f"{method_label(n)}\n(min ∠ {metrics['methods'][n]['frames'][k]['min_angle_deg']:.1f}°)"}
                      for n in trajs]
            pngs.append(frame_dir / f"frame_{k:03d}.png")
            render_frame(pngs[-1], panels, view, lim, suptitle=f"SPH staircase, frame {k}, t = {frame_t[k]:.3f} s")
        metrics["frames_png"] = [str(p.relative_to(out_dir)) for p in pngs]
        write_gif(out_dir / "fig9_stairs.gif", pngs, fps=float(e.get("gif_fps", 4.0)))
        panels = [{"v": v0, "f": f, "colors": colors, "title": f"start t={t0:.3g}"}]
        panels += [{"v": trajs[n][-1], "f": f, "colors": colors, "title": f"{method_label(n)}: t={t1:.3g}"}
                   for n in trajs]
        render_meshes(out_dir / "fig9_stairs.png", panels, view, ncols=len(panels), lim=lim,
                      suptitle="SPH staircase (checker texture of the start positions, carried by the vertices)")
    return out.write()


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

    from .config import setup

    parser = argparse.ArgumentParser(description="tiny sph_stairs run without experiments.run")
    parser.add_argument("--out", default="outputs/sph_stairs_tiny")
    args = parser.parse_args()
    out = Path(args.out).resolve()
    cfg = _tiny_cfg(out)
    setup(cfg)
    result = run(cfg, out)
    print(json.dumps({n: {k: m[k] for k in ("nan_vertices", "min_angle_deg", "max_distance", "volume_drift_rel",
                                            "seconds_per_frame")} for n, m in result["methods"].items()}, indent=1))
