"""Data passed between the stages of the data flow."""

from __future__ import annotations

import jax
from flax import struct


@struct.dataclass
class Transition:
    """One env step of a batch; in a rollout every leaf is time-major ``[T, B, ...]``.

    ``obs`` and ``next_obs`` are raw (unnormalised). ``next_obs`` is the observation the step
    reached before any auto-reset. ``termination`` is 1 only where the task ended the episode;
    ``truncation`` is 1 where a time limit cut it; ``done`` is either.
    ``log_prob``, ``loc`` and ``scale`` describe the behaviour policy that chose ``action``.
    """

    obs: jax.Array
    action: jax.Array
    reward: jax.Array
    next_obs: jax.Array
    termination: jax.Array
    truncation: jax.Array
    log_prob: jax.Array
    loc: jax.Array
    scale: jax.Array

    @property
    def done(self) -> jax.Array:
        return (self.termination + self.truncation > 0).astype(self.reward.dtype)
