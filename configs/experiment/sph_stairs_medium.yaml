# @package _global_
# The measured stand-in for sph_stairs_large: 3072 particles (particle radius 0.006), 30 frames simulated at
# 25 fps (1.2 s), 16 of them tracked (0.64 s), mesh resolution 24
# (~2.5k vertices). Everything else as sph_stairs_large.
defaults:
  - sph_stairs_large
  - _self_

experiment:
  name: sph_stairs_medium
  frames: 30
  fps: 25.0
  track_frames: 16    # 0.64 s of the 1.2 s simulated (what the shared machine's time allowed)
  timeout: 3600
  video_fps: 8.0
  scene:
    particle_radius: 0.006
mesh:
  resolution: 24
