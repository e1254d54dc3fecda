# @package _global_
# Figs 1/2 (2D): surface velocity (blue) vs its normal part (red) on a translating circle, and the
# same on a rotating shape, per method; the exact material velocity is drawn in green.
defaults:
  - override /fairing: none
  - override /method: all   # the paper's three methods and isometric (beyond the paper)

experiment:
  name: circle2d
  module: circle2d
  threshold: 0.5
  translate:          # Fig 1 / Fig 2 left: one blob (a circle of radius ≈ 0.454) moving right
    centers: [[0.0, 0.0]]
    radius: 1.0
    velocity: [1.0, 0.0]
    duration: 0.5
  rotate:             # Fig 2 right: a rotating circle is invisible to the field, so two unequal blobs
    centers: [[-0.25, 0.0], [0.3, 0.1]]   # (an irregular oval) rotate about the origin
    radii: [1.0, 0.8]
    angular_velocity: 6.283185307179586
    revolutions: 0.25  # a quarter turn: enough to show the drift, 2D is cheap
  arrow_stride: 2      # draw every 2nd vertex's arrows
mesh:
  resolution: 32       # 2D contours are cheap; ~100-150 polyline vertices
