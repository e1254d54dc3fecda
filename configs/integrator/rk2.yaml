# Time integrator of the surface velocity (torchsurf.INTEGRATORS).
name: rk2
projection_iterations: 3  # eq-11 projections after every step (library default)
