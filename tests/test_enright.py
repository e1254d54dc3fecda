"""The Enright experiment (experiments/enright.py) at a CI size, through Hydra's compose API.

The fast variant: a coarse start mesh (137 vertices, mean edge 0.049), a shorter period (T = 0.6, so the sphere is deformed
less than at T = 3 and few RK4 steps back to t = 0 are needed), 24 tracker steps, remeshing every step.
It checks the outputs and the metrics' keys, no NaN and no lost vertex, the minimum angle that the remesher
keeps, and that the oracle ``material`` follows the material better than ``normal`` at T/2.
"""
from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
from hydra import compose, initialize_config_dir

ROOT = Path(__file__).resolve().parents[1]
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from experiments.run import run_experiment  # noqa: E402

KEYS = ("volume_change_half", "volume_change_end", "volume_error_vs_exact", "min_angle_deg",
        "min_angle_deg_per_frame", "fraction_below_20deg", "vertices_per_frame", "material_error_rms_half",
        "material_error_max_half", "material_error_rms_end", "material_error_max_end",
        "material_error_rms_half_abs", "material_error_max_half_abs", "material_error_rms_end_abs",
        "material_error_max_end_abs", "checker_mismatch_half", "checker_mismatch_end", "checker_mismatch_per_frame",
        "wall_seconds", "nan_vertices", "lost_vertices")

FAST = ["progress=false", "experiment=enright", "mesh.resolution=8", "experiment.box_pad=0.04", "experiment.period=0.6",
        "experiment.steps=24", "experiment.save_every=3", "experiment.max_step=0.04"]


def compose_cfg(overrides):
    with initialize_config_dir(config_dir=str(ROOT / "configs"), version_base="1.3"):
        return compose(config_name="config", overrides=list(overrides))


def test_config_defaults_match_the_anchor():
    cfg = compose_cfg(["experiment=enright"])
    assert list(cfg.method.names) == ["material", "normal", "total", "curvature", "isometric"]
    assert cfg.experiment.steps == 300 and cfg.experiment.period == 3.0  # El Topo's dt = 0.01
    assert cfg.experiment.remesh.enabled and cfg.fairing.iterations == 0


def test_field_memo_from_the_config():
    from experiments.enright import make_field

    assert make_field(compose_cfg(["experiment=enright"])).memo is not None  # exact: on by default
    assert make_field(compose_cfg(["experiment=enright", "experiment.memo=false"])).memo is None


def test_remesher_attribute_options_from_the_config():
    from experiments.enright import make_remesher

    cfg = compose_cfg(["experiment=enright"])
    opts = make_remesher(cfg, 0.01).options
    # the measured best on the sheet (docs/deforming.md): half-edge collapses, no relaxation, X on the start sphere
    assert opts["collapse"] == "half_edge" and opts["interpolation"] == "jacobian" and opts["relax_weight"] == 0.0
    assert opts["jacobians"] == {"X": "J"} and make_remesher(cfg, 0.01, "normal").options["interpolation"] == "linear"
    assert opts["surface_attributes"] == {"X": 0.0}
    cfg = compose_cfg(["experiment=enright", "experiment.remesh.surface_attributes=[]"])
    assert make_remesher(cfg, 0.01).options["surface_attributes"] is None
    cfg = compose_cfg(["experiment=enright", "experiment.remesh.collapse=half_edge_first",
                       "experiment.remesh.interpolation=gradient"])
    opts = make_remesher(cfg, 0.01).options
    assert opts["collapse"] == "half_edge_first" and opts["interpolation"] == "gradient"
    with pytest.raises(ValueError, match="collapse"):
        make_remesher(compose_cfg(["experiment=enright", "experiment.remesh.collapse=half"]), 0.01)
    assert make_remesher(compose_cfg(["experiment=enright"]), 0.01).options["material"] is None
    cfg = compose_cfg(["experiment=enright", "experiment.remesh.material=X", "experiment.remesh.material_stretch=3"])
    opts = make_remesher(cfg, 0.01).options
    assert opts["material"] == "X" and opts["material_stretch"] == 3.0 and opts["material_exempt_angle"] == 0.0
    cfg = compose_cfg(["experiment=enright", "experiment.remesh.material_exempt_angle=20"])
    assert make_remesher(cfg, 0.01).options["material_exempt_angle"] == 20.0
    with pytest.raises(ValueError, match="material_stretch"):
        make_remesher(compose_cfg(["experiment=enright", "experiment.remesh.material_stretch=0"]), 0.01)
    assert make_remesher(compose_cfg(["experiment=enright"]), 0.01).options["max_normal_change"] == 60.0
    cfg = compose_cfg(["experiment=enright", "experiment.remesh.max_normal_change=90"])
    assert make_remesher(cfg, 0.01).options["max_normal_change"] == 90.0
    assert make_remesher(compose_cfg(["experiment=enright"]), 0.01).options["poor_collapse_angle"] == 0.0
    cfg = compose_cfg(["experiment=enright", "experiment.remesh.poor_collapse_angle=15",
                       "experiment.remesh.poor_collapse_hi=1.6"])
    opts = make_remesher(cfg, 0.01).options
    assert opts["poor_collapse_angle"] == 15.0 and opts["poor_collapse_hi"] == 1.6
    opts = make_remesher(compose_cfg(["experiment=enright"]), 0.01).options
    assert opts["repair_angle"] is None and opts["repair_iterations"] == 0
    cfg = compose_cfg(["experiment=enright", "experiment.remesh.estimators={repair_angle: 15, repair_iterations: 2}"])
    assert make_remesher(cfg, 0.01).options["repair_angle"] is None  # material keeps the section's
    opts = make_remesher(cfg, 0.01, method="normal").options
    assert opts["repair_angle"] == 15.0 and opts["repair_iterations"] == 2
    opts = make_remesher(compose_cfg(["experiment=enright"]), 0.01).options
    assert not opts["adaptive"] and opts["chord_error"] is None and opts["gradation"] is None
    cfg = compose_cfg(["experiment=enright", "experiment.remesh.adaptive=true", "experiment.remesh.chord_error=0.015",
                       "experiment.remesh.gradation=0.5", "experiment.remesh.min_scale=0.1"])
    opts = make_remesher(cfg, 0.01).options
    assert opts["adaptive"] and opts["chord_error"] == 0.015 and opts["gradation"] == 0.5 and opts["min_scale"] == 0.1
    with pytest.raises(ValueError, match="adaptive=True"):
        make_remesher(compose_cfg(["experiment=enright", "experiment.remesh.chord_error=0.015"]), 0.01)
    assert opts["curvature"] is None and opts["project_iterations"] == 3
    cfg = compose_cfg(["experiment=enright", "experiment.remesh.adaptive=true", "experiment.remesh.curvature=normals",
                       "experiment.remesh.project_iterations=2"])
    opts = make_remesher(cfg, 0.01).options
    assert opts["curvature"] == "normals" and opts["project_iterations"] == 2
    with pytest.raises(ValueError, match="curvature must be one of"):
        make_remesher(compose_cfg(["experiment=enright", "experiment.remesh.adaptive=true",
                                   "experiment.remesh.curvature=hessian"]), 0.01)


def test_estimator_remesh_keys_are_set_apart():
    """``experiment.remesh.estimators`` reaches the estimators' remeshers only; ``material``'s keeps the config's."""
    from experiments.enright import make_remesher

    cfg = compose_cfg(["experiment=enright", "experiment.remesh.estimators={relax_weight: 0.5, relax: poor}"])
    for m in ("normal", "total", "curvature", "isometric"):
        opts = make_remesher(cfg, 0.01, m).options
        assert opts["relax_weight"] == 0.5 and opts["relax"] == "poor" and opts["collapse"] == "half_edge"
    opts = make_remesher(cfg, 0.01, "material").options
    assert opts["relax_weight"] == 0.0 and opts["relax"] == "touched"
    assert make_remesher(compose_cfg(["experiment=enright"]), 0.01, "normal").options["relax_weight"] == 0.0
    with pytest.raises(ValueError, match="estimators may set"):
        make_remesher(compose_cfg(["experiment=enright", "experiment.remesh.estimators={every: 2}"]), 0.01, "normal")


def test_relaxing_poor_corners_keeps_the_estimators_triangles(tmp_path):
    """With ``estimators={relax_weight: 0.5, relax: poor}`` ``normal``'s worst triangle over the fast variant is
    far better than without (measured: 30.2° against 20.6°), at the same material error (it does not know the
    material either way); no NaN, no lost vertex."""
    run = lambda extra, name: run_experiment(compose_cfg(FAST + ["method.names=[normal]", "render=false",  # noqa: E731
                                                                 "save_meshes=false"] + extra), tmp_path / name)["methods"]["normal"]
    plain = run([], "plain")
    relaxed = run(["experiment.remesh.estimators={relax_weight: 0.5, relax: poor}"], "relaxed")
    assert relaxed["min_angle_deg"] > plain["min_angle_deg"] + 5.0 and relaxed["min_angle_deg"] > 25.0
    assert abs(relaxed["material_error_rms_half"] - plain["material_error_rms_half"]) < 0.05
    assert relaxed["nan_vertices"] == 0 and relaxed["lost_vertices"] == 0


def test_isometric_edge_rows_alone_from_the_config():
    """``+method.curvature_weight=0`` reaches the isometric method: its tracker reads the order-1 jet."""
    from experiments.enright import make_field, make_tracker

    cfg = compose_cfg(FAST)
    field = make_field(cfg)
    assert make_tracker(cfg, field, "isometric", None).jet_order == 3
    cfg = compose_cfg(FAST + ["+method.curvature_weight=0"])
    assert make_tracker(cfg, field, "isometric", None).jet_order == 1
    assert make_tracker(cfg, field, "curvature", None).jet_order == 3  # only isometric takes the option


def test_damping_from_the_config():
    """``method.damping`` and ``method.tol`` reach ``total`` and ``curvature`` (and no other method)."""
    from experiments.enright import make_field, make_tracker

    cfg = compose_cfg(FAST)
    field = make_field(cfg)
    assert make_tracker(cfg, field, "total", None).velocity_options == {}
    cfg = compose_cfg(FAST + ["method.damping=0.5", "method.tol=1e-6"])
    for method in ("total", "curvature"):
        assert make_tracker(cfg, field, method, None).velocity_options == {"damping": 0.5, "tol": 1e-6}
    assert "damping" not in make_tracker(cfg, field, "isometric", None).velocity_options
    assert make_tracker(cfg, field, "normal", None).velocity_options == {}


def test_jacobian_interpolation_from_the_config(tmp_path):
    """``experiment.remesh.interpolation: jacobian`` (the default): ``material`` carries ``J = ∂X/∂x`` and interpolates ``X``
    with it; an estimator, which has no known velocity, interpolates linearly. On the fast variant the
    carried ``X`` is closer to the material than with linear weights (measured: 1.1e-4 against 2.6e-3 of the
    diameter at T/2, 2.9e-4 against 5.2e-3 at T, the same mesh)."""
    from experiments.enright import make_field, make_remesher, make_tracker

    cfg = compose_cfg(FAST)  # the config's default since 2026-12-23
    field = make_field(cfg)
    rm = make_remesher(cfg, 0.01, "material")
    assert rm.options["interpolation"] == "jacobian" and rm.options["jacobians"] == {"X": "J"}
    assert make_tracker(cfg, field, "material", rm).material_jacobian == "J"
    rm = make_remesher(cfg, 0.01, "normal")
    assert rm.options["interpolation"] == "linear" and rm.options["jacobians"] is None
    assert make_tracker(cfg, field, "normal", rm).material_jacobian is None
    run = lambda extra, name: run_experiment(compose_cfg(FAST + ["method.names=[material]", "render=false",  # noqa: E731
                                                                 "save_meshes=false"] + extra), tmp_path / name)
    jac = run([], "jac")["methods"]["material"]
    lin = run(["experiment.remesh.interpolation=linear"], "lin")["methods"]["material"]
    assert jac["interpolation"] == "jacobian" and lin["interpolation"] == "linear"
    assert jac["material_error_rms_half"] < 0.2 * lin["material_error_rms_half"]
    assert jac["material_error_rms_end"] < 0.2 * lin["material_error_rms_end"]
    assert jac["min_angle_deg"] == lin["min_angle_deg"]  # the mesh does not depend on the interpolation
    assert jac["nan_vertices"] == 0 and jac["lost_vertices"] == 0


def test_start_remesh_iterations_decouple_the_start_mesh():
    """``experiment.start_remesh_iterations`` sets the start remesh's iterations apart from the steps'
    (``remesh.iterations``, its default), so a change of the latter keeps the start mesh, the reference of
    ``volume_change_*``."""
    from experiments.enright import make_field, start_mesh

    base = FAST[1:5]
    cfg = compose_cfg(base + ["experiment.remesh.iterations=1"])
    v1, f1, L1 = start_mesh(cfg, make_field(cfg))
    cfg = compose_cfg(base + ["experiment.remesh.iterations=3", "experiment.start_remesh_iterations=1"])
    v2, f2, L2 = start_mesh(cfg, make_field(cfg))
    assert L1 == L2 and torch.equal(f1, f2) and torch.equal(v1, v2)
    cfg = compose_cfg(base + ["experiment.remesh.iterations=3"])  # null: the steps' iterations
    v3, f3, _ = start_mesh(cfg, make_field(cfg))
    assert not (v3.shape == v1.shape and torch.equal(v3, v1))


def test_material_targets_preset_is_the_measured_command():
    """``experiment=enright_material_targets`` is the Enright config with the overrides of the run that met every
    ``material`` target (docs/deforming.md), key for key, and its remesher gets them."""
    from experiments.enright import make_remesher

    preset = compose_cfg(["experiment=enright_material_targets"])
    cmd = compose_cfg(["experiment=enright", "method.names=[material]", "experiment.steps=160",
                       "experiment.start_remesh_iterations=2", "experiment.remesh.iterations=3",
                       "experiment.remesh.material=X", "experiment.remesh.material_stretch=2.0",
                       "experiment.remesh.material_exempt_angle=20", "experiment.remesh.poor_collapse_angle=15",
                       "experiment.remesh.poor_collapse_hi=2.0", "experiment.remesh.adaptive=true",
                       "experiment.remesh.chord_error=0.015", "experiment.remesh.gradation=0.5"])
    assert preset.experiment.name == "enright_material_targets"
    preset.experiment.name = cmd.experiment.name
    assert preset == cmd
    opts = make_remesher(preset, 0.01, "material").options
    assert opts["material"] == "X" and opts["adaptive"] and opts["chord_error"] == 0.015 and opts["iterations"] == 3
    assert preset.experiment.start_remesh_iterations == 2


#: The cheap edge-row ``isometric`` command the isometric presets start from.
ISOMETRIC_CHEAP = ("experiment=enright", "method.names=[isometric]", "+method.curvature_weight=0", "integrator=euler",
                   "integrator.projection_iterations=2", "experiment.max_step=0.04")


def preset_equals_command(name, overrides, base=ISOMETRIC_CHEAP):
    """Compose ``experiment=name`` and the command ``base`` with ``overrides``; assert that they are the same
    config key for key (but the name) and return the preset."""
    preset = compose_cfg([f"experiment={name}"])
    cmd = compose_cfg(list(base) + list(overrides))
    assert preset.experiment.name == name
    preset.experiment.name = cmd.experiment.name
    assert preset == cmd
    return preset


#: the overrides of experiment=enright_total_damped other than its method (the damped presets share them)
DAMPED_TOTAL_SETTINGS = ("experiment.steps=160", "experiment.remesh.adaptive=true", "experiment.remesh.chord_error=0.015",
                         "experiment.remesh.gradation=0.5", "experiment.remesh.curvature=normals",
                         "experiment.remesh.poor_collapse_angle=15",
                         "experiment.remesh.estimators={relax_weight:1.0,relax:poor,iterations:3,project_iterations:2}")


def test_total_damped_preset_is_the_measured_command():
    """``experiment=enright_total_damped`` is the Enright config with the overrides of the run in which damped
    ``total`` met the volume and angle targets (docs/deforming.md, session 35), key for key; the damping
    reaches the tracker, the estimators' relaxation its remesher."""
    from experiments.enright import make_field, make_remesher, make_tracker

    preset = preset_equals_command("enright_total_damped", ["method.names=[total]", "method.damping=1.0",
                                                            *DAMPED_TOTAL_SETTINGS],
        base=("experiment=enright",))
    opts = make_remesher(preset, 0.01, "total").options
    assert opts["relax_weight"] == 1.0 and opts["relax"] == "poor" and opts["poor_collapse_angle"] == 15.0
    assert make_tracker(preset, make_field(preset), "total", None).velocity_options == {"damping": 1.0}


def test_curvature_damped_preset_is_the_measured_command():
    """``experiment=enright_curvature_damped`` is the Enright config with the overrides of the run in which
    damped ``curvature`` met the volume and angle targets (docs/deforming.md, session 36), key for key: the
    measured command was ``experiment=enright_total_damped`` with ``curvature`` and ``method.damping=10``."""
    from experiments.enright import make_field, make_remesher, make_tracker

    preset = preset_equals_command("enright_curvature_damped", ["method.names=[curvature]", "method.damping=10.0",
                                                                *DAMPED_TOTAL_SETTINGS],
        base=("experiment=enright",))
    measured = compose_cfg(["experiment=enright_total_damped", "method.names=[curvature]", "method.damping=10.0"])
    assert make_remesher(preset, 0.01, "curvature").options == make_remesher(measured, 0.01, "curvature").options
    for cfg in (preset, measured):
        assert make_tracker(cfg, make_field(cfg), "curvature", None).velocity_options == {"damping": 10.0}


def test_normal_repair_preset_is_the_measured_command():
    """``experiment=enright_normal_repair`` is the Enright config with the overrides of the run in which
    ``normal`` met the volume and angle targets (docs/deforming.md, session 36), key for key: the measured
    command was ``experiment=enright_total_damped`` with ``normal`` and the repair rounds, and its
    ``method.damping`` reaches no option of ``normal``."""
    from experiments.enright import make_field, make_remesher, make_tracker

    measured = ["method.names=[normal]", *DAMPED_TOTAL_SETTINGS, "experiment.remesh.repair_angle=15",
                "experiment.remesh.repair_iterations=3"]
    preset = preset_equals_command("enright_normal_repair", measured, base=("experiment=enright",))
    opts = make_remesher(preset, 0.01, "normal").options
    assert opts["repair_angle"] == 15.0 and opts["repair_iterations"] == 3 and opts["iterations"] == 3
    damped = compose_cfg(["experiment=enright_total_damped", "method.names=[normal]",
                          "experiment.remesh.repair_angle=15", "experiment.remesh.repair_iterations=3"])
    assert make_remesher(damped, 0.01, "normal").options == opts
    for cfg in (preset, damped):
        assert make_tracker(cfg, make_field(cfg), "normal", None).velocity_options == {}


def test_isometric_time_preset_is_the_measured_command():
    """``experiment=enright_isometric_time`` is the Enright config with the overrides of the run in which
    ``isometric`` kept 15° at every step within El Topo's time (docs/deforming.md), key for key, and its
    remesher gets the estimators' relaxation."""
    from experiments.enright import make_remesher

    preset = preset_equals_command("enright_isometric_time", [
        "experiment.steps=160", "experiment.remesh.every=2",
        "experiment.remesh.estimators={relax_weight: 1.0, relax: poor, iterations: 3}"])
    opts = make_remesher(preset, 0.01, "isometric").options
    assert opts["relax_weight"] == 1.0 and opts["relax"] == "poor" and opts["iterations"] == 3
    assert make_remesher(preset, 0.01, "material").options["relax_weight"] == 0.0  # the config's, untouched
    assert preset.experiment.remesh.every == 2 and preset.method.curvature_weight == 0


def test_isometric_chord_preset_is_the_measured_command():
    """``experiment=enright_isometric_chord`` is the Enright config with the overrides of the run in which
    ``isometric`` met the volume and angle targets with curvature from the field's normals (docs/deforming.md,
    session 33), key for key; its estimators' remesher gets them, ``material``'s keeps the config's."""
    from experiments.enright import make_remesher

    preset = preset_equals_command("enright_isometric_chord", [
        "experiment.steps=80", "experiment.remesh.estimators={relax_weight: 1.0, relax: poor, iterations: 3, "
        "project_iterations: 2}", "experiment.remesh.adaptive=true", "experiment.remesh.chord_error=0.015",
        "experiment.remesh.gradation=0.5", "experiment.remesh.curvature=normals"])
    opts = make_remesher(preset, 0.01, "isometric").options
    assert opts["curvature"] == "normals" and opts["project_iterations"] == 2 and opts["chord_error"] == 0.015
    assert opts["relax"] == "poor" and opts["iterations"] == 3
    assert make_remesher(preset, 0.01, "material").options["project_iterations"] == 3


def test_shapes_figure_from_saved_meshes(tmp_path):
    """``python -m experiments.enright RUN ... --shapes`` draws the shapes figure from a run's saved PLYs (for
    runs made with ``render=false``, e.g. one method per process): one column per saved frame, the faces in
    the carried checker colours, at the saved frames nearest to 0, T/4, T/2, 3T/4, T."""
    import matplotlib.image as mpimg

    from experiments.enright import shapes_from_runs

    out = tmp_path / "run"
    run_experiment(compose_cfg(FAST + ["method.names=[material]", "render=false", "save_meshes=true"]), out)
    assert len(list((out / "meshes").glob("material_step*.ply"))) == 9
    png = tmp_path / "shapes.png"
    shapes_from_runs([out], png)
    img = mpimg.imread(png)
    assert 4 * img.shape[0] < img.shape[1] < 6 * img.shape[0]  # one row of 5 of the 9 saved frames
    bare = tmp_path / "bare"  # a run made with save_meshes=false
    bare.mkdir()
    (bare / "metrics.json").write_text((out / "metrics.json").read_text())
    with pytest.raises(ValueError, match="no saved meshes"):
        shapes_from_runs([bare], tmp_path / "x.png")


def test_half_is_T_over_2_when_the_run_stops_there(tmp_path):
    """A run to T/2 (``end_fraction=0.5``, how the estimators are judged) reports its T/2 frame as "half",
    not its own midpoint T/4."""
    metrics = run_experiment(compose_cfg(FAST + ["method.names=[material]", "experiment.end_fraction=0.5",
                                                 "render=false", "save_meshes=false"]), tmp_path / "run")
    m, T = metrics["methods"]["material"], metrics["period"]
    assert m["half_time"] == pytest.approx(T / 2) and m["end_time"] == pytest.approx(T / 2)
    assert m["material_error_rms_half"] == m["material_error_rms_end"]


def test_fast_variant(tmp_path):
    out = tmp_path / "run"
    metrics = run_experiment(compose_cfg(FAST + ["method.names=[material,normal]", "save_meshes=false"]), out)
    on_disk = json.loads((out / "metrics.json").read_text())
    assert on_disk["complete"] is True and set(on_disk["methods"]) == {"material", "normal"}
    for name in ("enright_shapes.png", "enright.gif", "enright_min_angle.png", "enright_volume.png"):
        assert (out / name).stat().st_size > 0, name
    T = metrics["period"]
    for name, m in metrics["methods"].items():
        assert set(KEYS) <= set(m), (name, set(KEYS) - set(m))
        assert m["nan_vertices"] == 0 and m["lost_vertices"] == 0 and m["lost_vertices_half"] == 0, name
        assert m["half_time"] == pytest.approx(T / 2) and m["end_time"] == pytest.approx(T)
        n = len(m["frame_times"])
        assert n == 9 and len(m["min_angle_deg_per_frame"]) == n and len(m["vertices_per_frame"]) == n
        assert len(m["steps"]["min_angle_deg"]) == metrics["steps"] + 1
        per_call = m["remesh_per_call"]  # one remesh per step; the totals are its sums
        assert all(len(per_call[k]) == metrics["steps"] for k in per_call)
        assert all(sum(per_call[k]) == m["remesh_operations"][k] for k in ("splits", "collapses", "flips"))
        assert set(per_call["iterations"]) == {2}  # the config's rounds, no repair round (repair_angle is off)
        # the remesher keeps the mesh healthy (the start mesh after its remesh has ~30°)
        assert m["min_angle_deg"] >= 15.0, (name, m["min_angle_deg"])
        assert all(np.isfinite(m[k]) for k in ("volume_change_half", "volume_change_end", "material_error_rms_half"))
        assert m["material_error_rms_half"] == pytest.approx(m["material_error_rms_half_abs"] / metrics["diameter"])
        # the estimators' jet at each step's start is where the last step's remesh left the vertices (no
        # relaxation here): the field memo holds every one of them, the first of rk4's four stages
        memo = m["field_memo_rows"]
        assert memo["lookup_rows"] > 0 and 4 * memo["hit_rows"] == memo["lookup_rows"], (name, memo)
    mat, nor = metrics["methods"]["material"], metrics["methods"]["normal"]
    # the oracle follows the material; normal only moves along the normal
    assert mat["material_error_rms_half"] < 0.5 * nor["material_error_rms_half"]
    assert mat["material_error_max_half"] < nor["material_error_max_half"]
    # the carried texture: the oracle's checker cells are (nearly) the material's, normal's are not
    for m in (mat, nor):
        assert m["checker_mismatch_per_frame"][0] == 0.0 and all(0.0 <= c <= 1.0 for c in m["checker_mismatch_per_frame"])
    assert mat["checker_mismatch_half"] < 0.5 * nor["checker_mismatch_half"]


@pytest.mark.slow
def test_fast_variant_every_method(tmp_path):
    metrics = run_experiment(compose_cfg(FAST + ["render=false", "save_meshes=false"]), tmp_path / "run")
    for name, m in metrics["methods"].items():
        assert m["nan_vertices"] == 0 and m["lost_vertices"] == 0, name
        assert math.isfinite(m["material_error_rms_half"]), name
