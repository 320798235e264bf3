"""The pipeline's stages, one module per DVC stage, and the ``herdflow`` command line.

``scenarios``, ``field``, ``train``, ``evaluate`` and ``report`` each read their params
section and their inputs, call the library (:mod:`herdflow`), and write their outputs;
``dvc.yaml`` runs them through the CLI (:mod:`stages.cli`). The library itself knows
nothing of ``data/``, DVC or command-line flags.
"""

# herdflow pins the CPU code paths when it loads, before numpy or torch: every stage module
# imports numpy first (the import order of the linter), so the package does it for them.
import herdflow  # noqa: E402, F401
