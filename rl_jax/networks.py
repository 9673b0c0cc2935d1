"""MLPs for policies and value functions (flax.linen).

Weights are initialised orthogonally (gain √2 in the hidden layers, a chosen gain in the head),
with ``kernel_init="lecun_uniform"`` as brax's networks are (LeCun-uniform in every layer, the
head included), or with ``kernel_init="torch"`` as PyTorch's ``nn.Linear`` is, which is what
SB3 trains with when its ``ortho_init`` is off: weights and biases uniform in ±1/√fan_in, so
each kernel's bound is √3 smaller than LeCun-uniform's. Biases start at zero otherwise.
"""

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
KERNEL_INITS = ("orthogonal", "lecun_uniform", "torch")


def _uniform(bound: float):
    return lambda key, shape, dtype=jnp.float32: jax.random.uniform(key, shape, dtype, -bound, bound)


class MLP(nn.Module):
    """Hidden layers, then a linear head. ``kernel_init="orthogonal"``: orthogonal(√2) hidden
    layers and an orthogonal(head_scale) head; ``"lecun_uniform"`` and ``"torch"``: the same
    rule everywhere (``head_scale`` unused)."""

    hidden: Sequence[int]
    out: int
    activation: str = "tanh"
    head_scale: float = 1.0
    layer_norm: bool = False
    kernel_init: str = "orthogonal"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        act = ACTIVATIONS[self.activation]
        for width in self.hidden:
            x = nn.Dense(width, **self._inits(x.shape[-1], jnp.sqrt(2.0)))(x)
            if self.layer_norm:
                x = nn.LayerNorm()(x)
            x = act(x)
        return nn.Dense(self.out, **self._inits(x.shape[-1], self.head_scale))(x)

    def _inits(self, fan_in: int, gain: float) -> dict:
        """A layer's kernel and bias initialisers (``gain``: the orthogonal scheme's)."""
        if self.kernel_init == "torch":
            return dict(kernel_init=_uniform(fan_in ** -0.5), bias_init=_uniform(fan_in ** -0.5))
        kernel = (nn.initializers.lecun_uniform() if self.kernel_init == "lecun_uniform"
                  else nn.initializers.orthogonal(gain))
        return dict(kernel_init=kernel, bias_init=nn.initializers.zeros)


class GaussianPolicy(nn.Module):
    """Diagonal Gaussian with a state-independent, learned log standard deviation.

    Returns ``(loc, scale)``, each ``[..., action_size]``.
    """

    hidden: Sequence[int]
    action_size: int
    activation: str = "tanh"
    init_log_std: float = 0.0
    kernel_init: str = "orthogonal"

    @nn.compact
    def __call__(self, obs: jax.Array):
        loc = MLP(self.hidden, self.action_size, self.activation, head_scale=0.01, kernel_init=self.kernel_init)(obs)
        log_std = self.param("log_std", nn.initializers.constant(self.init_log_std), (self.action_size,))
        scale = jnp.broadcast_to(jnp.exp(log_std), loc.shape)
        return loc, scale


class SoftplusGaussianPolicy(nn.Module):
    """Diagonal Gaussian with a state-dependent scale ``softplus(raw) + min_std``.

    The parameterisation of brax's PPO policy (before its tanh squash, which the PPO learner
    applies when ``policy_distribution="tanh_normal"``). Returns ``(loc, scale)``.
    """

    hidden: Sequence[int]
    action_size: int
    activation: str = "tanh"
    min_std: float = 1e-3
    kernel_init: str = "orthogonal"

    @nn.compact
    def __call__(self, obs: jax.Array):
        out = MLP(self.hidden, 2 * self.action_size, self.activation, head_scale=0.01,
                  kernel_init=self.kernel_init)(obs)
        loc, raw = jnp.split(out, 2, axis=-1)
        return loc, jax.nn.softplus(raw) + self.min_std


def ppo_policy(config, action_size: int) -> nn.Module:
    """The policy network of a PPO config: :class:`GaussianPolicy` for ``"normal"``,
    :class:`SoftplusGaussianPolicy` (squashed by the learner) for ``"tanh_normal"``."""
    if config.policy_distribution == "tanh_normal":
        return SoftplusGaussianPolicy(config.policy_hidden, action_size, config.activation,
                                      kernel_init=config.kernel_init)
    return GaussianPolicy(config.policy_hidden, action_size, config.activation, config.init_log_std,
                          kernel_init=config.kernel_init)


class ValueNet(nn.Module):
    """State value, ``[...]``."""

    hidden: Sequence[int]
    activation: str = "tanh"
    kernel_init: str = "orthogonal"

    @nn.compact
    def __call__(self, obs: jax.Array) -> jax.Array:
        return MLP(self.hidden, 1, self.activation, head_scale=1.0, kernel_init=self.kernel_init)(obs)[..., 0]


class SquashedGaussianPolicy(nn.Module):
    """Gaussian with a state-dependent scale, to be squashed by tanh (SAC's actor).

    Returns ``(loc, scale)`` of the pre-squash Gaussian, each ``[..., action_size]``; the log
    standard deviation is bounded smoothly to ``[log_std_min, log_std_max]``.
    """

    hidden: Sequence[int]
    action_size: int
    activation: str = "relu"
    log_std_min: float = -5.0
    log_std_max: float = 2.0

    @nn.compact
    def __call__(self, obs: jax.Array):
        out = MLP(self.hidden, 2 * self.action_size, self.activation, head_scale=0.01)(obs)
        loc, raw = jnp.split(out, 2, axis=-1)
        log_std = self.log_std_min + 0.5 * (self.log_std_max - self.log_std_min) * (jnp.tanh(raw) + 1.0)
        return loc, jnp.exp(log_std)


class EnsembleQ(nn.Module):
    """``num_critics`` independent Q(s, a) MLPs; returns ``[..., num_critics]``.

    The critics are separate modules rather than one ``nn.vmap``-ed MLP: on CPU a batched
    matmul over the critic axis ran about 1.6× slower, fwd + bwd, than the separate matmuls
    (``benchmarks/NOTES.md``).
    """

    hidden: Sequence[int]
    num_critics: int = 2
    activation: str = "relu"
    layer_norm: bool = False

    @nn.compact
    def __call__(self, obs: jax.Array, action: jax.Array) -> jax.Array:
        x = jnp.concatenate([obs, action], axis=-1)
        qs = [MLP(self.hidden, 1, self.activation, 1.0, self.layer_norm, name=f"q{i}")(x)[..., 0]
              for i in range(self.num_critics)]
        return jnp.stack(qs, axis=-1)
