"""Figs 6-8: one particle (a rigid lump) revolved 30 times about a centre outside it, no fairing."""
from __future__ import annotations

from pathlib import Path
from typing import Dict

from omegaconf import DictConfig

import torchsurf as ts

from .config import revolution_schedule, tensor
from .render import plot_lines
from .rigid import rigid_experiment


def make_field(cfg: DictConfig) -> ts.RigidMotion:
    e = cfg.experiment
    lump = tensor(cfg, e.lump)
    centers = lump[:, :3] + tensor(cfg, [float(e.orbit_radius), 0.0, 0.0])
    blob = ts.BlobField(centers, radii=lump[:, 3], weights=float(e.weight), threshold=float(e.threshold))
    return ts.RigidMotion(blob, tensor(cfg, [0.0, 0.0, float(e.angular_velocity)]))


def plot_per_revolution(path: Path, metrics: Dict) -> None:
    """Fig 8: the mean vertex error after every revolution, per method (log scale)."""
    series = {n: (list(range(1, len(m["per_revolution_mean_error"]) + 1)), m["per_revolution_mean_error"])
              for n, m in metrics["methods"].items() if "per_revolution_mean_error" in m}
    plot_lines(path, series, "revolutions", "mean vertex error |x − x*| (length units)",
               "Fig 8: error after every revolution (no fairing)")


def run(cfg: DictConfig, out_dir: Path) -> Dict:
    field = make_field(cfg)
    revs, t1, steps = revolution_schedule(cfg)
    metrics = rigid_experiment(cfg, out_dir, field, t1, steps, "fig7_orbit30", revolutions=revs,
                               title=f"orbit30: {revs} revolutions about a centre outside the particle")
    if cfg.render:
        plot_per_revolution(Path(out_dir) / "fig8_per_revolution.png", metrics)
    return metrics
