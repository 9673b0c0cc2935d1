# rl-jax sweep --spec experiments/specs/tune_ppo_parallel_long_halfcheetah.yaml --out runs/tune/ppo_parallel_long_halfcheetah   # a GPU: minutes
# Issue 33, second round on halfcheetah: the tuned parallel entry (tune_ppo_parallel_halfcheetah: rewards
# unscaled) still ended below the SB3 zoo's figure at 6M env steps, and at 20M (5 seeds) two of
# five seeds stayed near 1,900 while three passed 4,700: γ and the learning rate at 12M env
# steps, traced, 4 configurations × 2 seeds (about 6 minutes on one GPU), around the entry of
# that time restated from `parallel` itself (`tuned: false`, so that a later entry does not move it).
algo: ppo
env: halfcheetah
preset: parallel
tuned: false
num_timesteps: 12000000
seeds: 2
eval_episodes: 10
set:
  ent_coef: 1.0e-3
  reward_scale: 1.0
grid:
  gamma: [0.99, 0.995]
  learning_rate: [3.0e-4, 1.0e-3]
