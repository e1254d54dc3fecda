"""The paper's experiments (Figs 1-8) as Hydra-configured runs: ``python -m experiments.run experiment=NAME``.

Modules: :mod:`.rotation3` (Fig 4, and the runs of the Fig 5 sweep), :mod:`.translation` (Fig 3),
:mod:`.orbit30` (Figs 6-8), :mod:`.circle2d` (Figs 1/2), :mod:`.gather` (Fig 5 plot from a multirun),
:mod:`.run` (entry point; :func:`experiments.run.run_experiment` runs a composed config).
"""
