# @package _global_
# Issue 18 §3: the Enright test (LeVeque's 3D deformation of a sphere on the unit cube, T = 3), tracked by
# material (the oracle: exact tangential velocity), normal, total, curvature and isometric, each with
# remeshing every step (experiments/enright.py). Anchor: El Topo with ~3.3k start vertices, mean edge
# 0.010, dt 0.01 (300 steps).
#
# Cost: the field integrates back to t = 0 at every evaluation (RK4 steps of at most max_step in
# G(t) = (T/π) sin(πt/T): up to 48 at T/2). Each method asks for the jet order it reads (material and
# normal 1, total 2, curvature and isometric 3: ts.velocity.jet_order); the order-3 flow-map jet costs
# about 16x the order-1 one (benchmarks/jet_order.py). Measured on this shared 2-core machine at ~3.1k
# vertices with the full jet: ~25-40 s per tracker step near T/4..T/2 (without the remesh), so the default
# (300 steps x 5 methods) runs for many hours.
defaults:
  - override /fairing: none   # the remesher keeps the mesh; fairing would move X off the material

method:
  names: [material, normal, total, curvature, isometric]

experiment:
  name: enright
  module: enright
  radius: 0.15
  center: [0.35, 0.35, 0.35]
  period: 3.0
  profile: cos          # g(t) = cos(πt/T) (LeVeque, Enright et al.); "sin": El Topo's sin(2πt/T)
  max_step: 0.02        # RK4 step of the field's flow map (in G); 1.1e-5 of the diameter at T/2
  memo: true            # the field keeps f, ∇f of its latest evaluations and gives them again at the same
                        # points and time (the estimators' jet at the remesher's vertices): the same values
  end_fraction: 1.0     # track to end_fraction * T
  steps: 300            # dt = 0.01, El Topo's; a multiple of 4 (frames at T/4, T/2, 3T/4)
  save_every: null      # saved frames (material error, figures): default steps/4; must divide steps/4
  box: null             # marching-cubes box [[lo x, y, z], [hi x, y, z]]; null: the sphere's box ± box_pad
  box_pad: 0.01         # tight box [0.19, 0.51]^3: at resolution 28 the anchor's size (below)
  start_remesh: true    # one remesh at t = 0 (marching cubes leaves ~2° slivers)
  start_remesh_iterations: null  # that remesh's iterations; null: remesh.iterations (the volume change is
                                 # relative to the start mesh, so this moves its reference; docs/deforming.md)
  checker_cell: 0.2     # checker cell of the texture of X, in sphere diameters
  remesh:
    enabled: true
    every: 1
    target_length: null # null: the start mesh's mean edge
    lo: 0.8
    hi: 1.3333333333333333
    iterations: 2
    adaptive: false
    curvature_factor: 1.0   # adaptive: target L / (1 + curvature_factor·|κ|·L), at least min_scale·L
    min_scale: 0.2
    chord_error: null       # adaptive: instead the chord of sagitta chord_error·L, sqrt(8·chord_error·L/|κ|) (the
                            # start sphere's own sagitta at resolution 28: L/(8r) = 0.0091; docs/deforming.md)
    gradation: null         # adaptive: targets grow by at most gradation × distance along the mesh
    curvature: null         # adaptive: |κ| from "field" (order-2 jet; the default), "normals" (a fit to the field's
                            # unit normals, order 1) or "mesh" (cotangent Laplacian): ts.mesh.CURVATURES
    relax: touched      # which vertices relaxation moves (with relax_weight > 0)
    relax_weight: 0.0   # no relaxation: on the thin sheet it lost volume and re-interpolated X every step
                        # (benchmarks/remesh_attributes.py --steps 40 --t1 1.5, docs/deforming.md); 0.5 before
    max_volume_change: 0.001
    max_normal_change: 60.0 # degrees a collapse or flip may turn a face normal (the remesher's default)
    project_iterations: 3   # eq-11 steps that put each new or moved vertex back on the zero set (the default)
    collapse: half_edge     # the kept endpoint keeps x and X exactly; "midpoint" before
    interpolation: jacobian # material: X from the J = dX/dx the tracker advances (25x less error at T/2 at resolution
                            # 28; the estimators, with no known velocity, interpolate linearly); "linear" until
                            # 2026-12-23; "gradient": a one-ring fit, unstable on the sheet (docs/deforming.md)
    surface_attributes: [X] # interpolated X projected back onto the start sphere f(·, 0) = 0; [] before
    material: null          # "X": collapses and flips may not join points further apart in X than
    material_stretch: 2.0   # material_stretch · hi · L (keeps the sheet's material for the way back; docs/deforming.md)
    material_exempt_angle: 0.0  # degrees: stars already holding a smaller angle are exempt from that guard
    poor_collapse_angle: 0.0    # degrees: a collapse of a star holding a smaller angle (a needle) may make edges
    poor_collapse_hi: 1.5       # up to poor_collapse_hi · L instead of hi · L (docs/deforming.md); 0: off
    repair_angle: null          # degrees: while a triangle has a smaller angle, up to repair_iterations more
    repair_iterations: 0        # rounds after the iterations (null: off)
    estimators: null            # remesh keys set apart for normal, total, curvature and isometric (no known X to
                                # keep), e.g. {relax_weight: 0.5, relax: poor}: relax the corners of poor triangles
  gif_fps: 4.0
  view: {elev: 25.0, azim: -50.0}

mesh:
  resolution: 28        # cells per axis of the box: 3029 vertices, mean edge 0.0106, min angle 31.9°
                        # after the start remesh (El Topo's start: 3296, 0.0100, 33.3°)
  project_iterations: 5
