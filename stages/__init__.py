"""The pipeline's stages, one module per DVC stage, and the ``herdflow`` command line.

``scenarios``, ``field``, ``train``, ``evaluate`` and ``report`` each read their params
section and their inputs, call the library (:mod:`herdflow`), and write their outputs;
``dvc.yaml`` runs them through the CLI (:mod:`stages.cli`). The library itself knows
nothing of ``data/``, DVC or command-line flags.
"""
