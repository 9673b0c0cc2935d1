"""Running statistics (count, mean, sum of squared deviations), merged exactly, for
observations and for the discounted return that scales rewards.

Batches are merged with Chan et al.'s parallel formula, so statistics gathered on several
devices or over several rollouts combine to the same numbers as one pass over all the data.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp
from flax import struct


@struct.dataclass
class RunningStats:
    """``count`` is ``[]``; ``mean`` and ``m2`` are ``[D]``."""

    count: jax.Array
    mean: jax.Array
    m2: jax.Array

    @property
    def variance(self) -> jax.Array:
        return self.m2 / jnp.maximum(self.count, 1.0)

    @property
    def std(self) -> jax.Array:
        return jnp.sqrt(self.variance)


def init(size: int) -> RunningStats:
    return RunningStats(
        count=jnp.zeros((), jnp.float32),
        mean=jnp.zeros((size,), jnp.float32),
        m2=jnp.zeros((size,), jnp.float32),
    )


def merge(a: RunningStats, b: RunningStats) -> RunningStats:
    count = a.count + b.count
    safe = jnp.maximum(count, 1.0)
    delta = b.mean - a.mean
    mean = a.mean + delta * (b.count / safe)
    m2 = a.m2 + b.m2 + delta**2 * (a.count * b.count / safe)
    return RunningStats(count=count, mean=mean, m2=m2)


def from_batch(x: jax.Array) -> RunningStats:
    """Statistics of ``x`` of shape ``[..., D]`` (all leading axes are samples)."""
    x = x.reshape(-1, x.shape[-1]).astype(jnp.float32)
    mean = jnp.mean(x, axis=0)
    m2 = jnp.sum((x - mean) ** 2, axis=0)
    return RunningStats(count=jnp.asarray(x.shape[0], jnp.float32), mean=mean, m2=m2)


def update(stats: RunningStats, x: jax.Array) -> RunningStats:
    return merge(stats, from_batch(x))


def _std_or_one(stats: RunningStats, eps: float) -> jax.Array:
    """The standard deviation, or 1 while no data was seen."""
    return jnp.where(stats.count > 1, jnp.sqrt(stats.variance + eps), 1.0)


def normalize(stats: RunningStats, x: jax.Array, clip: float = 10.0, eps: float = 1e-8) -> jax.Array:
    """``(x - mean) / std`` clipped to ``[-clip, clip]``; identity while no data was seen."""
    return jnp.clip((x - stats.mean) / _std_or_one(stats, eps), -clip, clip)


@struct.dataclass
class ReturnStats:
    """Reward scaling by the spread of the discounted return, as SB3's ``VecNormalize`` does.

    ``trace`` is ``[num_envs]``: each env's discounted return of its current episode so far,
    carried from one batch to the next; ``stats`` (``D = 1``) are those returns' running
    statistics over every step seen. Rewards are divided by their standard deviation, not
    centred: a shift of every reward would change what ending an episode early is worth.
    """

    stats: RunningStats
    trace: jax.Array


def init_returns(num_envs: int) -> ReturnStats:
    return ReturnStats(stats=init(1), trace=jnp.zeros((num_envs,), jnp.float32))


def update_returns(rs: ReturnStats, reward: jax.Array, done: jax.Array, gamma) -> ReturnStats:
    """Extends each env's discounted return through a time-major batch ``[T, B]`` (restarting it
    after every ``done``, truncations included) and merges all ``T × B`` returns into the stats."""

    def step(trace, inputs):
        r, d = inputs
        ret = trace * gamma + r
        return ret * (1.0 - d), ret

    trace, returns = jax.lax.scan(step, rs.trace, (reward.astype(jnp.float32), done.astype(jnp.float32)))
    return ReturnStats(stats=update(rs.stats, returns[..., None]), trace=trace)


def scale_rewards(rs: ReturnStats, reward: jax.Array, clip: float = 10.0, eps: float = 1e-8) -> jax.Array:
    """``reward / std(return)`` clipped to ``[-clip, clip]``; identity while no data was seen."""
    return jnp.clip(reward / _std_or_one(rs.stats, eps)[0], -clip, clip)
