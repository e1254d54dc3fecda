"""Checkpoints of a run, and resuming from them (config group ``checkpoint``, top-level key ``resume``).

A run is a sequence of *units* (one tracker run each: a method, or a scene and a method). Every
``checkpoint.every`` tracker steps, at the end of every unit, and on Ctrl-C, ``<run dir>/checkpoint.pt`` is
written (``torch.save`` to a temporary file, then ``os.replace``: a kill never leaves half a file). It holds

- ``config``: the run's resolved config (JSON) less :data:`IGNORED_KEYS`, to refuse a checkpoint of another run;
- ``metrics``: the partial metrics (JSON text, so every float comes back bit for bit);
- ``unit`` and ``state``: the unit in progress and its tracker state (:meth:`SurfaceTracker.track`'s
  ``TrackState.as_dict()``: mesh, attributes, spring rest lengths, warm-start history, per-step diagnostics,
  saved frames, step), with ``data``, what the experiment accumulates per step (e.g. per-step vertex errors);
- ``done``: per finished unit, what the experiment needs of it later (end mesh, errors, for the figures);
- ``rng``: the torch (and CUDA) and NumPy generator states; ``torch_threads``.

Loading uses ``torch.load(weights_only=True)``: plain containers and tensors only.

Resuming (:func:`resume_dir`): with ``resume=auto`` (default) a run whose directory holds a checkpoint
of the same config continues from it, and one whose ``metrics.json`` is complete with the same config is
not run again; a different config there is refused (``ValueError``). ``resume=true`` also looks for the
newest matching checkpoint in the sibling run directories (``outputs/<name>/*``, or for a multirun job
``multirun/<name>/*/<job>``) and continues there. ``resume=false`` starts over. The resumed
``metrics.json`` equals that of an uninterrupted run bit for bit (same thread count) except the
wall-clock fields :data:`WALL_CLOCK_KEYS`. A finished run removes its checkpoint
(``checkpoint.keep=true`` keeps it).
"""
from __future__ import annotations

import json
import logging
import os
from pathlib import Path
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf

from .config import device_of

__all__ = ["CHECKPOINT_FILE", "WALL_CLOCK_KEYS", "IGNORED_KEYS", "Checkpointer", "resume_dir", "config_key",
           "load_checkpoint", "strip_wall_clock"]

log = logging.getLogger("experiments")

CHECKPOINT_FILE = "checkpoint.pt"
FORMAT = 1
#: Metrics keys (at any depth) that hold wall-clock times: the only ones in which a resumed run's
#: ``metrics.json`` differs from an uninterrupted run's.
WALL_CLOCK_KEYS = ("wall_seconds", "seconds_per_frame", "simulation_or_cache_seconds")
#: Config keys that do not change the results: a checkpoint of a run that differs only in them is resumed.
IGNORED_KEYS = ("resume", "checkpoint", "progress")


def strip_wall_clock(x):
    """``x`` (metrics) without the :data:`WALL_CLOCK_KEYS`, at every depth."""
    if isinstance(x, dict):
        return {k: strip_wall_clock(v) for k, v in x.items() if k not in WALL_CLOCK_KEYS}
    if isinstance(x, list):
        return [strip_wall_clock(v) for v in x]
    return x


def config_key(cfg) -> Dict:
    """The part of a config (a ``DictConfig`` or the resolved dict in ``metrics.json``) that a resumed run
    must share with the checkpointed one: everything except :data:`IGNORED_KEYS`."""
    d = OmegaConf.to_container(cfg, resolve=True) if OmegaConf.is_config(cfg) else dict(cfg)
    return {k: v for k, v in d.items() if k not in IGNORED_KEYS}


def _differences(a: Dict, b: Dict, prefix: str = "") -> List[str]:
    out = []
    for k in sorted(set(a) | set(b), key=str):
        x, y = a.get(k, "<missing>"), b.get(k, "<missing>")
        if isinstance(x, dict) and isinstance(y, dict):
            out += _differences(x, y, f"{prefix}{k}.")
        elif x != y:
            out.append(f"{prefix}{k}: {x!r} here, {y!r} there")
    return out


def load_checkpoint(path, device=None) -> Dict:
    """The checkpoint at ``path`` (``torch.load(weights_only=True)``, tensors onto ``device``), checked for its
    format."""
    ck = torch.load(path, map_location=device if device is not None else "cpu", weights_only=True)
    if not isinstance(ck, dict) or ck.get("format") != FORMAT:
        raise ValueError(f"{path} is not a checkpoint of this version (format {FORMAT})")
    return ck


def _resume_mode(cfg: DictConfig) -> str:
    mode = cfg.get("resume", "auto")
    mode = {True: "true", False: "false", None: "auto"}.get(mode, mode)
    if str(mode) not in ("auto", "true", "false"):
        raise ValueError(f"resume must be auto, true or false, got {mode!r}")
    return str(mode)


def resume_dir(cfg: DictConfig, out_dir) -> Tuple[Path, Optional[Dict], Optional[Dict]]:
    """Where a run of ``cfg`` meant for ``out_dir`` goes, and what it continues from:
    ``(run dir, checkpoint or None, complete metrics or None)`` (see the module docstring).

    Raises:
        ValueError: ``out_dir`` holds a checkpoint or a complete ``metrics.json`` of another config
            (``resume=auto|true``); ``resume=true`` found nothing to continue.
    """
    out_dir = Path(out_dir)
    mode = _resume_mode(cfg)
    _every(cfg)  # a bad checkpoint.every fails before any work
    if mode == "false":
        return out_dir, None, None
    key = config_key(cfg)
    ck_path, metrics_path = out_dir / CHECKPOINT_FILE, out_dir / "metrics.json"
    if ck_path.is_file():
        ck = load_checkpoint(ck_path, device_of(cfg))
        diff = _differences(key, json.loads(ck["config"]))
        if diff:
            raise ValueError(f"{ck_path} is a checkpoint of another config ({'; '.join(diff[:5])}); "
                             "resume=false starts over in this directory, or give another hydra.run.dir")
        return out_dir, ck, None
    if metrics_path.is_file():
        done = json.loads(metrics_path.read_text())
        if done.get("complete") is True:
            diff = _differences(key, config_key(done.get("config", {})))
            if diff:
                raise ValueError(f"{metrics_path} is a finished run of another config ({'; '.join(diff[:5])}); "
                                 "resume=false runs again in this directory, or give another hydra.run.dir")
            return out_dir, None, done
    if mode == "true":
        found = []
        for p in list(out_dir.parent.glob(f"*/{CHECKPOINT_FILE}")) + list(
                out_dir.parent.parent.glob(f"*/{out_dir.name}/{CHECKPOINT_FILE}")):
            try:
                ck = load_checkpoint(p, device_of(cfg))
            except Exception:  # noqa: BLE001 - an unreadable or foreign file is not a candidate
                continue
            if not _differences(key, json.loads(ck["config"])):
                found.append((p.stat().st_mtime, str(p), ck))
        if not found:
            raise ValueError(f"resume=true: no checkpoint of this config in {out_dir} or its sibling run directories")
        _, p, ck = max(found)
        return Path(p).parent, ck, None
    return out_dir, None, None


def _every(cfg: DictConfig) -> int:
    c = cfg.get("checkpoint")
    every = 0 if c is None else c.get("every", 0)
    every = 0 if every is None else every
    if isinstance(every, bool) or int(every) != every or int(every) < 0:
        raise ValueError(f"checkpoint.every must be an int >= 0 (0: off), got {every!r}")
    return int(every)


def _rng_state() -> Dict[str, Any]:
    kind, keys, pos, has_gauss, gauss = np.random.get_state()
    state = {"torch": torch.get_rng_state(), "numpy": {"kind": str(kind), "keys": torch.from_numpy(keys.astype(np.int64)),
                                                        "pos": int(pos), "has_gauss": int(has_gauss),
                                                        "gauss": float(gauss)}}
    if torch.cuda.is_available() and torch.cuda.is_initialized():
        state["cuda"] = torch.cuda.get_rng_state_all()
    return state


def _set_rng_state(state: Dict[str, Any]) -> None:
    torch.set_rng_state(state["torch"].cpu())
    n = state["numpy"]
    np.random.set_state((n["kind"], n["keys"].cpu().numpy().astype(np.uint32), n["pos"], n["has_gauss"], n["gauss"]))
    if "cuda" in state and torch.cuda.is_available():
        torch.cuda.set_rng_state_all([s.cpu() for s in state["cuda"]])


class Checkpointer:
    """Writes a run's checkpoints and hands a resumed run what it continues from.

    Args:
        out: the run's :class:`~experiments.output.RunOutput` (its ``metrics`` go into every checkpoint).
        every: tracker steps between checkpoints (0: no checkpoints at all).
        loaded: the checkpoint to continue from (:func:`resume_dir`), or None.
        keep: keep the checkpoint when the run finishes.

    An experiment, per unit ``u`` (a string): ``done(u)`` (the data of a finished unit: skip it), else
    ``resume_point(u)`` (``(tracker state, data)`` to continue, or None), then
    ``step(u, step, state, data)`` from the tracker's callback after every step and ``finish(u, data)``.
    """

    def __init__(self, out, every: int, loaded: Optional[Dict] = None, keep: bool = False) -> None:
        self.out, self.every, self.keep = out, int(every), bool(keep)
        self.path = Path(out.out_dir) / CHECKPOINT_FILE
        self.loaded = loaded
        self.done_units: Dict[str, Dict] = dict(loaded["done"]) if loaded else {}
        self._pending: Optional[Tuple[str, int, Dict, Dict]] = None
        self.last_written: Optional[str] = loaded.get("where") if loaded else None
        self.config = json.dumps(config_key(out.cfg))

    @property
    def enabled(self) -> bool:
        return self.every > 0

    def restore_metrics(self, metrics: Dict) -> None:
        """Put the checkpoint's partial metrics into ``metrics`` (after the experiment's own set-up wrote its
        deterministic fields, so the order of the keys is that of an uninterrupted run); restore the RNGs if the
        checkpoint was written between units (else :meth:`resume_point` does, where the tracker continues)."""
        if self.loaded is None:
            return
        metrics.update(json.loads(self.loaded["metrics"]))
        if self.loaded.get("unit") is None:
            _set_rng_state(self.loaded["rng"])
        threads = self.loaded.get("torch_threads")
        if threads is not None and threads != torch.get_num_threads():
            log.warning("resuming a run checkpointed with %d threads on %d: the results may differ in the last bits",
                        threads, torch.get_num_threads())

    def done(self, unit: str) -> Optional[Dict]:
        """What :meth:`finish` stored for ``unit`` in the run being resumed, or None."""
        return self.done_units.get(unit) if self.loaded is not None else None

    def resume_point(self, unit: str) -> Optional[Tuple[Dict, Dict]]:
        """``(tracker state dict, data)`` where the resumed run stopped inside ``unit``, or None."""
        ck = self.loaded
        if ck is None or ck.get("unit") != unit or ck.get("state") is None:
            return None
        log.info("resuming %s from its checkpoint at step %d/%d", unit, int(ck["state"]["step"]),
                 int(ck["state"]["steps"]))
        _set_rng_state(ck["rng"])  # as it was after that step
        data = dict(ck["data"])
        for k in data.pop("_stacked", []):
            data[k] = list(data[k].unbind(0))
        return ck["state"], data

    def step(self, unit: str, step: int, state, data: Dict) -> None:
        """After tracker step ``step`` of ``unit``: remember ``state`` (a ``TrackState``) and ``data`` (the
        experiment's per-unit accumulation), write them every :attr:`every` steps except the last (the unit's
        :meth:`finish` follows)."""
        if not self.enabled:
            return
        self._pending = (unit, int(step), state, data)  # one assignment: consistent if Ctrl-C comes now
        if step % self.every == 0 and step < state.steps:
            self.write_pending()

    def write_pending(self) -> None:
        """Write the last remembered step (on Ctrl-C: the run continues from exactly there)."""
        if self._pending is None:
            return
        unit, step, state, data = self._pending
        out: Dict[str, Any] = {"_stacked": []}
        for k, v in data.items():
            if isinstance(v, list):
                v = v[: step + 1]
                if v and all(isinstance(r, torch.Tensor) and r.shape == v[0].shape for r in v):
                    v = torch.stack(v)  # one tensor: ~6x faster to save than a list of rows
                    out["_stacked"].append(k)
            out[k] = v
        self._write(unit, state.as_dict(), out, f"{unit}, step {step}/{state.steps}")

    def finish(self, unit: str, data: Dict) -> None:
        """``unit`` is done; ``data`` (tensors, numbers) is what a resumed run gets back from :meth:`done`."""
        if not self.enabled:
            return
        self.done_units[unit] = data
        self._pending = None
        self._write(None, None, {}, f"{unit} done")

    def _write(self, unit, state, data, where: str) -> None:
        from .output import jsonable

        ck = {"format": FORMAT, "config": self.config, "metrics": json.dumps(jsonable(self.out.metrics)),
              "unit": unit, "state": state, "data": data, "done": dict(self.done_units), "rng": _rng_state(),
              "torch_threads": torch.get_num_threads(), "where": where}
        tmp = self.path.with_name(self.path.name + ".tmp")
        torch.save(ck, tmp)
        os.replace(tmp, self.path)
        self.last_written = where

    def remove(self) -> None:
        """The run finished: remove the checkpoint (unless :attr:`keep`)."""
        if not self.keep:
            for p in (self.path, self.path.with_name(self.path.name + ".tmp")):
                if p.exists():
                    p.unlink()


def tracker_callback(ck: Checkpointer, unit: str, data: Dict, per_step: Optional[Callable] = None) -> Callable:
    """A ``track(..., callback=)`` ``(step, state)``: ``per_step(step, state)`` (e.g. append to ``data``'s
    lists), then :meth:`Checkpointer.step`."""

    def callback(step: int, state) -> None:
        if per_step is not None:
            per_step(step, state)
        ck.step(unit, step, state, data)

    return callback
