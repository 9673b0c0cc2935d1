# rl-jax sweep --spec experiments/specs/tune_ppo_parallel_humanoid.yaml --out runs/tune/tune_ppo_parallel_humanoid   # a GPU: minutes
# Issue 33: the parallel regime as it is (brax's Ant values) reached a humanoid training return
# near 600 at 8M env steps. brax's own humanoid configuration scales rewards by 0.1 with an
# entropy bonus of 1e-3 and 8 epochs a batch; the other tasks' sweeps found unscaled rewards and
# γ ≥ 0.99 better. γ × reward scale at brax's humanoid entropy bonus and epochs, all
# traced (the epochs are set for every run), 4 configurations × 2 seeds in one program. The
# shape is halfcheetah's entry (8192 envs × 8 steps from log σ -1): the same 65,536 env steps a
# batch in a quarter of the sequential physics steps, which a GPU runs side by side.
algo: ppo
env: humanoid
preset: parallel
tuned: false
num_timesteps: 8000000
seeds: 2
eval_episodes: 10
set:
  ent_coef: 1.0e-3
  num_epochs: 8
  num_envs: 8192
  rollout_length: 8
  init_log_std: -1.0
grid:
  gamma: [0.97, 0.99]
  reward_scale: [0.1, 1.0]
