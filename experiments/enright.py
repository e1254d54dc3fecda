"""The Enright test (issue 18 §3): LeVeque's 3D deformation of a sphere, tracked with remeshing per method.

The field is :func:`torchsurf.fields.enright` (``f(x, t) = f₀(Φ(x; t → 0))``, exact zero set; profile
``experiment.profile``, default ``"cos"``: ``g(t) = cos(πt/T)``). The start mesh is
:func:`torchsurf.from_field` on the box ``experiment.box`` (tight around the sphere) at ``mesh.resolution``
cells per axis, then (``experiment.start_remesh``) one remesh at ``t = 0`` to the target edge length so the
marching-cubes slivers do not count against the methods. Every method in ``method.names`` tracks it from
0 to T in ``experiment.steps`` steps with ``SurfaceTracker.track`` and a :class:`torchsurf.mesh.Remesher`
(``experiment.remesh``; target length: the start mesh's mean edge unless set) every
``experiment.remesh.every`` steps. Each vertex carries its material start position ``X`` as an attribute
(interpolated by the remesher; for ``material`` from the ``J = ∂X/∂x`` the tracker advances with the known
velocity, ``experiment.remesh.interpolation: jacobian``); its material error at ``t`` is ``|x − Φ(X; 0 → t)|``
(``field.material_position``), at ``T`` where the flow map is the identity ``|x − X|``.

Per method, ``metrics.json`` has the issue's keys (volume change against the start mesh at T/2 and T, the
volume error against the exact, incompressible sphere volume, the minimum angle over every step and per saved
frame, the fraction of triangles below 20° per frame, vertices per frame, material error rms/max at T/2 and
T relative to the sphere's diameter and ``_abs``, the distortion of the carried checker texture
(``checker_mismatch_half``, ``_end``, ``_per_frame``: the fraction of vertices whose checker colour from
``X`` is not the colour of their exact start position ``Φ(x; t → 0)``), NaN and lost-vertex counts, wall seconds) plus per-step
curves (``steps``: t, min angle, volume change, vertices).
Figures: ``enright_shapes.png`` (t = 0, T/4, T/2, 3T/4, T per method, the checker texture of ``X``),
``enright.gif`` (every saved frame), ``enright_min_angle.png``, ``enright_volume.png``,
``enright_material_error.png``.

Through Hydra: ``python -m experiments.run experiment=enright``.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Dict, List

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

import torchsurf as ts

from .config import device_of, dtype_of, make_fairing, method_names, method_options
from .output import current_run, log, save_ply
from .render import checker_colors, checker_parity, method_label, plot_lines
from .rigid import method_iter
from .sph_stairs import render_frame, signed_volume, write_gif

__all__ = ["make_field", "start_mesh", "make_remesher", "mesh_stats", "run"]


def make_field(cfg: DictConfig) -> ts.FlowMapField:
    e = cfg.experiment
    return ts.fields.enright(radius=float(e.radius), center=tuple(float(c) for c in e.center),
                             period=float(e.period), profile=str(e.profile), max_step=float(e.max_step),
                             dtype=dtype_of(cfg), device=device_of(cfg), memo=bool(e.get("memo", False)))


def start_mesh(cfg: DictConfig, field):
    """``(vertices, faces, target_length)``: marching cubes on ``experiment.box`` (default: the sphere's
    box padded by ``experiment.box_pad``), eq-11 projection, and (``experiment.start_remesh``) one remesh at ``t = 0``
    with ``experiment.start_remesh_iterations`` iterations (null: ``experiment.remesh.iterations``)."""
    e, dtype, device = cfg.experiment, dtype_of(cfg), device_of(cfg)
    if e.get("box") is not None:
        box = torch.tensor([list(e.box[0]), list(e.box[1])], dtype=dtype, device=device)
    else:
        c = torch.tensor([float(x) for x in e.center], dtype=dtype, device=device)
        r = float(e.radius) + float(e.get("box_pad", 0.01))
        box = torch.stack([c - r, c + r])
    v, f = ts.from_field(field, 0.0, resolution=int(cfg.mesh.resolution), bounds=box,
                         project_iterations=int(cfg.mesh.project_iterations), dtype=dtype, device=device)
    L = e.remesh.get("target_length")
    L = float(L) if L is not None else float(mean_edge(v, f))
    if bool(e.get("start_remesh", True)):
        it = e.get("start_remesh_iterations")
        it = int(e.remesh.iterations) if it is None else int(it)
        r = ts.mesh.remesh(v, f, field, 0.0, target_length=L, iterations=it,
                           lo=float(e.remesh.lo), hi=float(e.remesh.hi), relax="all")
        v, f = r.vertices, r.faces
    return v, f, L


def mean_edge(v: torch.Tensor, f: torch.Tensor) -> torch.Tensor:
    e = ts.MeshTopology(f, num_vertices=v.shape[0]).edges
    return torch.linalg.vector_norm(v[e[:, 0]] - v[e[:, 1]], dim=-1).mean()


def carries_jacobian(cfg: DictConfig, method: str) -> bool:
    """``experiment.remesh.interpolation: jacobian``: for ``material`` the tracker advances ``J = ∂X/∂x`` with
    the known velocity (``material_jacobian``) and the remesher interpolates ``X`` with it; the estimators have
    no velocity whose Jacobian is known, so they interpolate linearly."""
    r = cfg.experiment.remesh
    return bool(r.enabled) and str(r.get("interpolation", "linear")) == "jacobian" and method == "material"


#: The keys of ``experiment.remesh`` that are not the remesher's own options, so that
#: ``experiment.remesh.estimators`` may not set them apart (every other key of the section it may).
NOT_ESTIMATOR_REMESH_KEYS = ("enabled", "every", "target_length", "estimators")


def make_remesher(cfg: DictConfig, target_length: float, method: str = "material"):
    """The Enright run's :class:`~torchsurf.mesh.Remesher` for ``method`` from ``experiment.remesh``.

    ``material`` takes ``experiment.remesh`` as it is (the start mesh has its own remesh, :func:`start_mesh`).
    Every other method (the estimators, which have no known material to keep) takes it with
    ``experiment.remesh.estimators`` laid over it, a mapping of some of the section's remesher options (every
    key but :data:`NOT_ESTIMATOR_REMESH_KEYS`; ``null`` by default: none). E.g. ``{relax_weight: 0.5, relax:
    poor}`` relaxes the corners of poor triangles, which the estimators' sheared triangles need and which
    would re-interpolate ``material``'s ``X`` (docs/deforming.md). Raises ``ValueError`` for another key.
    """
    r = cfg.experiment.remesh
    if not bool(r.enabled):
        return None
    over = r.get("estimators", None) or {}
    allowed = sorted(set(r) - set(NOT_ESTIMATOR_REMESH_KEYS))
    bad = sorted(set(over) - set(allowed))
    if bad:
        raise ValueError(f"experiment.remesh.estimators may set {', '.join(allowed)}; got {', '.join(bad)}")
    if method != "material" and over:
        r = OmegaConf.merge(r, over)
    interpolation = str(r.get("interpolation", "linear"))
    if interpolation == "jacobian" and not carries_jacobian(cfg, method):
        interpolation = "linear"
    return ts.mesh.Remesher(target_length=target_length, lo=float(r.lo), hi=float(r.hi), iterations=int(r.iterations),
                            adaptive=bool(r.adaptive), curvature_factor=float(r.curvature_factor),
                            min_scale=float(r.get("min_scale", 0.2)), chord_error=r.get("chord_error", None),
                            gradation=r.get("gradation", None), curvature=r.get("curvature", None),
                            relax=str(r.relax), relax_weight=float(r.get("relax_weight", 0.5)),
                            max_volume_change=r.get("max_volume_change"),
                            max_normal_change=float(r.get("max_normal_change", 60.0)),
                            project_iterations=int(r.get("project_iterations", 3)),
                            collapse=str(r.get("collapse", "midpoint")),
                            interpolation=interpolation,
                            jacobians={"X": "J"} if interpolation == "jacobian" else None,
                            surface_attributes={str(n): 0.0 for n in r.get("surface_attributes", None) or []} or None,
                            material=r.get("material", None), material_stretch=float(r.get("material_stretch", 2.0)),
                            material_exempt_angle=float(r.get("material_exempt_angle", 0.0)),
                            poor_collapse_angle=float(r.get("poor_collapse_angle", 0.0)),
                            poor_collapse_hi=float(r.get("poor_collapse_hi", 1.5)),
                            repair_angle=None if r.get("repair_angle", None) is None else float(r.repair_angle),
                            repair_iterations=int(r.get("repair_iterations", 0)))


def make_tracker(cfg: DictConfig, field, method: str, remesher) -> ts.SurfaceTracker:
    extra = {"remesh": remesher, "remesh_every": int(cfg.experiment.remesh.every)} if remesher is not None else {}
    return ts.SurfaceTracker(field, method=method, fairing_iterations=0, fairing=make_fairing(cfg, method),
                             integrator=str(cfg.integrator.name),
                             projection_iterations=int(cfg.integrator.projection_iterations),
                             anchor_determined=bool(cfg.fairing.get("anchor_determined", False)),
                             progress=bool(cfg.progress),
                             material_jacobian="J" if carries_jacobian(cfg, method) else None,
                             **extra, **method_options(cfg, method))


def mesh_stats(v: torch.Tensor, f: torch.Tensor) -> Dict[str, float]:
    """Min angle (degrees), fraction of triangles with a smallest angle below 20°, volume, NaN count."""
    nan = int((~torch.isfinite(v)).any(-1).sum())
    ang = ts.mesh.triangle_angles(v, f).min(-1).values
    ang = ang[torch.isfinite(ang)]
    return {"min_angle_deg": math.degrees(float(ang.min())) if ang.numel() else float("nan"),
            "fraction_below_20deg": float((ang < math.radians(20.0)).double().mean()) if ang.numel() else float("nan"),
            "volume": signed_volume(v, f), "nan_vertices": nan, "vertices": int(v.shape[0])}


def material_error(field, x: torch.Tensor, X: torch.Tensor, t: float) -> torch.Tensor:
    """``|x − Φ(X; 0 → t)|`` ``(V,)``."""
    with torch.no_grad():
        return torch.linalg.vector_norm(x - field.material_position(X, t), dim=-1)


def checker_mismatch(field, x: torch.Tensor, X: torch.Tensor, t: float, cell: float) -> float:
    """The distortion of the carried checker texture (:func:`experiments.render.checker_colors`, cell edge
    ``cell``): the fraction of vertices whose colour from the carried ``X`` is not the colour of their exact
    start position ``Φ(x; t → 0)``, i.e. of the material at ``x``. 0 for a perfect tracker. Not monotone in the
    error beyond a cell: a shift by one cell along one axis gives every vertex the other colour (1), an ``X``
    unrelated to the material about half of them (0.5)."""
    with torch.no_grad():
        if x.shape[0] == 0:
            return 0.0
        exact = field.back_to_start(x, t)
        return float((checker_parity(X, cell) != checker_parity(exact, cell)).double().mean())


def run(cfg: DictConfig, out_dir: Path) -> Dict:
    out = current_run(out_dir, cfg)
    out_dir = out.out_dir
    e, dtype, device = cfg.experiment, dtype_of(cfg), device_of(cfg)
    field = make_field(cfg)
    T = float(e.period)
    t1 = T * float(e.get("end_fraction", 1.0))
    steps = int(e.steps)
    if steps % 4:
        raise ValueError(f"experiment.steps must be a multiple of 4 (frames at T/4, T/2, 3T/4), got {steps}")
    save_every = int(e.save_every) if e.get("save_every") else steps // 4
    if steps % save_every or (steps // 4) % save_every:
        raise ValueError(f"experiment.save_every must divide steps/4 = {steps // 4}, got {save_every}")
    out.at("enright: start mesh")
    t_start = time.perf_counter()
    v0, f0, L = start_mesh(cfg, field)
    start_seconds = time.perf_counter() - t_start
    diameter = 2.0 * float(e.radius)
    vol0 = signed_volume(v0, f0)
    vol_exact = 4.0 / 3.0 * math.pi * float(e.radius) ** 3  # the flow is divergence-free
    start = mesh_stats(v0, f0)
    metrics = out.metrics
    metrics.update({"experiment": str(e.name), "dtype": str(dtype).replace("torch.", ""), "device": str(device),
                    "profile": str(e.profile), "period": T, "t1": t1, "steps": steps, "dt": t1 / steps,
                    "num_vertices": int(v0.shape[0]), "num_faces": int(f0.shape[0]),
                    "mean_edge": float(mean_edge(v0, f0)), "target_length": L, "diameter": diameter,
                    "start_volume": vol0, "exact_volume": vol_exact, "start": start,
                    "start_mesh_seconds": start_seconds, "methods": {}})
    colors_cell = float(e.checker_cell) * diameter
    results = {}
    for name in method_iter(method_names(cfg), cfg):
        label = f"enright: {name}"
        out.at(f"{label}, tracking {steps} steps")
        tracker = make_tracker(cfg, field, name, make_remesher(cfg, L, name))
        curve: Dict[str, List[float]] = {"t": [0.0], "min_angle_deg": [start["min_angle_deg"]],
                                         "volume_change": [0.0], "vertices": [int(v0.shape[0])],
                                         "nan_vertices": [start["nan_vertices"]]}
        every = max(1, steps // 10)

        def callback(step, state, curve=curve, label=label):
            s = mesh_stats(state.vertices, state.faces)
            curve["t"].append(float(state.t))
            curve["min_angle_deg"].append(s["min_angle_deg"])
            curve["volume_change"].append((s["volume"] - vol0) / abs(vol0))
            curve["vertices"].append(s["vertices"])
            curve["nan_vertices"].append(s["nan_vertices"])
            if step % save_every == 0:  # as the run goes, so an interrupted run keeps them
                err = material_error(field, state.vertices, state.attributes["X"], float(state.t))
                curve.setdefault("material_error_t", []).append(float(state.t))
                curve.setdefault("material_error_rms", []).append(float(err.pow(2).mean().sqrt()) / diameter)
            out.where = f"{label}, step {step}/{steps} (t = {state.t:.4g})"
            if step % every == 0 or step == steps:
                log.info("%s: %d vertices, min angle %.2f°, volume change %.3g", out.where, s["vertices"],
                         s["min_angle_deg"], curve["volume_change"][-1])

        m: Dict = {"complete": False, "steps": curve,  # the interpolation this method's remesher uses
                   "interpolation": tracker.remesh.options["interpolation"] if tracker.remesh is not None else None}
        metrics["methods"][name] = m
        memo0 = dict(field.memo.stats) if field.memo is not None else None
        t_run = time.perf_counter()
        with torch.no_grad():
            attrs0 = {"X": v0.clone()}
            if carries_jacobian(cfg, name):  # J = ∂X/∂x, the identity at t = 0
                attrs0["J"] = torch.eye(v0.shape[1], dtype=v0.dtype, device=v0.device).expand(v0.shape[0], -1, -1).clone()
            res = tracker.track(v0, f0, 0.0, t1, steps, attributes=attrs0, save_every=save_every,
                                callback=callback)
        wall = time.perf_counter() - t_run
        # the field memo's rows over this method's tracking (experiment.memo): asked for, found, stored
        memo_rows = None if memo0 is None or field.memo is None else {k: field.memo.stats[k] - memo0[k] for k in memo0}
        out.at(f"{label}: frame metrics")
        per = []
        for fr in res.frames:
            s = mesh_stats(fr.vertices, fr.faces)
            err = material_error(field, fr.vertices, fr.attributes["X"], fr.t)
            s.update({"t": fr.t, "step": fr.step, "volume_change": (s["volume"] - vol0) / abs(vol0),
                      "volume_error_vs_exact": (s["volume"] - vol_exact) / vol_exact,
                      "material_error_rms_abs": float(err.pow(2).mean().sqrt()), "material_error_max_abs": float(err.max()),
                      "checker_mismatch": checker_mismatch(field, fr.vertices, fr.attributes["X"], fr.t, colors_cell)})
            per.append(s)
        per_frames = list(zip(res.frames, per))
        # "half" is T/2, where the issue judges the estimators; a run that stops before T/2 reports its midpoint
        # (half_time says which).
        t_half = T / 2 if t1 >= T / 2 * (1 - 1e-9) else t1 / 2
        half_fr, half = min(per_frames, key=lambda p: abs(p[0].t - t_half))
        end_fr, end = per_frames[-1]
        # per remesh call (one per step): where a dip in the angle curve comes from without a replay
        per_call = {k: [int(r.get(k, 0)) for r in res.info.get("remesh", [])]
                    for k in ("splits", "collapses", "flips", "splits_rejected", "collapses_rejected", "flips_rejected",
                              "iterations")}  # iterations: the rounds run (repair_angle may add some)
        m.update({
            "volume_change_half": half["volume_change"], "volume_change_end": end["volume_change"],
            "volume_error_vs_exact": {"start": (vol0 - vol_exact) / vol_exact, "half": half["volume_error_vs_exact"],
                                      "end": end["volume_error_vs_exact"]},
            "min_angle_deg": min(curve["min_angle_deg"]),
            "min_angle_deg_per_frame": [p["min_angle_deg"] for p in per],
            "fraction_below_20deg": [p["fraction_below_20deg"] for p in per],
            "vertices_per_frame": [p["vertices"] for p in per],
            "frame_times": [p["t"] for p in per],
            "material_error_rms_half": half["material_error_rms_abs"] / diameter,
            "material_error_max_half": half["material_error_max_abs"] / diameter,
            "material_error_rms_end": end["material_error_rms_abs"] / diameter,
            "material_error_max_end": end["material_error_max_abs"] / diameter,
            "material_error_rms_half_abs": half["material_error_rms_abs"],
            "material_error_max_half_abs": half["material_error_max_abs"],
            "material_error_rms_end_abs": end["material_error_rms_abs"],
            "material_error_max_end_abs": end["material_error_max_abs"],
            "checker_mismatch_half": half["checker_mismatch"], "checker_mismatch_end": end["checker_mismatch"],
            "checker_mismatch_per_frame": [p["checker_mismatch"] for p in per],
            "half_time": half["t"], "end_time": end["t"],
            "wall_seconds": wall, "field_memo_rows": memo_rows,
            "nan_vertices": max(max(curve["nan_vertices"]), max(p["nan_vertices"] for p in per)),
            # A lost vertex: one that left the zero set (more than 1 % of the target edge) or is not finite.
            "lost_vertices": lost_vertices(field, res.vertices, t1, L),
            "lost_vertices_half": lost_vertices(field, half_fr.vertices, half_fr.t, L),
            "frames": per,
            "speed_guard_fallbacks_total": int(sum(int(x) for x in torch.as_tensor(res.info["fallback"]).tolist()))
            if "fallback" in res.info else None,
            "remesh_per_call": per_call,
            "remesh_operations": {k: sum(per_call[k]) for k in ("splits", "collapses", "flips")},
            "complete": True})
        log.info("%s done in %.1f s: volume change %.3g (t = %.4g) %.3g (t = %.4g), min angle %.2f°, material error "
                 "rms %.3g (t = %.4g) %.3g (t = %.4g) of the diameter", label, wall, m["volume_change_half"],
                 half["t"], m["volume_change_end"], end["t"], m["min_angle_deg"], m["material_error_rms_half"],
                 half["t"], m["material_error_rms_end"], end["t"])
        results[name] = res
        if cfg.save_meshes:
            (out_dir / "meshes").mkdir(exist_ok=True)
            for fr in res.frames:
                save_ply(out_dir / "meshes" / f"{name}_step{fr.step:04d}.ply", fr.vertices, fr.faces,
                         checker_colors(fr.attributes["X"], colors_cell))
    if cfg.render and results:
        out.at("enright: rendering")
        render_all(cfg, out_dir, results, metrics, colors_cell)
    return out.write()


def lost_vertices(field, x: torch.Tensor, t: float, L: float) -> int:
    """Vertices not finite or farther than ``0.01 L`` from the zero set (first order, ``|f|/|∇f|``)."""
    from torchsurf.mesh.projection import field_value_and_grad

    good = torch.isfinite(x).all(-1)
    with torch.no_grad():
        val, g = field_value_and_grad(field, x[good], torch.as_tensor(t, dtype=x.dtype, device=x.device))
        dist = val.abs() / torch.linalg.vector_norm(g, dim=-1).clamp_min(torch.finfo(x.dtype).tiny)
    return int((~good).sum()) + int((dist > 0.01 * L).sum())


def render_all(cfg: DictConfig, out_dir: Path, results: Dict, metrics: Dict, cell: float) -> None:
    e = cfg.experiment
    view = e.view
    lim = [(0.0, 1.0)] * 3 if e.get("full_cube_axes", False) else _limits(results)
    names = list(results)
    n_frames = len(results[names[0]].frames)
    pngs = []
    frame_dir = out_dir / "frames"
    frame_dir.mkdir(exist_ok=True)
    for k in range(n_frames):
        panels = []
        for n in names:
            fr = results[n].frames[k]
            panels.append({"v": fr.vertices, "f": fr.faces, "colors": checker_colors(fr.attributes["X"], cell),
                           "title": f"{method_label(n)}\nmin ∠ {metrics['methods'][n]['min_angle_deg_per_frame'][k]:.1f}°, "
                                    f"err {metrics['methods'][n]['frames'][k]['material_error_rms_abs'] / metrics['diameter']:.1e}"})
        pngs.append(frame_dir / f"frame_{k:03d}.png")
        t = results[names[0]].frames[k].t
        render_frame(pngs[-1], panels, view, lim, suptitle=f"Enright test, t = {t:.3f} (T = {float(e.period):g}); "
                                                           f"checker texture of the material start position X")
    write_gif(out_dir / "enright.gif", pngs, fps=float(e.get("gif_fps", 4.0)))
    # The shapes at 0, T/4, T/2, 3T/4, T: rows = methods, columns = times.
    T = float(e.period)
    rows = {}
    for n in names:
        rows[n] = []
        for tq in (q * T for q in (0.0, 0.25, 0.5, 0.75, 1.0)):
            fr = min(results[n].frames, key=lambda fr: abs(fr.t - tq))
            rows[n].append((fr.t, fr.vertices.detach().cpu().numpy(), fr.faces.cpu().numpy(),
                            checker_colors(fr.attributes["X"], cell).cpu().numpy()))
    plot_shapes(out_dir / "enright_shapes.png", rows, view, lim)
    plot_curves(out_dir, metrics["methods"], metrics["diameter"])


def plot_shapes(path: Path, rows: Dict[str, List], view, lim, title: str = "Enright test with remeshing "
                "(checker texture carried by X)") -> None:
    """One row per method, one column per saved time: ``rows = {method: [(t, v (V, 3), f (F, 3), vertex
    colours (V, 3)), ...]}`` as NumPy arrays; each face takes its vertices' mean colour."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    from .render import ax3d

    names = list(rows)
    cols = max(len(r) for r in rows.values())
    fig = plt.figure(figsize=(3.0 * cols, 3.0 * len(names)))
    for i, n in enumerate(names):
        for j, (t, v, f, col) in enumerate(rows[n]):
            ax = ax3d(fig, (len(names), cols, i * cols + j + 1), f"{n}, t = {t:.2f}", view, lim)
            ax.add_collection3d(Poly3DCollection(v[f], facecolors=col[f].mean(1), edgecolors=(0, 0, 0, 0.1),
                                                 linewidths=0.1))
    fig.suptitle(title, fontsize=11)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def shapes_from_runs(run_dirs, path: Path, view=None) -> None:
    """:func:`plot_shapes` from the PLY meshes a run saved (``save_meshes``: the checker colours of ``X``
    at every ``save_every`` step), one row per method of every run directory, at the saved steps nearest to
    0, T/4, T/2, 3T/4 and T (those the run reached)."""
    import json

    import trimesh

    from .render import robust_limits

    rows: Dict[str, List] = {}
    for d in run_dirs:
        d = Path(d)
        m = json.loads((d / "metrics.json").read_text())
        dt, T, t1 = float(m["dt"]), float(m["period"]), float(m["t1"])
        for n in m["methods"]:
            saved = {int(p.stem.rsplit("step", 1)[1]): p for p in (d / "meshes").glob(f"{n}_step*.ply")}
            # the saved frames nearest to 0, T/4, T/2, 3T/4, T (those the run reached), as render_all picks
            picked = sorted({min(saved, key=lambda k: abs(k * dt - q * T)) for q in (0.0, 0.25, 0.5, 0.75, 1.0)
                             if q * T <= t1 + 1e-9} if saved else set())
            rows[n] = []
            for step in picked:
                tm = trimesh.load(str(saved[step]), process=False)
                col = np.asarray(tm.visual.vertex_colors)[:, :3] / 255.0
                rows[n].append((step * dt, np.asarray(tm.vertices), np.asarray(tm.faces), col))
    if not any(rows.values()):
        raise ValueError(f"no saved meshes (meshes/<method>_step*.ply) under {list(map(str, run_dirs))}")
    lim = robust_limits([torch.as_tensor(v) for r in rows.values() for _, v, _, _ in r])
    plot_shapes(path, {n: r for n, r in rows.items() if r}, view or {"elev": 25.0, "azim": -50.0}, lim)


def plot_curves(out_dir: Path, ms: Dict[str, Dict], diameter: float) -> None:
    """The min-angle, volume and material-error curves of every method in ``ms`` (``{method: metrics}``)."""
    names = list(ms)
    plot_lines(out_dir / "enright_min_angle.png", {n: (ms[n]["steps"]["t"], ms[n]["steps"]["min_angle_deg"]) for n in names},
               "t", "min triangle angle (°)", "Enright: smallest angle per step (target >= 15°)", logy=False)
    plot_lines(out_dir / "enright_volume.png",
               {n: (ms[n]["steps"]["t"], [100.0 * x for x in ms[n]["steps"]["volume_change"]]) for n in names},
               "t", "volume change vs start mesh (%)", "Enright: enclosed volume (target |Δ| <= 0.03 %)", logy=False)
    plot_lines(out_dir / "enright_material_error.png",
               {n: (ms[n]["frame_times"], [p["material_error_rms_abs"] / diameter for p in ms[n]["frames"]])
                for n in names}, "t", "material error rms / diameter", "Enright: |x − Φ(X; 0 → t)|")


def _limits(results: Dict):
    from .render import robust_limits

    return robust_limits([fr.vertices for r in results.values() for fr in r.frames])


TABLE_KEYS = ("volume_change_half", "volume_change_end", "min_angle_deg", "material_error_rms_half",
              "material_error_rms_end", "material_error_max_half", "checker_mismatch_half", "nan_vertices",
              "lost_vertices", "wall_seconds")


def combine(run_dirs, out_dir: Path) -> Dict[str, Dict]:
    """Merge the ``metrics.json`` of runs with one method each (e.g. one process per method, run side by
    side) into the curves of every method (``enright_min_angle.png``, ``enright_volume.png``,
    ``enright_material_error.png`` in ``out_dir``); returns ``{method: metrics}``."""
    import json

    ms: Dict[str, Dict] = {}
    diameter = None
    for d in run_dirs:
        m = json.loads((Path(d) / "metrics.json").read_text())
        diameter = m["diameter"]
        ms.update(m["methods"])
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    plot_curves(out_dir, ms, diameter)
    return ms


if __name__ == "__main__":
    import argparse

    parser = argparse.ArgumentParser(description="merge one-method Enright runs into the curves of every method")
    parser.add_argument("runs", nargs="+", help="run directories holding metrics.json")
    parser.add_argument("--out", default="docs/figures")
    parser.add_argument("--shapes", action="store_true",
                        help="also enright_shapes.png from the runs' saved meshes (save_meshes=true)")
    args = parser.parse_args()
    merged = combine(args.runs, Path(args.out))
    if args.shapes:
        shapes_from_runs(args.runs, Path(args.out) / "enright_shapes.png")
    print("method | " + " | ".join(TABLE_KEYS))
    for n, m in merged.items():
        print(n + " | " + " | ".join(f"{m.get(k, float('nan')):.4g}" for k in TABLE_KEYS))  # older runs lack some
