"""Rendering: the figures' meshes, colours and plots (matplotlib, Agg).

Conventions shared by every figure:

* Methods are labelled by :func:`method_label`: the paper's (``normal``, ``total``, ``curvature``) and
  those beyond it (``isometric``) say which they are.
* Scalar colours have a colour bar with its quantity and unit. The colour scale ends at a quantile of the
  values (:func:`robust_max`, default the 99th percentile), not at the largest, so one runaway vertex does
  not wash out the rest; the bar's arrow and the panel title mark how many values were clipped.
* Axis limits hold the reference meshes (start / exact end) whole and the tracked meshes up to their
  quantiles (:func:`robust_limits`, :func:`panel_limits`); faces with a vertex outside them are not
  drawn, and the panel says how many.
"""
from __future__ import annotations

import math
from pathlib import Path
from typing import Dict, List, Optional, Sequence, Tuple

import numpy as np
import torch
from torch import Tensor

__all__ = ["PAPER_METHODS", "method_label", "checker_parity", "checker_colors", "robust_max", "robust_limits", "panel_limits",
           "error_colors",
           "ax3d", "render_meshes", "plot_lines"]

#: The velocity models of the paper; every other method is beyond it.
PAPER_METHODS = ("normal", "total", "curvature")
#: Quantile at which colour scales and axis limits are clipped.
CLIP_QUANTILE = 0.99


def method_label(name: str) -> str:
    """``"curvature (paper)"``, ``"isometric (beyond the paper)"``."""
    return f"{name} ({'paper' if name in PAPER_METHODS else 'beyond the paper'})"


def checker_parity(x0: Tensor, cell: float) -> Tensor:
    """Which of the two checker colours each start position ``x0`` ``(V, D)`` gets: ``(V,)`` long, 0 or 1."""
    return torch.floor(x0 / cell).long().sum(-1) % 2


def checker_colors(x0: Tensor, cell: float) -> Tensor:
    """A 3D (or 2D) checker texture of the start positions ``x0`` ``(V, D)``, carried by the vertices:
    ``(V, 3)`` in [0, 1], on ``x0``'s device and dtype."""
    k = checker_parity(x0, cell)
    light = torch.tensor([0.95, 0.85, 0.30], dtype=x0.dtype, device=x0.device)
    dark = torch.tensor([0.15, 0.30, 0.65], dtype=x0.dtype, device=x0.device)
    return torch.where(k[:, None] == 0, light, dark)


def robust_max(values: Sequence[Tensor], q: float = CLIP_QUANTILE) -> Tuple[float, int]:
    """``(vmax, clipped)``: the ``q`` quantile of the finite entries of all ``values`` (the largest when that
    is at most twice the quantile, so nothing is clipped needlessly), and how many entries exceed it."""
    v = torch.cat([x.detach().flatten().double().cpu() for x in values])
    v = v[torch.isfinite(v)]
    if not v.numel():
        return 1.0, 0
    vq, vm = float(torch.quantile(v, q)), float(v.max())
    vmax = vm if vm <= 2.0 * vq else vq
    vmax = vmax if vmax > 0 else 1.0
    return vmax, int((v > vmax).sum())


def _box(v: Tensor, q: Optional[float]) -> Tuple[Tensor, Tensor]:
    """Bounding box of the finite rows of ``v`` ``(..., D)``: whole (``q=None``) or from the ``1 − q … q``
    quantiles per axis."""
    v = v.detach().reshape(-1, v.shape[-1]).double().cpu()
    v = v[torch.isfinite(v).all(-1)]
    if q is None or not v.numel():
        return v.min(0).values, v.max(0).values
    qs = torch.quantile(v, torch.tensor([1.0 - q, q], dtype=v.dtype), dim=0)
    return qs[0], qs[1]


def robust_limits(reference: Sequence[Tensor], tracked: Sequence[Tensor] = (), q: float = CLIP_QUANTILE,
                  pad: float = 0.05) -> List[Tuple[float, float]]:
    """Equal-aspect axis limits (one ``(lo, hi)`` per axis) that hold every finite ``reference`` vertex and
    the ``1 − q … q`` quantiles of the ``tracked`` ones, padded by ``pad`` of the extent."""
    boxes = [_box(r, None) for r in reference] + [_box(t, q) for t in tracked]
    lo = torch.stack([b[0] for b in boxes]).min(0).values
    hi = torch.stack([b[1] for b in boxes]).max(0).values
    c, r = (hi + lo) / 2, float((hi - lo).max()) / 2 * (1.0 + pad)
    return [(float(c[i]) - r, float(c[i]) + r) for i in range(lo.shape[0])]


def panel_limits(panels: Sequence[Dict], q: float = CLIP_QUANTILE, pad: float = 0.05) -> List[List[Tuple[float, float]]]:
    """Limits per panel, all of one size (so the panels share a scale): the size holds every reference panel
    (``"reference": True``) whole and the others' ``1 − q … q`` quantiles; each panel is centred on the box
    of its ``"center_on"`` vertices (e.g. the exact end of a tracked mesh; default its own quantile box)."""
    boxes = [_box(p["v"], None if p.get("reference") else q) for p in panels]
    r = max(float((hi - lo).max()) for lo, hi in boxes) / 2 * (1.0 + pad)
    centers = [((lo + hi) / 2) if p.get("center_on") is None else sum(_box(p["center_on"], None)) / 2
               for p, (lo, hi) in zip(panels, boxes)]
    return [[(float(c) - r, float(c) + r) for c in ctr.tolist()] for ctr in centers]


def error_colors(err: Tensor, vmax: float, cmap: str = "viridis") -> Tensor:
    """Colours ``(V, 3)`` of ``err`` ``(V,)`` on ``cmap`` over ``0 … vmax`` (above: the top colour)."""
    import matplotlib

    e = (err.detach().double().cpu() / max(float(vmax), 1e-300)).clamp(0, 1).nan_to_num(1.0).numpy()
    return torch.as_tensor(matplotlib.colormaps[cmap](e)[:, :3], dtype=err.dtype, device=err.device)


def ax3d(fig, pos, title: str, view, lim):
    """A 3D axes without axis lines, viewed from ``view`` (``elev``, ``azim``), with limits ``lim``."""
    ax = fig.add_subplot(*pos, projection="3d")
    ax.set_title(title, fontsize=9)
    ax.view_init(elev=float(view["elev"]), azim=float(view["azim"]))
    for set_lim, (lo, hi) in zip((ax.set_xlim, ax.set_ylim, ax.set_zlim), lim):
        set_lim(lo, hi)
    ax.set_box_aspect((1, 1, 1))
    ax.set_axis_off()
    return ax


def _inside(v: np.ndarray, lim) -> np.ndarray:
    lo, hi = np.array([a for a, _ in lim]), np.array([b for _, b in lim])
    return np.isfinite(v).all(-1) & (v >= lo).all(-1) & (v <= hi).all(-1)


def render_meshes(path: Path, panels: Sequence[Dict], view, ncols: int, suptitle: str = "",
                  lim=None, colorbar: Optional[Dict] = None) -> None:
    """Render triangle meshes with per-vertex colours (face colour = mean of its vertices) into one PNG.

    Args:
        panels: dicts with ``v (V, 3)``, ``f (F, 3)``, ``colors (V, 3)``, ``title`` and optionally
            ``reference`` / ``center_on`` (:func:`panel_limits`).
        lim: axis limits shared by every panel (default: :func:`panel_limits`, one size, each panel
            centred on its mesh). Faces with a vertex outside are not drawn; the panel's title says how many.
        colorbar: ``{"label", "vmax", "clipped", "cmap"}`` for one shared colour bar ``0 … vmax`` (its arrow
            marks values above ``vmax``, ``clipped`` of them).
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from mpl_toolkits.mplot3d.art3d import Poly3DCollection

    lims = [lim] * len(panels) if lim is not None else panel_limits(panels)
    nrows = int(math.ceil(len(panels) / ncols))
    fig = plt.figure(figsize=(3.2 * ncols + (0.9 if colorbar else 0.0), 3.4 * nrows))
    for i, p in enumerate(panels):
        v, f = p["v"].detach().cpu().double().numpy(), p["f"].cpu().numpy()
        keep = _inside(v, lims[i])[f].all(1)
        title = p["title"] + (f"\n{int((~keep).sum())} faces off the axes, not drawn" if not keep.all() else "")
        ax = ax3d(fig, (nrows, ncols, i + 1), title, view, lims[i])
        fc = p["colors"].detach().cpu().double().numpy()[f].mean(1)
        ax.add_collection3d(Poly3DCollection(v[f[keep]], facecolors=fc[keep], edgecolors=(0, 0, 0, 0.15),
                                             linewidths=0.2))
    if suptitle:
        fig.suptitle(suptitle, fontsize=10)
    fig.tight_layout(rect=(0, 0, 1.0 - (0.9 / fig.get_figwidth() if colorbar else 0.0), 1))
    if colorbar:
        sm = matplotlib.cm.ScalarMappable(norm=matplotlib.colors.Normalize(0.0, float(colorbar["vmax"])),
                                          cmap=colorbar.get("cmap", "viridis"))
        cax = fig.add_axes((1.0 - 0.75 / fig.get_figwidth(), 0.12, 0.15 / fig.get_figwidth(), 0.7))
        clipped = int(colorbar.get("clipped", 0))
        cb = fig.colorbar(sm, cax=cax, extend="max" if clipped else "neither")
        label = colorbar["label"] + (f"\n({clipped} above the scale)" if clipped else "")
        cb.set_label(label, fontsize=8)
        cb.ax.tick_params(labelsize=7)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def plot_lines(path: Path, series: Dict[str, Tuple[Sequence[float], Sequence[float]]], xlabel: str, ylabel: str,
               title: str, logy: bool = True) -> None:
    """One line per method (``name -> (x, y)``), labelled by :func:`method_label`; the paper's methods solid,
    the others dashed. ``logy``: a log scale, so one blown-up value does not flatten the rest (values
    ``<= 0`` or non-finite are not drawn on it; the legend says how many)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5.5, 3.8))
    for name, (x, y) in series.items():
        x, y = np.asarray(x, dtype=float), np.asarray(y, dtype=float)
        ok = np.isfinite(y) & ((y > 0) if logy else True)
        label = method_label(name) + (f", {int((~ok).sum())} not drawn" if not ok.all() else "")
        ax.plot(x[ok], y[ok], marker="o", ms=3, ls="-" if name in PAPER_METHODS else "--", label=label)
    if logy:
        ax.set_yscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
