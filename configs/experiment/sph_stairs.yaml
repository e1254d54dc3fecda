# @package _global_
# Fig 9: a viscous SPH fluid (SPlisHSPlasH: DFSPH + Weiler et al. 2018 viscosity) sliding down a
# staircase, tracked by normal, total, curvature and isometric (experiments/sph_stairs.py).
# The simulation runs once and is cached as particle keyframes: `cache` (a file) when set, otherwise
# <cache_dir>/stairs_<hash of scene, frames, fps, engine pin>/keyframes.npz, so reruns with the same
# scene skip the engine even though every run gets a new Hydra run directory.
#
# Default size: the whole run (simulation ~20 s, 4 methods x 8 tracker steps, 5 PNG frames + GIF, 20 PLY
# meshes) finishes in a few minutes on 2 shared CPU cores. The cost driver is the field's jet on the
# mesh vertices (~0.4 s per velocity evaluation for ~700 vertices, ~0.2 s per eq-11 projection pass);
# one faired RK4 step costs 4 velocity evaluations + 3 projections + fairing.iterations x 4 field passes.
# Paper-sized runs: raise frames/track_frames, mesh.resolution, fairing.iterations=10, lower particle_radius.
defaults:
  - override /method: all_isometric   # normal, total, curvature (faired) + isometric (unfaired, fairing.off_for)
  - override /fairing: spring

experiment:
  name: sph_stairs
  module: sph_stairs
  frames: 4           # simulated frames after t = 0 (keyframes: frames + 1); 0.4 s at 10 fps: the block lands
                      # on the top step and slides ~0.3 m along it (one step width) under initial_velocity
  fps: 10.0           # keyframe rate; the engine's CFL step is capped at half a frame (torchsurf.sim.scene)
  track_frames: 4     # frames tracked (<= frames); one PNG / PLY per tracked frame (+ the start)
  substeps: 2         # tracker steps per frame: dt = 0.05 s, the fluid moves ~0.05-0.1 m (< 1/2 blob radius σ)
                      # per step, which RK4 + eq-11 projection follows without losing vertices
  radius_factor: 4.0  # blob σ in particle radii (2 particle spacings: ~33 particles per support ball, smooth
                      # zero set without per-particle bumps; see torchsurf.sim.keyframes)
  cache: null         # explicit keyframe file (wins over cache_dir), e.g. a previous run's cache
  cache_dir: outputs/sph_cache  # relative to the working directory (Hydra does not chdir); null: <run dir>
  timeout: 600        # seconds before the engine's child process is killed
  threads: 1          # engine OpenMP threads: 1 = two fresh simulations are bit-identical (null: every core,
                      # runs differ in the last bits and the tracked table with them); part of the cache key
  gif_fps: 4.0        # playback rate of fig9_stairs.gif
  scene:
    viscosity: 0.05          # Weiler et al. 2018 kinematic viscosity coefficient: viscous enough to roll
                             # as a coherent blob at this resolution, low enough to flow within 0.4 s
    particle_radius: 0.0125  # ~250 particles in the default block (the field cost grows with the count)
    num_steps: 3
    step_width: 0.3
    step_height: 0.12
    depth: 0.3
    fluid_size: [0.2, 0.15, 0.2]
    initial_velocity: [1.0, 0.0, 0.0]  # push along +x (down the stairs) so the short run shows sliding
    map_resolution: 16       # volume-map resolution of the static boxes (coarse: the boxes are plain cuboids)
    floor: true
  view: {elev: 20.0, azim: -60.0}

mesh:
  resolution: 16      # marching-cubes cells per axis of the support box: ~700 vertices at t = 0
fairing:
  # Determined vertices are held during fairing (the paper's constraint points), except the suspect ones
  # (speed-guard fallbacks and ill-conditioned solves, SurfaceTracker.suspect_rcond), as the paper proposes
  # for the vertices that went to wrong solutions.
  anchor_determined: true
  iterations: 3       # spring fairing passes per step (the paper: 10); each pass costs 4 field evaluations,
                      # 10 would make fairing ~75 % of the run time; command line `fairing.iterations=10` wins
integrator:
  # eq-11 projections after every step.  The fluid moves fast for its mesh, and anchored vertices get only
  # these (fairing re-projects the others): with 3 the anchored vertices ended up to 3.6e-3 off the zero
  # set (total) and 1.5e-3 (curvature); with 10 every method stays within 1e-11.
  projection_iterations: 10
