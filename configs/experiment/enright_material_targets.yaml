# @package _global_
# The Enright test with the remesher settings under which `material` met every target of issue 18 at the
# anchor's size (docs/deforming.md, "The flow map channels first", last table; measured 2026-12-23 at
# d3ab3d7: volume +0.020 % / +0.002 % at T/2 / T against the start mesh, min angle >= 15.003 deg at every
# one of the 161 steps, material error rms 1.5e-4 / 5.5e-5 of the diameter, 3502 s on the shared 2-core
# machine). One scene and one resolution, with thin margins; the plain `enright` config keeps its defaults
# because these settings move every documented row.
#   python -m experiments.run experiment=enright_material_targets threads=1
defaults:
  - enright
  - _self_

method:
  names: [material]

experiment:
  name: enright_material_targets
  steps: 160                    # dt 0.01875
  start_remesh_iterations: 2    # the start mesh (the volume's reference) of the two-iteration remesh
  remesh:
    iterations: 3               # the third iteration repairs in the same step what a needle rule leaves
    material: X                 # collapses and flips may not join points far apart in X ...
    material_stretch: 2.0
    material_exempt_angle: 20.0 # ... unless the star already holds an angle below 20 deg
    poor_collapse_angle: 15.0   # a needle's collapse may make edges up to 2 L
    poor_collapse_hi: 2.0
    adaptive: true              # chord-error targets: the sheet's curved rims keep the volume at T/2
    chord_error: 0.015
    gradation: 0.5
