"""Training the learned shepherd: one run (:mod:`~herdflow.training.run`), its settings and
checks (:mod:`~herdflow.training.settings`), and every model and seed of the train stage,
side by side (:mod:`~herdflow.training.fanout`).

This package sits above the learner (:mod:`herdflow.rl`), the rules it labels with and the
recordings of its evaluations (:mod:`herdflow.record`); ``stages/train.py`` calls it.
"""
