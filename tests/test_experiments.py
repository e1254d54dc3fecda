"""The paper's experiments (experiments/, configs/) at tiny sizes through Hydra's compose API.

Each test checks that the outputs exist and are readable, and the qualitative ordering the paper reports,
at a size where it already shows (a few hundred vertices, a few steps). Pinned numbers are only those of
the documented worked examples (the demo and the translation scene), each with its tolerance; the other
tests assert orderings, which the estimator's defaults do not decide.
"""
from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
import trimesh
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
CONFIGS = ROOT / "configs"
if str(ROOT) not in sys.path:  # experiments/ is a top-level package of the repo, not installed
    sys.path.insert(0, str(ROOT))

from experiments.config import device_of, dtype_of, tensor  # noqa: E402
from experiments.gather import gather  # noqa: E402
from experiments.render import checker_colors, method_label, panel_limits, robust_limits, robust_max  # noqa: E402
from experiments.run import RunInterrupted, run_experiment  # noqa: E402

QUIET = ["progress=false"]
PAPER = ["normal", "total", "curvature"]


def compose_cfg(overrides, hydra_cfg: bool = False):
    with initialize_config_dir(config_dir=str(CONFIGS), version_base="1.3"):
        return compose(config_name="config", overrides=QUIET + list(overrides), return_hydra_config=hydra_cfg)


def run(tmp_path: Path, overrides, name="run"):
    out = tmp_path / name
    metrics = run_experiment(compose_cfg(overrides), out)
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["methods"].keys() == metrics["methods"].keys()
    assert on_disk["complete"] is True and metrics["complete"] is True
    return out, metrics


def check_rigid_outputs(out: Path, metrics, figure: str):
    assert (out / f"{figure}_texture.png").stat().st_size > 0
    assert (out / f"{figure}_error.png").stat().st_size > 0
    for name, m in metrics["methods"].items():
        assert m["complete"] is True and m["steps_done"] == metrics["steps"]
        for key in ("mean_vertex_error", "max_vertex_error", "median_vertex_error", "mean_vertex_error_rel",
                    "wall_seconds"):
            assert np.isfinite(m[key]), (name, key)
        mesh = trimesh.load(out / f"end_{name}.ply", process=False)
        assert len(mesh.vertices) == metrics["num_vertices"]
        assert mesh.visual.kind == "vertex"
        props = mesh.metadata["_ply_raw"]["vertex"]["data"].dtype.names
        assert {"vx", "vy", "vz", "error"} <= set(props)
    assert len(trimesh.load(out / "start.ply", process=False).vertices) == metrics["num_vertices"]


def test_default_config_is_rotation3_with_paper_methods_and_isometric():
    cfg = compose_cfg([])
    assert cfg.experiment.name == "rotation3"
    assert list(cfg.method.names) == PAPER + ["isometric"]  # isometric beside the paper's methods
    assert cfg.fairing.iterations == 10 and cfg.experiment.revolutions == 3
    assert cfg.device == "cpu" and cfg.dtype == "float64"
    assert list(compose_cfg(["method=paper"]).method.names) == PAPER
    # experiment files set group choices; the command line still wins
    cfg = compose_cfg(["experiment=orbit30", "method=curvature", "fairing.iterations=2"])
    assert list(cfg.method.names) == ["curvature"] and cfg.fairing.iterations == 2


def test_method_labels_say_paper_or_beyond():
    assert [method_label(n) for n in PAPER + ["isometric"]] == [
        "normal (paper)", "total (paper)", "curvature (paper)", "isometric (beyond the paper)"]


def test_dtype_and_device_keys():
    cfg = compose_cfg(["dtype=float32"])
    assert dtype_of(cfg) == torch.float32 and device_of(cfg) == torch.device("cpu")
    x = tensor(cfg, OmegaConf.create([[1, 2], [3, 4]]))
    assert x.dtype == torch.float32 and x.shape == (2, 2) and x.device == torch.device("cpu")
    with pytest.raises(ValueError, match="dtype must be one of"):
        dtype_of(compose_cfg(["dtype=float16"]))
    if not torch.cuda.is_available():
        with pytest.raises(ValueError, match="cuda"):
            device_of(compose_cfg(["device=cuda"]))
    # the checker texture is built on the positions' device and dtype (meta: no memory, any machine)
    x0 = torch.zeros(5, 3, dtype=torch.float32, device="meta")
    c = checker_colors(x0, 0.5)
    assert c.device.type == "meta" and c.dtype == torch.float32 and c.shape == (5, 3)


def test_robust_scales_clip_outliers_and_say_so():
    err = torch.cat([torch.linspace(0.0, 1.0, 1000, dtype=torch.float64), torch.tensor([1e3], dtype=torch.float64)])
    vmax, clipped = robust_max([err])
    assert vmax < 1.01 and clipped >= 1  # the runaway value does not set the scale, and is counted
    vmax, clipped = robust_max([torch.linspace(0.0, 1.0, 100, dtype=torch.float64)])
    assert vmax == 1.0 and clipped == 0  # nothing clipped without an outlier
    ref = torch.tensor([[-1.0, -1.0, -1.0], [1.0, 1.0, 1.0]], dtype=torch.float64)
    tracked = torch.cat([ref.repeat(500, 1), torch.tensor([[1e4, 0.0, 0.0]], dtype=torch.float64)])
    lim = robust_limits([ref], [tracked])
    assert all(hi - lo < 2.2 for lo, hi in lim)  # the reference whole, the runaway vertex left out
    lims = panel_limits([{"v": ref, "reference": True}, {"v": tracked + 5.0}])
    assert all(abs((hi - lo) - 2.1) < 1e-9 for lim in lims for lo, hi in lim)  # one size, own centres
    assert abs(sum(lims[1][0]) / 2 - 5.0) < 1e-9
    lims = panel_limits([{"v": ref, "reference": True}, {"v": tracked + 5.0, "center_on": ref}])
    assert abs(sum(lims[1][0]) / 2) < 1e-9  # centred on the given mesh


def test_translation_documented_result(tmp_path):
    """Fig 3 at the documented (default) size, the README's table: mean error / diagonal after the move is
    0.38 for normal (tolerance ±0.01, the digits shown), exact to rounding for total and curvature (< 1e-12,
    README 1.8e-16), and isometric (beyond the paper) is within its CG tolerance (< 1e-6, README 7.0e-8: on a
    sphere the spin is undetermined and moves with where CG starts)."""
    out, m = run(tmp_path, ["experiment=translation", "render=false"])
    e = {n: x["mean_vertex_error_rel"] for n, x in m["methods"].items()}
    assert list(e) == PAPER + ["isometric"]
    assert abs(e["normal"] - 0.38) <= 0.01
    assert e["total"] < 1e-12 and e["curvature"] < 1e-12
    assert e["isometric"] < 1e-6


def test_translation_small_outputs(tmp_path):
    out, m = run(tmp_path, ["experiment=translation", "method=paper", "mesh.resolution=10", "time.steps=4"])
    check_rigid_outputs(out, m, "fig3_translation")
    e = {n: x["mean_vertex_error_rel"] for n, x in m["methods"].items()}
    assert e["total"] < 1e-6 and e["curvature"] < 1e-6
    assert e["normal"] > 0.05


@pytest.mark.parametrize("dtype", ["float32", "float64"])
def test_scenes_run_in_both_dtypes(tmp_path, dtype):
    """The rigid scenes (tiny) run in float32 and float64 with the paper's methods, the dtype recorded and
    followed (isometric: the next test)."""
    over = ["render=false", "save_meshes=false", f"dtype={dtype}", "method=paper"]
    _, m = run(tmp_path, ["experiment=translation", "mesh.resolution=8", "time.steps=4"] + over, "tr")
    assert m["dtype"] == dtype and m["device"] == "cpu"
    assert all(np.isfinite(x["mean_vertex_error"]) for x in m["methods"].values())
    tol = 1e-4 if dtype == "float32" else 1e-12
    assert m["methods"]["total"]["mean_vertex_error_rel"] < tol
    _, m = run(tmp_path, ["experiment=circle2d", "mesh.resolution=12", "time.steps=2",
                          "time.steps_per_revolution=8"] + over, "c2")
    assert all(np.isfinite(x["rotate"]["mean_vertex_error"]) for x in m["methods"].values())


def test_isometric_runs_in_float32(tmp_path):
    """The isometric experiments in float32. The PCG used to break down there with rz = 0, and then on the
    translating sphere, whose rotations float32 cannot hold (the run ended 3.8e4 of the diagonal off)."""
    over = ["render=false", "save_meshes=false", "dtype=float32", "method=isometric"]
    _, m = run(tmp_path, ["experiment=translation", "mesh.resolution=16", "time.steps=4"] + over, "tr")
    assert m["dtype"] == "float32" and m["methods"]["isometric"]["mean_vertex_error_rel"] < 1e-5
    _, m = run(tmp_path, ["experiment=rotation3"] + TINY_ROTATION + over, "rot")
    assert m["methods"]["isometric"]["mean_vertex_error_rel"] < 1e-2


def test_translation_is_deterministic(tmp_path):
    over = ["experiment=translation", "mesh.resolution=8", "time.steps=2", "method=normal", "render=false",
            "save_meshes=false"]
    _, a = run(tmp_path, over, "a")
    _, b = run(tmp_path, over, "b")
    strip = lambda m: {n: {k: v for k, v in x.items() if k != "wall_seconds"} for n, x in m["methods"].items()}
    assert strip(a) == strip(b)


def test_demo_documented_result():
    """``python -m experiments.demo`` (defaults): curvature with total_weight=0 is exact where determined
    (< 1e-10; measured at the 1e-15 level), normal and total are off by > 10 % in the median."""
    from experiments.demo import demo

    r = demo(verbose=False)
    assert r["curvature total_weight=0"]["median_determined"] < 1e-10
    assert r["normal"]["median"] > 0.1 and r["total"]["median"] > 0.1


TINY_ROTATION = ["mesh.resolution=10", "time.steps_per_revolution=12", "experiment.revolutions=1"]


def test_rotation3(tmp_path):
    """Fig 4 with the default methods: curvature invariance follows the rotation better than Total Velocity
    and normal velocity, and isometric (beyond the paper) best."""
    out, m = run(tmp_path, ["experiment=rotation3"] + TINY_ROTATION)
    check_rigid_outputs(out, m, "fig4_rotation3")
    x = m["methods"]
    assert list(x) == PAPER + ["isometric"]
    assert m["num_vertices"] >= 100
    assert x["curvature"]["mean_vertex_error"] < x["total"]["mean_vertex_error"]
    # normal velocity does not follow at all: over the run it is far off (it only looks fine at whole turns)
    assert x["curvature"]["time_mean_vertex_error"] < x["normal"]["time_mean_vertex_error"]
    assert x["curvature"]["mean_velocity_error_rel"] < x["total"]["mean_velocity_error_rel"]
    # issue 6: the global edge-length solve, unfaired, far below the faired per-vertex methods
    assert x["isometric"]["fairing_iterations"] == 0 and x["curvature"]["fairing_iterations"] == 10
    assert x["isometric"]["mean_vertex_error_rel"] < 1e-2
    assert x["isometric"]["mean_vertex_error"] < 1e-2 * x["curvature"]["mean_vertex_error"]
    assert x["isometric"]["median_velocity_error_rel"] < 1e-6


def test_fairing_sweep_and_gather(tmp_path):
    """Fig 5: one rotation3 run per fairing count (what the multirun does), gathered into one plot; an
    incomplete run is left out and listed."""
    for it in (0, 10):
        run(tmp_path, ["experiment=fairing_sweep", f"fairing.iterations={it}", "save_meshes=false", "render=false",
                       "mesh.resolution=8", "time.steps_per_revolution=6", "experiment.revolutions=1"],
            name=f"{it}_fairing.iterations={it}")
    stale = tmp_path / "2_fairing.iterations=5"
    stale.mkdir()
    (stale / "metrics.json").write_text(json.dumps({"complete": False, "stopped_at": "somewhere", "methods": {}}))
    out = gather(tmp_path)
    assert (tmp_path / "fig5_fairing_sweep.png").stat().st_size > 0
    assert json.loads((tmp_path / "fairing_sweep.json").read_text()) == out
    assert out["incomplete"] == [{"dir": stale.name, "stopped_at": "somewhere"}]
    assert set(out["methods"]) == {"total", "curvature"}
    tv, cu = out["methods"]["total"], out["methods"]["curvature"]
    assert tv["fairing_iterations"] == cu["fairing_iterations"] == [0, 10]
    assert all(c < t for c, t in zip(cu["mean_vertex_error"], tv["mean_vertex_error"]))


@pytest.fixture(scope="module")
def orbit(tmp_path_factory):
    """One tiny orbit30 run (3 of the 30 revolutions) shared by the orbit tests."""
    return run(tmp_path_factory.mktemp("orbit"), ["experiment=orbit30", "experiment.revolutions=3",
                                                  "time.steps_per_revolution=16", "mesh.resolution=8"])


def test_orbit30(orbit):
    """Figs 6-8 (3 of the 30 revolutions, no fairing): the Total-Velocity error grows with every revolution."""
    out, m = orbit
    check_rigid_outputs(out, m, "fig7_orbit30")
    assert (out / "fig8_per_revolution.png").stat().st_size > 0
    tv = m["methods"]["total"]["per_revolution_mean_error"]
    assert len(tv) == len(m["methods"]["curvature"]["per_revolution_mean_error"]) == 3
    assert tv[0] < tv[1] < tv[2]


@pytest.mark.xfail(strict=False, reason="paper (Fig 8): curvature error flat and below TV; measured here without "
                   "fairing the curvature method loses its undetermined vertices in the first revolution")
def test_orbit30_curvature_below_total(orbit):
    _, m = orbit
    tv = m["methods"]["total"]["per_revolution_mean_error"]
    cu = m["methods"]["curvature"]["per_revolution_mean_error"]
    assert all(c < t for c, t in zip(cu, tv))


def test_circle2d(tmp_path):
    """Figs 1/2: translation — TV and curvature exact, normal not; rotation — curvature closest of the
    paper's methods (exact at the median: its rows determine most of the 2D shape), isometric (beyond the
    paper) tracks closer still (it spreads the rigid motion to the undetermined vertices)."""
    out, m = run(tmp_path, ["experiment=circle2d", "mesh.resolution=20"])
    assert (out / "fig1_2_circle2d.png").stat().st_size > 0
    x = m["methods"]
    assert list(x) == PAPER + ["isometric"]
    for name in ("total", "curvature"):
        assert x[name]["translate"]["mean_velocity_error_rel"] < 1e-8
        assert x[name]["translate"]["mean_vertex_error_rel"] < 1e-8
    assert x["normal"]["translate"]["mean_vertex_error_rel"] > 0.05
    rot = {n: x[n]["rotate"] for n in x}
    assert rot["curvature"]["median_velocity_error_rel"] < 0.1
    assert rot["curvature"]["median_velocity_error_rel"] < rot["total"]["median_velocity_error_rel"]
    assert rot["curvature"]["mean_vertex_error"] < min(rot["total"]["mean_vertex_error"],
                                                       rot["normal"]["mean_vertex_error"])
    assert rot["curvature"]["median_velocity_error_rel"] < 1e-12
    assert rot["isometric"]["median_velocity_error_rel"] < 1e-6
    assert rot["isometric"]["mean_vertex_error"] < 1e-2 * rot["curvature"]["mean_vertex_error"]
    assert x["curvature"]["median_velocity_error_rel"] == rot["curvature"]["median_velocity_error_rel"]


@pytest.mark.slow
def test_orbit30_isometric_stays_flat(tmp_path):
    """Issue 6 on the orbit: the isometric error per revolution stays far below Total Velocity's."""
    _, m = run(tmp_path, ["experiment=orbit30", "method=total_isometric", "experiment.revolutions=3",
                          "mesh.resolution=8", "time.steps_per_revolution=24", "save_meshes=false", "render=false"])
    tv = m["methods"]["total"]["per_revolution_mean_error"]
    iso = m["methods"]["isometric"]["per_revolution_mean_error"]
    assert len(iso) == 3 and max(iso) < 1e-2 * m["bbox_diagonal"]
    assert all(i < 0.1 * t for i, t in zip(iso, tv))


# ------------------------------------------------------------------------- interrupts and launchers
def test_keyboard_interrupt_writes_partial_metrics(tmp_path, monkeypatch):
    """Ctrl-C inside a tracker step: run_experiment writes what was reached ("complete": false, where it
    stopped, the interrupted method's error at its last step) and raises RunInterrupted."""
    import torchsurf as ts

    calls = {"n": 0}
    original = ts.SurfaceTracker.guarded_velocity

    def interrupt_later(self, *args, **kwargs):
        calls["n"] += self.method == "curvature"
        if calls["n"] > 10:
            raise KeyboardInterrupt
        return original(self, *args, **kwargs)

    monkeypatch.setattr(ts.SurfaceTracker, "guarded_velocity", interrupt_later)
    cfg = compose_cfg(["experiment=rotation3", "method=paper", "render=false", "save_meshes=false"] + TINY_ROTATION)
    with pytest.raises(RunInterrupted) as exc:
        run_experiment(cfg, tmp_path / "run")
    assert "curvature, step" in exc.value.where
    m = json.loads((tmp_path / "run" / "metrics.json").read_text())
    assert m["complete"] is False and m["stopped_at"] == exc.value.where
    assert m["methods"]["normal"]["complete"] is True and m["methods"]["total"]["complete"] is True
    cu = m["methods"]["curvature"]
    assert cu["complete"] is False and 0 < cu["steps_done"] < m["steps"] and np.isfinite(cu["mean_vertex_error"])


def _cli(*args):
    env = dict(os.environ, OMP_NUM_THREADS="1", PYTHONPATH=str(ROOT))
    return [sys.executable, "-m", "experiments.run", *args], env


@pytest.mark.slow
def test_cli_sigint_stops_cleanly(tmp_path):
    """SIGINT to ``python -m experiments.run``: its log lines were on disk before the signal (flushed as the
    run goes), it exits 130 with one line on stderr (where it stopped, how to resume) and no traceback, and
    metrics.json says incomplete. Resuming itself: tests/test_resume.py."""
    cmd, env = _cli("experiment=rotation3", "method=normal", "progress=false", "render=false", "save_meshes=false",
                    "mesh.resolution=10", "time.steps_per_revolution=400", "experiment.revolutions=1",
                    f"hydra.run.dir={tmp_path}")
    proc = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    log = tmp_path / "run.log"
    deadline = time.monotonic() + 120
    while time.monotonic() < deadline and proc.poll() is None:
        if log.exists() and re.search(r"step \d+/", log.read_text()):
            break
        time.sleep(0.2)
    assert proc.poll() is None, proc.communicate()
    assert "rotation3: normal, step" in log.read_text()  # written while the run goes on
    proc.send_signal(signal.SIGINT)
    _, err = proc.communicate(timeout=60)
    assert proc.returncode == 130, err
    assert "Traceback" not in err
    lines = [ln for ln in err.splitlines() if ln.strip()]
    assert len(lines) == 1 and lines[0].startswith("interrupted at rotation3: normal, step"), err
    assert "python -m experiments.run" in lines[0] and "experiment=rotation3" in lines[0]
    assert "; resume with: python -m experiments.run" in lines[0] and f"hydra.run.dir={tmp_path}" in lines[0]
    m = json.loads((tmp_path / "metrics.json").read_text())
    assert m["complete"] is False and m["methods"]["normal"]["complete"] is False


SWEEP = ["-m", "experiment=fairing_sweep", "progress=false", "render=false", "save_meshes=false",
         "mesh.resolution=8", "time.steps_per_revolution=4", "experiment.revolutions=1", "fairing.iterations=0,1"]


def _sweep(sweep_dir: Path, *extra):
    cmd, env = _cli(*SWEEP, f"hydra.sweep.dir={sweep_dir}", *extra)
    res = subprocess.run(cmd, cwd=ROOT, env=env, capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr[-3000:]
    return json.loads((sweep_dir / "fairing_sweep.json").read_text()), res


def _without_wall(out):
    return {n: {k: v for k, v in d.items() if k != "wall_seconds"} for n, d in out["methods"].items()}


@pytest.mark.slow
def test_cli_multirun_gathers_under_basic_and_joblib_launchers(tmp_path):
    """``python -m experiments.run -m experiment=fairing_sweep ...`` runs the sweep and the gather callback,
    one job at a time and as a 2-job joblib sweep (``sweep=local``), with the same gathered numbers."""
    import hydra_plugins.hydra_joblib_launcher  # noqa: F401  (a test dependency: setup.cfg, extra "test")
    basic, _ = _sweep(tmp_path / "basic", "threads=1")
    joblib, res = _sweep(tmp_path / "joblib", "sweep=local", "hydra.launcher.n_jobs=2")
    assert "Joblib.Parallel(n_jobs=2," in res.stdout + res.stderr
    for out, d in ((basic, tmp_path / "basic"), (joblib, tmp_path / "joblib")):
        assert out["methods"]["curvature"]["fairing_iterations"] == [0, 1] and out["runs"] == 2
        assert (d / "fig5_fairing_sweep.png").stat().st_size > 0
        runs = [json.loads(p.read_text()) for p in d.glob("*/metrics.json")]
        assert len(runs) == 2 and all(r["config"]["threads"] == 1 and r["torch_threads"] == 1 for r in runs)
    assert _without_wall(joblib) == _without_wall(basic)  # bit-identical for the same thread count


def test_slurm_sweep_config_composes_with_fields_to_fill():
    import hydra_plugins.hydra_submitit_launcher  # noqa: F401  (a test dependency: setup.cfg, extra "test")
    cfg = compose_cfg(["experiment=fairing_sweep", "sweep=slurm"], hydra_cfg=True)
    launcher = cfg.hydra.launcher
    assert launcher._target_.endswith("SlurmLauncher")
    assert launcher.partition is None and launcher.account is None  # the user's to fill in
    assert cfg.hydra.callbacks.gather._target_ == "experiments.gather.GatherCallback"
    cfg = compose_cfg(["experiment=fairing_sweep", "sweep=slurm", "hydra.launcher.partition=cpu"], hydra_cfg=True)
    assert cfg.hydra.launcher.partition == "cpu" and cfg.hydra.launcher.cpus_per_task == 2
    local = compose_cfg(["experiment=fairing_sweep", "sweep=local"], hydra_cfg=True)
    assert local.hydra.launcher._target_.endswith("JoblibLauncher") and local.threads == 1
