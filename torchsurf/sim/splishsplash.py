"""SPlisHSPlasH (``pysplishsplash``) from torchsurf: a safe loader and a headless keyframe recorder.

Facts about the engine this module relies on (measured with ``pysplishsplash==2.19.0``, CPython 3.11,
manylinux wheel):

* ``import pysplishsplash`` dies with SIGSEGV unless the system's ``libGLdispatch.so.0`` (package
  *libglvnd*) is loaded first with global symbol binding. :func:`load_splishsplash` does that and turns
  every failure it can catch into an :class:`ImportError` that names what is missing. A segfault cannot
  be caught in-process, so :func:`probe_splishsplash` tries the import in a child interpreter.
* Scene and model paths must be absolute (relative ones resolve against the Python executable's folder).
* The engine keeps process-wide singletons (``Simulation``, ``TimeManager``) and writes its log to
  stdout, so :func:`simulate` runs every simulation in a fresh child process
  (``python -m torchsurf.sim``) whose output goes to a log file; the child records the
  keyframes with a per-time-step callback and writes them to a compressed ``.npz`` cache.
"""
from __future__ import annotations

import argparse
import ctypes
import importlib
import os
import subprocess
import sys
import time
from pathlib import Path
from typing import Dict, Optional, Sequence, Tuple

import numpy as np

from .keyframes import ParticleKeyframes

__all__ = ["DEFAULT_THREADS", "GL_DISPATCH", "PACKAGE", "load_splishsplash", "splishsplash_version", "probe_splishsplash",
           "record_keyframes", "simulate", "main"]

GL_DISPATCH = "libGLdispatch.so.0"
PACKAGE = "pysplishsplash"
PIN = "2.19.0"

_MODULE = None


def load_splishsplash(gl_dispatch: str = GL_DISPATCH):
    """Import and return ``pysplishsplash``, preloading ``libGLdispatch.so.0`` with ``RTLD_GLOBAL``.

    Args:
        gl_dispatch: the library to preload (a soname or an absolute path).

    Returns:
        The ``pysplishsplash`` module (cached after the first successful call).

    Raises:
        ImportError: the system library cannot be loaded (its message names libglvnd and how to install
            it), or the Python package is missing or fails to import (the message says which and how to
            install it).
    """
    global _MODULE
    if _MODULE is not None:
        return _MODULE
    try:
        ctypes.CDLL(gl_dispatch, mode=ctypes.RTLD_GLOBAL)
    except OSError as err:
        raise ImportError(
            f"SPlisHSPlasH needs the system library {gl_dispatch} from libglvnd, loaded before "
            f"'import {PACKAGE}' (without it the import segfaults), and it could not be loaded: {err}. "
            "Install libglvnd (Debian/Ubuntu: apt-get install libglvnd0; Fedora/RHEL: dnf install libglvnd)."
        ) from err
    try:
        module = importlib.import_module(PACKAGE)
    except ImportError as err:
        missing = isinstance(err, ModuleNotFoundError) and err.name == PACKAGE
        what = "is not installed" if missing else "failed to import"
        raise ImportError(
            f"The Python package {PACKAGE} {what} ({err}). Install it with "
            f"'pip install {PACKAGE}=={PIN}' (binary wheels exist for CPython on manylinux x86_64)."
        ) from err
    _MODULE = module
    return module


def splishsplash_version() -> Optional[str]:
    """The installed distribution's version, without importing the extension (``None`` if absent)."""
    from importlib import metadata

    try:
        return metadata.version(PACKAGE)
    except metadata.PackageNotFoundError:
        return None


def probe_splishsplash(timeout: float = 120.0, python: str = sys.executable) -> Tuple[bool, str]:
    """Try :func:`load_splishsplash` in a child interpreter, so that a crash cannot take the caller down.

    Returns:
        ``(ok, reason)``: ``ok`` is True when the import worked; ``reason`` is the version on success and
        otherwise the measured cause (the ImportError text, the signal that killed the child, or a timeout).
    """
    code = ("from torchsurf.sim.splishsplash import load_splishsplash, splishsplash_version;"
            "load_splishsplash(); print(splishsplash_version())")
    try:
        proc = subprocess.run([python, "-c", code], capture_output=True, text=True, timeout=timeout,
                              env=_child_env())
    except subprocess.TimeoutExpired:
        return False, f"importing {PACKAGE} did not finish within {timeout:.0f} s"
    if proc.returncode == 0:
        return True, proc.stdout.strip().splitlines()[-1] if proc.stdout.strip() else "unknown version"
    return False, _describe_failure(proc.returncode, proc.stderr, what=f"importing {PACKAGE}")


def _describe_failure(returncode: int, text: str, what: str) -> str:
    tail = "\n".join(text.strip().splitlines()[-5:])
    if returncode < 0:
        import signal

        try:
            name = signal.Signals(-returncode).name
        except ValueError:
            name = f"signal {-returncode}"
        return f"{what} was killed by {name}" + (f": {tail}" if tail else "")
    return f"{what} failed with exit status {returncode}" + (f": {tail}" if tail else "")


def _child_env() -> Dict[str, str]:
    """The environment of a child interpreter: this repository's root on PYTHONPATH (it may not be installed)."""
    env = dict(os.environ)
    root = str(Path(__file__).resolve().parents[2])
    env["PYTHONPATH"] = root + (os.pathsep + env["PYTHONPATH"] if env.get("PYTHONPATH") else "")
    return env


def _fluid_state(fluid, n: int) -> Tuple[np.ndarray, np.ndarray]:
    """Positions and velocities ``(n, 3)`` ordered by the particles' persistent ids."""
    pos = np.array(fluid.getFieldBuffer("position"), dtype=np.float64, copy=True).reshape(-1, 3)[:n]
    vel = np.array(fluid.getFieldBuffer("velocity"), dtype=np.float64, copy=True).reshape(-1, 3)[:n]
    ids = np.fromiter((fluid.getParticleId(i) for i in range(n)), dtype=np.int64, count=n)
    order = np.argsort(ids, kind="stable")
    return pos[order], vel[order]


def record_keyframes(scene_file, output_dir, frames: int, fps: float, fluid_index: int = 0,
                     use_cache: bool = False) -> ParticleKeyframes:
    """Run a scene headless in this process and record particle keyframes with a per-step callback.

    The state right after initialisation is keyframe 0 (time 0); keyframe ``k`` is the first time step
    that reaches ``k / fps`` (its actual time is stored, so keyframe times lie within one time step after
    the frame times). Particles are ordered by their persistent ids, so z-sorting cannot permute them.

    Use :func:`simulate` instead unless this process runs nothing else: the engine's singletons make a
    second simulation in one process unreliable, and its log goes to stdout.

    Args:
        scene_file: the JSON scene (made absolute here).
        output_dir: the engine's output folder (its log, caches).
        frames: number of frames after the first (``K = frames + 1`` keyframes).
        fps: frames per second.
        fluid_index: which fluid model to record.
        use_cache: let the engine cache boundary volume maps in ``output_dir``.

    Raises:
        ValueError: bad ``frames`` / ``fps``; a missing scene file.
        RuntimeError: the particle count changes, or the run ends before the last frame.
    """
    if not isinstance(frames, int) or frames < 1:
        raise ValueError(f"frames must be an int >= 1, got {frames!r}")
    if not (fps > 0 and np.isfinite(fps)):
        raise ValueError(f"fps must be positive, got {fps!r}")
    scene_file = Path(scene_file).resolve()
    if not scene_file.is_file():
        raise ValueError(f"scene file {scene_file} does not exist")
    output_dir = Path(output_dir).resolve()
    output_dir.mkdir(parents=True, exist_ok=True)
    sph = load_splishsplash()
    end_time = frames / float(fps)

    base = sph.Exec.SimulatorBase()
    base.init(useGui=False, sceneFile=str(scene_file), outputDir=str(output_dir), useCache=use_cache,
              initialPause=False, stopAt=end_time)
    base.setValueFloat(base.STOP_AT, end_time)
    base.initSimulation()
    sim = sph.Simulation.getCurrent()
    fluid = sim.getFluidModel(fluid_index)
    n = int(fluid.numActiveParticles())
    times, positions, velocities = [0.0], [], []
    p, v = _fluid_state(fluid, n)
    positions.append(p)
    velocities.append(v)
    steps = [0]
    eps = 1e-6 / fps

    def on_step() -> None:
        steps[0] += 1
        k = len(times)
        if k > frames:
            return
        t = float(sph.TimeManager.getCurrent().getTime())
        if t + eps < k / fps:
            return
        if int(fluid.numActiveParticles()) != n:
            raise RuntimeError(f"the number of fluid particles changed from {n} to {fluid.numActiveParticles()}")
        p, v = _fluid_state(fluid, n)
        times.append(t)
        positions.append(p)
        velocities.append(v)

    base.setTimeStepCB(on_step)
    start = time.perf_counter()
    base.runSimulation()
    wall = time.perf_counter() - start
    base.cleanup()
    if len(times) != frames + 1:
        raise RuntimeError(f"the simulation recorded {len(times)} of {frames + 1} keyframes")
    meta = {"engine": PACKAGE, "engine_version": splishsplash_version(), "scene_file": str(scene_file),
            "frames": frames, "fps": float(fps), "time_steps": steps[0], "simulate_seconds": wall,
            "omp_num_threads": os.environ.get("OMP_NUM_THREADS")}
    return ParticleKeyframes(times=np.asarray(times), positions=np.stack(positions),
                             velocities=np.stack(velocities),
                             particle_radius=float(sim.getParticleRadius()), meta=meta)


#: Engine threads of :func:`simulate` by default: one, so that a fresh simulation is bit-identical to the
#: last (the engine's OpenMP reductions and neighbour search run in a thread-dependent order otherwise).
DEFAULT_THREADS = 1


def simulate(scene_file, cache_file, frames: int, fps: float, output_dir=None, timeout: Optional[float] = 600.0,
             fluid_index: int = 0, python: str = sys.executable,
             threads: Optional[int] = DEFAULT_THREADS) -> ParticleKeyframes:
    """Simulate a scene in a child process and cache its keyframes in ``cache_file`` (compressed ``.npz``).

    Args:
        scene_file: the JSON scene.
        cache_file: where the keyframes go (see :class:`~torchsurf.sim.keyframes.ParticleKeyframes`).
        frames, fps, fluid_index: as for :func:`record_keyframes`.
        output_dir: the engine's output folder; default ``<cache_file's folder>/splishsplash``. The engine's
            stdout/stderr go to ``output_dir/simulate.log``.
        timeout: seconds before the child is killed (``None``: no limit).
        python: the interpreter of the child.
        threads: OpenMP threads of the engine (``OMP_NUM_THREADS`` of the child; the wheel links libgomp).
            ``1`` (default): deterministic, two fresh simulations give bit-identical keyframes. ``None``:
            the child inherits this process's environment (the engine then uses every core and its
            reductions make runs differ in the last bits, which grow over the run).

    Returns:
        The keyframes read back from ``cache_file``; ``meta["threads"]`` records ``threads``.

    Raises:
        ValueError: ``threads`` not ``None`` or an int >= 1.
        RuntimeError: the child failed, crashed or timed out (the message gives the cause and the log tail).
    """
    if threads is not None and (isinstance(threads, bool) or not isinstance(threads, int) or threads < 1):
        raise ValueError(f"threads must be None or an int >= 1, got {threads!r}")
    env = _child_env()
    if threads is not None:
        env["OMP_NUM_THREADS"] = str(threads)
    cache_file = Path(cache_file).resolve()
    cache_file.parent.mkdir(parents=True, exist_ok=True)
    output_dir = Path(output_dir).resolve() if output_dir is not None else cache_file.parent / "splishsplash"
    output_dir.mkdir(parents=True, exist_ok=True)
    log_file = output_dir / "simulate.log"
    cmd = [python, "-m", "torchsurf.sim", str(Path(scene_file).resolve()), str(cache_file),
           "--frames", str(int(frames)), "--fps", repr(float(fps)), "--output-dir", str(output_dir),
           "--fluid-index", str(int(fluid_index))]
    with open(log_file, "w") as log:
        try:
            proc = subprocess.run(cmd, stdout=log, stderr=subprocess.STDOUT, timeout=timeout, env=env)
        except subprocess.TimeoutExpired as err:
            raise RuntimeError(f"the SPlisHSPlasH simulation did not finish within {timeout} s (log: {log_file})") from err
    if proc.returncode != 0:
        text = log_file.read_text(errors="replace")
        raise RuntimeError(_describe_failure(proc.returncode, text, what="the SPlisHSPlasH simulation")
                           + f" (log: {log_file})")
    kf = ParticleKeyframes.load(cache_file)
    kf.meta = dict(kf.meta, threads=threads)
    return kf


def main(argv: Optional[Sequence[str]] = None) -> int:
    """``python -m torchsurf.sim SCENE CACHE --frames K --fps F``: simulate a scene and cache its keyframes."""
    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("scene")
    parser.add_argument("cache")
    parser.add_argument("--frames", type=int, required=True)
    parser.add_argument("--fps", type=float, required=True)
    parser.add_argument("--output-dir", default=None)
    parser.add_argument("--fluid-index", type=int, default=0)
    args = parser.parse_args(argv)
    output_dir = args.output_dir or str(Path(args.cache).resolve().parent / "splishsplash")
    keyframes = record_keyframes(args.scene, output_dir, frames=args.frames, fps=args.fps,
                                 fluid_index=args.fluid_index)
    keyframes.save(args.cache)
    sys.stdout.flush()
    return 0
