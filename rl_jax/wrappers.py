"""A batch of envs with auto-reset and episode bookkeeping, as one pure pytree-in/out env.

``BatchedEnv(env, num_envs)`` vmaps an unbatched env (``envs.make(...)``) over a leading env axis.
When an episode ends, that env is reset with a fresh key inside the same step (a real reset
from the task's start distribution, not a replay of the first start state). The step's own
outcome is kept, so a trainer can bootstrap correctly:

* ``reward``, ``done``, ``metrics`` and ``info['truncation']`` are those of the step taken;
* ``obs`` is the observation to act on next (the reset observation where ``done``);
* ``info['final_obs']`` is the observation the step reached, before any reset (bootstrap from
  it on truncation);
* ``info['final_return']`` and ``info['final_length']`` are the undiscounted return and length
  of the episode including this step (meaningful where ``done``).

The reset is skipped at run time (``lax.cond``) on steps where no episode ended (under an outer
``vmap``, e.g. over seeds, the cond becomes a select and the reset runs every step: same
results, more work).
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

from envs.base import Env, EnvState
from rl_jax.utils import strip_weak_types


def _per_device(env: Env, fn, num_envs: int):
    """``fn`` (a function of batched pytrees, env axis leading) run per device where needed.

    A host-physics env (the native backend: one callback for the whole batch) under a program
    traced for several devices (:func:`rl_jax.distributed.tracing_for`) would otherwise have
    its inputs gathered and the whole batch stepped on every device. Wrapped in ``shard_map``
    over the ``"env"`` mesh axis, each device steps only its own envs. Anything else is
    returned unchanged (the compiler partitions MJX's array code itself).
    """
    if getattr(getattr(env, "unwrapped", env), "backend", None) != "native":
        return fn
    from rl_jax import distributed

    mesh = distributed.tracing_mesh()
    if mesh is None or num_envs % mesh.shape[distributed.AXIS]:
        return fn
    spec = jax.sharding.PartitionSpec(distributed.AXIS)
    return jax.shard_map(fn, mesh=mesh, in_specs=spec, out_specs=spec)


def _select(mask: jax.Array, on_true, on_false):
    """Per-env ``where`` over matching pytrees whose leaves have a leading env axis."""

    def sel(a, b):
        m = mask.reshape(mask.shape + (1,) * (a.ndim - 1)).astype(bool)
        return jnp.where(m, a, b)

    return jax.tree_util.tree_map(sel, on_true, on_false)


class BatchedEnv:
    """``num_envs`` copies of ``env`` stepped together; see the module docstring."""

    def __init__(self, env: Env, num_envs: int):
        if int(num_envs) <= 0:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        self.env = env
        self.num_envs = int(num_envs)
        self.observation_size = env.observation_size
        self.action_size = env.action_size

    def reset(self, key: jax.Array) -> EnvState:
        """Batched state, every leaf with a leading ``[num_envs]`` axis."""
        k_reset, k_next = jax.random.split(key)
        state = _per_device(self.env, jax.vmap(self.env.reset), self.num_envs)(
            jax.random.split(k_reset, self.num_envs))
        b = self.num_envs
        info = dict(state.info)
        info["reset_key"] = jax.random.split(k_next, b)
        info["final_obs"] = state.obs
        info["episode_return"] = jnp.zeros((b,), jnp.float32)
        info["episode_length"] = jnp.zeros((b,), jnp.int32)
        info["final_return"] = jnp.zeros((b,), jnp.float32)
        info["final_length"] = jnp.zeros((b,), jnp.int32)
        return strip_weak_types(state.replace(info=info))

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        """``action`` is ``[num_envs, action_size]``."""
        own = {k: state.info[k] for k in ("reset_key", "episode_return", "episode_length")}
        inner = state.replace(info={k: v for k, v in state.info.items()
                                    if k not in own and k not in ("final_obs", "final_return", "final_length")})
        nstate = _per_device(self.env, jax.vmap(self.env.step), self.num_envs)(inner, action)
        done = nstate.done
        ep_return = own["episode_return"] + nstate.reward
        ep_length = own["episode_length"] + 1
        keys = jax.vmap(jax.random.split)(own["reset_key"])  # [B, 2]
        next_keys, reset_keys = keys[:, 0], keys[:, 1]

        def with_reset(ns: EnvState) -> EnvState:
            fresh = _per_device(self.env, jax.vmap(self.env.reset), self.num_envs)(reset_keys)
            missing = sorted(set(ns.info) - set(fresh.info))
            if missing:
                raise ValueError(
                    f"env info keys {missing} appear after step() but not after reset(); an env must "
                    "return the same info keys from both so that a reset can replace a finished episode"
                )
            physics = _select(done, fresh.physics, ns.physics)
            obs = _select(done, fresh.obs, ns.obs)
            info = _select(done, {k: fresh.info[k] for k in ns.info}, ns.info)
            info["truncation"] = ns.info["truncation"]
            return ns.replace(physics=physics, obs=obs, info=info)

        reset_state = jax.lax.cond(jnp.any(done > 0), with_reset, lambda ns: ns, nstate)
        info = dict(reset_state.info)
        info["reset_key"] = next_keys
        info["final_obs"] = nstate.obs
        info["final_return"] = ep_return
        info["final_length"] = ep_length
        info["episode_return"] = jnp.where(done > 0, 0.0, ep_return)
        info["episode_length"] = jnp.where(done > 0, 0, ep_length)
        # an env may put Python floats into its state (brax's inverted_pendulum sets
        # info["time_out"] from jnp.where(..., 1.0, 0.0)): weak types that the reset state did
        # not have would make a jitted training step compile again for its own output
        return strip_weak_types(reset_state.replace(info=info))


def episode_record(state: EnvState) -> dict:
    """What a trainer keeps of each batched step for logging: ``done`` and the finished returns."""
    return {"done": state.done, "return": state.info["final_return"], "length": state.info["final_length"]}


def episode_metrics(records: dict) -> dict:
    """Count, mean return and mean length of the episodes that ended in ``records`` (any shape)."""
    done = records["done"]
    count = jnp.sum(done)
    return {
        "episodes": count,
        "episode_return": jnp.sum(records["return"] * done) / jnp.maximum(count, 1.0),
        "episode_length": jnp.sum(records["length"] * done) / jnp.maximum(count, 1.0),
    }
