"""rl_jax: PPO and SAC as pure, jit-compiled JAX functions fused with vectorized MJX envs."""

__version__ = "0.1.0"
