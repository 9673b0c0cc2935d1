"""Experiment scripts: the sweep launcher (``rl-jax sweep``, also ``python -m experiments.sweep``) and scripts that
reproduce the lecture's claims (``python -m experiments.is_collapse --quick`` and friends)."""
