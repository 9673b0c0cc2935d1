# rl-jax sweep --spec experiments/specs/tune_ppo_parallel_ant.yaml --out runs/tune/ppo_parallel_ant   # a GPU: minutes
# Issue 33: the parallel PPO preset is brax's Ant configuration; on hopper, walker2d and
# halfcheetah its reward scale 10 and γ 0.97 held it back (experiments/reports/tune/). The same
# three values on ant itself, all traced: 12 configurations × 2 seeds in one program.
algo: ppo
env: ant
preset: parallel
num_timesteps: 6000000
seeds: 2
eval_episodes: 10
grid:
  gamma: [0.97, 0.99, 0.995]
  ent_coef: [1.0e-2, 1.0e-3]
  reward_scale: [1.0, 10.0]
