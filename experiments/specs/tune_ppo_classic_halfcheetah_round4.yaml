# rl-jax sweep --spec experiments/specs/tune_ppo_classic_halfcheetah_round4.yaml --out runs/tune/tune_ppo_classic_halfcheetah_round4   # a 2-core CPU: about 25 minutes
# Issue 33, PPO halfcheetah on a CPU, fourth round: the entry (Tianshou's shape, γ 0.995, λ 0.9,
# 256×256 at lr 1e-4) reached IQM 5738 over 5 seeds against the zoo's 5819. The zoo's agent starts
# from a far narrower policy (log σ -2, where Tianshou's is -0.5) and clips at 0.1: the initial
# log σ (static: a program each) × clip ε, 2 seeds, around that entry restated from `classic`
# itself (`tuned: false`, so that a later entry does not move the sweep).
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
  normalize_advantages: false
  normalize_rewards: true
  lr_schedule: linear
  schedule_iterations: 1500
  vf_coef: 0.25
  gamma: 0.995
  gae_lambda: 0.9
  policy_hidden: [256, 256]
  value_hidden: [256, 256]
  learning_rate: 1.0e-4
grid:
  - init_log_std: [-1.0, -2.0]
    clip_eps: [0.1, 0.2]
