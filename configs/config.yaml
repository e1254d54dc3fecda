# Entry config of `python -m experiments.run`.  Pick the experiment with `experiment=NAME`
# (rotation3 | translation | fairing_sweep | orbit30 | circle2d | sph_stairs | inverse_*); the other groups
# are the knobs the paper varies.  `_self_` comes first and `experiment` last, so an experiment file can set
# values of the other groups (and `override` their choice) while the command line still wins over both.
# `sweep=local|slurm` (multirun only) picks a parallel launcher: configs/sweep/*.yaml.
defaults:
  - _self_
  - method: all      # the paper's normal, total, curvature and, beyond the paper, isometric (method=paper: without)
  - fairing: spring
  - integrator: rk4
  - mesh: default
  - time: default
  - experiment: rotation3
  - sweep: null      # the basic launcher: one job at a time

seed: 0            # torch.manual_seed; the pipeline has no randomness, the seed only pins the RNG state
dtype: float64     # float64 | float32 (curvature rows need third derivatives; float32 loses them near flat spots)
device: cpu        # torch device of every tensor of the run: cpu, cuda, cuda:1, ...
threads: null      # torch.set_num_threads (null: torch's default); results are bitwise repeatable per count
progress: true     # tqdm bars (methods and tracking steps)
render: true       # write PNG figures (matplotlib); off in quick sweeps if wanted
save_meshes: true  # write PLY meshes (start / end per method, per-vertex velocity + colour)

hydra:
  run:
    dir: outputs/${experiment.name}/${now:%Y-%m-%d_%H-%M-%S}
  sweep:
    dir: multirun/${experiment.name}/${now:%Y-%m-%d_%H-%M-%S}
    subdir: ${hydra.job.num}_${hydra.job.override_dirname}
  job:
    chdir: false
    config:
      override_dirname:
        kv_sep: "="
        item_sep: ","
