"""A tiny env in plain JAX for tests whose subject is not the physics (it compiles in a moment).

A point on a line, ``x_{t+1} = x_t + 0.1 a_t``, reward ``-|x|``; the episode terminates when
``|x| > 1.5`` and is truncated after ``episode_length`` steps, so both ends of an episode occur.
"""

import jax
import jax.numpy as jnp

from envs.base import Env, EnvState, TimeLimit


class Point(Env):
    observation_size = 2  # x and a constant 1, so the normaliser sees a column of zero variance
    action_size = 1

    def reset(self, key):
        x = jax.random.uniform(key, (), minval=-1.0, maxval=1.0)
        return EnvState(physics=x, obs=jnp.stack([x, jnp.ones(())]), reward=jnp.zeros(()), done=jnp.zeros(()))

    def step(self, state, action):
        x = state.physics + 0.1 * jnp.clip(action[0], -1.0, 1.0)
        done = (jnp.abs(x) > 1.5).astype(jnp.float32)
        return state.replace(physics=x, obs=jnp.stack([x, jnp.ones(())]), reward=-jnp.abs(x), done=done)


def make(episode_length: int = 20) -> Env:
    return TimeLimit(Point(), episode_length)
