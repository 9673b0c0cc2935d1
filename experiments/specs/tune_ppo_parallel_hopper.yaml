# rl-jax sweep --spec experiments/specs/tune_ppo_parallel_hopper.yaml --out runs/tune/ppo_parallel_hopper   # a GPU: minutes
# Issue 33: the parallel PPO preset (brax's Ant settings) is weak on hopper. Which of the discount,
# the entropy bonus and the reward scale holds it back: all three are traced, so the 12
# configurations × 2 seeds train side by side in one program.
algo: ppo
env: hopper
preset: parallel
num_timesteps: 6000000
seeds: 2
eval_episodes: 10
grid:
  gamma: [0.97, 0.99, 0.995]
  ent_coef: [1.0e-2, 1.0e-3]
  reward_scale: [1.0, 10.0]
