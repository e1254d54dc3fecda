# @package _global_
# Fig 9: a viscous SPH fluid (SPlisHSPlasH: DFSPH + Weiler et al. 2018 viscosity) sliding down a
# staircase. The simulation runs once and is cached as particle keyframes (experiment.cache, default
# <run dir>/keyframes.npz); point `cache` at an existing file to re-track without simulating.
defaults:
  - override /method: all
  - override /fairing: spring

experiment:
  name: sph_stairs
  module: sph_stairs
  frames: 12          # simulated frames after t = 0 (keyframes: frames + 1)
  fps: 20.0
  track_frames: 6     # frames tracked (<= frames)
  substeps: 2         # tracker steps per frame
  radius_factor: 4.0  # blob σ in particle radii (2 particle spacings; see torchsurf.sim.keyframes)
  cache: null
  timeout: 600
  scene:
    viscosity: 0.05          # Weiler et al. 2018 kinematic viscosity coefficient
    particle_radius: 0.0125  # ~250 particles in the default block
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
  resolution: 24
