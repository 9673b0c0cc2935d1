# rl-jax sweep --spec experiments/specs/tune_ppo_quick_pendulum.yaml --out runs/tune/ppo_quick_pendulum   # a 2-core CPU: minutes
# Issue 33: the quick PPO preset (made for cartpole) does not swing pendulum up in 200k env steps
# (IQM -1042 over 5 seeds). Pendulum's reward is dense and its horizon short, so the discount is
# the first suspect (the SB3 zoo's PPO uses 0.9 there); the learning rate beside it. All traced:
# one program, from `quick` as it was before pendulum had an entry (`tuned: false`).
algo: ppo
env: pendulum
preset: quick
tuned: false
num_timesteps: 200000
seeds: 2
eval_episodes: 10
grid:
  gamma: [0.9, 0.95, 0.99]
  learning_rate: [1.0e-3, 3.0e-4]
