# rl-jax sweep --spec experiments/specs/tune_ppo_classic_halfcheetah_round2.yaml --out runs/tune/tune_ppo_classic_halfcheetah_round2   # a 2-core CPU: about 25 minutes
# Issue 33, PPO halfcheetah on a CPU, second round: the entry tune_ppo_classic_halfcheetah chose
# (Tianshou's shape with γ 0.995) reached IQM 5163 over 5 seeds against the zoo's 5819, one seed
# of five at 3304. Around that entry, restated from `classic` itself (`tuned: false`, so that a
# later entry does not move the sweep): GAE's λ and the clip ε, both traced, so the 6
# configurations × 2 seeds train side by side in one program.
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
grid:
  gae_lambda: [0.9, 0.95, 0.98]
  clip_eps: [0.2, 0.3]
