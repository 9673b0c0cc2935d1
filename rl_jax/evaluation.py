"""Deterministic evaluation: full episodes without auto-reset, randomness apart from training."""

from __future__ import annotations

from typing import Callable, Dict

import jax
import jax.numpy as jnp
from flax import struct

from envs.base import Env


# an evaluation episode of a task without a time limit stops here
UNLIMITED_EPISODE_STEPS = 1000


def step_cap(env: Env) -> int:
    """The most steps an evaluation episode of ``env`` takes: its time limit, or
    :data:`UNLIMITED_EPISODE_STEPS` for a task that has none."""
    return env.episode_length or UNLIMITED_EPISODE_STEPS


@struct.dataclass
class _EvalCarry:
    env_state: object
    episode_return: jax.Array
    episode_length: jax.Array
    alive: jax.Array


def evaluate(
    env: Env,
    policy: Callable[[jax.Array], jax.Array],
    key: jax.Array,
    num_episodes: int,
    max_steps: int,
) -> Dict[str, jax.Array]:
    """Runs ``num_episodes`` episodes in parallel for up to ``max_steps`` steps each.

    ``policy`` maps a batch of observations ``[N, obs]`` to actions ``[N, act]`` (for example
    the mean of a Gaussian policy). An episode's return stops accumulating at its first
    ``done``. Returns ``{"return": [N], "length": [N]}``.
    """
    state = jax.vmap(env.reset)(jax.random.split(key, num_episodes))

    def step(carry: _EvalCarry, _):
        action = policy(carry.env_state.obs)
        nstate = jax.vmap(env.step)(carry.env_state, action)
        # where, not a product: a finished episode's physics may blow up, and 0 × NaN is NaN
        ret = carry.episode_return + jnp.where(carry.alive > 0, nstate.reward, 0.0)
        length = carry.episode_length + carry.alive
        alive = carry.alive * (1.0 - nstate.done)
        return _EvalCarry(nstate, ret, length, alive), None

    zeros = jnp.zeros((num_episodes,), jnp.float32)
    init = _EvalCarry(state, zeros, zeros, jnp.ones((num_episodes,), jnp.float32))
    final, _ = jax.lax.scan(step, init, None, length=max_steps)
    return {"return": final.episode_return, "length": final.episode_length}


def evaluate_policy(env: Env, policy: Callable, params, key: jax.Array, episodes: int) -> Dict[str, "np.ndarray"]:
    """Deterministic returns and lengths of ``policy(params, obs)`` as host arrays: the one
    evaluation a training's end and ``rl-jax eval`` share, so the two agree exactly."""
    import numpy as np

    ev = jax.jit(lambda p, k: evaluate(env, lambda o: policy(p, o), k, episodes, step_cap(env)))(params, key)
    return {k: np.asarray(v) for k, v in ev.items()}


def describe_returns(returns, lengths) -> Dict[str, float]:
    return {
        "eval_return_mean": float(returns.mean()),
        "eval_return_std": float(returns.std()),
        "eval_return_min": float(returns.min()),
        "eval_return_max": float(returns.max()),
        "eval_length_mean": float(lengths.mean()),
    }


def returns_line(episodes: int, d: Dict[str, float]) -> str:
    return (f"evaluation ({episodes} episodes, deterministic policy): return "
            f"{d['eval_return_mean']:.1f} ± {d['eval_return_std']:.1f} "
            f"(min {d['eval_return_min']:.1f}, max {d['eval_return_max']:.1f})")
