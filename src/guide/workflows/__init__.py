"""Workflows: what drives several layers below (docs/architecture.md, "Layers").

- :mod:`guide.workflows.factory`: env + model + runner of a ``TrainConfig``; ``load_policy``.
- :mod:`guide.workflows.recipe`: the staged training recipe (estimator, DAgger, PPO).
- :mod:`guide.workflows.rundir`: where a training run writes (never into another run's folder).
- :mod:`guide.workflows.evaluate`: a checkpoint's or a baseline's controller for the benchmark.
- :mod:`guide.workflows.demo`: the quick-start job (``guide demo``).
- :mod:`guide.workflows.accumulate`: accumulated training of ``models/``
  (``scripts/accumulate.py``).

Nothing is imported here: ``import guide.workflows`` stays cheap.
"""
