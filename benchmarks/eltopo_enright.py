"""El Topo's Enright run, measured with torchsurf's metrics (issue 18's anchor, side by side).

El Topo (github.com/tysonbrochu/eltopo) is not a dependency and none of its code is in this project. Build
its ``talpa`` driver yourself (Linux: in ``eltopo3d/Makefile.local_defs`` and ``talpa/Makefile.local_defs``
use the commented Linux lines ``-D__LITTLE_ENDIAN__ -DUSE_FORTRAN_BLAS -DNO_GUI`` and
``LINK_LIBS = -llapack -lblas``; then ``make depend && make release`` in ``talpa/``), then either

    python benchmarks/eltopo_enright.py --talpa PATH/talpa/talpa_release \
        --script PATH/talpa/sisc-scripts/enright-parameters.txt --out /tmp/eltopo

which runs and times it (wall clock, this process waiting), or ``--frames DIR`` to read the frames of a run
made before (``DIR`` holds ``frame0000.bin`` ...). The script's flow is El Topo's ``g(t) = sin(2πt/3)``
profile (``ts.fields.enright(profile="sin")``), which has the same shape as the default at T/2 and T.

talpa writes, in each frame file, the time before its step beside the positions after it; the script
finds that offset (one frame step) on the frame nearest T/4 and reports every frame at the time its mesh is
at (``time_offset``; ``file`` names the frame file).

Per frame at t = 0, T/4, T/2, 3T/4, T (and the worst over every frame), from El Topo's own mesh files:
vertices, min angle, the fraction of triangles with a smallest angle below 20°, the volume change against
frame 0 and the error against the exact (incompressible) sphere volume, both as ``experiments/enright.py``
computes them, and how far El Topo's vertices lie off the exact surface: ``|f| / |∇f|`` of the exact
flow-map field (a first-order distance; El Topo advects with the exact velocity, so this is its
integration and remeshing drift; torchsurf projects onto this zero set). Prints one JSON object.

The frame format (talpa's ``write_binary_file``): one byte (big-endian flag), the time (float64), the vertex
count (uint32), positions (3 float64 each), masses (float64 each), the triangle count (uint32), triangles
(3 uint32 each); read here with numpy (a few lines, no reader exists as a library).
"""
from __future__ import annotations

import argparse
import glob
import json
import math
import os
import subprocess
import sys
import time

import numpy as np
import torch

sys.path.insert(0, os.path.dirname(__file__))
import torchsurf as ts  # noqa: E402
from _machine import machine  # noqa: E402
from torchsurf.mesh.projection import field_value_and_grad  # noqa: E402

PERIOD = 3.0
RADIUS = 0.15


def read_frame(path: str):
    """``(t, vertices (V, 3) float64, faces (F, 3) int64)`` of one talpa frame file; unreferenced vertices and
    deleted (degenerate) triangles are dropped, so the mesh is the one El Topo keeps."""
    raw = open(path, "rb").read()
    big = raw[0] != 0
    end = ">" if big else "<"
    off = 1
    t = float(np.frombuffer(raw, f"{end}f8", 1, off)[0]); off += 8
    nv = int(np.frombuffer(raw, f"{end}u4", 1, off)[0]); off += 4
    x = np.frombuffer(raw, f"{end}f8", 3 * nv, off).reshape(nv, 3); off += 24 * nv
    off += 8 * nv  # masses
    nt = int(np.frombuffer(raw, f"{end}u4", 1, off)[0]); off += 4
    tri = np.frombuffer(raw, f"{end}u4", 3 * nt, off).reshape(nt, 3).astype(np.int64)
    keep = (tri[:, 0] != tri[:, 1]) & (tri[:, 1] != tri[:, 2]) & (tri[:, 0] != tri[:, 2])
    tri = tri[keep]
    used = np.zeros(nv, bool)
    used[tri.ravel()] = True
    remap = np.cumsum(used) - 1
    return t, torch.from_numpy(x[used].astype(np.float64)), torch.from_numpy(remap[tri])  # native byte order


def read_header_time(path: str) -> float:
    raw = open(path, "rb").read(9)
    return float(np.frombuffer(raw, (">" if raw[0] != 0 else "<") + "f8", 1, 1)[0])


def frame_stats_distance(field, t: float, v: torch.Tensor) -> float:
    """rms of ``|f| / |∇f|`` of the exact field at the vertices."""
    with torch.no_grad():
        val, grad = field_value_and_grad(field, v, torch.tensor(t, dtype=v.dtype))
    return float((val.abs() / torch.linalg.vector_norm(grad, dim=-1)).square().mean().sqrt())


def signed_volume(v: torch.Tensor, f: torch.Tensor) -> float:
    a, b, c = v[f[:, 0]], v[f[:, 1]], v[f[:, 2]]
    return float((a * torch.cross(b, c, dim=-1)).sum() / 6.0)


def frame_stats(field, t: float, v: torch.Tensor, f: torch.Tensor) -> dict:
    ang = ts.mesh.triangle_angles(v, f).min(-1).values
    with torch.no_grad():
        val, grad = field_value_and_grad(field, v, torch.tensor(t, dtype=v.dtype))
    dist = val.abs() / torch.linalg.vector_norm(grad, dim=-1)
    return {"t": t, "vertices": int(v.shape[0]), "min_angle_deg": math.degrees(float(ang.min())),
            "fraction_below_20deg": float((ang < math.radians(20.0)).double().mean()),
            "volume": signed_volume(v, f),
            "off_surface_rms": float(dist.square().mean().sqrt()), "off_surface_max": float(dist.max())}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--talpa", help="talpa_release executable (runs it)")
    p.add_argument("--script", help="talpa script, e.g. sisc-scripts/enright-parameters.txt")
    p.add_argument("--out", help="output folder for talpa (with --talpa)")
    p.add_argument("--frames", help="folder of frame*.bin of an earlier run (instead of --talpa)")
    p.add_argument("--max-step", type=float, default=0.02, help="RK4 step of the exact field (as the config)")
    a = p.parse_args()
    wall = None
    if a.talpa:
        if not (a.script and a.out):
            p.error("--talpa needs --script and --out")
        os.makedirs(a.out, exist_ok=True)
        t0 = time.perf_counter()
        subprocess.run([os.path.abspath(a.talpa), os.path.abspath(a.script), os.path.abspath(a.out) + "/"],
                       cwd=os.path.dirname(os.path.abspath(a.talpa)), check=True, stdout=subprocess.DEVNULL)
        wall = time.perf_counter() - t0
        runs = sorted(glob.glob(os.path.join(a.out, "**", "frame0000.bin"), recursive=True))
        if not runs:
            sys.exit(f"no frame0000.bin under {a.out}")
        a.frames = os.path.dirname(runs[-1])
    elif not a.frames:
        p.error("give --talpa (with --script, --out) or --frames")
    files = sorted(glob.glob(os.path.join(a.frames, "frame*.bin")))
    if not files:
        sys.exit(f"no frame*.bin in {a.frames}")
    field = ts.fields.enright(profile="sin", max_step=a.max_step)
    exact_volume = 4.0 / 3.0 * math.pi * RADIUS ** 3
    labels = [read_header_time(path) for path in files]
    frame_dt = labels[1] - labels[0] if len(labels) > 1 else 0.0
    # Which time a frame's mesh is at: talpa writes the time before the step beside the positions after it
    # (measured on its Enright run: at the frame labelled T/4 the vertices lie 100x closer to the exact
    # surface of T/4 + dt than of T/4). Decided here on the frame nearest T/4, where the speed is largest.
    k = min(range(len(files)), key=lambda i: abs(labels[i] - PERIOD / 4))
    t, v, _ = read_frame(files[k])
    fits = {off: frame_stats_distance(field, t + off, v) for off in (0.0, frame_dt)}
    offset = min(fits, key=fits.get)
    frames, worst = {}, {"min_angle_deg": math.inf, "t": None}
    vol0 = None
    marks = {0.0: "0", PERIOD / 4: "T/4", PERIOD / 2: "T/2", 3 * PERIOD / 4: "3T/4", PERIOD: "T"}
    for i, path in enumerate(files):
        label_t, v, f = read_frame(path)
        t = label_t + offset
        ang = math.degrees(float(ts.mesh.triangle_angles(v, f).min()))
        if ang < worst["min_angle_deg"]:
            worst = {"min_angle_deg": ang, "t": t}
        if vol0 is None:
            vol0 = signed_volume(v, f)
        label = next((name for tm, name in marks.items() if abs(t - tm) < 1e-6), None)
        if label is None and i == 0:
            label = "first"
        if label is not None:
            s = frame_stats(field, t, v, f)
            s.update(file=os.path.basename(path), volume_change=(s["volume"] - vol0) / abs(vol0),
                     volume_error_vs_exact=(s["volume"] - exact_volume) / exact_volume)
            frames[label] = s
    summary = {"frames_read": len(files), "time_offset": offset,
               "off_surface_rms_near_T/4": {str(k): v for k, v in fits.items()}}
    print(json.dumps({"machine": machine(), **summary, "wall_seconds": wall,
                      "worst_over_run": worst, "frames": frames, "frames_dir": a.frames}, indent=1))


if __name__ == "__main__":
    main()
