"""Figs 1/2 (2D): computed surface velocity vs its normal part on a translating circle and a rotating shape.

For each scene and method: the velocity on the start polyline (blue arrows), its normal part (red), the
exact material velocity (green); then the polyline tracked over the motion, against the exact end.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Dict

import torch
from omegaconf import DictConfig

import torchsurf as ts

from .common import (bbox_diagonal, dtype_of, error_metrics, method_iter, method_names, track, velocity_error,
                     vertex_error, write_metrics)


def make_scenes(cfg: DictConfig):
    e, dtype = cfg.experiment, dtype_of(cfg)
    tr = e.translate
    blob = ts.BlobField(torch.tensor([list(c) for c in tr.centers], dtype=dtype), radii=float(tr.radius),
                        threshold=float(e.threshold))
    translate = ts.RigidMotion(blob, 0.0, linear_velocity=torch.tensor(list(tr.velocity), dtype=dtype))
    ro = e.rotate
    blob = ts.BlobField(torch.tensor([list(c) for c in ro.centers], dtype=dtype),
                        radii=torch.tensor(list(ro.radii), dtype=dtype), threshold=float(e.threshold))
    rotate = ts.RigidMotion(blob, float(ro.angular_velocity))
    t_rot = float(ro.revolutions) * 2.0 * math.pi / float(ro.angular_velocity)
    steps_rot = max(1, int(round(float(ro.revolutions) * int(cfg.time.steps_per_revolution))))
    return {"translate": (translate, float(tr.duration), int(cfg.time.steps)), "rotate": (rotate, t_rot, steps_rot)}


def normal_part(field, x: Tensor, t: float, v: Tensor) -> Tensor:
    _, g = ts.mesh.field_value_and_grad(field, x, torch.as_tensor(t, dtype=x.dtype))
    n = g / torch.linalg.vector_norm(g, dim=-1, keepdim=True)
    return (v * n).sum(-1, keepdim=True) * n


Tensor = torch.Tensor


def _plot(path: Path, scenes: Dict, results: Dict, stride: int) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    names = list(next(iter(results.values())).keys())
    fig, axes = plt.subplots(len(scenes), len(names), figsize=(3.6 * len(names), 3.6 * len(scenes)), squeeze=False)
    for i, (scene, r) in enumerate(results.items()):
        for j, name in enumerate(names):
            ax, d = axes[i, j], r[name]
            v0, f = d["v0"].numpy(), d["faces"].numpy()
            for a, b in f:
                ax.plot(v0[[a, b], 0], v0[[a, b], 1], color="0.6", lw=1)
            end, exact = d["end"].numpy(), d["exact_end"].numpy()
            for a, b in f:
                ax.plot(exact[[a, b], 0], exact[[a, b], 1], color="0.8", lw=1, ls="--")
                ax.plot(end[[a, b], 0], end[[a, b], 1], color="tab:purple", lw=0.8)
            s = slice(None, None, stride)
            pts = torch.cat([d["v0"], d["end"], d["exact_end"]]).numpy()
            lo, hi = pts.min(0), pts.max(0)
            size = float((hi - lo).max())
            # arrows: the fastest exact material velocity is drawn 0.25 × the figure's extent long
            speed = float(torch.linalg.vector_norm(d["exact"], dim=-1).max())
            kw = dict(angles="xy", scale_units="xy", scale=speed / (0.25 * size), width=0.004)
            c, half = (hi + lo) / 2, 0.5 * size + 0.3 * size
            ax.set_xlim(c[0] - half, c[0] + half)
            ax.set_ylim(c[1] - half, c[1] + half)
            ax.quiver(v0[s, 0], v0[s, 1], *d["exact"].numpy()[s].T, color="tab:green", alpha=0.6, **kw)
            ax.quiver(v0[s, 0], v0[s, 1], *d["normal"].numpy()[s].T, color="tab:red", **kw)
            ax.quiver(v0[s, 0], v0[s, 1], *d["velocity"].numpy()[s].T, color="tab:blue", **kw)
            m = d["metrics"]
            ax.set_title(f"{scene} / {name}\nvel err {m['mean_velocity_error_rel']:.2g}, "
                         f"vertex err {m['mean_vertex_error']:.2g}", fontsize=9)
            ax.set_aspect("equal")
            ax.set_xticks([])
            ax.set_yticks([])
    fig.suptitle("blue: computed velocity, red: its normal part, green: exact; grey: start, "
                 "purple: tracked end, dashed: exact end", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(cfg: DictConfig, out_dir: Path) -> Dict:
    out_dir = Path(out_dir)
    scenes = make_scenes(cfg)
    metrics: Dict = {"experiment": str(cfg.experiment.name), "scenes": {}, "methods": {}}
    results: Dict = {}
    start = time.perf_counter()
    for scene, (field, t1, steps) in scenes.items():
        v0, f = ts.from_field(field, 0.0, resolution=int(cfg.mesh.resolution),
                              project_iterations=int(cfg.mesh.project_iterations), dtype=dtype_of(cfg))
        diag = bbox_diagonal(v0)
        metrics["scenes"][scene] = {"num_vertices": int(v0.shape[0]), "bbox_diagonal": diag, "t_end": t1, "steps": steps}
        results[scene] = {}
        for name in method_iter(method_names(cfg), cfg):
            m, v = velocity_error(field, v0, 0.0, name, cfg, f)
            traj, wall = track(cfg, field, name, v0, f, t1, steps)
            err = vertex_error(field, v0, traj[-1], t1)
            m.update(error_metrics(err, diag))
            m["wall_seconds"] = wall
            metrics["methods"].setdefault(name, {})[scene] = m
            results[scene][name] = {"v0": v0, "faces": f, "velocity": v, "normal": normal_part(field, v0, 0.0, v).detach(),
                                    "exact": field.material_velocity(v0, 0.0), "end": traj[-1],
                                    "exact_end": field.material_position(v0, t1), "metrics": m}
    # top-level summary per method: the rotating scene is the informative one (translation: TV exact too)
    for name, per in metrics["methods"].items():
        for k in ("mean_vertex_error", "max_vertex_error", "mean_vertex_error_rel", "mean_velocity_error_rel"):
            per[k] = per["rotate"][k]
        per["wall_seconds"] = sum(per[s]["wall_seconds"] for s in scenes)
    metrics["wall_seconds"] = time.perf_counter() - start
    if cfg.render:
        _plot(out_dir / "fig1_2_circle2d.png", scenes, results, int(cfg.experiment.arrow_stride))
    return write_metrics(out_dir, cfg, metrics)
