"""Config to objects: dtype and device, determinism, method options, fairing and tracker of a run.

Every experiment reads its tensors' dtype and device from the top-level ``dtype`` (``float64`` |
``float32``) and ``device`` (``cpu``, ``cuda``, ``cuda:1``, ...) keys through :func:`dtype_of`,
:func:`device_of` and :func:`tensor`; nothing else in ``experiments/`` creates a tensor without them.
"""
from __future__ import annotations

import math
from typing import Callable, Dict, List, Optional, Tuple

import numpy as np
import torch
from omegaconf import DictConfig, OmegaConf
from torch import Tensor

import torchsurf as ts

__all__ = ["DTYPES", "dtype_of", "device_of", "tensor", "setup", "method_names", "method_options", "needs_edges",
           "revolution_schedule", "fairing_iterations", "make_fairing", "make_tracker"]

DTYPES = {"float64": torch.float64, "float32": torch.float32}

#: Config keys of the ``method`` group each method takes (the rest of the group is for the other methods).
METHOD_KEYS = {"total": ("damping", "tol"), "curvature": ("total_weight", "damping", "tol"),
               "isometric": ("isometry_weight", "preconditioner", "curvature_weight")}


def dtype_of(cfg: DictConfig) -> torch.dtype:
    """``torch.float64`` or ``torch.float32`` from ``cfg.dtype`` (default float64)."""
    name = str(cfg.get("dtype", "float64"))
    if name not in DTYPES:
        raise ValueError(f"dtype must be one of {sorted(DTYPES)}, got {name!r}")
    return DTYPES[name]


def device_of(cfg: DictConfig) -> torch.device:
    """The ``torch.device`` of ``cfg.device`` (default ``cpu``); a CUDA device that is not there is refused
    here, before any work, rather than at the first tensor."""
    dev = torch.device(str(cfg.get("device", "cpu") or "cpu"))
    if dev.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={str(dev)!r} but torch.cuda.is_available() is False")
    return dev


def tensor(cfg: DictConfig, data) -> Tensor:
    """``data`` (numbers, lists, OmegaConf lists) as a tensor of the run's dtype and device."""
    if OmegaConf.is_config(data):
        data = OmegaConf.to_container(data, resolve=True)
    return torch.as_tensor(data, dtype=dtype_of(cfg), device=device_of(cfg))


def setup(cfg: DictConfig) -> None:
    """Determinism: fixed seed and (optionally) thread count; no randomness is used anywhere else."""
    torch.manual_seed(int(cfg.seed))
    np.random.seed(int(cfg.seed))
    if cfg.get("threads"):
        torch.set_num_threads(int(cfg.threads))
    dtype_of(cfg), device_of(cfg)  # fail on a bad dtype / device before any work


def method_names(cfg: DictConfig) -> List[str]:
    names = list(cfg.method.names)
    bad = [n for n in names if n not in ts.METHODS]
    if bad:
        raise ValueError(f"unknown method(s) {bad}; known: {sorted(ts.METHODS)}")
    return names


def needs_edges(method: str) -> bool:
    """Whether ``method`` solves over the whole mesh (needs its edges), from the method's own rows."""
    rows = ts.METHODS[method]()
    return bool(getattr(rows, "needs_edges", rows.solver == "isometric"))


def method_options(cfg: DictConfig, method: str, faces: Optional[Tensor] = None,
                   num_vertices: Optional[int] = None) -> Dict:
    """The options of ``ts.surface_velocity`` for ``method`` from the ``method`` config group (and, for a
    method that solves over the mesh, its edges from ``faces``, outside the tracker)."""
    opts: Dict = {}
    for key in METHOD_KEYS.get(method, ()):
        val = cfg.method.get(key)
        if val is not None:
            opts[key] = str(val) if key == "preconditioner" else float(val)
    if faces is not None and needs_edges(method):
        opts["edges"] = ts.MeshTopology(faces, num_vertices=num_vertices).edges
    return opts


def revolution_schedule(cfg: DictConfig) -> Tuple[int, float, int]:
    """``(revolutions, end time, steps)`` of a rotating scene from ``experiment.revolutions``,
    ``experiment.angular_velocity`` and ``time.steps_per_revolution``."""
    revs = int(cfg.experiment.revolutions)
    return revs, revs * 2.0 * math.pi / float(cfg.experiment.angular_velocity), revs * int(cfg.time.steps_per_revolution)


def fairing_iterations(cfg: DictConfig, method: str) -> int:
    """Fairing passes per step that ``method`` gets (0 for the methods in ``fairing.off_for``)."""
    return 0 if method in list(cfg.fairing.get("off_for", [])) else int(cfg.fairing.iterations)


def make_fairing(cfg: DictConfig, method: str):
    """The fairing module of ``method`` (``None`` when it gets no fairing passes)."""
    fcfg = cfg.fairing
    if fairing_iterations(cfg, method) == 0:
        return None
    kinds = {"spring": ts.SpringFairing, "laplacian": ts.LaplacianFairing}
    if fcfg.kind not in kinds:
        raise ValueError(f"fairing.kind must be one of {sorted(kinds)}, got {fcfg.kind!r}")
    return kinds[fcfg.kind](int(fcfg.iterations), step=float(fcfg.step))


def make_tracker(cfg: DictConfig, field, method: str, progress: Optional[bool] = None,
                 callback: Optional[Callable] = None) -> ts.SurfaceTracker:
    """The ``SurfaceTracker`` of ``method`` with the run's fairing, integrator and method options
    (``callback(step, t, x)`` after every step, e.g. :meth:`experiments.output.RunOutput.step_callback`)."""
    opts = method_options(cfg, method)  # the tracker adds the mesh edges itself
    extra = {"callback": callback} if callback is not None else {}
    return ts.SurfaceTracker(field, method=method, fairing_iterations=0, fairing=make_fairing(cfg, method),
                             integrator=str(cfg.integrator.name),
                             projection_iterations=int(cfg.integrator.projection_iterations),
                             anchor_determined=bool(cfg.fairing.get("anchor_determined", False)),
                             progress=bool(cfg.progress) if progress is None else progress, **extra, **opts)
