# @package _global_
# A local parallel sweep: the jobs of a multirun run in `hydra.launcher.n_jobs` worker processes
# (hydra-joblib-launcher: `pip install hydra-joblib-launcher`).
#
#   python -m experiments.run -m experiment=fairing_sweep sweep=local [hydra.launcher.n_jobs=4]
#
# Each worker runs `threads` torch threads; keep n_jobs × threads at or below the machine's cores, or the
# workers oversubscribe them and the sweep is slower than one job at a time (the default n_jobs=-1 is one
# worker per core, hence threads=1).  Results are the basic launcher's, bit for bit, for the same thread
# count.  The GatherCallback of the experiment (fairing_sweep) runs in the parent process when every job
# has finished and writes into the sweep directory.
defaults:
  - override /hydra/launcher: joblib

threads: 1
progress: false   # tqdm bars of parallel workers interleave

hydra:
  launcher:
    n_jobs: -1    # worker processes (-1: one per core)
