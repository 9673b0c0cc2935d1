# rl-jax sweep --spec experiments/specs/tune_ppo_classic_halfcheetah_round2.yaml --out runs/tune/tune_ppo_classic_halfcheetah_round2   # a 2-core CPU: about 25 minutes
# Issue 33, PPO halfcheetah on a CPU, second round: the entry tune_ppo_classic_halfcheetah chose
# (Tianshou's shape with γ 0.995) reached IQM 5163 over 5 seeds against the zoo's 5819, one seed
# of five at 3304. Around the entry itself (`tuned` as by default): GAE's λ and the clip ε, both
# traced, so the 6 configurations × 2 seeds train side by side in one program.
algo: ppo
env: halfcheetah
preset: classic
num_timesteps: 1000000
seeds: 2
eval_episodes: 10
grid:
  gae_lambda: [0.9, 0.95, 0.98]
  clip_eps: [0.2, 0.3]
