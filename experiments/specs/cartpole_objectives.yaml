# rl-jax sweep --spec experiments/specs/cartpole_objectives.yaml --out runs/sweeps/objectives
# The lecture's PPO objectives side by side: a grid that is a list of grids, whose products are
# joined. Off the CPU (--fuse auto) the fixed-β penalty, adaptive β, clipping and plain importance
# sampling train in one program (all are clip_kl with ε = ∞ and/or β = 0; adaptive β's runs adapt it).
algo: ppo
env: cartpole
preset: quick
num_timesteps: 100000
seeds: 3
grid:
  - objective: [kl_fixed]
    kl_beta: [0.3, 3.0]      # traced
  - objective: [kl_adaptive]
  - objective: [clip, is]
    num_epochs: [4, 16]      # static, but fused off the CPU: runs skip the epochs after their own
