"""Figs 1/2 (2D): computed surface velocity vs its normal part on a translating circle and a rotating shape.

For each scene and method: the velocity on the start polyline (blue arrows), its normal part (red), the
exact material velocity (green); then the polyline tracked over the motion, against the exact end. Each
panel's title gives the median relative velocity error (the statistic the README quotes) and the mean
vertex error over the bounding-box diagonal.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Dict

import torch
from omegaconf import DictConfig
from torch import Tensor

import torchsurf as ts
from torchsurf.metrics import bbox_diagonal, vertex_error

from .config import method_names, tensor
from .output import current_run, log
from .render import PAPER_METHODS, method_label, robust_limits
from .rigid import method_iter, start_mesh, track, velocity_metrics, vertex_metrics


def make_scenes(cfg: DictConfig):
    e = cfg.experiment
    tr = e.translate
    blob = ts.BlobField(tensor(cfg, tr.centers), radii=float(tr.radius), threshold=float(e.threshold))
    translate = ts.RigidMotion(blob, 0.0, linear_velocity=tensor(cfg, tr.velocity))
    ro = e.rotate
    blob = ts.BlobField(tensor(cfg, ro.centers), radii=tensor(cfg, ro.radii), threshold=float(e.threshold))
    rotate = ts.RigidMotion(blob, float(ro.angular_velocity))
    t_rot = float(ro.revolutions) * 2.0 * math.pi / float(ro.angular_velocity)
    steps_rot = max(1, int(round(float(ro.revolutions) * int(cfg.time.steps_per_revolution))))
    return {"translate": (translate, float(tr.duration), int(cfg.time.steps)), "rotate": (rotate, t_rot, steps_rot)}


def normal_part(field, x: Tensor, t: float, v: Tensor) -> Tensor:
    _, g = ts.mesh.field_value_and_grad(field, x, torch.as_tensor(t, dtype=x.dtype, device=x.device))
    n = g / torch.linalg.vector_norm(g, dim=-1, keepdim=True)
    return (v * n).sum(-1, keepdim=True) * n


def _plot(path: Path, results: Dict, stride: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    names = list(next(iter(results.values())).keys())
    fig, axes = plt.subplots(len(results), len(names), figsize=(3.6 * len(names), 4.2 * len(results)), squeeze=False)
    for i, (scene, r) in enumerate(results.items()):
        for j, name in enumerate(names):
            ax, d = axes[i, j], {k: (x.detach().cpu().double().numpy() if isinstance(x, Tensor) else x)
                                 for k, x in r[name].items()}
            v0, f, end, exact = d["v0"], r[name]["faces"].cpu().numpy(), d["end"], d["exact_end"]
            # axes: the start and the exact end, widened to the tracked polyline's 1 %…99 % quantiles
            lim = robust_limits([r[name]["v0"], r[name]["exact_end"]], [r[name]["end"]], pad=0.6)
            lo, hi = np.array([a for a, _ in lim]), np.array([b for _, b in lim])
            off = int((~(np.isfinite(end).all(-1) & (end >= lo).all(-1) & (end <= hi).all(-1))).sum())
            for a, b in f:
                ax.plot(v0[[a, b], 0], v0[[a, b], 1], color="0.6", lw=1)
                ax.plot(exact[[a, b], 0], exact[[a, b], 1], color="0.8", lw=1, ls="--")
                ax.plot(end[[a, b], 0], end[[a, b], 1], color="tab:purple", lw=0.8)
            s = slice(None, None, stride)
            size = float((hi - lo).max())
            # arrows: the fastest exact material velocity is drawn 0.25 × the axes' extent long
            speed = float(np.linalg.norm(d["exact"], axis=-1).max())
            kw = dict(angles="xy", scale_units="xy", scale=speed / (0.25 * size), width=0.004)
            ax.set_xlim(lo[0], hi[0])
            ax.set_ylim(lo[1], hi[1])
            ax.quiver(v0[s, 0], v0[s, 1], *d["exact"][s].T, color="tab:green", alpha=0.6, **kw)
            ax.quiver(v0[s, 0], v0[s, 1], *d["normal"][s].T, color="tab:red", **kw)
            ax.quiver(v0[s, 0], v0[s, 1], *d["velocity"][s].T, color="tab:blue", **kw)
            m = d["metrics"]
            ax.set_title(f"{scene} / {method_label(name)}\nmedian vel err {m['median_velocity_error_rel']:.2g}, "
                         f"mean vertex err/diag {m['mean_vertex_error_rel']:.2g}"
                         + (f"\n{off} vertices off the axes" if off else ""), fontsize=8)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
    paper = ", ".join(n for n in names if n in PAPER_METHODS)
    beyond = ", ".join(n for n in names if n not in PAPER_METHODS) or "none"
    fig.suptitle("blue: computed velocity, red: its normal part, green: exact; grey: start, purple: tracked end, "
                 f"dashed: exact end\nvelocity errors relative |v − v*|/|v*|; paper's methods: {paper}; "
                 f"beyond the paper: {beyond}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(cfg: DictConfig, out_dir: Path) -> Dict:
    out = current_run(out_dir, cfg)
    scenes = make_scenes(cfg)
    metrics = out.metrics
    metrics.update({"experiment": str(cfg.experiment.name), "scenes": {}, "methods": {}})
    results: Dict = {}
    start = time.perf_counter()
    for scene, (field, t1, steps) in scenes.items():
        v0, f = start_mesh(cfg, field)
        diag = bbox_diagonal(v0)
        metrics["scenes"][scene] = {"num_vertices": int(v0.shape[0]), "bbox_diagonal": diag, "t_end": t1,
                                    "steps": steps}
        results[scene] = {}
        for name in method_iter(method_names(cfg), cfg):
            out.at(f"circle2d: {scene} / {name}")
            m, v = velocity_metrics(field, v0, 0.0, name, cfg, f)
            traj, wall = track(cfg, field, name, v0, f, t1, steps,
                               callback=out.step_callback(f"circle2d: {scene} / {name}", steps))
            err = vertex_error(traj[-1], field.material_position(v0, t1))
            m.update(vertex_metrics(err, diag))
            m["wall_seconds"] = wall
            metrics["methods"].setdefault(name, {})[scene] = m
            log.info("circle2d: %s / %s: median velocity error %.3g, mean vertex error / diagonal %.3g", scene,
                     name, m["median_velocity_error_rel"], m["mean_vertex_error_rel"])
            results[scene][name] = {"v0": v0, "faces": f, "velocity": v, "normal": normal_part(field, v0, 0.0, v).detach(),
                                    "exact": field.material_velocity(v0, 0.0), "end": traj[-1],
                                    "exact_end": field.material_position(v0, t1), "metrics": m}
    # top-level summary per method: the rotating scene is the informative one (translation: TV exact too)
    for name, per in metrics["methods"].items():
        for k in ("mean_vertex_error", "max_vertex_error", "mean_vertex_error_rel", "mean_velocity_error_rel",
                  "median_velocity_error_rel"):
            per[k] = per["rotate"][k]
        per["wall_seconds"] = sum(per[s]["wall_seconds"] for s in scenes)
    metrics["wall_seconds"] = time.perf_counter() - start
    if cfg.render:
        out.at("circle2d: rendering")
        _plot(out.out_dir / "fig1_2_circle2d.png", results, int(cfg.experiment.arrow_stride))
    return out.write()
