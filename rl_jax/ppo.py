"""Proximal policy optimisation as pure functions over pytree state.

Two levels, each a small set of pure functions in the style of optax:

* ``make_learner(config, observation_size, action_size)`` -> :class:`Learner` with
  ``init(key, hp)``, ``act(state, obs, key)``, ``env_action(action)`` (what the env receives:
  tanh of the sample for ``policy_distribution="tanh_normal"``), ``mode(state, obs)`` and
  ``update(state, batch, hp, key)``. ``update`` takes a time-major batch of
  :class:`~rl_jax.types.Transition` from any source, computes GAE (once, or in every minibatch
  with ``recompute_advantages``), runs the epochs of
  minibatch gradient steps, and returns the new state and metrics. It can be called inside a
  user's own ``jit``/``lax.scan``.
* ``make_trainer(env, config)`` -> :class:`Trainer` with ``init(key, hp)``,
  ``iteration(state, hp)`` (rollout + GAE + epochs, one compiled function) and
  ``run(state, hp, num_iterations)`` (a ``lax.scan`` of iterations).

Shapes are fixed by the static :class:`PPOConfig` (closed over); every float is in the traced
:class:`PPOHyperparams` (an argument), so ``jax.vmap`` over seeds and hyperparameter values
gives many runs in one compiled program.

The observation normaliser's statistics are updated with a batch's observations at the start
of ``update``, before GAE and the gradient steps, so the value function and the policy are
trained on exactly the statistics they are then run with (in the next rollout, in evaluation
and in the saved policy). The behaviour policy's log-probabilities stored in the batch came
from the previous statistics; importance sampling accounts for that change like any other
difference between the behaviour and the current policy. In the first update the change can
be large where the policy's output depends on the observation from the start (LeCun-uniform
init: a KL of 2-4 nats on halfcheetah, 18-47 on humanoid). ``behaviour_stats="updated"`` takes
the behaviour policy under the updated statistics instead: the update then starts at a ratio of
1, and the correction for the statistics' move is dropped rather than made (the collected
actions count as the rebased policy's). Those actions can lie many standard deviations from the
rebased mean, where the ratio starts unclipped: a diagnosis, not a fix (benchmarks/NOTES.md).
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Dict, NamedTuple, Optional, Tuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from rl_jax import distributed, distributions, losses, networks, normalization
from rl_jax.returns import gae
from rl_jax.types import Transition
from rl_jax.utils import as_float_arrays, nonfinite_flags, strip_weak_types, validate_if_concrete
from rl_jax.wrappers import PHYSICS_STATES, BatchedEnv, episode_metrics, episode_record

LR_SCHEDULES = ("constant", "linear", "cosine")
POLICY_DISTRIBUTIONS = ("normal", "tanh_normal")
BEHAVIOUR_STATS = ("collected", "updated")


def _positive(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool) and v > 0


@dataclasses.dataclass(frozen=True)
class PPOConfig:
    """Static configuration: everything that fixes array shapes or program structure."""

    num_envs: int = 1
    rollout_length: int = 2048
    num_epochs: int = 10
    num_minibatches: int = 32
    objective: str = "clip"
    policy_hidden: Tuple[int, ...] = (64, 64)
    value_hidden: Tuple[int, ...] = (64, 64)
    activation: str = "tanh"
    kernel_init: str = "orthogonal"  # or "lecun_uniform" (brax's), "torch" (SB3 without ortho_init), see rl_jax.networks
    init_log_std: float = 0.0
    policy_distribution: str = "normal"
    normalize_observations: bool = True
    normalize_advantages: bool = True
    # divide rewards by a running estimate of the discounted return's standard deviation
    # (SB3's VecNormalize), which needs the batch's env axis to be num_envs across updates
    normalize_rewards: bool = False
    clip_value: bool = False
    lr_schedule: str = "constant"
    schedule_iterations: int = 0
    adam_eps: float = 1e-5
    # normalised observations are clipped to ±obs_clip (SB3's VecNormalize clips at 10; brax does
    # not clip: inf)
    obs_clip: float = 10.0
    # the observation statistics under which an update takes the collecting policy: "collected"
    # (those it acted with, as brax) or "updated" (with this batch folded in, so the update starts
    # at a ratio of 1: the first batch's move of the statistics is no jump of the policy that the
    # clip must undo). "updated" assumes the batch came from the learner's current parameters;
    # without normalize_observations the two are the same.
    behaviour_stats: str = "collected"
    # GAE over segments of this many steps, each bootstrapped from V at its end (brax's
    # unroll_length); 0: over the whole rollout.
    gae_segment_length: int = 0
    # Recompute V and GAE in every minibatch with the current value network, as brax's PPO does;
    # minibatches are then whole segments. False: GAE once per batch, before any gradient step.
    recompute_advantages: bool = False
    # the physics fields an iteration keeps current in the carried env state: "full" (all),
    # "live" (only those a later step reads: the compiler drops the rest's computation), "auto"
    # (full on a CPU or the native backend, live elsewhere). Each step computes the same
    # observations and rewards either way, up to float rounding; see rl_jax.wrappers.
    physics_state: str = "auto"

    @property
    def batch_size(self) -> int:
        """Env steps per iteration."""
        return self.num_envs * self.rollout_length

    @property
    def env_steps_per_iteration(self) -> int:
        return self.batch_size

    @property
    def minibatch_size(self) -> int:
        return self.batch_size // self.num_minibatches

    def validate(self) -> "PPOConfig":
        """Raises ``ValueError`` naming the field, the value and what is allowed."""
        for name in ("num_envs", "rollout_length", "num_epochs", "num_minibatches"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ValueError(f"ppo config: {name} must be a positive integer, got {v!r}")
        if self.batch_size % self.num_minibatches:
            raise ValueError(
                f"ppo config: num_minibatches ({self.num_minibatches}) must divide the batch "
                f"num_envs × rollout_length = {self.num_envs} × {self.rollout_length} = {self.batch_size}"
            )
        seg = self.gae_segment_length
        if not isinstance(seg, int) or isinstance(seg, bool) or seg < 0:
            raise ValueError(f"ppo config: gae_segment_length must be an integer >= 0 (0: the whole rollout), got {seg!r}")
        if seg and self.rollout_length % seg:
            raise ValueError(f"ppo config: gae_segment_length ({seg}) must divide rollout_length ({self.rollout_length})")
        if not _positive(self.adam_eps) or self.adam_eps == float("inf"):
            raise ValueError(f"ppo config: adam_eps must be a finite number > 0, got {self.adam_eps!r}")
        if not _positive(self.obs_clip):
            raise ValueError(f"ppo config: obs_clip must be a number > 0 (inf: no clip), got {self.obs_clip!r}")
        if self.behaviour_stats not in BEHAVIOUR_STATS:
            raise ValueError(f"ppo config: behaviour_stats must be one of {list(BEHAVIOUR_STATS)}, "
                             f"got {self.behaviour_stats!r}")
        if self.physics_state not in PHYSICS_STATES:
            raise ValueError(f"ppo config: physics_state must be one of {list(PHYSICS_STATES)}, got {self.physics_state!r}")
        for name in ("normalize_observations", "normalize_advantages", "normalize_rewards", "clip_value",
                     "recompute_advantages"):
            if not isinstance(getattr(self, name), bool):
                raise ValueError(f"ppo config: {name} must be True or False, got {getattr(self, name)!r}")
        segments = self.batch_size // (seg or self.rollout_length)
        if self.recompute_advantages and segments % self.num_minibatches:
            raise ValueError(
                f"ppo config: with recompute_advantages, minibatches are whole GAE segments, so "
                f"num_minibatches ({self.num_minibatches}) must divide the number of segments "
                f"num_envs × rollout_length / segment length = {segments}"
            )
        if self.objective not in losses.OBJECTIVES:
            raise ValueError(f"ppo config: objective must be one of {list(losses.OBJECTIVES)}, got {self.objective!r}")
        if self.activation not in networks.ACTIVATIONS:
            raise ValueError(
                f"ppo config: activation must be one of {sorted(networks.ACTIVATIONS)}, got {self.activation!r}"
            )
        if self.kernel_init not in networks.KERNEL_INITS:
            raise ValueError(f"ppo config: kernel_init must be one of {list(networks.KERNEL_INITS)}, "
                             f"got {self.kernel_init!r}")
        if self.policy_distribution not in POLICY_DISTRIBUTIONS:
            raise ValueError(f"ppo config: policy_distribution must be one of {list(POLICY_DISTRIBUTIONS)}, "
                             f"got {self.policy_distribution!r}")
        if self.lr_schedule not in LR_SCHEDULES:
            raise ValueError(f"ppo config: lr_schedule must be one of {list(LR_SCHEDULES)}, got {self.lr_schedule!r}")
        if self.lr_schedule != "constant" and self.schedule_iterations <= 0:
            raise ValueError(
                f"ppo config: lr_schedule {self.lr_schedule!r} needs schedule_iterations > 0 "
                f"(the number of iterations it anneals over), got {self.schedule_iterations!r}"
            )
        for name in ("policy_hidden", "value_hidden"):
            v = getattr(self, name)
            if not isinstance(v, tuple) or not all(isinstance(w, int) and w > 0 for w in v):
                raise ValueError(f"ppo config: {name} must be a tuple of positive integers, got {v!r}")
        return self


@struct.dataclass
class PPOHyperparams:
    """Traced hyperparameters (floats); any field may be batched for a vmapped sweep."""

    learning_rate: Any = 3e-4
    gamma: Any = 0.99
    gae_lambda: Any = 0.95
    clip_eps: Any = 0.2
    value_clip_eps: Any = 0.2
    kl_beta: Any = 1.0
    kl_target: Any = 0.01
    ent_coef: Any = 0.0
    vf_coef: Any = 0.5
    max_grad_norm: Any = 0.5
    reward_scale: Any = 1.0
    # how many of the config's num_epochs epochs an update runs (a whole number from 1 to
    # num_epochs); the later ones are skipped (lax.cond: under vmap every run computes them and
    # keeps its own result). None (the default): all of them, with no cond in the program. A
    # sweep sets it to train runs of different num_epochs in one compiled program.
    active_epochs: Any = None
    # whether β adapts after each update by the PPO paper's rule (1) or stays (0), per run. None
    # (the default): as the objective says (only kl_adaptive adapts), with no select in the
    # program. A sweep sets it to train kl_adaptive runs in one program with clip_kl ones.
    adapt_kl_beta: Any = None
    # early stopping of the update, per run: once a minibatch's KL(π_old || π) before its step
    # exceeds 1.5 × target_kl, that step and all later ones of the update are skipped (SB3's rule,
    # with the exact KL of the two policies where SB3 estimates it from samples; inf: never). None
    # (the default): no check, with no select in the program.
    target_kl: Any = None

    def validate(self) -> "PPOHyperparams":
        """Checks concrete values (scalars or arrays); raises ``ValueError`` naming the field."""
        import numpy as np

        may_be_inf = ("max_grad_norm", "clip_eps", "target_kl")

        def check(name, ok, allowed):
            v = np.asarray(getattr(self, name), dtype=np.float64)
            if not np.all(np.isfinite(v)) and name not in may_be_inf:
                raise ValueError(f"ppo hyperparameter {name} must be finite, got {v}")
            if not np.all(ok(v)):
                raise ValueError(f"ppo hyperparameter {name} must be {allowed}, got {v}")

        check("learning_rate", lambda v: v > 0, "> 0")
        check("gamma", lambda v: (v >= 0) & (v <= 1), "in [0, 1]")
        check("gae_lambda", lambda v: (v >= 0) & (v <= 1), "in [0, 1]")
        check("clip_eps", lambda v: v > 0, "> 0 (inf: no clipping)")
        if self.active_epochs is not None:
            check("active_epochs", lambda v: (v >= 1) & (v == np.round(v)), "a whole number >= 1 (or None: all epochs)")
        if self.target_kl is not None:
            check("target_kl", lambda v: v > 0, "> 0 (inf: never stop; or None: no check)")
        if self.adapt_kl_beta is not None:
            check("adapt_kl_beta", lambda v: (v == 0) | (v == 1), "0 or 1 (or None: as the objective says)")
        check("value_clip_eps", lambda v: v > 0, "> 0")
        check("kl_beta", lambda v: v >= 0, ">= 0")
        check("kl_target", lambda v: v > 0, "> 0")
        check("ent_coef", lambda v: v >= 0, ">= 0")
        check("vf_coef", lambda v: v >= 0, ">= 0")
        check("max_grad_norm", lambda v: v > 0, "> 0 (inf disables clipping)")
        check("reward_scale", lambda v: v > 0, "> 0")
        return self


def check_active_epochs(config: PPOConfig, hp: PPOHyperparams) -> None:
    """``active_epochs`` (where set and concrete) must not exceed ``config.num_epochs``."""
    import numpy as np

    v = hp.active_epochs
    if v is None or any(isinstance(x, jax.core.Tracer) for x in jax.tree_util.tree_leaves(v)):
        return
    if np.any(np.asarray(v, np.float64) > config.num_epochs):
        raise ValueError(f"ppo hyperparameter active_epochs must be at most num_epochs ({config.num_epochs}): "
                         f"the update's loop has that many epochs, got {np.asarray(v)}")
    if config.lr_schedule != "constant" and np.any(np.asarray(v, np.float64) < config.num_epochs):
        raise ValueError(f"ppo hyperparameter active_epochs must be num_epochs ({config.num_epochs}) or unset with "
                         f"lr_schedule {config.lr_schedule!r}, whose length counts every epoch; got {np.asarray(v)}")


@struct.dataclass
class LearnerState:
    params: Dict[str, Any]  # {"policy": ..., "value": ...}
    opt_state: Any
    obs_stats: normalization.RunningStats
    kl_beta: jax.Array  # current β of the KL-penalty objectives
    return_stats: Optional[normalization.ReturnStats] = None  # with config.normalize_rewards


class Learner(NamedTuple):
    init: Callable[..., LearnerState]
    act: Callable[..., Tuple[jax.Array, Dict[str, jax.Array]]]
    env_action: Callable[[jax.Array], jax.Array]
    mode: Callable[[LearnerState, jax.Array], jax.Array]
    update: Callable[..., Tuple[LearnerState, Dict[str, jax.Array]]]
    config: PPOConfig


@struct.dataclass
class _Batch:
    """Flattened learner data, leaves ``[N, ...]``; observations already normalised."""

    obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    loc: jax.Array
    scale: jax.Array
    advantages: jax.Array
    returns: jax.Array
    values: jax.Array


@struct.dataclass
class _Segments:
    """Learner data as GAE segments, leaves ``[S, L, ...]`` (``recompute_advantages``)."""

    obs: jax.Array
    next_obs: jax.Array
    action: jax.Array
    log_prob: jax.Array
    loc: jax.Array
    scale: jax.Array
    reward: jax.Array  # already scaled by reward_scale
    termination: jax.Array
    truncation: jax.Array
    done: jax.Array  # with the segment cuts
    values: jax.Array  # V before the update (for value clipping)
    truncation_bootstrap: jax.Array  # V(s'_t) before the update (used at truncated steps)


@struct.dataclass
class _SGDCarry:
    params: Any
    opt_state: Any
    stopped: Any  # with hp.target_kl, whether the update has stopped early; else None


@struct.dataclass
class _EpochCarry:
    sgd: _SGDCarry
    key: jax.Array


class _Observed(NamedTuple):
    """A batch's observations normalised under the statistics with it folded in."""

    obs: jax.Array
    next_obs: jax.Array
    stats_kl: Optional[jax.Array]  # with behaviour_stats="updated": how far the statistics moved the policy


class _Targets(NamedTuple):
    """What an update computes before its first gradient step: V, the rewards it trains on and
    their GAE, leaves ``[T, B]``."""

    values: jax.Array
    next_values: jax.Array  # V(s'_t), bootstrapped at truncated steps from their own next_obs
    reward: jax.Array  # scaled by reward_scale, normalised with normalize_rewards
    done: jax.Array  # with the segment cuts of gae_segment_length
    advantages: jax.Array
    returns: jax.Array


def _scan_epochs(epoch_step, carry0: _EpochCarry, num_epochs: int, active_epochs):
    """``num_epochs`` epochs, the metrics averaged over them; with a traced ``active_epochs``,
    the epochs from it on keep the carry as it is and are left out of the average."""
    if active_epochs is None:
        final, metrics = jax.lax.scan(epoch_step, carry0, None, length=num_epochs)
        return final, jax.tree_util.tree_map(jnp.mean, metrics)
    # an epoch's keys do not depend on how many follow, so the result is that of
    # num_epochs = active_epochs; a skipped epoch's metrics are zeros (weighted out below)
    zeros = jax.tree_util.tree_map(lambda m: jnp.zeros(m.shape, m.dtype),
                                   jax.eval_shape(epoch_step, carry0, None)[1])

    def maybe_epoch(carry, i):
        active = i < active_epochs
        new, ms = jax.lax.cond(active, lambda c: epoch_step(c, None), lambda c: (c, zeros), carry)
        return new, (ms, active)

    final, (metrics, active) = jax.lax.scan(maybe_epoch, carry0, jnp.arange(num_epochs))
    w = active.astype(jnp.float32) / jnp.maximum(jnp.sum(active), 1)  # [E]: mean over the epochs run
    return final, jax.tree_util.tree_map(lambda x: jnp.sum(jnp.mean(x.reshape(x.shape[0], -1), axis=1) * w), metrics)


def _lr_multiplier(config: PPOConfig) -> Callable[[jax.Array], jax.Array]:
    total = max(1, config.schedule_iterations * config.num_epochs * config.num_minibatches)
    if config.lr_schedule == "linear":
        return optax.linear_schedule(1.0, 0.0, total)
    if config.lr_schedule == "cosine":
        return optax.cosine_decay_schedule(1.0, total)
    return optax.constant_schedule(1.0)


def _unless(stopped, old, new):
    """``new`` where the update has not stopped, else ``old``; except the learning-rate
    schedule's count, which moves on at a skipped step: the schedule is laid out over every
    minibatch slot of the run, so that it ends where it was planned to (Adam's own count, like
    the parameters, stays)."""
    schedule = lambda x: isinstance(x, optax.ScaleByScheduleState)
    return jax.tree_util.tree_map(
        lambda o, n: n if schedule(n) else jax.tree_util.tree_map(lambda a, b: jnp.where(stopped, a, b), o, n),
        old, new, is_leaf=schedule)


def _optimizer(config: PPOConfig, hp: PPOHyperparams) -> optax.GradientTransformation:
    """Built inside the traced function so that the learning rate and clip norm are traced."""
    multiplier = _lr_multiplier(config)
    return optax.chain(
        optax.clip_by_global_norm(hp.max_grad_norm),
        optax.scale_by_adam(eps=config.adam_eps),
        optax.scale_by_learning_rate(lambda count: hp.learning_rate * multiplier(count)),
    )


def _values_and_bootstraps(value_fn, obs, next_obs, truncation):
    """``V(s_t)`` and ``V(s'_t)`` for a time-major batch, with one value pass instead of two.

    Where step ``t`` did not end an episode, ``s'_t`` is ``s_{t+1}``, so ``V(s'_t)`` is the next
    row of ``V(s)``; at a termination it is multiplied by zero in GAE. Only truncated steps need
    ``V`` of their own pre-reset observation, and those rows are evaluated separately, skipped at
    run time (``lax.cond``) in the rows without a truncation (under ``vmap`` the cond becomes a
    select and every row is evaluated: the results are the same, the saving is lost).
    """
    values_all = value_fn(jnp.concatenate([obs, next_obs[-1:]], axis=0))  # [T+1, B]
    values, following = values_all[:-1], values_all[1:]

    def bootstrap_row(row):
        v_row, next_obs_row, trunc_row = row
        truncated = trunc_row > 0
        return jax.lax.cond(
            jnp.any(truncated),
            lambda: jnp.where(truncated, value_fn(next_obs_row), v_row),
            lambda: v_row,
        )

    return values, jax.lax.map(bootstrap_row, (following, next_obs, truncation))


def segment_cuts(done: jax.Array, segment_length: int) -> jax.Array:
    """``done [T, ...]`` with the last step of every ``segment_length`` steps set too: GAE's
    λ-trace then stops there and is bootstrapped from V of the next state (``termination`` alone
    removes a bootstrap), as if each segment were a separate rollout."""
    t = done.shape[0]
    seg_end = (jnp.arange(t) % segment_length == segment_length - 1).reshape((t,) + (1,) * (done.ndim - 1))
    return jnp.maximum(done, seg_end.astype(done.dtype))


def greedy_action(config: PPOConfig, loc: jax.Array) -> jax.Array:
    """The deterministic action for the policy mean ``loc``: squashed by tanh for
    ``policy_distribution="tanh_normal"``, else clipped to [-1, 1]."""
    return jnp.tanh(loc) if config.policy_distribution == "tanh_normal" else jnp.clip(loc, -1.0, 1.0)


def make_learner(config: PPOConfig, observation_size: int, action_size: int) -> Learner:
    """The PPO learner alone: no env inside; see the module docstring."""
    config.validate()
    policy_net = networks.ppo_policy(config, action_size)
    squashed = config.policy_distribution == "tanh_normal"
    value_net = networks.ValueNet(config.value_hidden, config.activation, config.kernel_init)
    n, m = config.batch_size, config.num_minibatches

    def normalize(state: LearnerState, obs):
        if not config.normalize_observations:
            return obs
        return normalization.normalize(state.obs_stats, obs, clip=config.obs_clip)

    def init(key: jax.Array, hp: PPOHyperparams) -> LearnerState:
        hp = as_float_arrays(hp)
        k_pi, k_v = jax.random.split(key)
        dummy = jnp.zeros((observation_size,), jnp.float32)
        params = {"policy": policy_net.init(k_pi, dummy), "value": value_net.init(k_v, dummy)}
        opt_state = _optimizer(config, hp).init(params)
        state = LearnerState(
            params=params,
            opt_state=opt_state,
            obs_stats=normalization.init(observation_size),
            kl_beta=jnp.asarray(hp.kl_beta, jnp.float32),
            return_stats=normalization.init_returns(config.num_envs) if config.normalize_rewards else None,
        )
        return strip_weak_types(state)

    def act(state: LearnerState, obs: jax.Array, key: jax.Array):
        """Samples actions for raw ``obs`` of shape ``[..., obs]``; returns ``(action, extras)``.

        ``action`` is the Gaussian sample, what a :class:`~rl_jax.types.Transition` stores;
        ``extras`` holds its ``log_prob``, ``loc`` and ``scale``. Step the env with
        ``env_action(action)``: the sample itself for ``policy_distribution="normal"`` (the env
        clips it to [-1, 1]), ``tanh`` of it for ``"tanh_normal"``. The importance ratio of the
        squashed policy equals that of the Gaussian sample (the tanh Jacobian cancels), so the
        learner needs the sample, not the squashed action.
        """
        loc, scale = policy_net.apply(state.params["policy"], normalize(state, obs))
        action = distributions.sample(key, loc, scale)
        return action, {"log_prob": distributions.log_prob(action, loc, scale), "loc": loc, "scale": scale}

    def env_action(action: jax.Array) -> jax.Array:
        """What the env receives for a sample returned by :func:`act`."""
        return jnp.tanh(action) if squashed else action

    def mode(state: LearnerState, obs: jax.Array) -> jax.Array:
        """The deterministic action: the Gaussian's mean, squashed or clipped to [-1, 1]."""
        loc, _ = policy_net.apply(state.params["policy"], normalize(state, obs))
        return greedy_action(config, loc)

    def loss_from(params, mb: _Batch, values, hp: PPOHyperparams, kl_beta, key):
        """The PPO loss of flat minibatch ``mb`` given ``values = V(mb.obs)`` (differentiable)."""
        loc, scale = policy_net.apply(params["policy"], mb.obs)
        logp = distributions.log_prob(mb.action, loc, scale)
        kl = distributions.kl(mb.loc, mb.scale, loc, scale)
        adv = mb.advantages
        if config.normalize_advantages:
            adv = (adv - jnp.mean(adv)) / (jnp.std(adv) + 1e-8)
        pi_loss, metrics = losses.policy_objective(
            logp, mb.log_prob, adv, kl, config.objective, hp.clip_eps, kl_beta
        )
        v_loss = losses.value_loss(values, mb.values, mb.returns, config.clip_value, hp.value_clip_eps)
        # the squashed policy's entropy has no closed form: one reparameterised sample (as brax)
        ent = jnp.mean(distributions.tanh_entropy(key, loc, scale) if squashed else distributions.entropy(scale))
        total = pi_loss + hp.vf_coef * v_loss - hp.ent_coef * ent
        metrics = dict(metrics, value_loss=v_loss, entropy=ent, loss=total)
        return total, metrics

    def loss_fn(params, mb: _Batch, hp: PPOHyperparams, kl_beta, key):
        return loss_from(params, mb, value_net.apply(params["value"], mb.obs), hp, kl_beta, key)

    def segment_loss_fn(params, mb: _Segments, hp: PPOHyperparams, kl_beta, key):
        """``recompute_advantages``: GAE of whole segments ``[S, L]`` from the current V."""
        S, L = mb.reward.shape
        flat = lambda x: x.reshape((S * L,) + x.shape[2:])  # segment-major rows, as the shards lie
        values = value_net.apply(params["value"], flat(mb.obs)).reshape(S, L)
        # GAE's inputs are constants. V of each segment's last next_obs is a forward pass with
        # frozen parameters (so the value loss's backward covers only the L rows it trains); at
        # truncated steps V(s'_t) is the one computed before the update: evaluating it afresh in
        # every minibatch cost a forward pass over every row holding a truncation, i.e. nearly
        # all rows once episodes reach the time limit
        last = value_net.apply(jax.lax.stop_gradient(params["value"]), mb.next_obs[:, -1])
        following = jnp.concatenate([jax.lax.stop_gradient(values[:, 1:]), last[:, None]], axis=1)
        next_values = jnp.where(mb.truncation > 0, mb.truncation_bootstrap, following)
        tm = lambda x: jnp.swapaxes(x, 0, 1)  # GAE runs along time: [L, S]
        advantages, returns = gae(tm(mb.reward), tm(jax.lax.stop_gradient(values)), tm(next_values),
                                  tm(mb.termination), tm(mb.done), hp.gamma, hp.gae_lambda)
        fb = _Batch(flat(mb.obs), flat(mb.action), flat(mb.log_prob), flat(mb.loc), flat(mb.scale),
                    flat(tm(advantages)), flat(tm(returns)), flat(mb.values))
        return loss_from(params, fb, flat(values), hp, kl_beta, key)

    def observe(state: LearnerState, batch: Transition):
        """Folds the batch into the observation statistics and normalises its observations under
        them; with ``behaviour_stats="updated"`` also rebases the batch's behaviour policy onto
        them (and measures how far the statistics moved it)."""
        if config.normalize_observations:
            state = state.replace(obs_stats=normalization.update(state.obs_stats, batch.obs))
        obs = normalize(state, batch.obs)
        next_obs = normalize(state, batch.next_obs)
        stats_kl = None
        if config.behaviour_stats == "updated" and config.normalize_observations:
            loc, scale = policy_net.apply(state.params["policy"], obs)
            stats_kl = jnp.mean(distributions.kl(batch.loc, batch.scale, loc, scale))  # what the statistics moved
            batch = batch.replace(log_prob=distributions.log_prob(batch.action, loc, scale), loc=loc, scale=scale)
        return state, batch, _Observed(obs, next_obs, stats_kl)

    def targets(state: LearnerState, batch: Transition, seen: _Observed, hp: PPOHyperparams):
        """V before the update, the scaled (and normalised) rewards and their GAE; with
        ``normalize_rewards`` the state comes back with the batch folded into the return statistics."""
        t, b = batch.reward.shape
        values, next_values = _values_and_bootstraps(
            lambda o: value_net.apply(state.params["value"], o), seen.obs, seen.next_obs, batch.truncation
        )
        reward = batch.reward * hp.reward_scale
        if config.normalize_rewards:
            if b != config.num_envs:
                raise ValueError(f"normalize_rewards: the batch has {b} envs, config.num_envs is {config.num_envs} "
                                 f"(each env's discounted return is carried from one batch to the next)")
            state = state.replace(return_stats=normalization.update_returns(state.return_stats, reward, batch.done,
                                                                            hp.gamma))
            reward = normalization.scale_rewards(state.return_stats, reward)
        L = config.gae_segment_length or t  # a batch may be longer than one rollout
        if t % L:
            raise ValueError(f"batch has {t} time steps, not a multiple of gae_segment_length ({L})")
        done = segment_cuts(batch.done, L) if config.gae_segment_length else batch.done
        advantages, returns = gae(reward, values, next_values, batch.termination, done, hp.gamma, hp.gae_lambda)
        return state, _Targets(values, next_values, reward, done, advantages, returns)

    def learner_data(batch: Transition, seen: _Observed, tg: _Targets):
        """The rows the minibatches are drawn from, how many, and the loss they train: flat
        transitions, or with ``recompute_advantages`` whole GAE segments ``[S, L, ...]``."""
        t, b = batch.reward.shape
        if not config.recompute_advantages:
            data = jax.tree_util.tree_map(
                lambda x: x.reshape((n,) + x.shape[2:]),
                _Batch(seen.obs, batch.action, batch.log_prob, batch.loc, batch.scale, tg.advantages, tg.returns,
                       tg.values),
            )
            return data, n, loss_fn
        L = config.gae_segment_length or t  # as targets cut GAE
        if (t // L * b) % m:
            raise ValueError(f"recompute_advantages: num_minibatches ({m}) must divide the batch's "
                             f"{t // L * b} segments of {L} steps")

        def to_segments(x):  # [T, B, ...] -> [T/L × B, L, ...]: each row one env's L steps
            x = x.reshape((t // L, L, b) + x.shape[2:])
            return jnp.swapaxes(x, 1, 2).reshape((t // L * b, L) + x.shape[3:])

        data = jax.tree_util.tree_map(to_segments, _Segments(
            seen.obs, seen.next_obs, batch.action, batch.log_prob, batch.loc, batch.scale, tg.reward,
            batch.termination, batch.truncation, tg.done, tg.values, tg.next_values))
        return data, t // L * b, segment_loss_fn

    def epochs(state: LearnerState, data, rows: int, grad_fn, hp: PPOHyperparams, key: jax.Array):
        """``num_epochs`` passes of ``num_minibatches`` shuffled minibatches of ``data``: the
        final parameters and optimiser state, and the minibatches' metrics averaged."""
        optimizer = _optimizer(config, hp)

        def minibatch_step(carry: _SGDCarry, inputs):
            mb, k_ent = inputs
            grads, metrics = jax.grad(grad_fn, has_aux=True)(carry.params, mb, hp, state.kl_beta, k_ent)
            updates, opt_state = optimizer.update(grads, carry.opt_state, carry.params)
            params = optax.apply_updates(carry.params, updates)
            metrics["grad_norm"] = optax.global_norm(grads)
            stopped = carry.stopped
            if hp.target_kl is not None:
                # the minibatch's KL is that of the parameters before this step, as SB3 checks it
                stopped = stopped | (metrics["kl"] > 1.5 * hp.target_kl)
                params, opt_state = _unless(stopped, (carry.params, carry.opt_state), (params, opt_state))
                metrics["steps_taken"] = 1.0 - stopped.astype(jnp.float32)
            return _SGDCarry(params, opt_state, stopped), metrics

        def epoch_step(carry: _EpochCarry, _):
            key, k_perm = jax.random.split(carry.key)
            # entropy-sample keys only where they are used: the Gaussian's results stay as they were
            k_ent = jax.random.split(jax.random.fold_in(k_perm, 1), m) if squashed else jnp.zeros((m,))
            perm = jax.random.permutation(k_perm, rows)
            shuffled = jax.tree_util.tree_map(lambda x: x[perm].reshape((m, rows // m) + x.shape[1:]), data)
            shuffled = distributed.constrain_batch(shuffled, axis=1)  # on several devices: split each minibatch
            sgd, metrics = jax.lax.scan(minibatch_step, carry.sgd, (shuffled, k_ent))
            return _EpochCarry(sgd, key), metrics

        stopped0 = None if hp.target_kl is None else jnp.zeros((), bool)
        carry0 = _EpochCarry(_SGDCarry(state.params, state.opt_state, stopped0), key)
        final, metrics = _scan_epochs(epoch_step, carry0, config.num_epochs, hp.active_epochs)
        return final.sgd, metrics

    def finish(state: LearnerState, batch: Transition, seen: _Observed, tg: _Targets, sgd: _SGDCarry, metrics,
               hp: PPOHyperparams):
        """The new state (parameters, optimiser state, β of the KL penalty) and the update's metrics."""
        # KL between the policy before and after this update, over the whole batch.
        new_loc, new_scale = policy_net.apply(sgd.params["policy"], seen.obs)
        policy_kl = jnp.mean(distributions.kl(batch.loc, batch.scale, new_loc, new_scale))
        kl_beta = state.kl_beta
        if hp.adapt_kl_beta is not None:  # per run (a fused sweep's kl_adaptive runs among others)
            kl_beta = jnp.where(hp.adapt_kl_beta > 0, losses.adapt_kl_beta(kl_beta, policy_kl, hp.kl_target), kl_beta)
        elif config.objective == "kl_adaptive":
            kl_beta = losses.adapt_kl_beta(kl_beta, policy_kl, hp.kl_target)
        residual_var = jnp.var(tg.returns - tg.values)
        metrics.update(
            policy_kl=policy_kl,
            kl_beta=kl_beta,
            advantage_mean=jnp.mean(tg.advantages),
            advantage_std=jnp.std(tg.advantages),
            explained_variance=1.0 - residual_var / (jnp.var(tg.returns) + 1e-8),
            value_mean=jnp.mean(tg.values),
        )
        if config.normalize_rewards:
            metrics["return_std"] = state.return_stats.stats.std[0]
        if seen.stats_kl is not None:
            metrics["stats_kl"] = seen.stats_kl
        return state.replace(params=sgd.params, opt_state=sgd.opt_state, kl_beta=kl_beta), metrics

    def update(state: LearnerState, batch: Transition, hp: PPOHyperparams, key: jax.Array):
        """One PPO update on a time-major batch ``[T, B, ...]`` with ``T × B == batch_size``.

        GAE is computed once from the value function before any gradient step; then
        ``num_epochs`` passes of ``num_minibatches`` shuffled minibatches each. With
        ``config.gae_segment_length`` the λ-trace is cut every that many steps and bootstrapped
        from V there; with ``config.recompute_advantages`` the minibatches are whole segments and
        V and GAE are recomputed in each from the current value network (brax's scheme; the
        batch-level GAE above then only feeds the metrics), except V(s'_t) at truncated steps,
        which keeps its value from before the update.

        The batch must be contiguous in time per env: row ``t + 1`` follows row ``t`` unless
        step ``t`` ended the episode (``termination`` or ``truncation`` set), as a rollout gives
        it. ``V(s'_t)`` is then read from the value of row ``t + 1``; only truncated steps are
        bootstrapped from their own ``next_obs``. An env whose time limit is not flagged as a
        truncation would be bootstrapped from the next episode's first state.
        """
        hp = as_float_arrays(hp)
        t, b = batch.reward.shape
        if t * b != n:
            raise ValueError(f"batch has {t}×{b} = {t * b} transitions, config.batch_size is {n}")
        state, batch, seen = observe(state, batch)
        state, tg = targets(state, batch, seen, hp)
        data, rows, grad_fn = learner_data(batch, seen, tg)
        sgd, metrics = epochs(state, data, rows, grad_fn, hp, key)
        return finish(state, batch, seen, tg, sgd, metrics, hp)

    return Learner(init=init, act=act, env_action=env_action, mode=mode, update=update, config=config)


# ---------------------------------------------------------------------------------------------
# Fused with an env: one compiled iteration = rollout + GAE + epochs.


@struct.dataclass
class TrainState:
    learner: LearnerState
    env_state: Any
    key: jax.Array
    iteration: jax.Array
    env_steps: jax.Array


@struct.dataclass
class _RolloutCarry:
    env_state: Any
    key: jax.Array


class Trainer(NamedTuple):
    init: Callable[[jax.Array, PPOHyperparams], TrainState]
    rollout: Callable[[TrainState, jax.Array], Any]
    iteration: Callable[[TrainState, PPOHyperparams], Tuple[TrainState, Dict[str, jax.Array]]]
    run: Callable[..., Tuple[TrainState, Dict[str, jax.Array]]]
    mode: Callable[[TrainState, jax.Array], jax.Array]
    policy_params: Callable[[TrainState], Any]
    learner: Learner
    env: BatchedEnv
    config: PPOConfig


def make_trainer(env, config: PPOConfig) -> Trainer:
    """PPO fused with ``env`` (an unbatched env from ``envs.make``), batched to ``config.num_envs``."""
    config.validate()
    benv = BatchedEnv(env, config.num_envs, physics_state=config.physics_state)
    learner = make_learner(config, env.observation_size, env.action_size)

    def init(key: jax.Array, hp: PPOHyperparams) -> TrainState:
        validate_if_concrete(hp)  # eager calls: refused before anything is compiled
        check_active_epochs(config, hp)
        k_learner, k_env, k_run = jax.random.split(key, 3)
        state = TrainState(
            learner=learner.init(k_learner, hp),
            env_state=benv.reset(k_env),
            key=k_run,
            iteration=jnp.zeros((), jnp.int32),
            env_steps=jnp.zeros((), jnp.int32),
        )
        return strip_weak_types(state)

    def rollout_step(carry: _RolloutCarry, learner_state: LearnerState):
        key, k_act = jax.random.split(carry.key)
        action, extras = learner.act(learner_state, carry.env_state.obs, k_act)
        nstate = benv.step(carry.env_state, learner.env_action(action))
        truncation = nstate.info["truncation"]
        transition = Transition(
            obs=carry.env_state.obs,
            action=action,
            reward=nstate.reward,
            next_obs=nstate.info["final_obs"],
            termination=nstate.done * (1.0 - truncation),
            truncation=truncation,
            log_prob=extras["log_prob"],
            loc=extras["loc"],
            scale=extras["scale"],
        )
        return _RolloutCarry(nstate, key), (transition, episode_record(nstate))

    def rollout(state: TrainState, key: jax.Array):
        """``rollout_length`` steps of every env from ``state.env_state`` with the policy of
        ``state.learner``: ``(final carry (env_state, key), (batch [T, B], episode records))``."""
        return jax.lax.scan(lambda c, _: rollout_step(c, state.learner), _RolloutCarry(state.env_state, key),
                            None, length=config.rollout_length)

    def iteration(state: TrainState, hp: PPOHyperparams):
        key, k_update = jax.random.split(state.key)
        carry, (batch, episodes) = rollout(state, key)
        learner_state, metrics = learner.update(state.learner, batch, hp, k_update)
        metrics.update(episode_metrics(episodes))
        metrics["reward_mean"] = jnp.mean(batch.reward)
        metrics.update(nonfinite_flags(metrics["loss"], metrics["grad_norm"],
                                       (learner_state.params, learner_state.obs_stats, learner_state.return_stats)))
        env_steps = state.env_steps + config.batch_size
        metrics["env_steps"] = env_steps
        new_state = TrainState(learner_state, carry.env_state, carry.key, state.iteration + 1, env_steps)
        return new_state, metrics

    def run(state: TrainState, hp: PPOHyperparams, num_iterations: int):
        """``num_iterations`` iterations in one ``lax.scan``; metrics are stacked ``[num_iterations]``."""
        return jax.lax.scan(lambda s, _: iteration(s, hp), state, None, length=num_iterations)

    def mode(state: TrainState, obs):
        """Deterministic action of the current policy for raw observations ``[..., obs]``."""
        return learner.mode(state.learner, obs)

    def policy_params(state: TrainState):
        """What the deployed policy needs: its network parameters and normaliser statistics."""
        return {"params": state.learner.params, "obs_stats": state.learner.obs_stats}

    return Trainer(init=init, rollout=rollout, iteration=iteration, run=run, mode=mode, policy_params=policy_params,
                   learner=learner, env=benv, config=config)
