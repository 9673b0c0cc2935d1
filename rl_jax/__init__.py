"""rl_jax: PPO and SAC as pure, jit-compiled JAX functions fused with vectorized MJX envs.

    import rl_jax
    summary = rl_jax.train(rl_jax.TrainRequest(algo="ppo", env="cartpole", num_timesteps=200_000))

The pure pieces (``rl_jax.ppo``, ``rl_jax.sac``: ``make_trainer``, ``make_learner``, their
``init``/``update``) are for embedding in your own JAX code.
"""

from rl_jax.config import UserError
from rl_jax.plan import TrainRequest
from rl_jax.run import TrainingStopped, train

__version__ = "0.1.0"
__all__ = ["TrainRequest", "TrainingStopped", "UserError", "train"]
