import sys

from rl_jax.cli import main

sys.exit(main())
