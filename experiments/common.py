"""Shared pieces of the paper's experiments: fields, trackers, metrics, PLY/PNG/JSON output."""
from __future__ import annotations

import json
import math
import time
from pathlib import Path
from typing import Dict, Iterable, List, Optional, Sequence, Tuple

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor
from tqdm.auto import tqdm

import torchsurf as ts

__all__ = ["setup", "dtype_of", "make_tracker", "track", "vertex_error", "error_metrics", "checker_colors",
           "error_colors", "save_ply", "write_metrics", "render_meshes", "method_names", "bbox_diagonal"]


def dtype_of(cfg: DictConfig) -> torch.dtype:
    return {"float64": torch.float64, "float32": torch.float32}[str(cfg.dtype)]


def setup(cfg: DictConfig) -> None:
    """Determinism: fixed seed and (optionally) thread count; no randomness is used anywhere else."""
    torch.manual_seed(int(cfg.seed))
    np.random.seed(int(cfg.seed))
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))


def method_names(cfg: DictConfig) -> List[str]:
    names = list(cfg.method.names)
    bad = [n for n in names if n not in ts.METHODS]
    if bad:
        raise ValueError(f"unknown method(s) {bad}; known: {sorted(ts.METHODS)}")
    return names


def method_options(cfg: DictConfig, method: str, faces: Optional[Tensor] = None,
                   num_vertices: Optional[int] = None) -> Dict:
    """The options of ``ts.surface_velocity`` for ``method`` from the ``method`` config group (and, for
    ``"isometric"`` outside the tracker, the mesh's edges from ``faces``)."""
    opts: Dict = {}
    if method == "curvature" and cfg.method.get("total_weight") is not None:
        opts["total_weight"] = float(cfg.method.total_weight)
    if method == "isometric":
        opts["isometry_weight"] = float(cfg.method.get("isometry_weight", 10.0))
        if cfg.method.get("preconditioner") is not None:
            opts["preconditioner"] = str(cfg.method.preconditioner)
        if faces is not None:
            opts["edges"] = ts.MeshTopology(faces, num_vertices=num_vertices).edges
    return opts


def revolution_schedule(cfg: DictConfig) -> Tuple[int, float, int]:
    """``(revolutions, end time, steps)`` of a rotating scene from ``experiment.revolutions``,
    ``experiment.angular_velocity`` and ``time.steps_per_revolution``."""
    revs = int(cfg.experiment.revolutions)
    return revs, revs * 2.0 * math.pi / float(cfg.experiment.angular_velocity), revs * int(cfg.time.steps_per_revolution)


def fairing_iterations(cfg: DictConfig, method: str) -> int:
    """Fairing passes per step that ``method`` gets (0 for the methods in ``fairing.off_for``)."""
    return 0 if method in list(cfg.fairing.get("off_for", [])) else int(cfg.fairing.iterations)


def make_tracker(cfg: DictConfig, field, method: str, progress: Optional[bool] = None) -> ts.SurfaceTracker:
    fcfg = cfg.fairing
    fairing = None
    if fairing_iterations(cfg, method) > 0:
        if fcfg.kind == "spring":
            fairing = ts.SpringFairing(int(fcfg.iterations), step=float(fcfg.step))
        elif fcfg.kind == "laplacian":
            fairing = ts.LaplacianFairing(int(fcfg.iterations), step=float(fcfg.step))
        else:
            raise ValueError(f"fairing.kind must be spring or laplacian, got {fcfg.kind!r}")
    opts = method_options(cfg, method)  # the tracker adds the mesh edges for "isometric" itself
    return ts.SurfaceTracker(field, method=method, fairing_iterations=0, fairing=fairing,
                             integrator=str(cfg.integrator.name),
                             projection_iterations=int(cfg.integrator.projection_iterations),
                             anchor_determined=bool(fcfg.get("anchor_determined", False)),
                             progress=bool(cfg.progress) if progress is None else progress, **opts)


def track(cfg: DictConfig, field, method: str, vertices: Tensor, faces: Tensor, t1: float, steps: int):
    """Run one tracker; returns ``(trajectory (steps+1, V, D), wall seconds)``."""
    tracker = make_tracker(cfg, field, method)
    start = time.perf_counter()
    with torch.no_grad():
        traj = tracker(vertices, faces, 0.0, float(t1), int(steps))
    return traj.detach(), time.perf_counter() - start


def vertex_error(field, start: Tensor, tracked: Tensor, t: float) -> Tensor:
    """``|tracked − RigidMotion.material_position(start, t)|`` per vertex."""
    return torch.linalg.vector_norm(tracked - field.material_position(start, float(t)), dim=-1)


def bbox_diagonal(v: Tensor) -> float:
    return float(torch.linalg.vector_norm(v.max(0).values - v.min(0).values))


def error_metrics(err: Tensor, diag: float) -> Dict[str, float]:
    return {"mean_vertex_error": float(err.mean()), "max_vertex_error": float(err.max()),
            "mean_vertex_error_rel": float(err.mean()) / diag, "max_vertex_error_rel": float(err.max()) / diag}


def velocity_error(field, x: Tensor, t: float, method: str, cfg: DictConfig,
                   faces: Optional[Tensor] = None) -> Dict[str, float]:
    """Relative velocity error ``|v − v*|/|v*|`` on the start mesh, and the fraction of determined points."""
    opts = method_options(cfg, method, faces, x.shape[0])
    with torch.no_grad():
        v, info = ts.surface_velocity(field, x, float(t), method=method, return_info=True, **opts)
        vs = field.material_velocity(x, float(t))
        n = torch.linalg.vector_norm(vs, dim=-1)
        ok = n > 1e-12 * float(n.max().clamp_min(1e-300))
        rel = torch.linalg.vector_norm(v - vs, dim=-1)[ok] / n[ok]
    return {"mean_velocity_error_rel": float(rel.mean()), "median_velocity_error_rel": float(rel.median()),
            "determined_fraction": float(info["determined"].double().mean())}, v


def min_angle_deg(v: Tensor, f: Tensor) -> float:
    return math.degrees(float(ts.mesh.min_triangle_angle(v, f)))


def checker_colors(x0: Tensor, cell: float) -> Tensor:
    """A 3D (or 2D) checker texture of the start positions, carried by the vertices: ``(V, 3)`` in [0, 1]."""
    k = torch.floor(x0 / cell).long().sum(-1) % 2
    light = torch.tensor([0.95, 0.85, 0.30], dtype=x0.dtype)
    dark = torch.tensor([0.15, 0.30, 0.65], dtype=x0.dtype)
    return torch.where(k[:, None] == 0, light, dark)


def error_colors(err: Tensor, vmax: float) -> Tensor:
    import matplotlib

    cmap = matplotlib.colormaps["viridis"]
    e = (err / max(vmax, 1e-300)).clamp(0, 1).cpu().numpy()
    return torch.as_tensor(cmap(e)[:, :3], dtype=err.dtype)


def save_ply(path: Path, v: Tensor, f: Tensor, colors: Tensor, velocity: Optional[Tensor] = None,
             error: Optional[Tensor] = None) -> None:
    """PLY with per-vertex colour and (as extra vertex properties) velocity vx, vy, vz and error."""
    mesh = ts.mesh.to_trimesh(v, f, colors)
    if velocity is not None:
        vel = velocity.detach().cpu().double().numpy()
        for i, name in enumerate(("vx", "vy", "vz")):
            mesh.vertex_attributes[name] = np.ascontiguousarray(vel[:, i])
    if error is not None:
        mesh.vertex_attributes["error"] = error.detach().cpu().double().numpy()
    mesh.export(str(path))


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, Tensor):
        return x.tolist()
    return x


def write_metrics(out_dir: Path, cfg: DictConfig, metrics: Dict) -> Dict:
    metrics = dict(metrics)
    metrics["config"] = OmegaConf.to_container(cfg, resolve=True)
    metrics = _jsonable(metrics)
    (out_dir / "metrics.json").write_text(json.dumps(metrics, indent=2, sort_keys=False))
    return metrics


def _ax3d(fig, pos, title, view, lim):
    ax = fig.add_subplot(*pos, projection="3d")
    ax.set_title(title, fontsize=9)
    ax.view_init(elev=float(view["elev"]), azim=float(view["azim"]))
    for set_lim, (lo, hi) in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), lim):
        set_lim(lo, hi)
    ax.set_box_aspect((1, 1, 1))
    ax.set_axis_off()
    return ax


def render_meshes(path: Path, panels: Sequence[Dict], view, ncols: int, suptitle: str = "") -> None:
    """Render triangle meshes with per-vertex colours (face colour = mean of its vertices) into one PNG.

    ``panels``: dicts with ``v (V,3)``, ``f (F,3)``, ``colors (V,3)``, ``title``.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    allv = torch.cat([p["v"] for p in panels]).cpu().numpy()
    c, r = (allv.max(0) + allv.min(0)) / 2, (allv.max(0) - allv.min(0)).max() / 2 * 1.05
    lim = [(c[i] - r, c[i] + r) for i in range(3)]
    nrows = int(math.ceil(len(panels) / ncols))
    fig = plt.figure(figsize=(3.2 * ncols, 3.2 * nrows))
    for i, p in enumerate(panels):
        ax = _ax3d(fig, (nrows, ncols, i + 1), p["title"], view, lim)
        v, f = p["v"].cpu().numpy(), p["f"].cpu().numpy()
        fc = p["colors"].cpu().numpy()[f].mean(1)
        ax.add_collection3d(Poly3DCollection(v[f], facecolors=fc, edgecolors=(0, 0, 0, 0.15), linewidths=0.2))
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def method_iter(names: Iterable[str], cfg: DictConfig):
    return tqdm(list(names), desc="methods", disable=not bool(cfg.progress))


def rigid_experiment(cfg: DictConfig, out_dir: Path, field, t1: float, steps: int, figure: str,
                     revolutions: Optional[int] = None, view=None, title: str = "") -> Dict:
    """Track the start mesh of a rigidly moving blob field with every configured method; write outputs.

    Per method: end-of-run vertex errors (against the rigid map of the start vertices), the error
    averaged over all steps (a method that does not follow a rotation can look fine after whole
    revolutions but not in between), per-revolution errors when ``revolutions`` is given, the start-mesh
    velocity error, minimum triangle angles, wall time.
    """
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    dtype = dtype_of(cfg)
    v0, f = ts.from_field(field, 0.0, resolution=int(cfg.mesh.resolution),
                          project_iterations=int(cfg.mesh.project_iterations), dtype=dtype)
    diag = bbox_diagonal(v0)
    colors = checker_colors(v0, diag / 6.0)  # ~6 checker cells across the body
    view = view if view is not None else cfg.experiment.view
    times = torch.linspace(0.0, float(t1), int(steps) + 1, dtype=torch.float64)
    metrics: Dict = {"experiment": str(cfg.experiment.name), "num_vertices": int(v0.shape[0]),
                     "num_faces": int(f.shape[0]), "bbox_diagonal": diag, "t_end": float(t1), "steps": int(steps),
                     "min_triangle_angle_start_deg": min_angle_deg(v0, f),
                     "edge_length_spread_start": float(ts.losses.edge_length_spread(v0, f)), "methods": {}}
    if cfg.save_meshes:
        save_ply(out_dir / "start.ply", v0, f, colors, velocity=field.material_velocity(v0, 0.0))
    ends, errs = {}, {}
    total_start = time.perf_counter()
    for name in method_iter(method_names(cfg), cfg):
        m: Dict = {}
        m.update(velocity_error(field, v0, 0.0, name, cfg, f)[0])
        traj, wall = track(cfg, field, name, v0, f, t1, steps)
        err_t = torch.stack([vertex_error(field, v0, traj[k], float(times[k])) for k in range(traj.shape[0])])
        err = err_t[-1]
        m.update(error_metrics(err, diag))
        m["time_mean_vertex_error"] = float(err_t.mean())
        m["time_mean_vertex_error_rel"] = float(err_t.mean()) / diag
        if revolutions:
            per = int(steps) // int(revolutions)
            m["per_revolution_mean_error"] = [float(err_t[k * per].mean()) for k in range(1, int(revolutions) + 1)]
        m["min_triangle_angle_end_deg"] = min_angle_deg(traj[-1], f)
        m["edge_length_spread_end"] = float(ts.losses.edge_length_spread(traj[-1], f))  # var/mean² of lengths
        m["wall_seconds"] = wall
        m["fairing_iterations"] = fairing_iterations(cfg, name)
        metrics["methods"][name] = m
        ends[name], errs[name] = traj[-1], err
        if cfg.save_meshes:
            with torch.no_grad():
                vel = ts.surface_velocity(field, traj[-1], float(t1), method=name,
                                          **method_options(cfg, name, f, traj.shape[1]))
            save_ply(out_dir / f"end_{name}.ply", traj[-1], f, colors, velocity=vel, error=err)
        if cfg.experiment.get("save_trajectory"):
            torch.save({"trajectory": traj.float(), "faces": f}, out_dir / f"trajectory_{name}.pt")
    metrics["wall_seconds"] = time.perf_counter() - total_start
    if cfg.render:
        vmax = max(float(e.max()) for e in errs.values()) if errs else 1.0
        panels = [{"v": v0, "f": f, "colors": colors, "title": "start"}]
        panels += [{"v": ends[n], "f": f, "colors": colors, "title": f"{n}: end (texture)"} for n in ends]
        render_meshes(out_dir / f"{figure}_texture.png", panels, view, ncols=len(panels), suptitle=title)
        panels = [{"v": field.material_position(v0, float(t1)), "f": f, "colors": colors, "title": "exact end"}]
        panels += [{"v": ends[n], "f": f, "colors": error_colors(errs[n], vmax),
                    "title": f"{n}: mean err {float(errs[n].mean()):.3g}"} for n in ends]
        render_meshes(out_dir / f"{figure}_error.png", panels, view, ncols=len(panels),
                      suptitle=f"{title} — colour: vertex error (viridis, 0..{vmax:.3g})")
    return write_metrics(out_dir, cfg, metrics)
