"""Worked inverse problems (experiments/inverse.py, configs/experiment/inverse_*.yaml) at tiny sizes, through
Hydra's compose API, each converging to a stated tolerance; and the differentiable ``total_weight``."""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import pytest
import torch
from hydra import compose, initialize_config_dir

import torchsurf as ts
from torchsurf.learning import curvature_system, weighted_curvature_velocity
from torchsurf.testing import blob_cluster, cluster_inside, random_rigid_motion, zero_set_points

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from experiments.run import run_experiment  # noqa: E402

F64 = torch.float64
# Tiny rigid problem (210-vertex start mesh, Chamfer, 20 L-BFGS iterations): measured 0.028 (ω) and 0.037
# (pivot ⊥); the sampling of the coarse meshes, not the optimiser, sets this floor (the default config: 0.009).
RIGID_W_TOL, RIGID_P_TOL = 0.05, 0.08


def run(tmp_path: Path, overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        cfg = compose(config_name="config", overrides=["progress=false"] + list(overrides))
    metrics = run_experiment(cfg, tmp_path)
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert on_disk["problem"] == metrics["problem"]
    return metrics


def test_weighted_velocity_matches_surface_velocity_and_has_gradient():
    field = random_rigid_motion(blob_cluster(), 0)
    x = zero_set_points(field, 0.0, 60, cluster_inside(field))
    system = curvature_system(field, x, 0.0)
    for w in (0.0, 1e-4, 1.0):
        ref = ts.surface_velocity(field, x, 0.0, method="curvature", total_weight=w)
        v = weighted_curvature_velocity(None, None, 0.0, torch.tensor(w, dtype=F64), system=system)
        torch.testing.assert_close(v, ref, rtol=0, atol=1e-12)
    log_w = torch.tensor(math.log(0.3), dtype=F64, requires_grad=True)
    v = weighted_curvature_velocity(field, x, 0.0, log_w.exp())
    ((v - field.material_velocity(x, 0.0)) ** 2).sum().backward()
    assert log_w.grad is not None and torch.isfinite(log_w.grad) and float(log_w.grad) != 0.0
    with pytest.raises(ValueError):
        weighted_curvature_velocity(None, None, 0.0, torch.tensor(-1.0, dtype=F64), system=system)


def test_inverse_rigid_recovers_angular_velocity_and_pivot(tmp_path):
    """ω (11 % off) and the pivot's identifiable part (69 % off) of a rigid motion of the rotation3 blobs,
    from a target mesh at t1, through 5 tracker steps (210-vertex start mesh)."""
    m = run(tmp_path, ["experiment=inverse_rigid", "mesh.resolution=12", "experiment.target_resolution=30",
                       "experiment.target_samples=2000", "experiment.source_subdivision=2",
                       "experiment.max_iter=20", "render=false"])
    assert m["initial_errors"]["angular_velocity_rel_error"] > 0.1
    assert m["errors"]["angular_velocity_rel_error"] < RIGID_W_TOL, m["errors"]
    assert m["errors"]["pivot_perp_rel_error"] < RIGID_P_TOL, m["errors"]
    assert m["final_loss"] < m["loss_curve"][0]


@pytest.mark.slow
@pytest.mark.parametrize("w_off,p_off", [
    (None, None),  # the config's own offsets (the README's documented run)
    ([0.0586, -0.1621, -0.1281], [-0.0964, 0.0711, 0.0452]),  # another draw of the same sizes (11 %, 0.128)
])
def test_inverse_rigid_at_the_config_defaults(tmp_path, w_off, p_off):
    """The documented result at the config's defaults (16-cell start mesh, 12 L-BFGS iterations): ω and the
    pivot's identifiable part within 2 %. This is the check that would have caught the regression of the
    point-last fast path (0.087 / 0.046 there): at a 12-cell start mesh and 20 iterations it did not show."""
    over = ["experiment=inverse_rigid", "render=false"]
    if w_off is not None:
        over += [f"experiment.init_offset_angular_velocity={w_off}", f"experiment.init_offset_pivot={p_off}"]
    m = run(tmp_path, over)
    assert m["initial_errors"]["angular_velocity_rel_error"] > 0.1
    assert m["initial_errors"]["pivot_perp_rel_error"] > 0.5
    assert m["errors"]["angular_velocity_rel_error"] < 0.02, m["errors"]
    assert m["errors"]["pivot_perp_rel_error"] < 0.02, m["errors"]


def test_inverse_particles_recovers_keyframes(tmp_path):
    """Three keyframe centres of one particle (up to 0.21 off) from three target meshes."""
    m = run(tmp_path, ["experiment=inverse_particles", "experiment.target_resolution=12", "experiment.frames=3",
                       "experiment.max_iter=15"])
    assert m["initial_errors"]["max_keyframe_error"] > 0.1
    assert m["errors"]["max_keyframe_error"] < 1e-4, m["errors"]  # measured 6.3e-8
    assert (tmp_path / "loss_curve.png").stat().st_size > 0


def test_inverse_total_weight_fits_and_transfers(tmp_path):
    m = run(tmp_path, ["experiment=inverse_total_weight", "experiment.num_points=150",
                       "experiment.heldout_seeds=[1]", "render=false"])
    assert m["settings"]["fitted"] < 1e-2 < m["settings"]["init"]
    for scene in ("train", "heldout_1"):
        before, after = m["scenes"][scene]["init"]["nmse"], m["scenes"][scene]["fitted"]["nmse"]
        assert after < 0.95 * before, (scene, before, after)


def test_learned_correction_starts_as_curvature_is_equivariant_and_trains():
    from torchsurf.learning.correction import TangentialCorrection, correction_features, train_correction

    field = random_rigid_motion(blob_cluster(), 3)
    x = zero_set_points(field, 0.0, 40, cluster_inside(field), seed=3)
    model = TangentialCorrection()
    with torch.no_grad():
        torch.testing.assert_close(model(field, x, 0.0), ts.surface_velocity(field, x, 0.0, method="curvature"),
                                   rtol=0, atol=1e-12)  # zero last layer: untrained = "curvature"
        torch.nn.init.normal_(model.mlp[-1].weight, std=0.3)
        # Rotating the whole scene (field and points) rotates the corrected velocities.
        R = ts.fields.rigid.rotation_matrix(torch.tensor([0.3, -0.5, 0.8], dtype=F64), 3)
        rotated = lambda y, t: field(y @ R, t)  # noqa: E731  f(Rᵀy, t)
        v = model(field, x, 0.0)
        torch.testing.assert_close(model(rotated, x @ R.T, 0.0), v @ R.T, rtol=1e-7, atol=1e-9)
        feats = correction_features(field, x, 0.0)[0]
        assert feats.shape == (40, 11) and torch.isfinite(feats).all()
    scenes = [(f, zero_set_points(f, 0.0, 60, cluster_inside(f), seed=s))
              for s in (0, 1) for f in [random_rigid_motion(blob_cluster(), s)]]
    _, history = train_correction(scenes, steps=30)
    assert history[-1] < history[0]


def test_inverse_correction_experiment_reports_both_estimators(tmp_path):
    m = run(tmp_path, ["experiment=inverse_correction", "experiment.num_train_seeds=2", "experiment.num_points=50",
                       "experiment.heldout_seeds=[100]", "experiment.steps=20", "mesh.resolution=10"])
    for part in ("train", "heldout", "rotation3"):
        for which in ("untrained", "learned"):
            assert math.isfinite(m["summary"][part][which]["nmse"])
    assert m["loss_curve"][-1] <= m["loss_curve"][0]
    assert (tmp_path / "loss_curve.png").stat().st_size > 0
