"""Fig 3: one particle translated from left to right."""
from __future__ import annotations

from pathlib import Path
from typing import Dict

import torch
from omegaconf import DictConfig

import torchsurf as ts

from .common import dtype_of, rigid_experiment


def make_field(cfg: DictConfig) -> ts.RigidMotion:
    e, dtype = cfg.experiment, dtype_of(cfg)
    blob = ts.BlobField(torch.tensor([list(e.start)], dtype=dtype), radii=float(e.radius), weights=float(e.weight),
                        threshold=float(e.threshold))
    return ts.RigidMotion(blob, torch.zeros(3, dtype=dtype), linear_velocity=torch.tensor(list(e.velocity), dtype=dtype))


def run(cfg: DictConfig, out_dir: Path) -> Dict:
    field = make_field(cfg)
    t1 = float(cfg.experiment.duration)
    return rigid_experiment(cfg, out_dir, field, t1, int(cfg.time.steps), "fig3_translation",
                            title=f"translation by {[float(u) * t1 for u in cfg.experiment.velocity]}")
