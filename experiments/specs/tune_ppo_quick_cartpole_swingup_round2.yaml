# rl-jax sweep --spec experiments/specs/tune_ppo_quick_cartpole_swingup_round2.yaml --out runs/tune/ppo_quick_cartpole_swingup_round2   # a 2-core CPU: ~5 minutes
# Issue 33, second round on cartpole_swingup: the first round's best (the `quick` values at 600k
# env steps, 944 on its 2 seeds) evaluated IQM 601 over 5 seeds in benchmarks/returns.py, and 662
# at 2M, its seeds' training returns reaching about 940 and falling back. A learning rate that
# decays to 0 over the run (lr_schedule, static: two programs) against the constant one, 5 seeds, 1M.
# `tuned: false`: the `quick` regime's own values, as the task's entry was when this ran (it
# now decays the learning rate over 2M env steps).
algo: ppo
env: cartpole_swingup
preset: quick
tuned: false
num_timesteps: 1000000
seeds: 5
eval_episodes: 10
grid:
  lr_schedule: [constant, linear]
