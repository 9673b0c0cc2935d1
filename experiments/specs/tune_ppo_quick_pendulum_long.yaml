# rl-jax sweep --spec experiments/specs/tune_ppo_quick_pendulum_long.yaml --out runs/tune/ppo_quick_pendulum_long   # a 2-core CPU: ~15 minutes
# Issue 33, second round on pendulum (after tune_ppo_quick_pendulum.yaml: at 200k env steps the
# best, γ 0.9 with lr 1e-3, still ended near -650): pendulum's PPO command in docs/cli.md (64
# envs, 8 minibatches, λ 0.9, 600k env steps) at γ 0.9 and 0.95, with 4 and 10 epochs. γ is
# traced; num_epochs is static, so two programs.
algo: ppo
env: pendulum
preset: quick
num_timesteps: 600000
seeds: 2
eval_episodes: 10
set:
  num_envs: 64
  num_minibatches: 8
  gae_lambda: 0.9
grid:
  gamma: [0.9, 0.95]
  num_epochs: [4, 10]
