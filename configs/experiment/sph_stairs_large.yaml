# @package _global_
# Issue 19 §2: the staircase fluid at scale (experiments/sph_stairs_large.py). SPlisHSPlasH (DFSPH +
# Weiler et al. 2018 viscosity, as sph_stairs), ~20k particles, 200 frames at 50 fps (4 s: the block
# slides down the three steps onto the floor); the blob field of the keyframes on the neighbour grid;
# normal, total, curvature (faired) and isometric (unfaired) tracked with remeshing and topology repair;
# the tangential velocity of every method against the fluid's own (SPH-interpolated particle velocities);
# an MP4 of the methods side by side. Variants: sph_stairs_medium (measured), sph_stairs_remesh (the
# default sph_stairs scene with remeshing), and the CI test in tests/test_sph.py.
# The full size was NOT run: see the medium run's measured times and the projection in the report.
defaults:
  - override /method: all_isometric
  - override /fairing: spring

experiment:
  name: sph_stairs_large
  module: sph_stairs_large
  frames: 200         # simulated frames after t = 0
  fps: 50.0
  track_frames: 200   # frames tracked (<= frames)
  substeps: 2         # tracker steps per frame
  radius_factor: 4.0  # blob σ in particle radii (torchsurf.sim.keyframes)
  threads: 1          # engine OpenMP threads: 1 = bit-identical reruns (measured: also faster on 2 shared
                      # cores); null = every core, runs differ. Part of the cache key.
  cache: null
  cache_dir: outputs/sph_cache
  timeout: 14400      # seconds for the engine's child process
  video_fps: 12.0
  # Measured on sph_stairs_remesh (the default scene; min angle over the 5 frames, normal / total / curvature):
  #   remesh every step (5 iterations), repair on events only, every other frame: 0° / 1.7° / 0.8°;
  #   remesh every other step (3 iterations), same repair:                    4.4° / 0.9° / 0.6°;
  #   the frames right after a repair (re-extraction + 5 remesh iterations): 28-38° for every method.
  # The remesher does not untangle a mesh that a method has folded within a step or two (total after two
  # unremeshed steps: 0.0°, enclosed volume off by 117 %), so the default re-extracts every frame (Müller
  # 2009: force=true, the attributes go over by closest point) and remeshes the result.
  remesh:
    enabled: true
    every: 2          # tracker steps between remeshes (once a frame, after the repair)
    start_iterations: 5  # remesh the marching-cubes start mesh (min angle ~1°) once before tracking
    target_length: null  # null: the marching-cubes start mesh's mean edge length, kept for the whole run
    lo: 0.8
    hi: 1.3333333333333333
    iterations: 2
    flip: delaunay
    relax_weight: 0.5
    relax: all
    project_iterations: 3
    sliver_angle: 10.0
    max_volume_change: 0.001
  topology:
    enabled: true
    every: 2          # once a frame (substeps)
    force: true       # re-extract even without a detected event (false: only on events)
    mode: global      # Müller 2009: re-extract the whole mesh; "local": Wojtan et al. 2009 (events only)
    remesh_iterations: 5  # remesh a repaired (re-extracted, marching-cubes) mesh with this many iterations
    contact_tolerance: 0.25
    max_resolution: 192
  scene:
    viscosity: 0.05
    particle_radius: 0.0031  # ~24.6k particles expected (r = 0.0032 gave 19,800, measured)
    num_steps: 3
    step_width: 0.3
    step_height: 0.12
    depth: 0.3
    fluid_size: [0.2, 0.15, 0.2]
    initial_velocity: [1.0, 0.0, 0.0]
    map_resolution: 16
    floor: true
  view: {elev: 20.0, azim: -60.0}

mesh:
  resolution: 64      # marching cubes of the start zero set (~40k vertices at this particle size)
fairing:
  anchor_determined: true
  iterations: 3
integrator:
  projection_iterations: 10
