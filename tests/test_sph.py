"""torchsurf.sim: the SPlisHSPlasH loader, the staircase scene, the keyframe cache and a tiny real run.

The engine (``pysplishsplash``) is optional. Every import of it happens in a child process, so the
segfault it is known for cannot take pytest down; only the end-to-end test needs it and it is skipped,
with the measured reason, where the import fails.
"""
from __future__ import annotations

import ctypes
import json
import math
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch

import torchsurf as ts
from torchsurf.sim import (ParticleKeyframes, interior_density, keyframe_field, load_keyframes, probe_splishsplash,
                           save_keyframes, simulate, stairs_scene, write_stairs_scene)
from torchsurf.sim import splishsplash as sph_mod


@pytest.fixture
def fresh_loader(monkeypatch):
    monkeypatch.setattr(sph_mod, "_MODULE", None)
    return sph_mod


# --- loader ------------------------------------------------------------------------------------------

def test_loader_names_libglvnd_when_gl_dispatch_is_missing(fresh_loader, monkeypatch):
    real_cdll = ctypes.CDLL

    def fake_cdll(name, *args, **kwargs):
        if "GLdispatch" in str(name):
            raise OSError(f"{name}: cannot open shared object file: No such file or directory")
        return real_cdll(name, *args, **kwargs)

    monkeypatch.setattr(ctypes, "CDLL", fake_cdll)
    with pytest.raises(ImportError, match="libGLdispatch.so.0") as info:
        fresh_loader.load_splishsplash()
    assert "libglvnd" in str(info.value)
    assert isinstance(info.value.__cause__, OSError)


def test_loader_preloads_with_rtld_global_before_import(fresh_loader, monkeypatch):
    calls = []
    monkeypatch.setattr(ctypes, "CDLL", lambda name, mode=0: calls.append(("cdll", name, mode)))
    sentinel = object()

    def fake_import(name):
        calls.append(("import", name))
        return sentinel

    monkeypatch.setattr(fresh_loader.importlib, "import_module", fake_import)
    assert fresh_loader.load_splishsplash() is sentinel
    assert calls == [("cdll", "libGLdispatch.so.0", ctypes.RTLD_GLOBAL), ("import", "pysplishsplash")]


def test_loader_names_the_package_when_it_is_missing(fresh_loader, monkeypatch):
    monkeypatch.setattr(ctypes, "CDLL", lambda *a, **k: None)
    # None in sys.modules makes the real import machinery raise ModuleNotFoundError without loading
    # anything (a real, un-preloaded import would segfault this process where the package exists).
    monkeypatch.setitem(sys.modules, "pysplishsplash", None)
    with pytest.raises(ImportError, match=r"pysplishsplash is not installed.*pip install pysplishsplash==2\.19\.0"):
        fresh_loader.load_splishsplash()


def test_loader_reports_a_broken_package(fresh_loader, monkeypatch):
    monkeypatch.setattr(ctypes, "CDLL", lambda *a, **k: None)

    def broken(name):
        raise ImportError("libfoo.so: cannot open shared object file")

    monkeypatch.setattr(fresh_loader.importlib, "import_module", broken)
    with pytest.raises(ImportError, match="pysplishsplash failed to import.*libfoo"):
        fresh_loader.load_splishsplash()


def test_probe_reports_a_crashing_child_as_a_signal(tmp_path):
    # A stand-in interpreter that dies by SIGSEGV, as `import pysplishsplash` does without the preload.
    fake = tmp_path / "python"
    fake.write_text("#!/bin/sh\nkill -SEGV $$\n")
    fake.chmod(0o755)
    ok, reason = probe_splishsplash(python=str(fake), timeout=30)
    assert not ok and "SIGSEGV" in reason


# --- scene -------------------------------------------------------------------------------------------

def test_stairs_scene_structure(tmp_path):
    path = write_stairs_scene(tmp_path / "scene", viscosity=2.5, particle_radius=0.02, num_steps=4, frames=8,
                              fps=16.0, floor=True)
    scene = json.loads(path.read_text())
    assert set(scene) == {"Configuration", "Materials", "RigidBodies", "FluidBlocks"}
    conf = scene["Configuration"]
    assert conf["simulationMethod"] == 4  # DFSPH
    assert conf["particleRadius"] == 0.02
    assert conf["enableZSort"] is False
    assert math.isclose(conf["stopAt"], 0.5)
    assert conf["cflMaxTimeStepSize"] <= 0.5 / 16.0
    (mat,) = scene["Materials"]
    assert mat["viscosityMethod"] == 6 and mat["Weiler et al. 2018"]["viscosity"] == 2.5
    bodies = scene["RigidBodies"]
    assert len(bodies) == 4 + 1  # steps + floor
    for b in bodies:
        assert Path(b["geometryFile"]).is_absolute() and Path(b["geometryFile"]).is_file()
        assert b["isDynamic"] is False
    # Steps descend along +x: heights strictly decrease, all boxes stand on y = 0.
    steps = bodies[:4]
    tops = [b["translation"][1] + 0.5 * b["scale"][1] for b in steps]
    assert all(a > b for a, b in zip(tops, tops[1:]))
    assert all(math.isclose(b["translation"][1] - 0.5 * b["scale"][1], 0.0, abs_tol=1e-12) for b in steps)
    xs = [b["translation"][0] for b in steps]
    assert all(a < b for a, b in zip(xs, xs[1:]))
    # The fluid block lies above the top step, inside its footprint.
    (block,) = scene["FluidBlocks"]
    top = steps[0]
    x0, x1 = top["translation"][0] - 0.5 * top["scale"][0], top["translation"][0] + 0.5 * top["scale"][0]
    assert block["start"][1] > tops[0]
    assert x0 < block["start"][0] < block["end"][0] < x1
    assert all(s < e for s, e in zip(block["start"], block["end"]))


def test_stairs_scene_rejects_bad_parameters(tmp_path):
    box = tmp_path / "box.obj"
    with pytest.raises(ValueError, match="absolute"):
        stairs_scene(Path("box.obj"))
    with pytest.raises(ValueError, match="num_steps"):
        stairs_scene(box.resolve(), num_steps=0)
    with pytest.raises(ValueError, match="viscosity"):
        stairs_scene(box.resolve(), viscosity=-1.0)
    with pytest.raises(ValueError, match="does not fit"):
        stairs_scene(box.resolve(), fluid_size=(1.0, 0.1, 0.1))


# --- keyframe cache ----------------------------------------------------------------------------------

def _lattice_keyframes(K=3, n=6, r=0.05):
    h = 2 * r
    g = (np.arange(n) + 0.5) * h
    p0 = np.stack(np.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    times = np.linspace(0.0, 0.2, K)
    vel = np.zeros((K,) + p0.shape)
    vel[..., 1] = -9.81 * times[:, None]
    pos = p0[None] + np.zeros((K, 1, 1))
    pos[..., 1] += -0.5 * 9.81 * times[:, None] ** 2
    return ParticleKeyframes(times, pos, vel, r, {"note": "lattice"})


def test_keyframe_cache_round_trip(tmp_path):
    kf = _lattice_keyframes()
    path = save_keyframes(tmp_path / "kf", kf.times, kf.positions, kf.velocities, kf.particle_radius, kf.meta)
    assert path.suffix == ".npz" and path.is_file()
    back = load_keyframes(path)
    np.testing.assert_array_equal(back.times, kf.times)
    np.testing.assert_array_equal(back.positions, kf.positions)
    np.testing.assert_array_equal(back.velocities, kf.velocities)
    assert back.particle_radius == kf.particle_radius and back.meta == {"note": "lattice"}
    with np.load(path) as data:  # compressed members
        assert data["positions"].shape == kf.positions.shape


def test_keyframe_cache_validates(tmp_path):
    kf = _lattice_keyframes()
    with pytest.raises(ValueError, match="increasing"):
        ParticleKeyframes(kf.times[::-1].copy(), kf.positions, kf.velocities, 0.05)
    bad = kf.positions.copy()
    bad[0, 0, 0] = np.nan
    with pytest.raises(ValueError, match="finite"):
        ParticleKeyframes(kf.times, bad, kf.velocities, 0.05)
    with pytest.raises(ValueError, match="velocities"):
        ParticleKeyframes(kf.times, kf.positions, kf.velocities[:, :-1], 0.05)
    np.savez_compressed(tmp_path / "other.npz", a=np.zeros(3))
    with pytest.raises(ValueError, match="not a keyframe cache"):
        load_keyframes(tmp_path / "other.npz")


def test_keyframe_field_radii_threshold_and_motion(tmp_path):
    kf = _lattice_keyframes(n=8)
    field = keyframe_field(kf.save(tmp_path / "kf.npz"))
    assert isinstance(field, ts.KeyframedBlobField)
    assert torch.allclose(field.radii, torch.full_like(field.radii, 4 * kf.particle_radius))
    assert math.isclose(field.threshold, 0.5 * interior_density(4.0))
    # Deep inside, the sum is about the continuum interior value (f ≈ +T); the lattice's faces, one
    # particle radius beyond the outer centres, lie near the zero set.
    centre = torch.tensor([[0.4, 0.4, 0.4]], dtype=torch.float64)
    assert abs(float(field(centre, 0.0)) - field.threshold) < 0.1 * field.threshold
    face = torch.tensor([[0.4, 0.4, 0.8]], dtype=torch.float64)
    assert abs(float(field(face, 0.0))) < 0.15 * field.threshold
    # Centres follow the keyframes' free fall (Hermite interpolation with the cached velocities).
    pos, vel = field.particles(0.05)
    expected = torch.as_tensor(kf.positions[0], dtype=torch.float64).clone()
    expected[:, 1] -= 0.5 * 9.81 * 0.05 ** 2
    assert torch.allclose(pos, expected, atol=1e-9)
    assert torch.allclose(vel[:, 1], torch.full_like(vel[:, 1], -9.81 * 0.05), atol=1e-9)


# --- the real engine ---------------------------------------------------------------------------------

_PROBE = None


def engine_or_skip():
    global _PROBE
    if _PROBE is None:
        _PROBE = probe_splishsplash()
    ok, reason = _PROBE
    if not ok:
        pytest.skip(f"SPlisHSPlasH unusable here (measured by probe_splishsplash): {reason}")
    return reason


def test_tiny_stairs_simulation_falls_and_stays_finite(tmp_path):
    engine_or_skip()
    frames, fps = 4, 20.0
    scene = write_stairs_scene(tmp_path / "scene", viscosity=0.05, particle_radius=0.0125, num_steps=2,
                               frames=frames, fps=fps, fluid_size=(0.2, 0.15, 0.2), map_resolution=12)
    start = time.perf_counter()
    kf = simulate(scene, tmp_path / "kf.npz", frames=frames, fps=fps, timeout=120)
    wall = time.perf_counter() - start
    assert wall < 60, f"tiny simulation took {wall:.1f} s"
    assert 100 <= kf.num_particles <= 600
    assert kf.positions.shape == (frames + 1, kf.num_particles, 3)
    assert np.isfinite(kf.positions).all() and np.isfinite(kf.velocities).all()
    assert kf.times[0] == 0.0 and (np.diff(kf.times) > 0).all()
    assert abs(kf.times[-1] - frames / fps) < 0.01
    assert kf.particle_radius == pytest.approx(0.0125)
    # Gravity: the block moves down, its vertical velocity is negative after the first frame.
    y = kf.positions[..., 1].mean(-1)
    assert (np.diff(y) < 0).all(), y
    assert kf.velocities[1, :, 1].mean() < -0.1
    # Free fall before the block touches the step (one particle diameter below it at t = 0).
    assert kf.velocities[1, :, 1].mean() == pytest.approx(-9.81 * kf.times[1], rel=0.2)
    # The cache feeds a field whose start surface encloses the block.
    field = load_keyframes(tmp_path / "kf.npz").to_field()
    inside = torch.as_tensor(kf.positions[0].mean(0, keepdims=True), dtype=torch.float64)
    assert float(field(inside, 0.0)) > 0


# --- the Hydra experiment (experiment=sph_stairs) at a tiny size ---------------------------------------

_TINY_STAIRS = ["experiment=sph_stairs", "progress=false", "experiment.frames=2", "experiment.fps=10.0",
                "experiment.track_frames=1", "experiment.substeps=1", "experiment.scene.particle_radius=0.02",
                "experiment.scene.num_steps=1", "experiment.scene.map_resolution=10", "mesh.resolution=10",
                "fairing.iterations=1"]


@pytest.fixture(scope="module")
def tiny_stairs(tmp_path_factory):
    """The tiny experiment's config (cache_dir in a temporary folder) and its keyframes, simulated once."""
    engine_or_skip()
    from hydra import compose, initialize_config_dir

    from experiments.sph_stairs import cache_path, keyframes_for

    cache_dir = tmp_path_factory.mktemp("sph_cache")
    with initialize_config_dir(config_dir=str(Path(__file__).resolve().parents[1] / "configs"), version_base="1.3"):
        cfg = compose(config_name="config", overrides=_TINY_STAIRS + [f"experiment.cache_dir={cache_dir}"])
    kf = keyframes_for(cfg, cache_dir / "unused")
    assert not kf.meta["cache_hit"] and cache_path(cfg, cache_dir).is_file()
    return cfg, kf


def test_sph_stairs_experiment_through_hydra(tiny_stairs, tmp_path):
    from experiments.run import run_experiment

    cfg, kf = tiny_stairs
    metrics = run_experiment(cfg, tmp_path)
    assert metrics["simulation"]["cache_hit"] is True  # the fixture's simulation, found by its scene key
    assert metrics["num_particles"] == kf.num_particles
    assert set(metrics["methods"]) == {"normal", "total", "curvature", "isometric"}
    for name, m in metrics["methods"].items():
        assert m["nan_vertices"] == 0, name
        assert len(m["frames"]) == 2 and all(p["nan_vertices"] == 0 for p in m["frames"])
        assert m["suspect_vertices_total"] == sum(m["suspect_vertices"]) >= m["speed_guard_fallbacks_total"]
        assert m["max_distance"] < 1e-2 * kf.particle_radius, (name, m["max_distance"])  # on the zero set
        assert math.isfinite(m["volume_drift_rel"]) and abs(m["volume_drift_rel"]) < 0.5, name
        assert 0 < m["min_angle_deg"] <= 60 and 0 <= m["max_fraction_under_10deg"] <= 1
        assert m["seconds_per_frame"] > 0
        for k in range(2):
            ply = tmp_path / "meshes" / f"{name}_frame{k:03d}.ply"
            header = ply.read_bytes()[:1000].decode("ascii", errors="replace")
            assert all(p in header for p in (" vx", " vy", " vz", " red", " green", " blue")), header
    for k in range(2):
        assert (tmp_path / "frames" / f"frame_{k:03d}.png").is_file()
    import imageio.v2 as imageio

    assert len(imageio.mimread(tmp_path / "fig9_stairs.gif")) == 2
    on_disk = json.loads((tmp_path / "metrics.json").read_text())
    assert set(on_disk["methods"]) == set(metrics["methods"])


# --- the neighbour-grid field and the fluid's velocity (torchsurf.sim.fluid) ---------------------------

from torchsurf.sim import (GridKeyframedBlobField, cubic_spline_kernel, fluid_velocity,  # noqa: E402
                           grid_blob_value_and_grad, sph_interpolate)
from torchsurf.fields import KeyframedBlobField  # noqa: E402


def _random_keyframed(dtype, P=300, K=3, seed=0):
    g = torch.Generator().manual_seed(seed)
    times = torch.linspace(0.0, 0.2, K, dtype=dtype)
    c0 = torch.rand(P, 3, generator=g, dtype=dtype)
    vel = torch.randn(K, P, 3, generator=g, dtype=dtype)
    centers = c0 + vel.cumsum(0) * 0.1
    return times, centers, vel


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_grid_field_equals_the_dense_field(dtype):
    times, centers, vel = _random_keyframed(dtype)
    grid = GridKeyframedBlobField(times, centers, vel, radii=0.15, threshold=0.3)
    dense = KeyframedBlobField(times, centers, vel, radii=0.15, threshold=0.3)
    x = torch.rand(500, 3, generator=torch.Generator().manual_seed(1), dtype=dtype)
    tol = 50 * torch.finfo(dtype).eps
    for t in (0.0, 0.07, 0.07, 0.2):  # the repeated time reuses the cached grid
        tt = torch.tensor(t, dtype=dtype)
        f = grid(x, tt)
        assert f.dtype == dtype and f.shape == (500,)
        assert torch.allclose(f, dense(x, tt), atol=tol, rtol=0)
        fv, g = grid.value_and_grad(x, tt)
        xr = x.clone().requires_grad_(True)
        (gd,) = torch.autograd.grad(dense(xr, tt).sum(), xr)
        assert torch.allclose(fv, f) and torch.allclose(g, gd, atol=tol * 10, rtol=0)
    assert grid(x.reshape(50, 10, 3), 0.1).shape == (50, 10)
    # from_field gives the same field; the dense twin round-trips
    same = GridKeyframedBlobField.from_field(dense)
    assert torch.equal(same(x, 0.1), grid(x, 0.1))
    with pytest.raises(TypeError, match="KeyframedBlobField"):
        GridKeyframedBlobField.from_field(object())
    with pytest.raises(ValueError, match="x must have shape"):
        grid(torch.zeros(3, 2, dtype=dtype), 0.0)


def test_grid_value_and_grad_gradcheck():
    times, centers, vel = _random_keyframed(torch.float64, P=40)
    x = (0.3 + 0.4 * torch.rand(6, 3, generator=torch.Generator().manual_seed(2), dtype=torch.float64)).requires_grad_(True)
    c, r, w = centers[0], torch.full((40,), 0.4, dtype=torch.float64), torch.ones(40, dtype=torch.float64)
    assert torch.autograd.gradcheck(lambda y: grid_blob_value_and_grad(y, c, r, w, 0.2), (x,))


def test_cubic_spline_kernel_has_unit_integral_and_compact_support():
    h = 0.3
    r = torch.linspace(0.0, h, 20001, dtype=torch.float64)
    integral = torch.trapezoid(4 * math.pi * r * r * cubic_spline_kernel(r, h), r)
    assert abs(float(integral) - 1.0) < 1e-6
    assert float(cubic_spline_kernel(torch.tensor([h, 1.5 * h], dtype=torch.float64), h).abs().max()) == 0.0


@pytest.mark.parametrize("dtype", [torch.float32, torch.float64])
def test_sph_interpolate_reproduces_constant_and_linear_fields(dtype):
    # A lattice of spacing 2r (as the engine samples the fluid), support 4r: constant exactly, linear to
    # the lattice's symmetry inside.
    r = 0.05
    g = torch.arange(12, dtype=dtype) * 2 * r
    p = torch.stack(torch.meshgrid(g, g, g, indexing="ij"), -1).reshape(-1, 3)
    A = torch.tensor([[1.0, -2.0, 0.5], [0.0, 1.0, 3.0], [2.0, 0.0, -1.0]], dtype=dtype)
    vals = p @ A.T + torch.tensor([0.3, -0.1, 2.0], dtype=dtype)
    x = 0.4 + 0.3 * torch.rand(64, 3, generator=torch.Generator().manual_seed(3), dtype=dtype)
    out, w = sph_interpolate(x, p, torch.ones(p.shape[0], 2, dtype=dtype), support=4 * r)
    assert out.dtype == dtype and out.shape == (64, 2) and (w > 0).all()
    assert torch.allclose(out, torch.ones_like(out), atol=100 * torch.finfo(dtype).eps)
    lin, _ = sph_interpolate(x, p, vals, support=4 * r, chunk=7)  # chunking changes nothing
    lin_one, _ = sph_interpolate(x, p, vals, support=4 * r)
    assert torch.allclose(lin, lin_one, atol=100 * torch.finfo(dtype).eps)
    exact = x @ A.T + torch.tensor([0.3, -0.1, 2.0], dtype=dtype)
    assert float((lin - exact).abs().max()) < 0.05 * float(exact.abs().max())


def test_sph_interpolate_marks_points_out_of_reach_and_checks_inputs():
    c = torch.zeros(3, 3, dtype=torch.float64)
    out, w = sph_interpolate(torch.tensor([[5.0, 5.0, 5.0], [0.01, 0, 0]], dtype=torch.float64), c,
                             torch.ones(3, 1, dtype=torch.float64), support=0.1)
    assert torch.isnan(out[0]).all() and w[0] == 0 and out[1, 0] == 1.0
    with pytest.raises(ValueError, match="values must have shape"):
        sph_interpolate(c, c, torch.ones(2, 1, dtype=torch.float64), support=0.1)
    with pytest.raises(ValueError, match="support must be positive"):
        sph_interpolate(c, c, c, support=0.0)
    with pytest.raises(ValueError, match="chunk"):
        sph_interpolate(c, c, c, support=0.1, chunk=0)
    with pytest.raises(ValueError, match="finite"):
        sph_interpolate(c, c, torch.full((3, 3), float("nan"), dtype=torch.float64), support=0.1)


def test_fluid_velocity_of_a_translating_lattice():
    kf = _lattice_keyframes(n=6)
    field = kf.to_field()
    x = torch.tensor([[0.3, 0.3, 0.3], [0.1, 0.5, 0.2]], dtype=torch.float64)
    for t in (0.0, 0.05, 0.2):
        u = fluid_velocity(field, x + torch.tensor([0.0, -0.5 * 9.81 * t * t, 0.0], dtype=torch.float64), t,
                           support=4 * kf.particle_radius)
        assert torch.allclose(u, torch.tensor([0.0, -9.81 * t, 0.0], dtype=torch.float64).expand(2, 3), atol=1e-9)
    with pytest.raises(TypeError, match="KeyframedBlobField"):
        fluid_velocity(object(), x, 0.0, 0.1)


def test_simulate_rejects_bad_threads_and_the_cache_key_holds_them(tmp_path):
    with pytest.raises(ValueError, match="threads"):
        simulate(tmp_path / "scene.json", tmp_path / "kf.npz", frames=1, fps=10.0, threads=0)
    with pytest.raises(ValueError, match="threads"):
        simulate(tmp_path / "scene.json", tmp_path / "kf.npz", frames=1, fps=10.0, threads=True)
    from hydra import compose, initialize_config_dir

    from experiments.sph_stairs import cache_path

    with initialize_config_dir(config_dir=str(Path(__file__).resolve().parents[1] / "configs"), version_base="1.3"):
        one = compose(config_name="config", overrides=["experiment=sph_stairs", f"experiment.cache_dir={tmp_path}"])
        many = compose(config_name="config", overrides=["experiment=sph_stairs", f"experiment.cache_dir={tmp_path}",
                                                        "experiment.threads=null"])
    assert one.experiment.get("threads", 1) == 1
    assert cache_path(one, tmp_path) != cache_path(many, tmp_path)


def test_single_threaded_simulations_are_bit_identical(tmp_path):
    engine_or_skip()
    runs = []
    for i in range(2):
        scene = write_stairs_scene(tmp_path / f"s{i}", viscosity=0.05, particle_radius=0.02, num_steps=1, frames=2,
                                   fps=10.0, map_resolution=10)
        runs.append(simulate(scene, tmp_path / f"kf{i}.npz", frames=2, fps=10.0, timeout=120, threads=1))
    assert runs[0].meta["threads"] == 1 and runs[0].meta["omp_num_threads"] == "1"
    np.testing.assert_array_equal(runs[0].positions, runs[1].positions)
    np.testing.assert_array_equal(runs[0].velocities, runs[1].velocities)


def test_sph_stairs_large_module_tiny(tiny_stairs, tmp_path):
    """The CI variant of experiment=sph_stairs_large: the tiny scene's keyframes, 1 frame, two methods."""
    from hydra import compose, initialize_config_dir

    from experiments.run import run_experiment

    cfg, kf = tiny_stairs
    try:
        import imageio_ffmpeg  # noqa: F401
        render = True
    except ImportError:
        render = False
    with initialize_config_dir(config_dir=str(Path(__file__).resolve().parents[1] / "configs"), version_base="1.3"):
        big = compose(config_name="config", overrides=[
            "experiment=sph_stairs_remesh", "progress=false", "experiment.frames=2", "experiment.fps=10.0",
            "experiment.track_frames=1", "experiment.substeps=2", "experiment.scene.particle_radius=0.02",
            "experiment.scene.num_steps=1", "experiment.scene.map_resolution=10", "mesh.resolution=10",
            "fairing.iterations=1", "method.names=[curvature,isometric]", f"render={render}",
            f"experiment.cache_dir={cfg.experiment.cache_dir}"])
    metrics = run_experiment(big, tmp_path)
    assert metrics["simulation"]["cache_hit"] is True and metrics["num_particles"] == kf.num_particles
    assert metrics["start"]["min_angle_deg"] > metrics["marching_cubes_min_angle_deg"]
    for name, m in metrics["methods"].items():
        assert m["nan_vertices"] == 0 and m["velocity_nan"] == 0, name
        assert len(m["frames"]) == 2 and m["remesh_calls"] == 2 // int(big.experiment.remesh.every)
        assert m["repairs"]["global"] == 1  # forced re-extraction once a frame (experiment.topology.force)
        assert m["min_angle_deg"] >= 15.0, (name, m["min_angle_deg_per_frame"])
        assert m["max_distance"] < 1e-2 * kf.particle_radius, name
        for p in m["frames"]:
            assert 0 <= p["determined"] <= p["num_vertices"]
            te = p["tangential_error"]
            assert te["nan_reference"] == 0 and math.isfinite(te["mean"]) and te["fluid_rms_speed"] > 0
        assert m["tracking_seconds_per_frame"] > 0 and m["repair_seconds_per_frame"] > 0
        assert m["peak_memory"]["self_mb"] > 0
    if render:
        import imageio.v2 as imageio

        assert len(imageio.mimread(tmp_path / "sph_stairs.mp4", format="FFMPEG")) == 2
