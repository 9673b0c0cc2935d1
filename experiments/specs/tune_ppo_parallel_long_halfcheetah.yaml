# rl-jax sweep --spec experiments/specs/tune_ppo_parallel_long_halfcheetah.yaml --out runs/tune/ppo_parallel_long_halfcheetah   # a GPU: minutes
# Issue 33, second round on halfcheetah: the tuned parallel entry (tune_ppo_parallel_halfcheetah: rewards
# unscaled) still ended below the SB3 zoo's figure at 6M env steps, and one run of 2048 envs
# leaves a GPU mostly idle, so a budget of minutes holds many more env steps. γ and the learning
# rate at 30M env steps, traced: 4 configurations × 2 seeds in one program.
algo: ppo
env: halfcheetah
preset: parallel
num_timesteps: 30000000
seeds: 2
eval_episodes: 10
grid:
  gamma: [0.99, 0.995]
  learning_rate: [3.0e-4, 1.0e-3]
