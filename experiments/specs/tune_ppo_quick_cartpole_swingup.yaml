# rl-jax sweep --spec experiments/specs/tune_ppo_quick_cartpole_swingup.yaml --out runs/tune/ppo_quick_cartpole_swingup   # a 2-core CPU: ~10 minutes
# Issue 33: `rl-jax train --env cartpole_swingup` (PPO quick, 200k env steps) reached IQM 475 of
# the ~940 that SAC's quick entry reaches in 60k. The swing-up's 1000-step episodes pay for the
# whole horizon once the pole is up: γ (traced) × learning rate (traced) × entropy bonus
# (traced), at 600k env steps: one program of 16 runs.
# `tuned: false`: the `quick` regime's own values, as the task's entry was when this ran (it
# now decays the learning rate over 2M env steps).
algo: ppo
env: cartpole_swingup
preset: quick
tuned: false
num_timesteps: 600000
seeds: 2
eval_episodes: 10
grid:
  gamma: [0.99, 0.995]
  learning_rate: [0.0003, 0.001]
  ent_coef: [0.0, 0.001]
