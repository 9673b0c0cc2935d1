# rl-jax sweep --spec experiments/specs/tune_ppo_classic_halfcheetah.yaml --out runs/tune/tune_ppo_classic_halfcheetah   # a 2-core CPU: about half an hour
# Issue 33, PPO halfcheetah on a CPU: the SB3 zoo's values (one env, lr 2e-5) reached IQM 4377 over
# 5 seeds against the zoo's 5819, at about 15 minutes a seed. Tianshou's published MuJoCo PPO
# shape (examples/mujoco/mujoco_ppo.py: 8 envs × 256 steps, 10 epochs of 64-sample minibatches,
# 64×64 tanh, log σ -0.5, no advantage normalisation, lr 3e-4 decaying linearly over its 3M-step
# run, vf 0.25) trains 1M env steps in about 2 minutes here on the native backend and reached IQM
# 4971 over 5 seeds (benchmarks/results/cpu/returns_ppo_classic_halfcheetah_gamma099.json). Around it: γ, the learning rate, and whether the decay ends at 1M (488
# iterations) or at Tianshou's 3M (1500), 8 configurations × 2 seeds.
algo: ppo
env: halfcheetah
preset: classic
num_timesteps: 1000000
seeds: 2
eval_episodes: 10
set:
  num_envs: 8
  rollout_length: 256
  num_epochs: 10
  num_minibatches: 32
  policy_hidden: [64, 64]
  value_hidden: [64, 64]
  activation: tanh
  kernel_init: orthogonal
  init_log_std: -0.5
  normalize_advantages: false
  normalize_rewards: true
  lr_schedule: linear
  clip_eps: 0.2
  gae_lambda: 0.95
  ent_coef: 0.0
  vf_coef: 0.25
  max_grad_norm: 0.5
grid:
  gamma: [0.99, 0.995]
  learning_rate: [3.0e-4, 1.0e-3]
  schedule_iterations: [488, 1500]
