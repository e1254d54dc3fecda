# @package _global_
# Fig 5: mean vertex error after the rotation3 run vs fairing iterations, Total Velocity vs curvature.
# Run as a multirun:  python -m experiments.run -m experiment=fairing_sweep
# (the sweep below; override with fairing.iterations=0,5,20 etc.), one job at a time, or in parallel with
# `sweep=local` (joblib workers on this machine) or `sweep=slurm` (a SLURM cluster), configs/sweep/.
# A Hydra callback gathers the runs into fig5_fairing_sweep.png / fairing_sweep.json in the sweep dir
# (multirun/fairing_sweep/<date>/, or hydra.sweep.dir=...) when the multirun ends, under every launcher;
# the same gather is `python -m experiments.gather multirun/fairing_sweep/<date>`.
defaults:
  - rotation3
  - override /method: total_curvature
  - _self_

experiment:
  name: fairing_sweep
  module: rotation3

hydra:
  sweeper:
    params:
      fairing.iterations: 0,1,2,5,10,20
  callbacks:
    gather:
      _target_: experiments.gather.GatherCallback
      x_key: fairing.iterations   # the swept config value on the plot's x axis (e.g. mesh.resolution)
