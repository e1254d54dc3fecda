"""Figs 6-8: one particle (a rigid lump) revolved 30 times about a centre outside it, no fairing."""
from __future__ import annotations

from pathlib import Path
from typing import Dict

import torch
from omegaconf import DictConfig

import torchsurf as ts

from .common import dtype_of, revolution_schedule, rigid_experiment


def make_field(cfg: DictConfig) -> ts.RigidMotion:
    e, dtype = cfg.experiment, dtype_of(cfg)
    lump = torch.tensor([list(r) for r in e.lump], dtype=dtype)
    centers = lump[:, :3] + torch.tensor([float(e.orbit_radius), 0.0, 0.0], dtype=dtype)
    blob = ts.BlobField(centers, radii=lump[:, 3], weights=float(e.weight), threshold=float(e.threshold))
    return ts.RigidMotion(blob, torch.tensor([0.0, 0.0, float(e.angular_velocity)], dtype=dtype))


def plot_per_revolution(path: Path, metrics: Dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for name, m in metrics["methods"].items():
        per = m["per_revolution_mean_error"]
        ax.plot(range(1, len(per) + 1), per, marker="o", ms=3, label=name)
    ax.set_xlabel("revolutions")
    ax.set_ylabel("mean vertex error")
    ax.set_title("Fig 8: error after every revolution (no fairing)")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def run(cfg: DictConfig, out_dir: Path) -> Dict:
    field = make_field(cfg)
    revs, t1, steps = revolution_schedule(cfg)
    metrics = rigid_experiment(cfg, out_dir, field, t1, steps, "fig7_orbit30", revolutions=revs,
                               title=f"orbit30: {revs} revolutions about a centre outside the particle")
    if cfg.render:
        plot_per_revolution(Path(out_dir) / "fig8_per_revolution.png", metrics)
    return metrics
