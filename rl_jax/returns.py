"""Generalized advantage estimation with termination and truncation kept apart."""

from __future__ import annotations

from typing import Tuple

import jax
import jax.numpy as jnp


def gae(
    r_t: jax.Array,
    v_t: jax.Array,
    v_next: jax.Array,
    termination_t: jax.Array,
    done_t: jax.Array,
    gamma: jax.Array | float,
    lam: jax.Array | float,
) -> Tuple[jax.Array, jax.Array]:
    """GAE(γ, λ) over a time-major batch; all inputs ``[T, ...]``.

    ``v_next[t]`` is V of the observation step ``t`` reached *before* any auto-reset, so a
    truncated step still bootstraps from the state it stopped in:

        δ_t = r_t + γ (1 - termination_t) V(s'_t) - V(s_t)
        A_t = δ_t + γ λ (1 - done_t) A_{t+1},      A_T = 0

    ``done_t`` (termination or truncation) cuts the recursion at an episode boundary, since
    step ``t+1`` then belongs to a new episode; only ``termination_t`` removes the bootstrap.

    Returns ``(advantages, returns)`` with ``returns = advantages + v_t`` (the λ-return).
    """
    not_term = 1.0 - termination_t
    not_done = 1.0 - done_t
    delta = r_t + gamma * not_term * v_next - v_t

    def backward(a_next, inputs):
        delta_t, not_done_t = inputs
        a_t = delta_t + gamma * lam * not_done_t * a_next
        return a_t, a_t

    _, adv = jax.lax.scan(backward, jnp.zeros_like(delta[0]), (delta, not_done), reverse=True)
    return adv, adv + v_t
