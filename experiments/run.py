"""Entry point: ``python -m experiments.run experiment=NAME [method=...] [fairing.iterations=...] ...``.

Writes metrics.json, PNG figures and PLY meshes into the Hydra run directory (``outputs/NAME/<date>``;
multirun: ``multirun/NAME/<date>/<job>``), and its progress lines into the console and ``run.log`` there,
as the run goes. :func:`run_experiment` is the same run for a composed config and any output directory
(tests use it through Hydra's compose API).

Ctrl-C stops a run cleanly: the metrics reached so far are written with ``"complete": false`` and
``"stopped_at"``, one line says where it stopped and how to run it again, and the exit status is 130
(no traceback). A run that finishes writes ``"complete": true``. Runs do not resume: a re-run starts over.
"""
from __future__ import annotations

import contextlib
import importlib
import logging
import shlex
import signal
import sys
import threading
from pathlib import Path
from typing import Dict, Sequence

import hydra
import torch
from omegaconf import DictConfig

from .config import setup
from .output import RunInterrupted, RunOutput

EXPERIMENTS = ("rotation3", "translation", "orbit30", "circle2d", "inverse", "sph_stairs", "enright")  # modules; fairing_sweep runs rotation3
#: Exit status of an interrupted run (128 + SIGINT, as a shell reports it).
EXIT_INTERRUPTED = 130
log = logging.getLogger("experiments")


def run_experiment(cfg: DictConfig, out_dir) -> Dict:
    """Run ``cfg.experiment`` into ``out_dir``; returns the metrics written to ``out_dir/metrics.json``.

    Raises:
        RunInterrupted: on Ctrl-C (``KeyboardInterrupt``), after the partial metrics were written.
    """
    module = str(cfg.experiment.module)
    if module not in EXPERIMENTS:
        raise ValueError(f"experiment.module must be one of {EXPERIMENTS}, got {module!r}")
    setup(cfg)
    out = RunOutput(out_dir, cfg)
    out.metrics["experiment"] = str(cfg.experiment.name)
    out.metrics["torch_threads"] = torch.get_num_threads()  # what this process ran with (``threads``)
    with out.active():
        try:
            return importlib.import_module(f"experiments.{module}").run(cfg, out.out_dir)
        except KeyboardInterrupt:
            with _sigint_ignored():  # a second Ctrl-C must not leave a half-written metrics.json
                out.write(complete=False)
            raise RunInterrupted(out.where, out.out_dir) from None


@contextlib.contextmanager
def _sigint_ignored():
    if threading.current_thread() is not threading.main_thread():  # signal handlers: main thread only
        yield
        return
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)


def summary(metrics: Dict) -> str:
    lines = []
    for name, m in metrics.get("methods", {}).items():
        keys = [k for k in ("mean_vertex_error", "max_vertex_error", "mean_vertex_error_rel",
                            "time_mean_vertex_error", "nan_vertices", "min_angle_deg", "max_fraction_under_10deg",
                            "max_distance", "volume_drift_rel", "volume_error_rel_vs_zero_set", "seconds_per_frame",
                            "wall_seconds") if k in m]
        lines.append(f"{name:>10}: " + ", ".join(f"{k}={m[k]:.4g}" for k in keys))
    return "\n".join(lines)


def interrupted_line(exc: RunInterrupted, overrides: Sequence[str]) -> str:
    """The one line printed on Ctrl-C: where the run stopped, where its partial metrics are, how to re-run."""
    cmd = " ".join(["python -m experiments.run"] + [shlex.quote(o) for o in overrides])
    return (f"interrupted at {exc.where}; partial metrics (\"complete\": false) in {exc.out_dir / 'metrics.json'}; "
            f"runs do not resume, re-run from the start with: {cmd}")


@hydra.main(version_base="1.3", config_path="../configs", config_name="config")
def main(cfg: DictConfig) -> float:
    from hydra.core.hydra_config import HydraConfig

    hc = HydraConfig.get()
    out_dir = Path(hc.runtime.output_dir)
    try:
        metrics = run_experiment(cfg, out_dir)
    except RunInterrupted as exc:
        print(interrupted_line(exc, list(hc.overrides.task)), file=sys.stderr, flush=True)
        sys.exit(EXIT_INTERRUPTED)  # SystemExit passes Hydra's error report: no traceback
    log.info("%s → %s\n%s", cfg.experiment.name, out_dir, summary(metrics))
    methods = metrics.get("methods", {})
    last = methods.get("curvature") or (next(iter(methods.values())) if methods else {})
    return float(last.get("mean_vertex_error", float("nan"))) if isinstance(last, dict) else float("nan")


if __name__ == "__main__":
    main()
