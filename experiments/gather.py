"""Fig 5 from a fairing sweep: ``python -m experiments.gather SWEEP_DIR`` (or automatically, as a Hydra
callback at the end of ``python -m experiments.run -m experiment=fairing_sweep``).

Reads every ``SWEEP_DIR/*/metrics.json``, writes ``SWEEP_DIR/fairing_sweep.json`` (per method: fairing
iterations and the mean / max / relative vertex errors) and ``SWEEP_DIR/fig5_fairing_sweep.png``.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Dict

from hydra.experimental.callback import Callback

__all__ = ["gather", "GatherCallback"]


def gather(sweep_dir, x_key: str = "iterations") -> Dict:
    sweep_dir = Path(sweep_dir)
    runs = []
    for p in sorted(sweep_dir.glob("*/metrics.json")):
        m = json.loads(p.read_text())
        runs.append((int(m["config"]["fairing"][x_key]), m))
    if not runs:
        raise FileNotFoundError(f"no */metrics.json under {sweep_dir}")
    runs.sort(key=lambda r: r[0])
    out: Dict[str, Any] = {"x": "fairing_iterations", "methods": {}}
    for it, m in runs:
        for name, mm in m["methods"].items():
            d = out["methods"].setdefault(name, {"fairing_iterations": [], "mean_vertex_error": [],
                                                 "max_vertex_error": [], "mean_vertex_error_rel": [],
                                                 "time_mean_vertex_error": [], "wall_seconds": []})
            d["fairing_iterations"].append(it)
            for k in ("mean_vertex_error", "max_vertex_error", "mean_vertex_error_rel", "time_mean_vertex_error",
                      "wall_seconds"):
                d[k].append(mm.get(k))
    (sweep_dir / "fairing_sweep.json").write_text(json.dumps(out, indent=2))
    _plot(sweep_dir / "fig5_fairing_sweep.png", out)
    return out


def _plot(path: Path, out: Dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(5, 3.5))
    for name, d in out["methods"].items():
        ax.plot(d["fairing_iterations"], d["mean_vertex_error"], marker="o", label=name)
    ax.set_xlabel("fairing iterations")
    ax.set_ylabel("mean vertex error after the revolutions")
    ax.set_title("Fig 5: fairing iterations vs vertex error")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


class GatherCallback(Callback):
    """Hydra callback: gather the runs of a multirun into Fig 5 when it ends."""

    def on_multirun_end(self, config, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        try:
            out = gather(sweep_dir)
        except FileNotFoundError as exc:  # e.g. every job failed
            print(f"[gather] {exc}", file=sys.stderr)
            return
        print(f"[gather] {sweep_dir / 'fig5_fairing_sweep.png'}: " + "; ".join(
            f"{n}: " + ", ".join(f"{i}→{e:.4g}" for i, e in zip(d['fairing_iterations'], d['mean_vertex_error']))
            for n, d in out["methods"].items()))


if __name__ == "__main__":
    if len(sys.argv) != 2:
        sys.exit("usage: python -m experiments.gather SWEEP_DIR")
    gather(sys.argv[1])
