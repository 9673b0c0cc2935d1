# rl-jax sweep --spec experiments/specs/tune_ppo_classic_halfcheetah_round3.yaml --out runs/tune/tune_ppo_classic_halfcheetah_round3   # a 2-core CPU: about 15 minutes
# Issue 33, PPO halfcheetah on a CPU, third round: the entry (Tianshou's shape, γ 0.995, λ 0.9)
# reached IQM 5222 over 5 seeds against the zoo's 5819. The zoo's own HalfCheetah agent has
# 256×256 networks where Tianshou's have 64×64: the width of both networks (static: a program
# each) × the learning rate, 2 seeds, around that entry restated from `classic` itself
# (`tuned: false`, so that a later entry does not move the sweep).
algo: ppo
env: halfcheetah
preset: classic
tuned: false
num_timesteps: 1000000
seeds: 2
eval_episodes: 10
set:
  num_envs: 8
  rollout_length: 256
  init_log_std: -0.5
  normalize_advantages: false
  normalize_rewards: true
  lr_schedule: linear
  schedule_iterations: 1500
  vf_coef: 0.25
  gamma: 0.995
  gae_lambda: 0.9
grid:
  - policy_hidden: [[64, 64]]
    value_hidden: [[64, 64]]
    learning_rate: [1.0e-4, 3.0e-4]
  - policy_hidden: [[256, 256]]
    value_hidden: [[256, 256]]
    learning_rate: [1.0e-4, 3.0e-4]
