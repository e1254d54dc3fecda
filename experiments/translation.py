"""Fig 3: one particle translated from left to right."""
from __future__ import annotations

from pathlib import Path
from typing import Dict

from omegaconf import DictConfig

import torchsurf as ts

from .config import tensor
from .rigid import rigid_experiment


def make_field(cfg: DictConfig) -> ts.RigidMotion:
    e = cfg.experiment
    blob = ts.BlobField(tensor(cfg, [list(e.start)]), radii=float(e.radius), weights=float(e.weight),
                        threshold=float(e.threshold))
    return ts.RigidMotion(blob, tensor(cfg, [0.0, 0.0, 0.0]), linear_velocity=tensor(cfg, e.velocity))


def run(cfg: DictConfig, out_dir: Path) -> Dict:
    field = make_field(cfg)
    t1 = float(cfg.experiment.duration)
    return rigid_experiment(cfg, out_dir, field, t1, int(cfg.time.steps), "fig3_translation",
                            title=f"translation by {[float(u) * t1 for u in cfg.experiment.velocity]}")
