"""float32 against float64 for every scene and method of the experiments (fast variants of each), one key
metric per scene, with the wall time of each run. Prints one JSON object (and writes it to OUT if given).

    python benchmarks/float32_experiments.py [--out OUT.json] [SCENE ...]
"""
import json, os, sys, tempfile, time
from pathlib import Path
ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, os.path.dirname(__file__))
from _machine import machine  # noqa: E402
from hydra import compose, initialize_config_dir
from experiments.run import run_experiment

Q = ["progress=false", "render=false", "save_meshes=false"]
SCENES = {
    "translation": (["experiment=translation"], lambda m: m["mean_vertex_error_rel"], "mean err/diag"),
    "rotation3": (["experiment=rotation3", "mesh.resolution=16", "time.steps_per_revolution=24", "experiment.revolutions=1"],
                  lambda m: m["mean_vertex_error_rel"], "mean err/diag"),
    "orbit30": (["experiment=orbit30", "experiment.revolutions=3"], lambda m: m["mean_vertex_error_rel"], "mean err/diag"),
    "circle2d": (["experiment=circle2d"], lambda m: m["rotate"]["median_velocity_error_rel"], "rotate median vel err"),
    "sph_stairs": (["experiment=sph_stairs", "experiment.track_frames=2", "experiment.frames=4", "mesh.resolution=16",
                    "experiment.cache_dir=" + os.path.join(tempfile.gettempdir(), "torchsurf_sph_cache")], lambda m: m["volume_error_rel_vs_zero_set"], "volume err vs zero set"),
}
METHODS = ["normal", "total", "curvature", "isometric"]
args = sys.argv[1:]
out_path = None
if args[:1] == ["--out"]:
    out_path, args = args[1], args[2:]
only = args or list(SCENES)
work = tempfile.mkdtemp(prefix="torchsurf_f32_")
rows = []
for scene in only:
    over, key, label = SCENES[scene]
    for method in METHODS:
        for dtype in ("float32", "float64"):
            with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
                cfg = compose(config_name="config", overrides=Q + over + [f"method={method}", f"dtype={dtype}"])
            t = time.perf_counter()
            try:
                m = run_experiment(cfg, os.path.join(work, f"{scene}_{method}_{dtype}"))
                val, err = key(m["methods"][method]), None
            except Exception as exc:
                val, err = None, f"{type(exc).__name__}: {str(exc)[:80]}"
            wall = time.perf_counter() - t
            rows.append({"scene": scene, "method": method, "dtype": dtype, "metric": label, "value": val,
                         "wall_s": round(wall, 2), "error": err})
            print(json.dumps(rows[-1]), file=sys.stderr, flush=True)
result = {"machine": machine(), "rows": rows}
if out_path:
    Path(out_path).write_text(json.dumps(result, indent=1))
print(json.dumps(result, indent=1))
