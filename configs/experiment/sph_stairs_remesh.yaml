# @package _global_
# Issue 18's sph_stairs target: the default sph_stairs scene, size and tracking (245 particles, 4 frames,
# mesh resolution 16, 2 substeps) tracked with remeshing and topology repair by the sph_stairs_large module
# (metrics as there: the sph_stairs columns, determined and suspect vertices, tangential error against the
# fluid's own velocity).
defaults:
  - sph_stairs_large
  - _self_

experiment:
  name: sph_stairs_remesh
  frames: 4
  fps: 10.0
  track_frames: 4
  substeps: 2
  timeout: 600
  video_fps: 4.0
  scene:
    particle_radius: 0.0125
mesh:
  resolution: 16
