# rl-jax sweep --spec experiments/specs/tune_ppo_parallel_halfcheetah_target_kl.yaml --out runs/tune/tune_ppo_parallel_halfcheetah_target_kl   # a GPU: about 6 minutes
# Issue 33: on brax's halfcheetah, halfcheetah's `parallel` entry (8192 envs × 8 steps, 128
# minibatch steps an update) had on every seed bins of 3-4 iterations whose mean KL from the
# collecting policy reached 8.7-55, where the median bin's was 0.024-0.056; with brax's
# configuration mapped onto ours, one seed's fall began at a single iteration of KL 53. target_kl
# stops an update once a minibatch passes 1.5 × target_kl: unset (the entry as it is), 0.1 (only
# the spikes) and 0.03 (about the median), here on our halfcheetah at the entry's 20M env steps.
algo: ppo
env: halfcheetah
preset: parallel
num_timesteps: 20000000
seeds: 2
eval_episodes: 10
grid:
  target_kl: [null, 0.1, 0.03]
