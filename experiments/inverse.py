"""Worked inverse problems (issue 9): ``python -m experiments.run experiment=inverse_rigid`` (or
``inverse_particles``, ``inverse_total_weight``, ``inverse_correction``).  ``cfg.experiment.problem`` picks the problem:

* ``rigid``: recover ω and the pivot of a ``RigidMotion`` of the rotation3 blobs from one target mesh at
  ``t1`` (marching cubes of the true field, its own sampling: no vertex correspondence), by L-BFGS on the
  symmetric Chamfer distance between the *tracked* start mesh (``SurfaceTracker``, differentiable) and the
  target.  Only the pivot's component perpendicular to ω is identifiable (a shift along the axis does not
  move anything); its error is reported for that component.
* ``particles``: recover the keyframe centres of one particle of a two-particle
  ``BlobField.from_keyframes`` from a short sequence of target meshes (one marching-cubes mesh per frame).
  The loss is the squared implicit residual ``f_θ(y, t_j)²`` of the *target* vertices ``y`` against the
  learnable field at each frame (``torchsurf.losses.implicit_residual``): every target vertex lies on the
  true zero set, so the loss vanishes at the truth, needs no correspondence and no tracker (the unknown is
  the field, not a vertex motion) — each evaluation is one field evaluation per frame.
* ``total_weight``: fit ``log total_weight`` of ``method="curvature"`` (differentiable through
  :func:`torchsurf.learning.weighted_curvature_velocity`) to minimise the normalised velocity error
  ``Σ|v − v*|² / Σ|v*|²`` against ``RigidMotion.material_velocity`` on one random rigid scene, then
  evaluate on held-out seeds (before/after).
* ``correction``: train the learned tangential correction (:mod:`torchsurf.learning.correction`) on random
  rigid motions, evaluate on held-out seeds and the rotation3 start mesh against the untrained estimator.

In ``rigid`` the tracked mesh is always projected onto the learnable field's zero set, so the loss sees the
surface at ``t1`` (the tracker supplies the differentiable, well-spread sampling of it); ``experiment.loss``:
``chamfer`` (fixed barycentric points on the tracked faces vs target vertices + area samples; default, fast)
or ``point_to_mesh`` (exact point-to-triangle distances both ways; more accurate, several times slower).

Writes ``metrics.json`` and ``loss_curve.png``.
"""
from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Dict, List

import torch
from omegaconf import DictConfig, OmegaConf

import torchsurf as ts
from torchsurf.losses import chamfer_distance, implicit_residual, point_to_mesh_distance
from torchsurf.testing import blob_cluster, cluster_inside, random_rigid_motion, zero_set_points

from .config import device_of, dtype_of
from .output import write_metrics
from .orbit30 import make_field as orbit30_field
from .rotation3 import make_field as rotation3_field


def _vec(x, dtype, device=None) -> torch.Tensor:
    return torch.as_tensor(list(x), dtype=dtype, device=device)


def plot_curve(path: Path, curves: Dict[str, List[float]], title: str, xlabel: str = "loss evaluation") -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(curves), figsize=(4.2 * len(curves), 3.4))
    axes = [axes] if len(curves) == 1 else list(axes)
    for ax, (name, ys) in zip(axes, curves.items()):
        ys = [max(float(y), 1e-300) for y in ys]
        ax.semilogy(range(len(ys)), ys, "o-", ms=3)
        ax.set_xlabel(xlabel)
        ax.set_title(name, fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
    fig.suptitle(title, fontsize=10)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _lbfgs(params, closure_loss, max_iter: int, lr: float = 1.0):
    """One ``torch.optim.LBFGS`` step (strong-Wolfe line search); returns the loss at every evaluation."""
    opt = torch.optim.LBFGS(params, lr=lr, max_iter=max_iter, line_search_fn="strong_wolfe",
                            tolerance_grad=1e-12, tolerance_change=1e-14)
    history: List[float] = []
    snapshots: List[List[torch.Tensor]] = []

    def closure():
        opt.zero_grad()
        loss = closure_loss()
        loss.backward()
        for p in params:
            if p.grad is None or not bool(torch.isfinite(p.grad).all()):
                raise RuntimeError("non-finite or missing gradient in the inverse problem")
        history.append(float(loss.detach()))
        snapshots.append([p.detach().clone() for p in params])
        return loss

    opt.step(closure)
    return history, snapshots


# ----------------------------------------------------------------------------------------------- rigid
def face_points(v: torch.Tensor, f: torch.Tensor, n: int) -> torch.Tensor:
    """Points at the fixed barycentric coordinates ``(i/n, j/n, 1 − i/n − j/n)`` of every face (with the
    vertices, ``n = 1``): a dense, *smooth* sampling of the tracked mesh (random area-weighted sampling would
    jump between faces as the areas change, which breaks L-BFGS's line search)."""
    if n <= 1:
        return v
    grid = [[i / n, j / n, (n - i - j) / n] for i in range(n + 1) for j in range(n + 1 - i)]
    bary = torch.tensor([b for b in grid if max(b) < 1.0], dtype=v.dtype, device=v.device)  # not the corners
    corners = v[f]  # (F, 3, D)
    inner = torch.einsum("sk,fkd->fsd", bary, corners).reshape(-1, v.shape[-1])
    return torch.cat([v, inner])


def rigid(cfg: DictConfig, out_dir: Path) -> Dict:
    e, dtype, dev = cfg.experiment, dtype_of(cfg), device_of(cfg)
    blob = rotation3_field(cfg).field  # the rotation3 particles (BlobField)
    w_true, p_true = _vec(e.true_angular_velocity, dtype, dev), _vec(e.true_pivot, dtype, dev)
    t1, steps = float(e.t1), int(e.steps)
    true_field = ts.RigidMotion(blob, w_true, 0.0, p_true)
    start = time.perf_counter()
    v0, f0 = ts.from_field(true_field, 0.0, resolution=int(cfg.mesh.resolution),
                           project_iterations=int(cfg.mesh.project_iterations), dtype=dtype, device=dev)  # t=0: no ω, p
    target, target_f = ts.from_field(true_field, t1, resolution=int(e.target_resolution),
                                     project_iterations=int(cfg.mesh.project_iterations), dtype=dtype, device=dev)
    w = (w_true + _vec(e.init_offset_angular_velocity, dtype, dev)).requires_grad_(True)
    params = [w]
    if bool(e.learn_pivot):
        p = (p_true + _vec(e.init_offset_pivot, dtype, dev)).requires_grad_(True)
        params.append(p)
    else:
        p = p_true
    fairing = ts.SpringFairing(int(cfg.fairing.iterations), step=float(cfg.fairing.step),
                               projection_iterations=int(e.fairing_projection_iterations))
    opts = ({"total_weight": float(cfg.method.total_weight)}
            if str(e.method) == "curvature" and cfg.method.get("total_weight") is not None else {})
    tracker = ts.SurfaceTracker(ts.RigidMotion(blob, w, 0.0, p), method=str(e.method), integrator=str(e.integrator),
                                fairing=fairing, projection_iterations=int(cfg.integrator.projection_iterations),
                                progress=False, **opts)
    init = [q.detach().clone() for q in params]

    nsub = int(e.source_subdivision)
    g = torch.Generator().manual_seed(int(cfg.seed))
    target_pts = torch.cat([target, ts.losses.sample_points_on_mesh(target, target_f, int(e.target_samples), generator=g)])

    kind = str(e.loss)
    if kind not in ("chamfer", "point_to_mesh"):
        raise ValueError(f"experiment.loss must be chamfer or point_to_mesh, got {kind!r}")

    def mesh_loss(x):
        if kind == "chamfer":  # symmetric Chamfer between point sets (dense fixed points on both meshes)
            return chamfer_distance(face_points(x, f0, nsub), target_pts)
        # symmetric exact point-to-surface: tracked vertices → target mesh, target vertices → tracked mesh
        return (point_to_mesh_distance(x, target, target_f, squared=True)
                + point_to_mesh_distance(target, x, f0, squared=True))

    def loss_fn():
        return mesh_loss(tracker(v0, f0, 0.0, t1, steps)[-1])

    history, snaps = _lbfgs(params, loss_fn, int(e.max_iter))
    wall = time.perf_counter() - start

    axis = w_true / w_true.norm()

    def perp(q):
        return q - (q @ axis) * axis

    def errors(qs):
        out = {"angular_velocity_rel_error": float((qs[0] - w_true).norm() / w_true.norm())}
        if len(qs) > 1:
            out["pivot_perp_rel_error"] = float((perp(qs[1]) - perp(p_true)).norm() / perp(p_true).norm())
            out["pivot_perp_abs_error"] = float((perp(qs[1]) - perp(p_true)).norm())
        return out

    final = [q.detach() for q in params]
    with torch.no_grad():
        final_loss = float(loss_fn())
        true_track = ts.SurfaceTracker(true_field, method=str(e.method), integrator=str(e.integrator), fairing=fairing,
                                       progress=False, projection_iterations=int(cfg.integrator.projection_iterations),
                                       **opts)(v0, f0, 0.0, t1, steps)[-1]
        true_loss = float(mesh_loss(true_track))
    metrics = {"experiment": str(e.name), "problem": "rigid", "num_vertices": int(v0.shape[0]),
               "num_target_vertices": int(target.shape[0]), "t1": t1, "steps": steps,
               "true": {"angular_velocity": w_true, "pivot": p_true},
               "initial": {"angular_velocity": init[0], **({"pivot": init[1]} if len(init) > 1 else {})},
               "recovered": {"angular_velocity": final[0], **({"pivot": final[1]} if len(final) > 1 else {})},
               "initial_errors": errors(init), "errors": errors(final),
               "error_curve": [errors(s)["angular_velocity_rel_error"] for s in snaps],
               "loss_curve": history, "final_loss": final_loss, "loss_at_true_parameters": true_loss,
               "evaluations": len(history), "wall_seconds": wall}
    if cfg.render:
        curves = {"Chamfer loss": history, "|ω − ω*|/|ω*|": metrics["error_curve"]}
        if len(params) > 1:
            curves["pivot ⊥ error (rel)"] = [errors(s)["pivot_perp_rel_error"] for s in snaps]
        plot_curve(out_dir / "loss_curve.png", curves, f"inverse_rigid: L-BFGS through {steps} tracker steps")
    return write_metrics(out_dir, cfg, metrics)


# ------------------------------------------------------------------------------------------- particles
def _keyframe_field(times, learned, fixed, e):
    centers = torch.stack([learned, fixed], dim=1)  # (K, 2, 3)
    return ts.BlobField.from_keyframes(times, centers, radii=float(e.radius), weights=float(e.weight),
                                       threshold=float(e.threshold))


def particles(cfg: DictConfig, out_dir: Path) -> Dict:
    e, dtype, dev = cfg.experiment, dtype_of(cfg), device_of(cfg)
    times = torch.linspace(0.0, float(e.t1), int(e.keyframes), dtype=dtype, device=dev)
    true_path = torch.as_tensor([list(c) for c in e.true_centers], dtype=dtype, device=dev)  # (K, 3) particle 0
    fixed_path = torch.as_tensor([list(c) for c in e.other_centers], dtype=dtype, device=dev)  # (K, 3) particle 1
    if true_path.shape != (times.shape[0], 3) or fixed_path.shape != true_path.shape:
        raise ValueError(f"true_centers and other_centers must be ({times.shape[0]}, 3) lists")
    start = time.perf_counter()
    true_field = _keyframe_field(times, true_path, fixed_path, e)
    frames = torch.linspace(0.0, float(e.t1), int(e.frames), dtype=dtype, device=dev)
    targets = []
    for tj in frames.tolist():
        y, _ = ts.from_field(true_field, tj, resolution=int(e.target_resolution),
                             project_iterations=int(cfg.mesh.project_iterations), dtype=dtype, device=dev)
        targets.append(y)
    g = torch.Generator().manual_seed(int(cfg.seed))
    offset = float(e.init_offset) * torch.randn(true_path.shape, generator=g, dtype=dtype).to(dev)  # CPU RNG: same draw on any device
    c = (true_path + offset).requires_grad_(True)
    init = c.detach().clone()

    def loss_fn():
        field = _keyframe_field(times, c, fixed_path, e)
        return sum(implicit_residual(field, y, tj, squared=True) for y, tj in zip(targets, frames.tolist())) / len(targets)

    history, snaps = _lbfgs([c], loss_fn, int(e.max_iter))
    wall = time.perf_counter() - start

    def errors(q):
        err = (q - true_path).norm(dim=-1)
        # the trajectory between keyframes too (Hermite interpolation), at 41 times
        ts_ = torch.linspace(0.0, float(e.t1), 41, dtype=dtype, device=dev)
        with torch.no_grad():
            a, b = _keyframe_field(times, q, fixed_path, e), true_field
            traj_err = torch.stack([(a.particles(t)[0][0] - b.particles(t)[0][0]).norm() for t in ts_])
        return {"max_keyframe_error": float(err.max()), "mean_keyframe_error": float(err.mean()),
                "max_keyframe_error_rel_radius": float(err.max()) / float(e.radius),
                "max_trajectory_error": float(traj_err.max())}

    final = c.detach()
    metrics = {"experiment": str(e.name), "problem": "particles", "keyframe_times": times,
               "frames": frames, "num_target_vertices": [int(y.shape[0]) for y in targets],
               "true_centers": true_path, "initial_centers": init, "recovered_centers": final,
               "initial_errors": errors(init), "errors": errors(final),
               "error_curve": [errors(s[0])["max_keyframe_error"] for s in snaps],
               "loss_curve": history, "evaluations": len(history), "wall_seconds": wall,
               "loss": "mean over frames of mean f_θ(y, t_j)² over target vertices y (implicit residual)"}
    if cfg.render:
        plot_curve(out_dir / "loss_curve.png", {"implicit-residual loss": history,
                                                "max keyframe error": metrics["error_curve"]},
                   f"inverse_particles: {int(e.keyframes)} keyframes from {int(e.frames)} target meshes")
    return write_metrics(out_dir, cfg, metrics)


# ---------------------------------------------------------------------------------------- total_weight
def _scene(seed: int, n: int):
    field = random_rigid_motion(blob_cluster(), seed)
    x = zero_set_points(field, 0.0, n, cluster_inside(field), seed=seed)
    with torch.no_grad():
        vs = field.material_velocity(x, 0.0)
    return field, x, vs


def _velocity_errors(system, vs, weight) -> Dict[str, float]:
    from torchsurf.learning import weighted_curvature_velocity

    with torch.no_grad():
        v = weighted_curvature_velocity(None, None, 0.0, torch.as_tensor(float(weight), dtype=vs.dtype), system=system)
        n = vs.norm(dim=-1)
        rel = (v - vs).norm(dim=-1) / n.clamp_min(1e-12)
        return {"nmse": float(((v - vs) ** 2).sum() / (vs ** 2).sum()), "median_rel": float(rel.median()),
                "mean_rel": float(rel.mean())}


def total_weight(cfg: DictConfig, out_dir: Path) -> Dict:
    from torchsurf.learning import curvature_system, weighted_curvature_velocity

    e = cfg.experiment
    start = time.perf_counter()
    n = int(e.num_points)
    field, x, vs = _scene(int(e.train_seed), n)
    system = curvature_system(field, x, 0.0)
    log_w = torch.tensor(math.log(float(e.init_total_weight)), dtype=x.dtype, requires_grad=True)
    norm = (vs ** 2).sum()

    def loss_fn():
        v = weighted_curvature_velocity(None, None, 0.0, log_w.exp(), system=system)
        return ((v - vs) ** 2).sum() / norm

    history, snaps = _lbfgs([log_w], loss_fn, int(e.max_iter))
    fitted = float(log_w.detach().exp())
    settings = {"init": float(e.init_total_weight), "default": float(ts.velocity.DEFAULT_TOTAL_WEIGHT), "fitted": fitted}
    scenes = {"train": int(e.train_seed), **{f"heldout_{s}": int(s) for s in e.heldout_seeds}}
    results = {}
    for name, seed in scenes.items():
        if name == "train":
            sys_s, vs_s = system, vs
        else:
            f_s, x_s, vs_s = _scene(seed, n)
            sys_s = curvature_system(f_s, x_s, 0.0)
        results[name] = {k: _velocity_errors(sys_s, vs_s, w) for k, w in settings.items()}
    wall = time.perf_counter() - start
    metrics = {"experiment": str(e.name), "problem": "total_weight", "num_points": n, "settings": settings,
               "log_total_weight_curve": [float(s[0]) for s in snaps], "loss_curve": history,
               "evaluations": len(history), "scenes": results, "wall_seconds": wall,
               "loss": "Σ|v − v*|² / Σ|v*|² over zero-set points (v*: RigidMotion.material_velocity)"}
    if cfg.render:
        plot_curve(out_dir / "loss_curve.png", {"normalised velocity MSE (train)": history,
                                                "total_weight": [math.exp(float(s[0])) for s in snaps]},
                   "fit of total_weight on one random rigid scene")
    return write_metrics(out_dir, cfg, metrics)


# ------------------------------------------------------------------------------------------ correction
def correction(cfg: DictConfig, out_dir: Path) -> Dict:
    """Train :class:`torchsurf.learning.correction.TangentialCorrection` on random rigid motions of the blob
    cluster (seeds ``train_seeds``), evaluate on held-out seeds and on the rotation3 and orbit30 start meshes, against the
    untrained estimator (``"curvature"``)."""
    from torchsurf.learning.correction import evaluate_correction, train_correction

    e = cfg.experiment
    start = time.perf_counter()
    train = [_scene(sd, int(e.num_points)) for sd in range(int(e.num_train_seeds))]
    model, history = train_correction(train, steps=int(e.steps), lr=float(e.lr), hidden=int(e.hidden),
                                      torch_seed=int(cfg.seed))
    scenes = []
    for sd in list(range(int(e.num_train_seeds))):
        f_, x_, _ = _scene(sd, int(e.num_points))
        scenes.append((f"train_{sd}", f_, x_))
    for sd in e.heldout_seeds:
        f_, x_, _ = _scene(int(sd), int(e.num_points))
        scenes.append((f"heldout_{int(sd)}", f_, x_))
    rot = rotation3_field(cfg)
    xr, _ = ts.from_field(rot, 0.0, resolution=int(cfg.mesh.resolution), dtype=dtype_of(cfg))
    scenes.append(("rotation3_mesh", rot, xr))
    # orbit30's lump at its start, from that experiment's own config
    ocfg = OmegaConf.load(Path(__file__).resolve().parents[1] / "configs" / "experiment" / "orbit30.yaml")
    orb = orbit30_field(OmegaConf.create({"dtype": cfg.dtype, "device": cfg.get("device", "cpu"),
                                         "experiment": ocfg.experiment}))
    xo, _ = ts.from_field(orb, 0.0, resolution=int(cfg.mesh.resolution), dtype=dtype_of(cfg))
    scenes.append(("orbit30_mesh", orb, xo))
    res = evaluate_correction(model, scenes)

    def mean_of(prefix, which, key):
        vals = [r[which][key] for k, r in res.items() if k.startswith(prefix)]
        return sum(vals) / len(vals)

    summary = {p_: {w_: {k_: mean_of(p_, w_, k_) for k_ in ("nmse", "median_rel")} for w_ in ("untrained", "learned")}
               for p_ in ("train", "heldout", "rotation3", "orbit30")}
    metrics = {"experiment": str(e.name), "problem": "correction", "loss_curve": history, "scenes": res,
               "summary": summary, "wall_seconds": time.perf_counter() - start}
    if cfg.render:
        plot_curve(out_dir / "loss_curve.png", {"training NMSE": history}, "learned tangential correction", "Adam step")
    return write_metrics(out_dir, cfg, metrics)


PROBLEMS = {"correction": correction, "rigid": rigid, "particles": particles, "total_weight": total_weight}


def run(cfg: DictConfig, out_dir: Path) -> Dict:
    problem = str(cfg.experiment.problem)
    if problem not in PROBLEMS:
        raise ValueError(f"experiment.problem must be one of {sorted(PROBLEMS)}, got {problem!r}")
    return PROBLEMS[problem](cfg, Path(out_dir))
