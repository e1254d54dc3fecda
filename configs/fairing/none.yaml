# No fairing (Figs 6-8: "この例ではフェアリングを行っていない").
kind: spring
iterations: 0
step: 0.5
# Hold the vertices whose velocity the method's own rows determine (§3.4 "constraint points") while
# fairing.  Off by default: for Total Velocity every point is "determined" (its rows always have full
# rank, right or wrong), so anchoring would switch its fairing off.
anchor_determined: false
# Methods tracked without fairing even here: "isometric" keeps the mesh through its edge rows and is
# compared unfaired against the faired per-vertex methods (issue 6's targets are for it unfaired).
off_for: [isometric]
