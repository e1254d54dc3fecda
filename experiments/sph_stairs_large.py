"""The staircase fluid with remeshing and topology repair, at any size, against the fluid's own velocity.

``experiment=sph_stairs_large`` (>= 20k particles, 200 frames), ``experiment=sph_stairs_medium`` (about 3k
particles, 30 frames: what was measured), ``experiment=sph_stairs_remesh`` (the default 245-particle
``sph_stairs`` scene with remeshing) all run this module:

1. SPlisHSPlasH (DFSPH, Weiler et al. 2018 viscosity) simulates the scene once, single-threaded by default
   (``experiment.threads``: bit-identical reruns; the keyframe cache is keyed by the thread count), see
   :func:`experiments.sph_stairs.keyframes_for`.
2. The field is the eq-12 blob field of the keyframes on the neighbour grid
   (:class:`torchsurf.sim.GridKeyframedBlobField`).
3. Every method tracks the start zero set with :meth:`torchsurf.SurfaceTracker.track`, with
   :class:`torchsurf.mesh.TopologyRepair` every ``experiment.topology.every`` steps and
   :class:`torchsurf.mesh.Remesher` every ``experiment.remesh.every`` steps; the vertices carry a checker
   colour of their start positions. By default the repair re-extracts the zero set every frame
   (``topology.force``, Müller 2009; colours go over by closest point) and remeshes it
   (``topology.remesh_iterations``): the remesher alone did not keep the minimum angle (see the config).
   Then the frame meshes hardly depend on the method; the method shows in its velocity (item 4), in the
   colours it carries, and within each frame.
4. At every frame (``substeps`` tracker steps) the method's velocity (``tracker.velocity``, with its info)
   gives the number of determined vertices, and its tangential part is compared with the fluid's own
   velocity, the SPH particle velocities interpolated to the vertices with SPlisHSPlasH's cubic kernel
   (support ``4 r``, :func:`torchsurf.sim.fluid_velocity`).

``metrics.json``: per method and frame the columns of ``sph_stairs`` (NaN, min angle, fraction < 10° and
< 20°, distance from the zero set, volume against the start and against the zero set re-meshed at that
frame) and vertices, determined, suspects, topology events, tangential error (mean, median, p90 over the
vertices, absolute and relative to the frame's RMS fluid speed); summaries over the frames (mean and
percentiles); wall seconds per frame for simulation, field, tracking and repair (remesh + topology);
peak memory (this process and the engine's child). Outputs: ``frames/frame_NNN.png``, ``sph_stairs.mp4``
(imageio-ffmpeg, the methods side by side), ``metrics.json``.
"""
from __future__ import annotations

import math
import resource
import time
from pathlib import Path
from typing import Dict, List

import numpy as np
import torch
from omegaconf import DictConfig

import torchsurf as ts
from torchsurf.metrics import bbox_diagonal
from torchsurf.mesh.projection import field_value_and_grad
from torchsurf.sim import GridKeyframedBlobField, fluid_velocity
from torchsurf.sim.fluid import SPH_SUPPORT_FACTOR

from .config import device_of, dtype_of, fairing_iterations, make_tracker, method_names, method_options
from .output import current_run, log
from .render import checker_colors, method_label
from .rigid import method_iter
from .sph_stairs import axis_limits, frame_metrics, keyframes_for, render_frame, signed_volume

__all__ = ["run", "Timed", "tangential_error", "summary"]


class Timed:
    """A tracker hook (remesher or topology repair) that adds its wall time to ``seconds`` and counts calls."""

    def __init__(self, fn) -> None:
        self.fn, self.seconds, self.calls = fn, 0.0, 0

    def __call__(self, *args):
        t = time.perf_counter()
        try:
            return self.fn(*args)
        finally:
            self.seconds += time.perf_counter() - t
            self.calls += 1


def tangential_error(field, v: torch.Tensor, vel: torch.Tensor, ref: torch.Tensor, t: float) -> Dict[str, float]:
    """Tangential parts (plane normal to ``∇f``) of the method's ``vel`` against the fluid's ``ref`` ``(V, 3)``:
    mean, median and 90th percentile of ``|P (vel − ref)|`` over the vertices, absolute and divided by the
    RMS fluid speed of the frame; ``nan_reference``: vertices without a particle in reach (left out)."""
    with torch.no_grad():
        _, g = field_value_and_grad(field, v, torch.as_tensor(t, dtype=v.dtype, device=v.device))
        n = g / torch.linalg.vector_norm(g, dim=-1, keepdim=True).clamp_min(torch.finfo(v.dtype).tiny)
        d = vel - ref
        dt = d - (d * n).sum(-1, keepdim=True) * n
        err = torch.linalg.vector_norm(dt, dim=-1)
        ok = torch.isfinite(err)
        e = err[ok].double()
        speed = float(torch.sqrt((ref[ok] * ref[ok]).sum(-1).mean())) if bool(ok.any()) else float("nan")
        q = torch.quantile(e, torch.tensor([0.5, 0.9], dtype=e.dtype)) if e.numel() else torch.full((2,), float("nan"))
        out = {"mean": float(e.mean()), "median": float(q[0]), "p90": float(q[1]), "fluid_rms_speed": speed,
               "nan_reference": int((~ok).sum())}
    for k in ("mean", "median", "p90"):
        out[f"{k}_rel"] = out[k] / speed if speed > 0 else float("nan")
    return out


def summary(values: List[float]) -> Dict[str, float]:
    """Mean and percentiles (50, 90, max) of per-frame values (NaN ignored)."""
    a = np.asarray([x for x in values if x is not None and math.isfinite(x)], dtype=np.float64)
    if a.size == 0:
        return {"mean": float("nan"), "p50": float("nan"), "p90": float("nan"), "max": float("nan")}
    return {"mean": float(a.mean()), "p50": float(np.percentile(a, 50)), "p90": float(np.percentile(a, 90)),
            "max": float(a.max())}


def _peak_mb() -> Dict[str, float]:
    # ru_maxrss is in KiB on Linux.
    return {"self_mb": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0,
            "children_mb": resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0}


def _remesher(e, target_length: float) -> ts.mesh.Remesher:
    r = e.remesh
    return ts.mesh.Remesher(target_length=float(target_length),
                            lo=float(r.lo), hi=float(r.hi), iterations=int(r.iterations), flip=str(r.flip),
                            relax_weight=float(r.relax_weight), relax=str(r.relax),
                            project_iterations=int(r.project_iterations), sliver_angle=float(r.sliver_angle),
                            max_volume_change=None if r.get("max_volume_change") is None else float(r.max_volume_change))


def _topology(e) -> ts.mesh.TopologyRepair:
    tp = e.topology
    return ts.mesh.TopologyRepair(force=bool(tp.get("force", False)), mode=str(tp.mode), contact_tolerance=float(tp.contact_tolerance),
                                  max_resolution=int(tp.max_resolution))


def write_mp4(path: Path, pngs, fps: float) -> None:
    """The PNG sequence as an H.264 MP4 through imageio-ffmpeg (frames padded to a multiple of 16 pixels)."""
    import imageio.v2 as imageio

    with imageio.get_writer(path, fps=fps, codec="libx264", quality=7, macro_block_size=16) as w:
        for p in pngs:
            w.append_data(imageio.imread(p)[..., :3])


def run(cfg: DictConfig, out_dir: Path) -> Dict:
    out = current_run(out_dir, cfg)
    out_dir = out.out_dir
    e, dtype, device = cfg.experiment, dtype_of(cfg), device_of(cfg)
    timing: Dict[str, float] = {}
    t_sim = time.perf_counter()
    out.at(f"{e.name}: simulation (or its cache)")
    kf = keyframes_for(cfg, out_dir)
    timing["simulation_or_cache_seconds"] = time.perf_counter() - t_sim
    t_field = time.perf_counter()
    field = GridKeyframedBlobField.from_field(kf.to_field(radius_factor=float(e.radius_factor), dtype=dtype,
                                                          device=device))
    n_track = min(int(e.track_frames), kf.times.shape[0] - 1)
    if n_track < 1:
        raise ValueError(f"experiment.track_frames must be >= 1, got {int(e.track_frames)}")
    sub = int(e.substeps)
    t0, t1 = float(kf.times[0]), float(kf.times[n_track])
    frame_t = [t0 + k * (t1 - t0) / n_track for k in range(n_track + 1)]
    res, pit = int(cfg.mesh.resolution), int(cfg.mesh.project_iterations)
    v0, f0 = ts.from_field(field, t0, resolution=res, project_iterations=pit, dtype=dtype, device=device)
    mc_angle = math.degrees(float(ts.mesh.triangle_angles(v0, f0).min()))
    diag = bbox_diagonal(v0)
    colors = checker_colors(v0, diag / 8.0)
    # One target edge length for the whole run (the remesher's own default, the input's mean edge, would
    # drift with every call): experiment.remesh.target_length, else the start mesh's mean edge length.
    target = e.remesh.get("target_length")
    target = float(target) if target is not None else float(ts.MeshTopology(f0, vertices=v0).edge_lengths(v0).mean())
    start_it = int(e.remesh.get("start_iterations", 0)) if e.remesh.get("enabled", True) else 0
    if start_it:  # marching cubes leaves slivers (~1°): the start mesh is remeshed once, shared by every method
        opts = dict(_remesher(e, target).options, iterations=start_it)
        r0 = ts.mesh.remesh(v0, f0, field, t0, {"color": colors}, **opts)
        v0, f0, colors = r0.vertices.detach(), r0.faces, r0.attributes["color"]
    out.at(f"{e.name}: the zero set re-meshed at every frame")
    ref = [ts.from_field(field, t, resolution=res, project_iterations=pit, dtype=dtype, device=device) for t in frame_t]
    ref_volume = [signed_volume(*m) for m in ref]
    ref_angle = [math.degrees(float(ts.mesh.triangle_angles(*m).min())) for m in ref]
    timing["field_seconds"] = time.perf_counter() - t_field  # field + start mesh + per-frame reference meshes
    steps = n_track * sub
    support = SPH_SUPPORT_FACTOR * kf.particle_radius
    metrics = out.metrics
    metrics.update({"experiment": str(e.name), "dtype": str(dtype).replace("torch.", ""), "device": str(device),
                    "num_particles": kf.num_particles, "particle_radius": kf.particle_radius,
                    "radius_factor": float(e.radius_factor), "threshold": field.threshold,
                    "sph_support": support, "marching_cubes_min_angle_deg": mc_angle,
                    "start_remesh_iterations": start_it, "remesh_target_length": target, "num_vertices": int(v0.shape[0]), "num_faces": int(f0.shape[0]),
                    "frames": n_track, "frame_times": frame_t, "tracker_steps": steps,
                    "zero_set_volume": ref_volume, "zero_set_min_angle_deg": ref_angle,
                    "simulation": kf.meta, "timing": timing, "methods": {}})
    metrics["start"] = frame_metrics(field, v0, f0, t0)
    start_volume = metrics["start"]["volume"]
    eng = kf.meta.get("simulate_seconds")
    timing["simulation_seconds_per_frame"] = (float(eng) / int(kf.meta.get("frames", n_track))
                                              if eng is not None else None)
    timing["field_seconds_per_frame"] = timing["field_seconds"] / (n_track + 1)
    meshes: Dict[str, list] = {}
    for name in method_iter(method_names(cfg), cfg):
        out.at(f"{name}: tracking {steps} steps with remeshing and topology repair")
        remesher = Timed(_remesher(e, target)) if e.remesh.get("enabled", True) else None
        topo_repair = _topology(e)
        topology = Timed(topo_repair) if e.topology.get("enabled", True) else None
        tracker = make_tracker(cfg, field, name, callback=out.step_callback(f"{e.name}: {name}", steps, every=sub))
        tracker.remesh, tracker.remesh_every = remesher, int(e.remesh.every)
        tracker.topology, tracker.topology_every = topology, int(e.topology.every)
        repairs: List[str] = []
        if topology is not None:
            inner = topology.fn
            after = dict(_remesher(e, target).options, iterations=int(e.topology.get("remesh_iterations", 0)))

            def repaired(v, f, fld, t, attrs, _inner=inner, _after=after):
                # A repair re-extracts by marching cubes (slivers of ~1°): remesh it as the start mesh was.
                v, f, attrs, events = _inner(v, f, fld, t, attrs)
                repairs.append(_inner.last_repair)
                if _inner.last_repair != "none" and _after["iterations"]:
                    r = ts.mesh.remesh(v, f, fld, t, attrs, **_after)
                    v, f, attrs = r.vertices, r.faces, r.attributes
                return v, f, attrs, events
            topology.fn = repaired
        t_start = time.perf_counter()
        with torch.no_grad():
            result = tracker.track(v0, f0, t0, t1, steps, attributes={"color": colors}, save_every=sub)
        wall = time.perf_counter() - t_start
        repair_s = (remesher.seconds if remesher else 0.0) + (topology.seconds if topology else 0.0)
        info = result.info
        frames = [fr for fr in result.frames]
        if len(frames) != n_track + 1:
            raise RuntimeError(f"expected {n_track + 1} saved frames, got {len(frames)}")
        per, out.where = [], f"{e.name}: {name}, frame metrics"
        t_eval = time.perf_counter()
        for k, fr in enumerate(frames):
            v, f = fr.vertices.detach(), fr.faces
            p = frame_metrics(field, v, f, frame_t[k])
            ang = ts.mesh.triangle_angles(v, f).min(-1).values
            p["fraction_under_20deg"] = float((ang < math.radians(20.0)).double().mean())
            p["num_vertices"] = int(v.shape[0])
            p["volume_drift_rel"] = (p["volume"] - start_volume) / abs(start_volume)
            p["volume_error_rel_vs_zero_set"] = (p["volume"] - ref_volume[k]) / abs(ref_volume[k])
            with torch.no_grad():
                vel, vinfo = ts.surface_velocity(field, v, frame_t[k], method=name, return_info=True,
                                                 **method_options(cfg, name, faces=f, num_vertices=v.shape[0]))
                fluid = fluid_velocity(field, v, frame_t[k], support)
            det = vinfo.get("determined")
            p["determined"] = int(det.sum()) if isinstance(det, torch.Tensor) else None
            p["velocity_nan"] = int((~torch.isfinite(vel)).any(-1).sum())
            p["tangential_error"] = tangential_error(field, v, vel.to(v.dtype), fluid.to(v.dtype), frame_t[k])
            # steps (k-1)*sub+1 .. k*sub end in this frame
            lo, hi = (k - 1) * sub, k * sub
            p["suspect"] = int(info["suspect"][lo:hi].max()) if k else 0
            p["topology_events"] = int(info["topology_events"][lo:hi].sum()) if k else 0
            per.append(p)
        eval_s = time.perf_counter() - t_eval
        te = [p["tangential_error"] for p in per[1:]] or [per[0]["tangential_error"]]
        m = {"frames": per, "wall_seconds": wall, "fairing_iterations": fairing_iterations(cfg, name),
             "tracking_seconds_per_frame": (wall - repair_s) / n_track,
             "repair_seconds_per_frame": repair_s / n_track,
             "remesh_seconds": remesher.seconds if remesher else 0.0,
             "topology_seconds": topology.seconds if topology else 0.0,
             "frame_metrics_seconds": eval_s,
             "repairs": {kind: repairs.count(kind) for kind in ("none", "local", "global")},
             "nan_vertices": max(p["nan_vertices"] for p in per),
             "velocity_nan": max(p["velocity_nan"] for p in per),
             "min_angle_deg": min(p["min_angle_deg"] for p in per),
             "min_angle_deg_per_frame": [p["min_angle_deg"] for p in per],
             "max_fraction_under_10deg": max(p["fraction_under_10deg"] for p in per),
             "max_fraction_under_20deg": max(p["fraction_under_20deg"] for p in per),
             "max_distance": max(p["max_distance"] for p in per),
             "volume_drift_rel": per[-1]["volume_drift_rel"],
             "volume_error_rel_vs_zero_set": per[-1]["volume_error_rel_vs_zero_set"],
             "max_abs_volume_error_rel_vs_zero_set": max(abs(p["volume_error_rel_vs_zero_set"]) for p in per),
             "vertices_per_frame": [p["num_vertices"] for p in per],
             "determined_per_frame": [p["determined"] for p in per],
             "suspect_per_frame": [p["suspect"] for p in per],
             "suspect_vertices_total": int(info["suspect"].sum()),
             "speed_guard_fallbacks_total": int(info["fallback"].sum()),
             "topology_events_total": int(info["topology_events"].sum()),
             "remesh_calls": len(info.get("remesh", [])),
             "tangential_error_mean": summary([x["mean"] for x in te]),
             "tangential_error_mean_rel": summary([x["mean_rel"] for x in te]),
             "tangential_error_median_rel": summary([x["median_rel"] for x in te]),
             "tangential_error_p90_rel": summary([x["p90_rel"] for x in te]),
             "peak_memory": _peak_mb()}
        metrics["methods"][name] = m
        log.info("%s: %s done in %.1f s (repair %.1f s): min angle %.3g°, max frac<20° %.3g, volume err vs zero set "
                 "%.3g, NaN %d, events %d, suspects %d, tangential err (rel, mean over frames) %.3g", e.name, name, wall,
                 repair_s, m["min_angle_deg"], m["max_fraction_under_20deg"], m["volume_error_rel_vs_zero_set"],
                 m["nan_vertices"], m["topology_events_total"], m["suspect_vertices_total"],
                 m["tangential_error_mean_rel"]["mean"])
        meshes[name] = [(fr.vertices.detach(), fr.faces, fr.attributes["color"]) for fr in frames]
        out.write(complete=False)  # partial metrics after every method (long runs)
    metrics["peak_memory"] = _peak_mb()
    if cfg.render and meshes:
        t_r = time.perf_counter()
        out.at(f"{e.name}: rendering")
        lim = axis_limits([fr[0] for ms in meshes.values() for fr in ms], ref=[v0])
        frame_dir = out_dir / "frames"
        frame_dir.mkdir(exist_ok=True)
        pngs = []
        for k in range(n_track + 1):
            panels = [{"v": meshes[n][k][0], "f": meshes[n][k][1], "colors": meshes[n][k][2],
                       "title": f"{method_label(n)}\n(min ∠ {metrics['methods'][n]['frames'][k]['min_angle_deg']:.1f}°)"}
                      for n in meshes]
            pngs.append(frame_dir / f"frame_{k:03d}.png")
            render_frame(pngs[-1], panels, e.view, lim,
                         suptitle=f"SPH staircase ({kf.num_particles} particles), frame {k}, t = {frame_t[k]:.3f} s")
        metrics["frames_png"] = [str(p.relative_to(out_dir)) for p in pngs]
        write_mp4(out_dir / "sph_stairs.mp4", pngs, fps=float(e.get("video_fps", 10.0)))
        metrics["video"] = "sph_stairs.mp4"
        timing["render_seconds"] = time.perf_counter() - t_r
    return out.write()


def join_videos(run_dirs, out_path: Path, fps: float) -> Path:
    """Put the ``frames/frame_NNN.png`` of several runs (e.g. the methods split over parallel processes) side
    by side and write them as one MP4; returns ``out_path``."""
    import imageio.v2 as imageio

    run_dirs = [Path(d) for d in run_dirs]
    names = sorted(p.name for p in (run_dirs[0] / "frames").glob("frame_*.png"))
    if not names:
        raise ValueError(f"no frames/frame_*.png in {run_dirs[0]}")
    out_path = Path(out_path)
    tmp = out_path.parent / (out_path.stem + "_frames")
    tmp.mkdir(parents=True, exist_ok=True)
    pngs = []
    for name in names:
        imgs = [imageio.imread(d / "frames" / name)[..., :3] for d in run_dirs]
        h = min(i.shape[0] for i in imgs)
        pngs.append(tmp / name)
        imageio.imwrite(pngs[-1], np.concatenate([i[:h] for i in imgs], axis=1))
    write_mp4(out_path, pngs, fps)
    return out_path


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description="join the frames of sph_stairs_large runs into one MP4")
    parser.add_argument("runs", nargs="+", help="run directories (their frames/ side by side, in this order)")
    parser.add_argument("--out", required=True)
    parser.add_argument("--fps", type=float, default=8.0)
    args = parser.parse_args()
    print(join_videos(args.runs, Path(args.out), args.fps))
