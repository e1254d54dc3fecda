# A finer start mesh for figures (~1500 vertices on rotation3); several times slower.
resolution: 28
project_iterations: 5
