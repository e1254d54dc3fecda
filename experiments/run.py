"""Entry point: ``python -m experiments.run experiment=NAME [method=...] [fairing.iterations=...] ...``.

Writes metrics.json, PNG figures and PLY meshes into the Hydra run directory (``outputs/NAME/<date>``;
multirun: ``multirun/NAME/<date>/<job>``).  :func:`run_experiment` is the same run for a composed config
and any output directory (tests use it through Hydra's compose API).
"""
from __future__ import annotations

import importlib
import logging
from pathlib import Path
from typing import Dict

import hydra
from omegaconf import DictConfig

from .common import setup

EXPERIMENTS = ("rotation3", "translation", "orbit30", "circle2d", "inverse", "sph_stairs")  # modules; fairing_sweep runs rotation3
log = logging.getLogger(__name__)


def run_experiment(cfg: DictConfig, out_dir) -> Dict:
    module = str(cfg.experiment.module)
    if module not in EXPERIMENTS:
        raise ValueError(f"experiment.module must be one of {EXPERIMENTS}, got {module!r}")
    setup(cfg)
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    metrics = importlib.import_module(f"experiments.{module}").run(cfg, out_dir)
    return metrics


def summary(metrics: Dict) -> str:
    lines = []
    for name, m in metrics.get("methods", {}).items():
        keys = [k for k in ("mean_vertex_error", "max_vertex_error", "mean_vertex_error_rel",
                            "time_mean_vertex_error", "nan_vertices", "min_angle_deg", "max_fraction_under_10deg",
                            "max_distance", "volume_drift_rel", "volume_error_rel_vs_zero_set", "seconds_per_frame",
                            "wall_seconds") if k in m]
        lines.append(f"{name:>10}: " + ", ".join(f"{k}={m[k]:.4g}" for k in keys))
    return "\n".join(lines)


@hydra.main(version_base="1.3", config_path="../configs", config_name="config")
def main(cfg: DictConfig) -> float:
    from hydra.core.hydra_config import HydraConfig

    out_dir = Path(HydraConfig.get().runtime.output_dir)
    metrics = run_experiment(cfg, out_dir)
    log.info("%s → %s\n%s", cfg.experiment.name, out_dir, summary(metrics))
    methods = metrics.get("methods", {})
    last = methods.get("curvature") or (next(iter(methods.values())) if methods else {})
    return float(last.get("mean_vertex_error", float("nan"))) if isinstance(last, dict) else float("nan")


if __name__ == "__main__":
    main()
