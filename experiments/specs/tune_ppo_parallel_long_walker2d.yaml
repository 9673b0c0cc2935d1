# rl-jax sweep --spec experiments/specs/tune_ppo_parallel_long_walker2d.yaml --out runs/tune/ppo_parallel_long_walker2d   # a GPU: minutes
# Issue 33, second round on walker2d: the tuned parallel entry (tune_ppo_parallel_walker2d: rewards
# unscaled) ended below the SB3 zoo's figure at 6M env steps and above it at its 20M budget; this
# asks whether γ or the learning rate gain more with a budget past what 5 minutes hold: 30M env
# steps, traced, 4 configurations × 2 seeds in one program.
algo: ppo
env: walker2d
preset: parallel
num_timesteps: 30000000
seeds: 2
eval_episodes: 10
grid:
  gamma: [0.99, 0.995]
  learning_rate: [3.0e-4, 1.0e-3]
