"""Fig 4: three particles on a circle about the origin, rotated CCW about the viewing axis (z)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Dict

import torch
from omegaconf import DictConfig

import torchsurf as ts

from .common import dtype_of, revolution_schedule, rigid_experiment


def make_field(cfg: DictConfig) -> ts.RigidMotion:
    e = cfg.experiment
    p, dtype = e.particles, dtype_of(cfg)
    n = int(p.count)
    ang = torch.arange(n, dtype=dtype) * (2.0 * math.pi / n)
    centers = torch.stack([p.ring_radius * torch.cos(ang), p.ring_radius * torch.sin(ang), torch.zeros(n, dtype=dtype)], 1)
    blob = ts.BlobField(centers, radii=float(p.radius), weights=float(p.weight), threshold=float(e.threshold))
    return ts.RigidMotion(blob, torch.tensor([0.0, 0.0, float(e.angular_velocity)], dtype=dtype))


def run(cfg: DictConfig, out_dir: Path) -> Dict:
    field = make_field(cfg)
    revs, t1, steps = revolution_schedule(cfg)
    title = f"rotation3: {revs} revolutions, {int(cfg.fairing.iterations)} fairing iterations"
    return rigid_experiment(cfg, out_dir, field, t1, steps, "fig4_rotation3", revolutions=revs, title=title)
