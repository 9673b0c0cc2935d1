# rl-jax sweep --spec experiments/specs/tune_ppo_parallel_halfcheetah_target_kl.yaml --out runs/tune/tune_ppo_parallel_halfcheetah_target_kl   # a GPU: about 6 minutes
# Issue 33: halfcheetah's `parallel` entry (8192 envs × 8 steps, 128 minibatch steps an update)
# had, on every seed, single iterations whose KL from the collecting policy reached 8-55 while
# the median iteration's was 0.02-0.06, and on brax's halfcheetah one seed's fall began at such
# an iteration. target_kl stops an update once a minibatch passes 1.5 × target_kl: unset (the
# entry as it is), 0.1 (only the spikes) and 0.03 (about the median), at the entry's 20M env steps.
algo: ppo
env: halfcheetah
preset: parallel
num_timesteps: 20000000
seeds: 2
eval_episodes: 10
grid:
  target_kl: [null, 0.1, 0.03]
