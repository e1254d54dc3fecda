"""Fig 4: three particles on a circle about the origin, rotated CCW about the viewing axis (z)."""
from __future__ import annotations

import math
from pathlib import Path
from typing import Dict

import torch
from omegaconf import DictConfig

import torchsurf as ts

from .config import device_of, dtype_of, revolution_schedule, tensor
from .rigid import rigid_experiment


def make_field(cfg: DictConfig) -> ts.RigidMotion:
    e = cfg.experiment
    p = e.particles
    n = int(p.count)
    ang = torch.arange(n, dtype=dtype_of(cfg), device=device_of(cfg)) * (2.0 * math.pi / n)
    r = float(p.ring_radius)
    centers = torch.stack([r * torch.cos(ang), r * torch.sin(ang), torch.zeros_like(ang)], 1)
    blob = ts.BlobField(centers, radii=float(p.radius), weights=float(p.weight), threshold=float(e.threshold))
    return ts.RigidMotion(blob, tensor(cfg, [0.0, 0.0, float(e.angular_velocity)]))


def run(cfg: DictConfig, out_dir: Path) -> Dict:
    field = make_field(cfg)
    revs, t1, steps = revolution_schedule(cfg)
    title = f"rotation3: {revs} revolutions, {int(cfg.fairing.iterations)} fairing iterations"
    return rigid_experiment(cfg, out_dir, field, t1, steps, "fig4_rotation3", revolutions=revs, title=title)
