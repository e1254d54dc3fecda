"""Fig 5 from a fairing sweep: ``python -m experiments.gather SWEEP_DIR`` (or automatically, as a Hydra
callback at the end of ``python -m experiments.run -m experiment=fairing_sweep``, under any launcher:
basic, ``sweep=local`` (joblib) or ``sweep=slurm`` (submitit)).

Reads every ``SWEEP_DIR/<job>/metrics.json``, writes ``SWEEP_DIR/fairing_sweep.json`` (per method: the swept
value and the mean / max / relative vertex errors; runs that did not complete are listed under
``incomplete`` and left out) and ``SWEEP_DIR/fig5_fairing_sweep.png``.
"""
from __future__ import annotations

import json
import sys
from pathlib import Path
from typing import Any, Dict

from hydra.experimental.callback import Callback

from .render import plot_lines

__all__ = ["gather", "GatherCallback"]

KEYS = ("mean_vertex_error", "max_vertex_error", "mean_vertex_error_rel", "time_mean_vertex_error", "wall_seconds")


def _get(cfg: Dict, dotted: str):
    for part in dotted.split("."):
        cfg = cfg[part]
    return cfg


def gather(sweep_dir, x_key: str = "fairing.iterations") -> Dict:
    """Gather the runs under ``sweep_dir`` by the config value ``x_key`` (dotted); see the module notes."""
    sweep_dir = Path(sweep_dir)
    runs, incomplete = [], []
    for p in sorted(sweep_dir.glob("*/metrics.json")):
        m = json.loads(p.read_text())
        if not m.get("complete", True):
            incomplete.append({"dir": p.parent.name, "stopped_at": m.get("stopped_at")})
            continue
        runs.append((_get(m["config"], x_key), m))
    if not runs:
        raise FileNotFoundError(f"no complete */metrics.json under {sweep_dir}")
    runs.sort(key=lambda r: r[0])
    x_name = x_key.replace(".", "_")
    out: Dict[str, Any] = {"x": x_name, "x_key": x_key, "runs": len(runs), "incomplete": incomplete, "methods": {}}
    for x, m in runs:
        for name, mm in m["methods"].items():
            d = out["methods"].setdefault(name, {x_name: [], **{k: [] for k in KEYS}})
            d[x_name].append(x)
            for k in KEYS:
                d[k].append(mm.get(k))
    (sweep_dir / "fairing_sweep.json").write_text(json.dumps(out, indent=2))
    series = {n: (d[x_name], [float("nan") if e is None else e for e in d["mean_vertex_error"]])
              for n, d in out["methods"].items()}
    xlabel = "fairing iterations" if x_key == "fairing.iterations" else x_key
    plot_lines(sweep_dir / "fig5_fairing_sweep.png", series, xlabel,
               "mean vertex error |x − x*| after the run\n(length units, log scale)",
               f"{'Fig 5: ' if x_key == 'fairing.iterations' else ''}{xlabel} vs vertex error")
    return out


class GatherCallback(Callback):
    """Hydra callback: gather the runs of a multirun into Fig 5 when it ends.

    ``on_multirun_end`` runs in the launching process after the launcher has returned every job's result,
    for the basic, joblib and submitit launchers alike, so it sees every job's ``metrics.json``."""

    def __init__(self, x_key: str = "fairing.iterations") -> None:
        self.x_key = x_key

    def on_multirun_end(self, config, **kwargs: Any) -> None:
        sweep_dir = Path(config.hydra.sweep.dir)
        try:
            out = gather(sweep_dir, self.x_key)
        except FileNotFoundError as exc:  # e.g. every job failed
            print(f"[gather] {exc}", file=sys.stderr)
            return
        x = out["x"]
        print(f"[gather] {sweep_dir / 'fairing_sweep.json'}, {sweep_dir / 'fig5_fairing_sweep.png'}: " + "; ".join(
            f"{n}: " + ", ".join(f"{i}→{e:.4g}" for i, e in zip(d[x], d['mean_vertex_error']))
            for n, d in out["methods"].items())
            + (f" ({len(out['incomplete'])} incomplete runs left out)" if out["incomplete"] else ""))


if __name__ == "__main__":
    if len(sys.argv) not in (2, 3):
        sys.exit("usage: python -m experiments.gather SWEEP_DIR [X_KEY (default fairing.iterations)]")
    gather(*sys.argv[1:])
