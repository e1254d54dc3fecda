# @package _global_
# Fig 3: one particle moved from left to right.  Total Velocity and curvature invariance should carry
# the mesh (almost) exactly; the normal velocity leaves behind the vertices whose normal is nearly
# perpendicular to the motion (they stay on the sphere but slide on it).
defaults:
  - override /fairing: none
  - override /method: all   # the paper's three methods and isometric (beyond the paper)

experiment:
  name: translation
  module: translation
  radius: 1.0       # σ = 1, T = 0.5: a sphere of radius ≈ 0.454
  weight: 1.0
  threshold: 0.5
  start: [-1.0, 0.0, 0.0]
  # Distance 2 (≈ 2.2 sphere diameters) in unit time: long enough that normal-velocity vertices near
  # the equator (normal ⟂ motion) are visibly left behind, i.e. the distortion of Fig 3(a).
  velocity: [2.0, 0.0, 0.0]
  duration: 1.0
  # No fairing: the paper does not state it for Fig 3; fairing would partially hide the distortion
  # the figure is about, and TV / curvature need none for a translation.
  view: {elev: 20.0, azim: -90.0}
