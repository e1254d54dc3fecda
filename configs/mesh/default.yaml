# Start mesh: marching cubes over the particles' support box (centres ± radii), then eq-11 projection.
# 24 cells per axis gives ~800 vertices on the rotation3 shape; enough to see the drift, small enough
# that the generic torch.func jet (the cost driver: ~1e3-3e3 points/s on 2 shared cores) keeps the
# default run to a few minutes.
resolution: 24
project_iterations: 5
