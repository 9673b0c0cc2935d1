"""Diagonal Gaussian policy distributions, plain and tanh-squashed (pure functions on
``loc``/``scale`` arrays).

Shapes: ``loc`` and ``scale`` are ``[..., A]``; log-probabilities, entropies and KLs sum over
the last axis and are ``[...]``.
"""

from __future__ import annotations

import jax
import jax.numpy as jnp

_LOG_2PI = jnp.log(2.0 * jnp.pi)


def sample(key: jax.Array, loc: jax.Array, scale: jax.Array) -> jax.Array:
    return loc + scale * jax.random.normal(key, loc.shape, loc.dtype)


def log_prob(x: jax.Array, loc: jax.Array, scale: jax.Array) -> jax.Array:
    z = (x - loc) / scale
    return jnp.sum(-0.5 * z**2 - jnp.log(scale) - 0.5 * _LOG_2PI, axis=-1)


def entropy(scale: jax.Array) -> jax.Array:
    return jnp.sum(0.5 + 0.5 * _LOG_2PI + jnp.log(scale), axis=-1)


def kl(loc_p: jax.Array, scale_p: jax.Array, loc_q: jax.Array, scale_q: jax.Array) -> jax.Array:
    """KL(p || q) between diagonal Gaussians, exact."""
    var_ratio = (scale_p / scale_q) ** 2
    term = ((loc_p - loc_q) / scale_q) ** 2
    return jnp.sum(0.5 * (var_ratio + term - 1.0 - jnp.log(var_ratio)), axis=-1)


def tanh_log_det(u: jax.Array) -> jax.Array:
    """``Σ log(1 - tanh(u)²)`` over the last axis, in the stable form
    ``2 (log 2 - u - softplus(-2u))``: the log-Jacobian of ``a = tanh(u)``."""
    return jnp.sum(2.0 * (jnp.log(2.0) - u - jax.nn.softplus(-2.0 * u)), axis=-1)


def tanh_entropy(key: jax.Array, loc: jax.Array, scale: jax.Array) -> jax.Array:
    """A one-sample estimate of the entropy of ``tanh(u)``, ``u ~ N(loc, scale)``:
    ``H[tanh U] = H[U] + E[log |d tanh(u)/du|]``, with ``u`` reparameterised so that the
    estimate is differentiable in ``loc`` and ``scale``."""
    return entropy(scale) + tanh_log_det(sample(key, loc, scale))


def tanh_log_prob(u: jax.Array, loc: jax.Array, scale: jax.Array) -> jax.Array:
    """log-density of ``a = tanh(u)`` for ``u ~ N(loc, scale)``, given the pre-squash ``u``.

    log π(a) = log N(u) - Σ log(1 - tanh(u)²), with the stable form
    log(1 - tanh(u)²) = 2 (log 2 - u - softplus(-2u)).
    """
    return log_prob(u, loc, scale) - tanh_log_det(u)
