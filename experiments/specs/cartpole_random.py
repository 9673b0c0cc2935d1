"""rl-jax sweep --spec experiments/specs/cartpole_random.py --out runs/sweeps/cartpole_random"""

SPEC = dict(
    algo="ppo",
    env="cartpole",
    preset="quick",
    num_timesteps=100_000,
    seeds=2,
    random={"learning_rate": "loguniform(1e-4, 3e-3)", "gae_lambda": "uniform(0.8, 1.0)"},
    num_samples=6,
    search_seed=0,
)
