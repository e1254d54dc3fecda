"""The staircase scene of the paper's Fig 9 as a SPlisHSPlasH JSON scene.

Geometry (y up, gravity −y): ``num_steps`` static boxes, step ``i`` covering
``x ∈ [i·w, (i+1)·w]``, ``y ∈ [0, (num_steps − i)·h]``, ``z ∈ [−d/2, d/2]`` (``w = step_width``,
``h = step_height``, ``d = depth``), so the stairs descend along +x; optionally a floor box after the
last step. A block of fluid (``fluid_size``) sits one particle diameter above the top step, pushed along
+x by ``initial_velocity`` so that it slides down the stairs. Pressure: DFSPH; viscosity: Weiler et al.
2018 (implicit, for highly viscous fluids); boundaries: volume maps (Bender et al. 2019) of the boxes.
"""
from __future__ import annotations

import json
from pathlib import Path
from typing import Dict, Optional, Sequence

__all__ = ["stairs_scene", "write_stairs_scene", "write_box_obj", "BOX_OBJ", "DFSPH", "WEILER2018"]

DFSPH = 4  # simulationMethod
WEILER2018 = 6  # viscosityMethod
VOLUME_MAPS = 2  # boundaryHandlingMethod

# A unit cube centred at the origin, faces oriented outwards.
BOX_OBJ = """# unit cube centred at the origin, outward faces (torchsurf.sim.scene)
v -0.5 -0.5 -0.5
v 0.5 -0.5 -0.5
v 0.5 0.5 -0.5
v -0.5 0.5 -0.5
v -0.5 -0.5 0.5
v 0.5 -0.5 0.5
v 0.5 0.5 0.5
v -0.5 0.5 0.5
f 1 4 3
f 1 3 2
f 5 6 7
f 5 7 8
f 1 2 6
f 1 6 5
f 4 8 7
f 4 7 3
f 1 5 8
f 1 8 4
f 2 3 7
f 2 7 6
"""


def write_box_obj(path) -> Path:
    """Write :data:`BOX_OBJ` to ``path``; returns the absolute path."""
    path = Path(path).resolve()
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(BOX_OBJ)
    return path


def _positive(name: str, value) -> float:
    value = float(value)
    if not value > 0:
        raise ValueError(f"{name} must be positive, got {value}")
    return value


def stairs_scene(box_mesh, viscosity: float = 0.05, particle_radius: float = 0.0125, num_steps: int = 3,
                 frames: int = 12, fps: float = 20.0, step_width: float = 0.3, step_height: float = 0.12,
                 depth: float = 0.3, fluid_size: Sequence[float] = (0.2, 0.15, 0.2),
                 initial_velocity: Sequence[float] = (1.0, 0.0, 0.0), viscosity_boundary: Optional[float] = None,
                 density0: float = 1000.0, gravity: Sequence[float] = (0.0, -9.81, 0.0),
                 time_step: float = 0.001, max_time_step: Optional[float] = None, map_resolution: int = 16,
                 floor: bool = True, visco_max_iter: int = 100, visco_max_error: float = 0.05) -> Dict:
    """The JSON scene (a dict) of a viscous block sliding down a staircase.

    Args:
        box_mesh: absolute path of a unit-cube OBJ (see :func:`write_box_obj`); every box is it, scaled.
        viscosity: kinematic viscosity coefficient of Weiler et al. 2018.
        particle_radius: the engine's particle radius ``r`` (the fluid is sampled at spacing ``2r``).
        num_steps: number of stairs (>= 1).
        frames, fps: the run lasts ``frames / fps`` (``stopAt``); the time step is capped at half a frame.
        step_width, step_height, depth: stair sizes (x, y, z).
        fluid_size: the fluid block's extent (x, y, z); it must fit on the top step.
        initial_velocity: of every fluid particle.
        viscosity_boundary: fluid–boundary viscosity (default: ``viscosity``).
        density0: rest density.
        gravity: gravitational acceleration.
        time_step: initial time step; adaptive (CFL) up to ``max_time_step`` (default ``min(0.005, 0.5/fps)``).
        map_resolution: volume-map resolution per axis of each box.
        floor: add a floor box after the last step.
        visco_max_iter, visco_max_error: the viscosity solver's limits.

    Raises:
        ValueError: a non-positive size, ``num_steps < 1``, a relative ``box_mesh``, or a fluid block that
            does not fit on the top step.
    """
    box_mesh = Path(box_mesh)
    if not box_mesh.is_absolute():
        raise ValueError(f"box_mesh must be an absolute path (the engine resolves relative paths against "
                         f"the Python executable's folder), got {box_mesh}")
    if not isinstance(num_steps, int) or num_steps < 1:
        raise ValueError(f"num_steps must be an int >= 1, got {num_steps!r}")
    if not isinstance(frames, int) or frames < 1:
        raise ValueError(f"frames must be an int >= 1, got {frames!r}")
    r = _positive("particle_radius", particle_radius)
    w, h, d = (_positive(n, v) for n, v in (("step_width", step_width), ("step_height", step_height),
                                            ("depth", depth)))
    fps = _positive("fps", fps)
    _positive("viscosity", viscosity)
    fx, fy, fz = (_positive("fluid_size", v) for v in fluid_size)
    margin = 2.0 * r
    if fx + 2 * margin > w or fz + 2 * margin > d:
        raise ValueError(f"fluid_size {tuple(fluid_size)} does not fit on a {w} x {d} step with a margin of {margin}")
    if max_time_step is None:
        max_time_step = min(0.005, 0.5 / fps)
    top = num_steps * h
    box = str(box_mesh)

    def static_box(center, size) -> Dict:
        return {"geometryFile": box, "translation": [float(c) for c in center], "scale": [float(s) for s in size],
                "rotationAxis": [1.0, 0.0, 0.0], "rotationAngle": 0.0, "isDynamic": False, "isWall": False,
                "mapInvert": False, "mapThickness": 0.0, "mapResolution": [int(map_resolution)] * 3,
                "color": [0.6, 0.6, 0.6, 1.0]}

    bodies = [static_box(((i + 0.5) * w, 0.5 * (num_steps - i) * h, 0.0), (w, (num_steps - i) * h, d))
              for i in range(num_steps)]
    if floor:
        bodies.append(static_box(((num_steps + 1.0) * w, -0.5 * h, 0.0), (2.0 * w, h, d)))
    start = [margin, top + margin, -0.5 * fz]
    fluid = {"id": "Fluid", "denseMode": 0, "start": start,
             "end": [start[0] + fx, start[1] + fy, start[2] + fz],
             "initialVelocity": [float(v) for v in initial_velocity]}
    vb = float(viscosity if viscosity_boundary is None else viscosity_boundary)
    return {
        "Configuration": {
            "particleRadius": r, "sim2D": False, "gravitation": [float(g) for g in gravity],
            "simulationMethod": DFSPH, "boundaryHandlingMethod": VOLUME_MAPS,
            "timeStepSize": float(time_step), "cflMethod": 1, "cflFactor": 1.0,
            "cflMaxTimeStepSize": float(max_time_step),
            "stopAt": frames / fps, "pause": False,
            # Particle identity must persist between keyframes (the recorder also sorts by id).
            "enableZSort": False,
            "enablePartioExport": False, "enableVTKExport": False, "enableRigidBodyExport": False,
            "enableStateExport": False,
            "DFSPH": {"minIterations": 2, "maxIterations": 100, "maxError": 0.01,
                      "maxIterationsV": 100, "maxErrorV": 0.1, "enableDivergenceSolver": True},
        },
        "Materials": [{
            "id": "Fluid", "density0": float(density0), "viscosityMethod": WEILER2018,
            "Weiler et al. 2018": {"viscosity": float(viscosity), "viscosityBoundary": vb,
                                   "viscoMaxIter": int(visco_max_iter), "viscoMaxError": float(visco_max_error)},
        }],
        "RigidBodies": bodies,
        "FluidBlocks": [fluid],
    }


def write_stairs_scene(directory, **params) -> Path:
    """Write ``box.obj`` and ``scene.json`` (all paths absolute) into ``directory``; returns the scene path.

    ``params`` are those of :func:`stairs_scene` (except ``box_mesh``).
    """
    directory = Path(directory).resolve()
    box = write_box_obj(directory / "box.obj")
    scene = stairs_scene(box, **params)
    path = directory / "scene.json"
    path.write_text(json.dumps(scene, indent=2))
    return path
