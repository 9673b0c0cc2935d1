"""Running observation statistics (count, mean, sum of squared deviations), merged exactly.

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


def normalize(stats: RunningStats, x: jax.Array, clip: float = 10.0, eps: float = 1e-8) -> jax.Array:
    """``(x - mean) / std`` clipped to ``[-clip, clip]``; identity while no data was seen."""
    std = jnp.where(stats.count > 1, jnp.sqrt(stats.variance + eps), 1.0)
    return jnp.clip((x - stats.mean) / std, -clip, clip)
