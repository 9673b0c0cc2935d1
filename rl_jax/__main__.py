from rl_jax.cli import run_main

run_main()
