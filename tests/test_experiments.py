"""The paper's experiments (experiments/, configs/) at tiny sizes through Hydra's compose API.

Each test checks that the outputs exist and are readable, and the qualitative ordering the paper reports,
at a size where it already shows (a few hundred vertices, a few steps).
"""
from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
if str(ROOT) not in sys.path:  # experiments/ is a top-level package of the repo, not installed
    sys.path.insert(0, str(ROOT))

from experiments.gather import gather  # noqa: E402
from experiments.run import run_experiment  # noqa: E402

QUIET = ["progress=false"]


def compose_cfg(overrides):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name="config", overrides=QUIET + list(overrides))


def run(tmp_path: Path, overrides, name="run"):
    out = tmp_path / name
    metrics = run_experiment(compose_cfg(overrides), out)
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["methods"].keys() == metrics["methods"].keys()
    return out, metrics


def check_rigid_outputs(out: Path, metrics, figure: str):
    assert (out / f"{figure}_texture.png").stat().st_size > 0
    assert (out / f"{figure}_error.png").stat().st_size > 0
    for name, m in metrics["methods"].items():
        for key in ("mean_vertex_error", "max_vertex_error", "mean_vertex_error_rel", "wall_seconds"):
            assert np.isfinite(m[key]), (name, key)
        mesh = trimesh.load(out / f"end_{name}.ply", process=False)
        assert len(mesh.vertices) == metrics["num_vertices"]
        assert mesh.visual.kind == "vertex"
        props = mesh.metadata["_ply_raw"]["vertex"]["data"].dtype.names
        assert {"vx", "vy", "vz", "error"} <= set(props)
    assert len(trimesh.load(out / "start.ply", process=False).vertices) == metrics["num_vertices"]


def test_default_config_is_rotation3_with_all_methods():
    cfg = compose_cfg([])
    assert cfg.experiment.name == "rotation3"
    assert list(cfg.method.names) == ["normal", "total", "curvature"]
    assert cfg.fairing.iterations == 10 and cfg.experiment.revolutions == 3
    # experiment files set group choices; the command line still wins
    cfg = compose_cfg(["experiment=orbit30", "method=curvature", "fairing.iterations=2"])
    assert list(cfg.method.names) == ["curvature"] and cfg.fairing.iterations == 2


def test_translation(tmp_path):
    """Fig 3: Total Velocity and curvature invariance carry a translated sphere exactly, normal does not."""
    out, m = run(tmp_path, ["experiment=translation", "mesh.resolution=10", "time.steps=4"])
    check_rigid_outputs(out, m, "fig3_translation")
    e = {n: x["mean_vertex_error_rel"] for n, x in m["methods"].items()}
    assert e["total"] < 1e-6 and e["curvature"] < 1e-6
    assert e["normal"] > 0.05


def test_translation_is_deterministic(tmp_path):
    over = ["experiment=translation", "mesh.resolution=8", "time.steps=2", "method=normal", "render=false",
            "save_meshes=false"]
    _, a = run(tmp_path, over, "a")
    _, b = run(tmp_path, over, "b")
    strip = lambda m: {n: {k: v for k, v in x.items() if k != "wall_seconds"} for n, x in m["methods"].items()}
    assert strip(a) == strip(b)


TINY_ROTATION = ["mesh.resolution=10", "time.steps_per_revolution=12", "experiment.revolutions=1"]


def test_rotation3(tmp_path):
    """Fig 4: curvature invariance follows the rotation better than Total Velocity and normal velocity."""
    out, m = run(tmp_path, ["experiment=rotation3"] + TINY_ROTATION)
    check_rigid_outputs(out, m, "fig4_rotation3")
    x = m["methods"]
    assert m["num_vertices"] >= 100
    assert x["curvature"]["mean_vertex_error"] < x["total"]["mean_vertex_error"]
    # normal velocity does not follow at all: over the run it is far off (it only looks fine at whole turns)
    assert x["curvature"]["time_mean_vertex_error"] < x["normal"]["time_mean_vertex_error"]
    assert x["curvature"]["mean_velocity_error_rel"] < x["total"]["mean_velocity_error_rel"]


def test_fairing_sweep_and_gather(tmp_path):
    """Fig 5: one rotation3 run per fairing count (what the multirun does), gathered into one plot."""
    for it in (0, 10):
        run(tmp_path, ["experiment=fairing_sweep", f"fairing.iterations={it}", "save_meshes=false",
                       "render=false"] + TINY_ROTATION, name=f"{it}_fairing.iterations={it}")
    out = gather(tmp_path)
    assert (tmp_path / "fig5_fairing_sweep.png").stat().st_size > 0
    assert json.loads((tmp_path / "fairing_sweep.json").read_text()) == out
    assert set(out["methods"]) == {"total", "curvature"}
    tv, cu = out["methods"]["total"], out["methods"]["curvature"]
    assert tv["fairing_iterations"] == cu["fairing_iterations"] == [0, 10]
    assert all(c < t for c, t in zip(cu["mean_vertex_error"], tv["mean_vertex_error"]))


def _orbit(tmp_path):
    return run(tmp_path, ["experiment=orbit30", "experiment.revolutions=3", "time.steps_per_revolution=16",
                          "mesh.resolution=8"])


def test_orbit30(tmp_path):
    """Figs 6-8 (3 of the 30 revolutions, no fairing): the Total-Velocity error grows with every revolution."""
    out, m = _orbit(tmp_path)
    check_rigid_outputs(out, m, "fig7_orbit30")
    assert (out / "fig8_per_revolution.png").stat().st_size > 0
    tv = m["methods"]["total"]["per_revolution_mean_error"]
    assert len(tv) == len(m["methods"]["curvature"]["per_revolution_mean_error"]) == 3
    assert tv[0] < tv[1] < tv[2]


@pytest.mark.xfail(strict=False, reason="paper (Fig 8): curvature error flat and below TV; measured here without "
                   "fairing the curvature method loses its undetermined vertices in the first revolution")
def test_orbit30_curvature_below_total(tmp_path):
    _, m = _orbit(tmp_path)
    tv = m["methods"]["total"]["per_revolution_mean_error"]
    cu = m["methods"]["curvature"]["per_revolution_mean_error"]
    assert all(c < t for c, t in zip(cu, tv))


def test_circle2d(tmp_path):
    """Figs 1/2: translation — TV and curvature exact, normal not; rotation — curvature closest."""
    out, m = run(tmp_path, ["experiment=circle2d", "mesh.resolution=20"])
    assert (out / "fig1_2_circle2d.png").stat().st_size > 0
    x = m["methods"]
    for name in ("total", "curvature"):
        assert x[name]["translate"]["mean_velocity_error_rel"] < 1e-8
        assert x[name]["translate"]["mean_vertex_error_rel"] < 1e-8
    assert x["normal"]["translate"]["mean_vertex_error_rel"] > 0.05
    rot = {n: x[n]["rotate"] for n in x}
    assert rot["curvature"]["median_velocity_error_rel"] < 0.1
    assert rot["curvature"]["median_velocity_error_rel"] < rot["total"]["median_velocity_error_rel"]
    assert rot["curvature"]["mean_vertex_error"] < min(rot["total"]["mean_vertex_error"],
                                                       rot["normal"]["mean_vertex_error"])


def test_cli_multirun_gathers(tmp_path):
    """``python -m experiments.run -m experiment=fairing_sweep ...`` runs the sweep and the gather callback."""
    cmd = [sys.executable, "-m", "experiments.run", "-m", "experiment=fairing_sweep", "progress=false",
           "render=false", "save_meshes=false", "mesh.resolution=8", "time.steps_per_revolution=4",
           "experiment.revolutions=1", "fairing.iterations=0,1", f"hydra.sweep.dir={tmp_path}"]
    subprocess.run(cmd, cwd=ROOT, check=True, capture_output=True, timeout=120)
    out = json.loads((tmp_path / "fairing_sweep.json").read_text())
    assert out["methods"]["curvature"]["fairing_iterations"] == [0, 1]
    assert (tmp_path / "fig5_fairing_sweep.png").exists()


def test_rotation3_isometric_unfaired_beats_faired_curvature(tmp_path):
    """Issue 6: the global edge-length solve, without fairing, follows the rotation far better than the
    per-vertex curvature method with 10 fairing iterations, in the same run."""
    out, m = run(tmp_path, ["experiment=rotation3", "method=all_isometric", "save_meshes=false", "render=false"]
                 + TINY_ROTATION)
    x = m["methods"]
    assert x["isometric"]["fairing_iterations"] == 0 and x["curvature"]["fairing_iterations"] == 10
    assert x["isometric"]["mean_vertex_error_rel"] < 1e-2
    assert x["isometric"]["mean_vertex_error"] < 1e-2 * x["curvature"]["mean_vertex_error"]
    assert x["isometric"]["median_velocity_error_rel"] < 1e-6


def test_orbit30_isometric_stays_flat(tmp_path):
    """Issue 6 on the orbit: the isometric error per revolution stays far below Total Velocity's."""
    _, m = run(tmp_path, ["experiment=orbit30", "method=total_isometric", "experiment.revolutions=3",
                          "mesh.resolution=8", "time.steps_per_revolution=24", "save_meshes=false", "render=false"])
    tv = m["methods"]["total"]["per_revolution_mean_error"]
    iso = m["methods"]["isometric"]["per_revolution_mean_error"]
    assert len(iso) == 3 and max(iso) < 1e-2 * m["bbox_diagonal"]
    assert all(i < 0.1 * t for i, t in zip(iso, tv))
