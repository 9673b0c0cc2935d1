"""``python -m experiments.sweep ...`` is ``rl-jax sweep ...`` (see ``rl-jax sweep --help``)."""

import sys

from rl_jax.cli import run_main

if __name__ == "__main__":
    sys.argv[1:1] = ["sweep"]
    run_main()
