"""Output writing: ``metrics.json`` (complete or partial), PLY meshes, and progress lines as a run goes.

Checkpoints and resuming: :mod:`experiments.checkpoint` (:attr:`RunOutput.checkpoint`).

A run's results grow in one dict, :attr:`RunOutput.metrics`, that the experiment fills as it goes. When the
run is interrupted (Ctrl-C), :func:`experiments.run.run_experiment` writes that dict as it stands, with
``"complete": false`` and ``"stopped_at"`` (where it stopped); a finished run writes ``"complete": true``.
Progress lines go through :mod:`logging` (logger ``experiments``), which Hydra sends to the console and to
``<run dir>/run.log``; every line is flushed when it is written.
"""
from __future__ import annotations

import contextlib
import json
import logging
import os
import signal
import threading
from pathlib import Path
from typing import Callable, Dict, Iterator, Optional

import numpy as np
from omegaconf import DictConfig, OmegaConf
from torch import Tensor

import torchsurf as ts

__all__ = ["RunOutput", "RunInterrupted", "current_run", "write_metrics", "save_ply", "jsonable"]

log = logging.getLogger("experiments")


#: Set by the SIGINT handler of :func:`sigint_latched`; the step callbacks re-raise from it.
_SIGINT = threading.Event()


@contextlib.contextmanager
def sigint_latched() -> Iterator[None]:
    """While the block runs, Ctrl-C raises ``KeyboardInterrupt`` as usual and is also remembered: the next
    tracker step (:meth:`RunOutput.step_callback`) raises it again. An interrupt that lands in a finaliser or a
    C callback is only printed ("Exception ignored in ...") and lost; without the latch the run would then go
    on to the end and exit 0. A process that ignores SIGINT (``SIG_IGN``), or a thread that is not the main
    one, is left as it is."""
    if threading.current_thread() is not threading.main_thread() or \
            signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        yield
        return

    def handler(signum, frame):
        _SIGINT.set()
        raise KeyboardInterrupt

    _SIGINT.clear()
    previous = signal.signal(signal.SIGINT, handler)
    try:
        yield
    finally:
        signal.signal(signal.SIGINT, previous)
        _SIGINT.clear()


class RunInterrupted(KeyboardInterrupt):
    """A run stopped by Ctrl-C after its partial metrics were written: ``where`` it stopped, ``out_dir``, and
    ``checkpoint``: what its last checkpoint holds (e.g. ``"curvature, step 7/24"``; None: no checkpoint), and
    ``every``: its ``checkpoint.every``."""

    def __init__(self, where: str, out_dir: Path, checkpoint: Optional[str] = None, every: int = 0) -> None:
        super().__init__(where)
        self.where, self.out_dir, self.checkpoint, self.every = where, Path(out_dir), checkpoint, int(every)


class RunOutput:
    """The output directory of one run and its results as they grow.

    Args:
        out_dir: where ``metrics.json`` and the other files go (created).
        cfg: the run's composed config (stored in ``metrics.json``).
        resume_from: a checkpoint to continue (:func:`experiments.checkpoint.resume_dir`), or None.

    Attributes:
        metrics: the results so far; an experiment fills this dict in place.
        where: a short text saying what the run is doing (shown when it is interrupted).
        checkpoint: the run's :class:`~experiments.checkpoint.Checkpointer` (``checkpoint.every``,
            ``checkpoint.keep`` of ``cfg``).
    """

    def __init__(self, out_dir, cfg: DictConfig, resume_from: Optional[Dict] = None) -> None:
        from .checkpoint import Checkpointer, _every

        self.out_dir = Path(out_dir)
        self.out_dir.mkdir(parents=True, exist_ok=True)
        self.cfg = cfg
        self.metrics: Dict = {}
        self.where = "setting up"
        ck = cfg.get("checkpoint") or {}
        self.checkpoint = Checkpointer(self, _every(cfg), resume_from, keep=bool(ck.get("keep", False)))

    def at(self, where: str) -> None:
        """Record (and log) what the run does now."""
        self.where = where
        log.info("%s", where)

    def step_callback(self, label: str, steps: int, every: Optional[int] = None) -> Callable:
        """A ``SurfaceTracker`` callback ``(step, t, x)`` that records where the run is and logs a line every
        ``every`` steps (default: ten lines per run) and at the last step."""
        every = max(1, int(every) if every else int(steps) // 10)

        def callback(step: int, t: float, x: Tensor) -> None:
            if _SIGINT.is_set():  # a Ctrl-C that was swallowed on its way up (see sigint_latched)
                raise KeyboardInterrupt
            self.where = f"{label}, step {step}/{steps} (t = {t:.4g})"
            if step % every == 0 or step == steps:
                log.info("%s", self.where)

        return callback

    def write(self, complete: bool = True) -> Dict:
        """Write :attr:`metrics` (with ``complete`` and, if not complete, ``stopped_at``); returns what was
        written."""
        extra = {} if complete else {"stopped_at": self.where}
        written = write_metrics(self.out_dir, self.cfg, dict(self.metrics, **extra), complete=complete)
        if complete:
            self.checkpoint.remove()
        return written

    @contextlib.contextmanager
    def active(self) -> Iterator["RunOutput"]:
        """Make this the run that :func:`current_run` returns for its ``out_dir`` while the block runs."""
        global _ACTIVE
        prev, _ACTIVE = _ACTIVE, self
        try:
            yield self
        finally:
            _ACTIVE = prev


_ACTIVE: Optional[RunOutput] = None


def current_run(out_dir, cfg: DictConfig) -> RunOutput:
    """The active :class:`RunOutput` of ``out_dir`` (set by :func:`experiments.run.run_experiment`), or a new
    one when an experiment module is called directly."""
    if _ACTIVE is not None and _ACTIVE.out_dir.resolve() == Path(out_dir).resolve():
        return _ACTIVE
    return RunOutput(out_dir, cfg)


def jsonable(x):
    """``x`` with tensors, NumPy scalars and tuples turned into JSON types."""
    if isinstance(x, dict):
        return {str(k): jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [jsonable(v) for v in x]
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, Tensor):
        return x.tolist()
    return x


def write_metrics(out_dir, cfg: DictConfig, metrics: Dict, complete: bool = True) -> Dict:
    """Write ``out_dir/metrics.json``: ``metrics`` plus ``complete`` and the resolved ``config``.

    Written to a temporary file and renamed, so a reader (or an interrupt) never sees half a file.
    """
    out = dict(metrics)
    out["complete"] = bool(complete)
    out["config"] = OmegaConf.to_container(cfg, resolve=True)
    out = jsonable(out)
    path = Path(out_dir) / "metrics.json"
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(out, indent=2, sort_keys=False))
    os.replace(tmp, path)
    return out


def save_ply(path: Path, v: Tensor, f: Tensor, colors: Tensor, velocity: Optional[Tensor] = None,
             error: Optional[Tensor] = None) -> None:
    """PLY with per-vertex colour and (as extra vertex properties) velocity ``vx, vy, vz`` and ``error``.

    Args:
        v: ``(V, 3)`` vertices; f: ``(F, 3)`` faces; colors: ``(V, 3)`` in [0, 1];
        velocity: ``(V, 3)``; error: ``(V,)``.
    """
    mesh = ts.mesh.to_trimesh(v, f, colors)
    if velocity is not None:
        vel = velocity.detach().cpu().double().numpy()
        for i, name in enumerate(("vx", "vy", "vz")):
            mesh.vertex_attributes[name] = np.ascontiguousarray(vel[:, i])
    if error is not None:
        mesh.vertex_attributes["error"] = error.detach().cpu().double().numpy()
    mesh.export(str(path))
