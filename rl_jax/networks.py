"""MLPs for policies and value functions (flax.linen), orthogonally initialised."""

from __future__ import annotations

from typing import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp

ACTIVATIONS: dict[str, Callable[[jax.Array], jax.Array]] = {
    "tanh": nn.tanh,
    "relu": nn.relu,
    "silu": nn.silu,
    "elu": nn.elu,
}


class MLP(nn.Module):
    """Hidden layers with orthogonal(sqrt 2) init, then a linear head with orthogonal(head_scale)."""

    hidden: Sequence[int]
    out: int
    activation: str = "tanh"
    head_scale: float = 1.0
    layer_norm: bool = False

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = ACTIVATIONS[self.activation]
        for width in self.hidden:
            x = nn.Dense(width, kernel_init=nn.initializers.orthogonal(jnp.sqrt(2.0)),
                         bias_init=nn.initializers.zeros)(x)
            if self.layer_norm:
                x = nn.LayerNorm()(x)
            x = act(x)
        return nn.Dense(self.out, kernel_init=nn.initializers.orthogonal(self.head_scale),
                        bias_init=nn.initializers.zeros)(x)


class GaussianPolicy(nn.Module):
    """Diagonal Gaussian with a state-independent, learned log standard deviation.

    Returns ``(loc, scale)``, each ``[..., action_size]``.
    """

    hidden: Sequence[int]
    action_size: int
    activation: str = "tanh"
    init_log_std: float = 0.0

    @nn.compact
    def __call__(self, obs: jax.Array):
        loc = MLP(self.hidden, self.action_size, self.activation, head_scale=0.01)(obs)
        log_std = self.param("log_std", nn.initializers.constant(self.init_log_std), (self.action_size,))
        scale = jnp.broadcast_to(jnp.exp(log_std), loc.shape)
        return loc, scale


class ValueNet(nn.Module):
    """State value, ``[...]``."""

    hidden: Sequence[int]
    activation: str = "tanh"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return MLP(self.hidden, 1, self.activation, head_scale=1.0)(obs)[..., 0]
