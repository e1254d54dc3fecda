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
