# rl-jax sweep --spec experiments/specs/tune_ppo_classic_halfcheetah.yaml --out runs/tune/tune_ppo_classic_halfcheetah   # a 2-core CPU: about half an hour
# Issue 33, PPO halfcheetah on a CPU: the SB3 zoo's values (one env, lr 2e-5) reached IQM 4377 over
# 5 seeds against the zoo's 5819, at about 15 minutes a seed. Tianshou's published MuJoCo PPO
# (examples/mujoco/mujoco_ppo.py) is the lecture's `classic` loop but for the fields set below
# (8 envs × 256 steps, log σ -0.5, no advantage normalisation, rewards scaled, vf 0.25, lr
# decaying linearly); it trains 1M env steps in about 2 minutes here on the native backend and
# reached IQM 4971 over 5 seeds with γ 0.99 and the decay over its 3M-step run
# (benchmarks/results/cpu/returns_ppo_classic_halfcheetah_gamma099.json). Around it: γ, the
# learning rate, and whether the decay ends at 1M (488 iterations) or at 3M (1500), 8
# configurations × 2 seeds. `tuned: false` starts from `classic` itself, not from the entry this
# sweep chose.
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
  vf_coef: 0.25
grid:
  gamma: [0.99, 0.995]
  learning_rate: [3.0e-4, 1.0e-3]
  schedule_iterations: [488, 1500]
