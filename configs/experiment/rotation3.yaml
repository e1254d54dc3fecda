# @package _global_
# Fig 4: three particles on a circle about the origin, rotated counter-clockwise about the viewing axis
# (z, the camera looks down -z) for 3 full revolutions, 10 fairing iterations.  Ideal: every vertex
# returns to its start.
defaults:
  - override /fairing: spring
  - override /method: all   # the paper's three methods and isometric (beyond the paper)

experiment:
  name: rotation3
  module: rotation3
  # Eq 12 parameters the paper leaves open.  σ = 1 and T = 0.5 put a lone blob's surface at
  # r ≈ 0.454.  ring_radius = 0.5 puts the centres 0.87 apart: the three blobs merge into one
  # three-lobed body (field 0.78 > T midway between two centres) whose lobes are still distinct.
  # A rounder body (ring_radius 0.35) is nearly rotation-invariant: non-following methods then look
  # good after whole revolutions and the curvature rows are weak (40 % of vertices determined).
  particles:
    count: 3
    ring_radius: 0.5
    radius: 1.0
    weight: 1.0
  threshold: 0.5
  angular_velocity: 6.283185307179586  # 2π per unit time → one revolution per unit time, about +z (CCW)
  revolutions: 3                        # the paper's 3 revolutions
  view: {elev: 90.0, azim: -90.0}       # look down the rotation axis, x right, y up
