"""The paper's experiments (Figs 1-9) as Hydra-configured runs: ``python -m experiments.run experiment=NAME``.

Scenes: :mod:`.rotation3` (Fig 4, and the runs of the Fig 5 sweep), :mod:`.translation` (Fig 3),
:mod:`.orbit30` (Figs 6-8), :mod:`.circle2d` (Figs 1/2), :mod:`.sph_stairs` (Fig 9), :mod:`.inverse`
(worked inverse problems), :mod:`.demo` (velocities per method, no Hydra).

Shared pieces, one job each: :mod:`.config` (config to objects: dtype/device, method options, fairing,
tracker), :mod:`.rigid` (the rigid-scene runner and its metrics, from :mod:`torchsurf.metrics`),
:mod:`.output` (``metrics.json`` complete or partial, PLY, progress lines), :mod:`.render` (figures),
:mod:`.gather` (Fig 5 from a multirun, a Hydra callback), :mod:`.run` (entry point;
:func:`experiments.run.run_experiment` runs a composed config).
"""
