"""The rigid-scene runner: track the start mesh of a rigidly moving field with every configured method and
measure it against the exact material motion (``RigidMotion.material_position``).

Metrics come from :mod:`torchsurf.metrics`; outputs are written through :mod:`experiments.output` and
figures through :mod:`experiments.render`.
"""
from __future__ import annotations

import time
from pathlib import Path
from typing import Dict, Optional, Tuple

import torch
from omegaconf import DictConfig
from torch import Tensor
from tqdm.auto import tqdm

import torchsurf as ts
from torchsurf.metrics import bbox_diagonal, error_summary, mesh_quality, velocity_error, vertex_error

from .config import device_of, dtype_of, fairing_iterations, make_tracker, method_names, method_options
from .output import RunOutput, current_run, log, save_ply
from .render import checker_colors, error_colors, method_label, render_meshes, robust_max

__all__ = ["start_mesh", "track", "velocity_metrics", "vertex_metrics", "method_iter", "rigid_experiment"]


def start_mesh(cfg: DictConfig, field, t: float = 0.0) -> Tuple[Tensor, Tensor]:
    """The start mesh of ``field`` at ``t`` (``mesh`` group), on the run's dtype and device."""
    return ts.from_field(field, t, resolution=int(cfg.mesh.resolution),
                         project_iterations=int(cfg.mesh.project_iterations), dtype=dtype_of(cfg),
                         device=device_of(cfg))


def method_iter(names, cfg: DictConfig):
    return tqdm(list(names), desc="methods", disable=not bool(cfg.progress))


def track(cfg: DictConfig, field, method: str, vertices: Tensor, faces: Tensor, t1: float, steps: int,
          callback=None) -> Tuple[Tensor, float]:
    """Run one tracker from ``t = 0`` to ``t1``; returns ``(trajectory (steps+1, V, D), wall seconds)``."""
    tracker = make_tracker(cfg, field, method, callback=callback)
    start = time.perf_counter()
    with torch.no_grad():
        traj = tracker(vertices, faces, 0.0, float(t1), int(steps))
    return traj.detach(), time.perf_counter() - start


def velocity_metrics(field, x: Tensor, t: float, method: str, cfg: DictConfig,
                     faces: Optional[Tensor] = None) -> Tuple[Dict[str, float], Tensor]:
    """Relative velocity error ``|v − v*|/|v*|`` on ``x`` (mean, median, p90, max) and the fraction of
    determined points; returns ``(metrics, v (N, D))``."""
    opts = method_options(cfg, method, faces, x.shape[0])
    with torch.no_grad():
        v, info = ts.surface_velocity(field, x, float(t), method=method, return_info=True, **opts)
        rel = velocity_error(v, field.material_velocity(x, float(t)))
    s = error_summary(rel)
    return {"mean_velocity_error_rel": s["mean"], "median_velocity_error_rel": s["median"],
            "p90_velocity_error_rel": s["p90"], "max_velocity_error_rel": s["max"],
            "determined_fraction": float(info["determined"].double().mean())}, v


def vertex_metrics(err: Tensor, diag: float) -> Dict[str, float]:
    """Mean, median, p90, max of the vertex errors ``err`` ``(V,)``, absolute and divided by ``diag``."""
    out: Dict[str, float] = {}
    for scale, suffix in ((1.0, ""), (diag, "_rel")):
        s = error_summary(err, scale=scale)
        out.update({f"{k}_vertex_error{suffix}": s[k] for k in ("mean", "median", "p90", "max")})
    return out


def _recording(last: Dict, then):
    """A tracker callback ``(step, t, x)`` that keeps the last step's ``x`` in ``last`` and calls ``then``."""

    def callback(step: int, t: float, x: Tensor) -> None:
        last["step"], last["x"] = step, x.detach()
        then(step, t, x)

    return callback


def rigid_experiment(cfg: DictConfig, out_dir: Path, field, t1: float, steps: int, figure: str,
                     revolutions: Optional[int] = None, view=None, title: str = "") -> Dict:
    """Track the start mesh of a rigidly moving blob field with every configured method; write outputs.

    Per method: end-of-run vertex errors (against the rigid map of the start vertices), the error
    averaged over all steps (a method that does not follow a rotation can look fine after whole
    revolutions but not in between), per-revolution errors when ``revolutions`` is given, the start-mesh
    velocity error, mesh quality at the end, wall time. A method interrupted by Ctrl-C leaves its metrics
    at the last finished step (``"complete": false``).
    """
    out: RunOutput = current_run(out_dir, cfg)
    v0, f = start_mesh(cfg, field)
    diag = bbox_diagonal(v0)
    colors = checker_colors(v0, diag / 6.0)  # ~6 checker cells across the body
    view = view if view is not None else cfg.experiment.view
    dt = float(t1) / int(steps)  # the tracker's own step times: t_k = k dt
    q0 = mesh_quality(v0, f)
    metrics = out.metrics
    metrics.update({"experiment": str(cfg.experiment.name), "dtype": str(v0.dtype).replace("torch.", ""),
                    "device": str(v0.device), "num_vertices": int(v0.shape[0]), "num_faces": int(f.shape[0]),
                    "bbox_diagonal": diag, "t_end": float(t1), "steps": int(steps),
                    "min_triangle_angle_start_deg": q0["min_angle_deg"],
                    "edge_length_spread_start": q0["edge_length_spread"], "methods": {}})
    if cfg.save_meshes:
        save_ply(out.out_dir / "start.ply", v0, f, colors, velocity=field.material_velocity(v0, 0.0))
    ends, errs = {}, {}
    total_start = time.perf_counter()
    for name in method_iter(method_names(cfg), cfg):
        m: Dict = {"complete": False}
        metrics["methods"][name] = m
        out.at(f"{cfg.experiment.name}: {name}, velocity on the start mesh")
        m.update(velocity_metrics(field, v0, 0.0, name, cfg, f)[0])
        out.at(f"{cfg.experiment.name}: {name}, tracking {int(steps)} steps")
        last = {"step": 0, "x": v0}
        try:
            traj, wall = track(cfg, field, name, v0, f, t1, steps,
                               callback=_recording(last, out.step_callback(f"{cfg.experiment.name}: {name}", int(steps))))
        except KeyboardInterrupt:  # what was reached, then let run_experiment write it
            k = int(last["step"])
            m.update({"steps_done": k, "t": k * dt})
            m.update(vertex_metrics(vertex_error(last["x"], field.material_position(v0, k * dt)), diag))
            raise
        err_t = torch.stack([vertex_error(traj[k], field.material_position(v0, k * dt)) for k in range(traj.shape[0])])
        err = err_t[-1]
        m.update(vertex_metrics(err, diag))
        m["time_mean_vertex_error"] = float(err_t.mean())
        m["time_mean_vertex_error_rel"] = float(err_t.mean()) / diag
        if revolutions:
            per = int(steps) // int(revolutions)
            m["per_revolution_mean_error"] = [float(err_t[k * per].mean()) for k in range(1, int(revolutions) + 1)]
        q = mesh_quality(traj[-1], f)
        m["min_triangle_angle_end_deg"] = q["min_angle_deg"]
        m["fraction_below_20deg_end"] = q["fraction_below_20deg"]
        m["edge_length_spread_end"] = q["edge_length_spread"]  # var/mean² of the edge lengths
        m["nan_vertices"] = int((~torch.isfinite(traj[-1])).any(-1).sum())
        m["wall_seconds"] = wall
        m["fairing_iterations"] = fairing_iterations(cfg, name)
        m["steps_done"], m["complete"] = int(steps), True
        log.info("%s: %s done in %.1f s: mean vertex error / diagonal %.3g, averaged over the run %.3g",
                 cfg.experiment.name, name, wall, m["mean_vertex_error_rel"], m["time_mean_vertex_error_rel"])
        ends[name], errs[name] = traj[-1], err
        if cfg.save_meshes:
            with torch.no_grad():
                vel = ts.surface_velocity(field, traj[-1], float(t1), method=name,
                                          **method_options(cfg, name, f, traj.shape[1]))
            save_ply(out.out_dir / f"end_{name}.ply", traj[-1], f, colors, velocity=vel, error=err)
        if cfg.experiment.get("save_trajectory"):
            torch.save({"trajectory": traj.float().cpu(), "faces": f.cpu()}, out.out_dir / f"trajectory_{name}.pt")
    metrics["wall_seconds"] = time.perf_counter() - total_start
    if cfg.render and ends:
        out.at(f"{cfg.experiment.name}: rendering")
        render_rigid(out.out_dir, figure, field, v0, f, colors, float(t1), ends, errs, diag, view, title)
    return out.write()


def render_rigid(out_dir: Path, figure: str, field, v0: Tensor, f: Tensor, colors: Tensor, t1: float,
                 ends: Dict[str, Tensor], errs: Dict[str, Tensor], diag: float, view, title: str) -> None:
    """``<figure>_texture.png`` (the carried checker texture) and ``<figure>_error.png`` (vertex error, one
    colour bar for every panel, clipped at the 99th percentile)."""
    exact = field.material_position(v0, t1)
    legend = "paper's methods: normal, total, curvature; beyond the paper: isometric"
    panels = [{"v": v0, "f": f, "colors": colors, "title": "start", "reference": True}]
    panels += [{"v": ends[n], "f": f, "colors": colors, "title": f"{method_label(n)}: end", "center_on": exact}
               for n in ends]
    render_meshes(Path(out_dir) / f"{figure}_texture.png", panels, view, ncols=len(panels),
                  suptitle=f"{title}\nchecker texture carried by the vertices ({legend})")
    vmax, clipped = robust_max(list(errs.values()))
    panels = [{"v": exact, "f": f, "colors": colors, "title": "exact end", "reference": True}]
    panels += [{"v": ends[n], "f": f, "colors": error_colors(errs[n], vmax), "center_on": exact,
                "title": f"{method_label(n)}\nmean err / diag {float(errs[n].mean()) / diag:.3g}"} for n in ends]
    render_meshes(Path(out_dir) / f"{figure}_error.png", panels, view, ncols=len(panels),
                  suptitle=f"{title}\ncolour: vertex error at the end ({legend})",
                  colorbar={"label": f"vertex error |x − x*| (length units; bbox diagonal {diag:.3g})",
                            "vmax": vmax, "clipped": clipped})
