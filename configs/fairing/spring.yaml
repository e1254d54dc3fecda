# §3.4 spring-mass fairing (torchsurf.SpringFairing), applied after every tracking step.
kind: spring
iterations: 10   # the paper's Fig 4 setting ("フェアリング反復数は10")
step: 0.5        # library default relaxation step
# Hold the vertices whose velocity the method's own rows determine (§3.4 "constraint points") while
# fairing.  Off by default: for Total Velocity every point is "determined" (its rows always have full
# rank, right or wrong), so anchoring would switch its fairing off.
anchor_determined: false
# Methods tracked without fairing even here: "isometric" keeps the mesh through its edge rows and is
# compared unfaired against the faired per-vertex methods (issue 6's targets are for it unfaired).
off_for: [isometric]
