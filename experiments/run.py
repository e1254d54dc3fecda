"""Entry point: ``python -m experiments.run experiment=NAME [method=...] [fairing.iterations=...] ...``.

Writes metrics.json, PNG figures and PLY meshes into the Hydra run directory (``outputs/NAME/<date>``;
multirun: ``multirun/NAME/<date>/<job>``), and its progress lines into the console and ``run.log`` there,
as the run goes. :func:`run_experiment` is the same run for a composed config and any output directory
(tests use it through Hydra's compose API).

Ctrl-C stops a run cleanly: the metrics reached so far are written with ``"complete": false`` and
``"stopped_at"``, a checkpoint of the last finished step is written, one line says where it stopped and how
to resume, and the exit status is 130 (no traceback). A run that finishes writes ``"complete": true``.

Runs resume (:mod:`experiments.checkpoint`): every ``checkpoint.every`` tracker steps a checkpoint is written
to ``<run dir>/checkpoint.pt``; the same command with the same ``hydra.run.dir`` (or with ``resume=true``)
continues from it, after Ctrl-C or a kill, to the metrics of an uninterrupted run.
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
from typing import Dict, Optional, Sequence

import hydra
import torch
from omegaconf import DictConfig

from .checkpoint import resume_dir
from .config import setup
from .output import RunInterrupted, RunOutput, sigint_latched

EXPERIMENTS = ("rotation3", "translation", "orbit30", "circle2d", "inverse", "sph_stairs", "sph_stairs_large",
               "enright")  # modules; fairing_sweep runs rotation3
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
    given = Path(out_dir)
    out_dir, checkpoint, finished = resume_dir(cfg, out_dir)
    if finished is not None:
        log.info("%s: %s holds the finished run of this config (resume=false runs it again)", cfg.experiment.name,
                 out_dir)
        return finished
    out = RunOutput(out_dir, cfg, resume_from=checkpoint)
    out.metrics["experiment"] = str(cfg.experiment.name)
    out.metrics["torch_threads"] = torch.get_num_threads()  # what this process ran with (``threads``)
    with out.active(), _also_logged_to(out_dir / "run.log" if out_dir.resolve() != given.resolve() else None):
        if checkpoint is not None:
            log.info("%s: resuming in %s from its checkpoint (%s)", cfg.experiment.name, out_dir, checkpoint["where"])
        try:
            with sigint_latched():
                return importlib.import_module(f"experiments.{module}").run(cfg, out.out_dir)
        except KeyboardInterrupt:
            with _sigint_ignored():  # a second Ctrl-C must not leave a half-written metrics.json
                out.checkpoint.write_pending()  # the last finished step: resuming loses nothing
                out.write(complete=False)
            raise RunInterrupted(out.where, out.out_dir, out.checkpoint.last_written, out.checkpoint.every) from None


@contextlib.contextmanager
def _also_logged_to(path: Optional[Path]):
    """While the block runs, the ``experiments`` log lines also go to ``path`` (a run resumed into another
    directory than Hydra's: its own ``run.log`` goes on)."""
    if path is None:
        yield
        return
    handler = logging.FileHandler(path, mode="a")
    handler.setFormatter(logging.Formatter("[%(asctime)s][%(name)s][%(levelname)s] - %(message)s"))
    log.addHandler(handler)
    try:
        yield
    finally:
        log.removeHandler(handler)
        handler.close()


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


def interrupted_line(exc: RunInterrupted, overrides: Sequence[str], sweep_dir: Optional[Path] = None) -> str:
    """The one line printed on Ctrl-C: where the run stopped, where its partial metrics are, how to resume:
    the same overrides with the run's directory (``hydra.run.dir``), or for a multirun job (``sweep_dir``
    given, ``overrides`` the multirun's command-line arguments) the multirun with its ``hydra.sweep.dir``,
    whose finished jobs are then not run again."""
    key = "hydra.sweep.dir" if sweep_dir is not None else "hydra.run.dir"
    overrides = [o for o in overrides if not o.startswith(("resume=", key + "="))]
    cmd = " ".join(["python -m experiments.run"] + [shlex.quote(o) for o in overrides]
                   + [shlex.quote(f"{key}={sweep_dir if sweep_dir is not None else exc.out_dir}")])
    head = f"interrupted at {exc.where}; partial metrics (\"complete\": false) in {exc.out_dir / 'metrics.json'}; "
    if exc.checkpoint is None:
        return head + f"no checkpoint yet (checkpoints every {exc.every} steps, 0: off), re-run from the start with: {cmd}"
    return head + f"checkpoint at {exc.checkpoint}; resume with: {cmd}"


@hydra.main(version_base="1.3", config_path="../configs", config_name="config")
def main(cfg: DictConfig) -> float:
    from hydra.core.hydra_config import HydraConfig

    hc = HydraConfig.get()
    out_dir = Path(hc.runtime.output_dir)
    try:
        metrics = run_experiment(cfg, out_dir)
    except RunInterrupted as exc:
        from hydra.types import RunMode

        if hc.mode == RunMode.MULTIRUN:
            line = interrupted_line(exc, sys.argv[1:], sweep_dir=Path(hc.sweep.dir).resolve())
        else:
            line = interrupted_line(exc, list(hc.overrides.task))
        print(line, file=sys.stderr, flush=True)
        sys.exit(EXIT_INTERRUPTED)  # SystemExit passes Hydra's error report: no traceback
    log.info("%s → %s\n%s", cfg.experiment.name, out_dir, summary(metrics))
    methods = metrics.get("methods", {})
    last = methods.get("curvature") or (next(iter(methods.values())) if methods else {})
    return float(last.get("mean_vertex_error", float("nan"))) if isinstance(last, dict) else float("nan")


if __name__ == "__main__":
    main()
