# rl-jax sweep --spec experiments/specs/tune_ppo_parallel_halfcheetah.yaml --out runs/tune/ppo_parallel_halfcheetah   # a GPU: minutes
# Issue 33: the parallel PPO preset (brax's Ant settings) on halfcheetah, against brax's own
# halfcheetah values (γ 0.95, entropy 1e-3, reward scale 1): all three traced, so the 12
# configurations × 2 seeds train side by side in one program. It starts from `parallel` itself
# (`tuned: false`), as it did before halfcheetah had an entry, so that a later entry does not move it.
algo: ppo
env: halfcheetah
preset: parallel
tuned: false
num_timesteps: 6000000
seeds: 2
eval_episodes: 10
grid:
  gamma: [0.95, 0.97, 0.99]
  ent_coef: [1.0e-2, 1.0e-3]
  reward_scale: [1.0, 10.0]
