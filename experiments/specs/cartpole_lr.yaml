# rl-jax sweep --spec experiments/specs/cartpole_lr.yaml --out runs/sweeps/cartpole_lr
algo: ppo
env: cartpole
preset: quick
num_timesteps: 100000
seeds: 4
eval_episodes: 8
set:
  num_epochs: 4
grid:
  learning_rate: [1.0e-3, 3.0e-4]   # traced: both values and all seeds vmapped in one program
  num_minibatches: [4, 8]           # static: one program per value
