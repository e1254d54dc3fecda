# @package _global_
# The measured stand-in for sph_stairs_large: 3072 particles (particle radius 0.006), 30 frames at 25 fps
# (1.2 s: the block lands on the top step, slides over it and falls to the second), mesh resolution 24
# (~2.5k vertices). Everything else as sph_stairs_large.
defaults:
  - sph_stairs_large
  - _self_

experiment:
  name: sph_stairs_medium
  frames: 30
  fps: 25.0
  track_frames: 30
  timeout: 3600
  video_fps: 8.0
  scene:
    particle_radius: 0.006
mesh:
  resolution: 24
