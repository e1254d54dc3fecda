"""Particle simulations as field sources: SPlisHSPlasH (optional ``pysplishsplash``) and keyframe caches.

Importing this package does not import the engine; :func:`load_splishsplash` does, safely.

Example (needs ``pip install pysplishsplash==2.19.0`` and libglvnd)::

    scene = write_stairs_scene("run/scene", viscosity=1.0, particle_radius=0.02, num_steps=3, frames=10)
    keyframes = simulate(scene, "run/keyframes.npz", frames=10, fps=25.0)
    field = keyframes.to_field()          # torchsurf.KeyframedBlobField, σ = 4 particle radii
"""
from .fluid import (SPH_SUPPORT_FACTOR, GridKeyframedBlobField, cubic_spline_kernel, fluid_velocity,
                    grid_blob_value_and_grad, sph_interpolate)
from .keyframes import (DEFAULT_RADIUS_FACTOR, ParticleKeyframes, interior_density, keyframe_field,
                        load_keyframes, save_keyframes)
from .scene import stairs_scene, write_box_obj, write_stairs_scene
from .splishsplash import DEFAULT_THREADS, load_splishsplash, probe_splishsplash, record_keyframes, simulate, splishsplash_version

__all__ = ["SPH_SUPPORT_FACTOR", "GridKeyframedBlobField", "cubic_spline_kernel", "fluid_velocity",
           "grid_blob_value_and_grad", "sph_interpolate", "DEFAULT_THREADS", "DEFAULT_RADIUS_FACTOR", "ParticleKeyframes", "interior_density", "keyframe_field", "load_keyframes",
           "save_keyframes", "stairs_scene", "write_box_obj", "write_stairs_scene", "load_splishsplash",
           "probe_splishsplash", "record_keyframes", "simulate", "splishsplash_version"]
