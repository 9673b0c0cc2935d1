"""Soft actor-critic as pure functions over pytree state, with the replay buffer on the device.

Two levels, as for PPO (:mod:`rl_jax.ppo`):

* ``make_learner(config, observation_size, action_size)`` -> :class:`Learner` with
  ``init(key, hp)``, ``act(state, obs, key)``, ``mode(state, obs)`` and
  ``update(state, batch, hp, key)``: one gradient step of the temperature, the twin critics
  and the actor on a batch of :class:`~rl_jax.replay.Experience` ``[N, ...]``, then a Polyak
  step of the target critics. A user can call it inside their own ``jit``/``lax.scan``.
* ``make_trainer(env, config)`` -> :class:`Trainer` whose ``iteration(state, hp)`` collects
  ``steps_per_iteration`` steps from ``num_envs`` envs, writes them into the replay buffer
  (part of the train state), and takes ``updates_per_iteration`` gradient steps on batches
  sampled from it; ``run(state, hp, n)`` scans ``n`` iterations.

What this SAC is, against the lecture's simpler description (one Q-function, an actor trained
with the score-function (REINFORCE-style) gradient of E[Q], no entropy term):

* the actor is a tanh-squashed Gaussian trained through the *reparameterisation trick*
  (a = tanh(μ(s) + σ(s) ε)): the gradient of min_i Q_i(s, a) flows through a, which has far
  lower variance than the score-function estimator, and the tanh keeps actions in [-1, 1]
  (its log-det-Jacobian is part of log π);
* *twin critics*: the target and the actor use min(Q_1, Q_2), which counters the
  over-estimation a single max-seeking critic accumulates (as in TD3);
* *target critics* updated by Polyak averaging (τ) make the bootstrap target move slowly;
* *maximum entropy*: rewards are augmented with −α log π, and α is learned so that the
  policy's entropy tracks a target (−|A| by default); ``learn_alpha=False`` keeps α fixed.

The next action a' in the critic target is drawn from the *current* policy at s' (not taken
from the buffer): the Q-function is learned off-policy, for the current policy, from old data.
(``SACConfig(next_action="buffer")`` takes it from the buffer instead, as an ablation.)
"""

from __future__ import annotations

import dataclasses
from typing import Any, Callable, Dict, NamedTuple, Tuple

import jax
import jax.numpy as jnp
import optax
from flax import struct

from rl_jax import distributed, distributions, losses, networks, normalization
from rl_jax.replay import Experience, ReplayBuffer, ReplayState, format_bytes
from rl_jax.utils import as_float_arrays, gated, nonfinite_flags, strip_weak_types, validate_if_concrete
from rl_jax.wrappers import PHYSICS_STATES, BatchedEnv, episode_metrics, episode_record


UPDATE_GATES = {"auto": None, "cond": False, "select": True}  # -> rl_jax.utils.gated(select=...)
WARMUP_ACTIONS = ("uniform", "policy")
NEXT_ACTIONS = ("policy", "buffer")


@dataclasses.dataclass(frozen=True)
class SACConfig:
    """Static configuration: everything that fixes array shapes or program structure."""

    num_envs: int = 1
    steps_per_iteration: int = 1
    updates_per_iteration: int = 1
    batch_size: int = 256
    buffer_capacity: int = 1_000_000
    warmup_steps: int = 5_000
    # what acts in the first warmup_steps env steps: "uniform" (uniform random actions in [-1, 1],
    # SB3's and most SAC papers' choice) or "policy" (samples of the current policy, as brax's
    # prefill does; no update runs before learning starts, so this is the initial policy)
    warmup_actions: str = "uniform"
    # the next action a' at which the target critics value s' in the critic target: "policy" (a
    # fresh sample of the current policy, SAC's choice: the Q-function of the current policy) or
    # "buffer" (the action the same env took next, as stored; a transition that ended its
    # episode keeps the policy's sample). "buffer" is an ablation (experiments/sac_components.py):
    # its critics learn the value of the behaviour that filled the buffer, a mixture of old
    # policies (the target's entropy term stays the current policy's).
    next_action: str = "policy"
    actor_hidden: Tuple[int, ...] = (256, 256)
    critic_hidden: Tuple[int, ...] = (256, 256)
    activation: str = "relu"
    num_critics: int = 2
    critic_layer_norm: bool = False
    learn_alpha: bool = True
    normalize_observations: bool = False
    # how an iteration skips its updates during warm-up: "cond" (a conditional: nothing runs),
    # "select" (the updates run and their result is discarded), "auto" (cond on a CPU, select
    # elsewhere: on a GPU the conditional around the update loop cost more than the work it
    # skipped; rl_jax.utils.gated). The same values either way, up to float rounding.
    update_gate: str = "auto"
    # the physics fields an iteration keeps current in the carried env state: "full" (all),
    # "live" (only those a later step reads: the compiler drops the rest's computation), "auto"
    # (full on a CPU or the native backend, live elsewhere). Each step computes the same
    # observations and rewards either way, up to float rounding; see rl_jax.wrappers.
    physics_state: str = "auto"

    @property
    def env_steps_per_iteration(self) -> int:
        return self.num_envs * self.steps_per_iteration

    def validate(self) -> "SACConfig":
        """Raises ``ValueError`` naming the field, the value and what is allowed."""
        for name in ("num_envs", "steps_per_iteration", "updates_per_iteration", "batch_size",
                     "buffer_capacity", "num_critics"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise ValueError(f"sac config: {name} must be a positive integer, got {v!r}")
        if not isinstance(self.warmup_steps, int) or self.warmup_steps < 0:
            raise ValueError(f"sac config: warmup_steps must be an integer >= 0, got {self.warmup_steps!r}")
        if self.next_action not in NEXT_ACTIONS:
            raise ValueError(f"sac config: next_action must be one of {list(NEXT_ACTIONS)}, got {self.next_action!r}")
        if self.next_action == "buffer" and max(self.batch_size, self.warmup_steps) <= self.num_envs:
            raise ValueError(
                f"sac config: next_action 'buffer' needs learning to start once the buffer holds more than one "
                f"env step of every env: max(batch_size, warmup_steps) = {max(self.batch_size, self.warmup_steps)} "
                f"must be > num_envs ({self.num_envs})"
            )
        if self.warmup_actions not in WARMUP_ACTIONS:
            raise ValueError(
                f"sac config: warmup_actions must be one of {list(WARMUP_ACTIONS)}, got {self.warmup_actions!r}")
        starts = max(self.batch_size, self.warmup_steps)
        if starts > self.buffer_capacity:
            raise ValueError(
                f"sac config: learning starts once the buffer holds max(batch_size, warmup_steps) = {starts} "
                f"transitions, more than buffer_capacity ({self.buffer_capacity}) can hold"
            )
        if self.buffer_capacity < self.env_steps_per_iteration:
            raise ValueError(
                f"sac config: buffer_capacity ({self.buffer_capacity}) must hold at least one iteration's "
                f"num_envs × steps_per_iteration = {self.env_steps_per_iteration} transitions"
            )
        if self.physics_state not in PHYSICS_STATES:
            raise ValueError(f"sac config: physics_state must be one of {list(PHYSICS_STATES)}, got {self.physics_state!r}")
        if self.update_gate not in UPDATE_GATES:
            raise ValueError(f"sac config: update_gate must be one of {list(UPDATE_GATES)}, got {self.update_gate!r}")
        if self.activation not in networks.ACTIVATIONS:
            raise ValueError(
                f"sac config: activation must be one of {sorted(networks.ACTIVATIONS)}, got {self.activation!r}"
            )
        for name in ("actor_hidden", "critic_hidden"):
            v = getattr(self, name)
            if not isinstance(v, tuple) or not all(isinstance(w, int) and w > 0 for w in v):
                raise ValueError(f"sac config: {name} must be a tuple of positive integers, got {v!r}")
        return self


@struct.dataclass
class SACHyperparams:
    """Traced hyperparameters (floats); any field may be batched for a vmapped sweep.

    ``target_entropy`` None means −action_size.
    """

    learning_rate: Any = 3e-4  # actor and critics
    alpha_learning_rate: Any = 3e-4
    gamma: Any = 0.99
    tau: Any = 0.005
    init_alpha: Any = 1.0  # the fixed α when learn_alpha is False
    target_entropy: Any = None
    reward_scale: Any = 1.0

    def validate(self) -> "SACHyperparams":
        import numpy as np

        def check(name, ok, allowed):
            v = getattr(self, name)
            if v is None:
                return
            v = np.asarray(v, dtype=np.float64)
            if not np.all(np.isfinite(v)) or not np.all(ok(v)):
                raise ValueError(f"sac hyperparameter {name} must be {allowed}, got {v}")

        check("learning_rate", lambda v: v > 0, "> 0")
        check("alpha_learning_rate", lambda v: v > 0, "> 0")
        check("gamma", lambda v: (v >= 0) & (v <= 1), "in [0, 1]")
        check("tau", lambda v: (v > 0) & (v <= 1), "in (0, 1]")
        check("init_alpha", lambda v: v > 0, "> 0")
        check("target_entropy", lambda v: v == v, "a finite number")
        check("reward_scale", lambda v: v > 0, "> 0")
        return self


@struct.dataclass
class LearnerState:
    actor_params: Any
    critic_params: Any
    target_critic_params: Any
    log_alpha: jax.Array
    actor_opt: Any
    critic_opt: Any
    alpha_opt: Any
    obs_stats: normalization.RunningStats
    num_updates: jax.Array


class Learner(NamedTuple):
    init: Callable[..., LearnerState]
    act: Callable[..., Tuple[jax.Array, Dict[str, jax.Array]]]
    mode: Callable[[LearnerState, jax.Array], jax.Array]
    update: Callable[..., Tuple[LearnerState, Dict[str, jax.Array]]]
    update_obs_stats: Callable[[LearnerState, jax.Array], LearnerState]
    config: SACConfig


def _resolve(hp: SACHyperparams, action_size: int) -> SACHyperparams:
    if hp.target_entropy is None:
        hp = hp.replace(target_entropy=-float(action_size))
    return as_float_arrays(hp)


def make_learner(config: SACConfig, observation_size: int, action_size: int) -> Learner:
    """The SAC learner alone: no env and no buffer inside; see the module docstring."""
    config.validate()
    actor = networks.SquashedGaussianPolicy(config.actor_hidden, action_size, config.activation)
    critic = networks.EnsembleQ(config.critic_hidden, config.num_critics, config.activation, config.critic_layer_norm)

    def normalize(state, obs):
        if not config.normalize_observations:
            return obs
        return normalization.normalize(state.obs_stats, obs)

    def opt(lr):
        return optax.adam(lr)

    def init(key: jax.Array, hp: SACHyperparams) -> LearnerState:
        hp = _resolve(hp, action_size)
        k_actor, k_critic = jax.random.split(key)
        obs = jnp.zeros((observation_size,), jnp.float32)
        act = jnp.zeros((action_size,), jnp.float32)
        actor_params = actor.init(k_actor, obs)
        critic_params = critic.init(k_critic, obs, act)
        log_alpha = jnp.log(hp.init_alpha)
        return strip_weak_types(LearnerState(
            actor_params=actor_params,
            critic_params=critic_params,
            target_critic_params=critic_params,
            log_alpha=log_alpha,
            actor_opt=opt(hp.learning_rate).init(actor_params),
            critic_opt=opt(hp.learning_rate).init(critic_params),
            alpha_opt=opt(hp.alpha_learning_rate).init(log_alpha),
            obs_stats=normalization.init(observation_size),
            num_updates=jnp.zeros((), jnp.int32),
        ))

    def sample_action(actor_params, obs_n, key):
        """Reparameterised a = tanh(u), u = μ + σ ε; returns (a, log π(a|s))."""
        loc, scale = actor.apply(actor_params, obs_n)
        u = distributions.sample(key, loc, scale)
        return jnp.tanh(u), distributions.tanh_log_prob(u, loc, scale)

    def act(state: LearnerState, obs: jax.Array, key: jax.Array):
        a, logp = sample_action(state.actor_params, normalize(state, obs), key)
        return a, {"log_prob": logp}

    def mode(state: LearnerState, obs: jax.Array) -> jax.Array:
        loc, _ = actor.apply(state.actor_params, normalize(state, obs))
        return jnp.tanh(loc)

    def update_obs_stats(state: LearnerState, obs: jax.Array) -> LearnerState:
        if not config.normalize_observations:
            return state
        return state.replace(obs_stats=normalization.update(state.obs_stats, obs))

    def critic_step(state: LearnerState, batch: Experience, obs, next_obs, hp, alpha, key, next_action):
        """The twin critics' gradient step toward targets from the target critics at a' ~ π(.|s')."""
        next_a, next_logp = sample_action(state.actor_params, next_obs, key)
        if next_action is not None:
            stored, use = next_action
            next_a = jnp.where(use[:, None], stored, next_a)
        next_q = critic.apply(state.target_critic_params, next_obs, next_a)
        target = losses.sac_critic_target(batch.reward * hp.reward_scale, batch.termination, next_q, next_logp,
                                          hp.gamma, alpha)

        def critic_loss_fn(params):
            q = critic.apply(params, obs, batch.action)
            return losses.sac_critic_loss(q, target), q

        (critic_loss, q), g = jax.value_and_grad(critic_loss_fn, has_aux=True)(state.critic_params)
        grad_norm = optax.global_norm(g)
        upd, critic_opt = opt(hp.learning_rate).update(g, state.critic_opt)
        critic_params = optax.apply_updates(state.critic_params, upd)
        metrics = {"critic_loss": critic_loss, "q_mean": jnp.mean(q), "target_mean": jnp.mean(target),
                   "critic_grad_norm": grad_norm}
        return critic_params, critic_opt, metrics

    def actor_step(state: LearnerState, critic_params, obs, hp, alpha, key):
        """The actor's step through the reparameterised action and the updated critics; also
        returns the sampled actions' log-probabilities, which the temperature's step reuses."""
        def actor_loss_fn(params):
            a, logp = sample_action(params, obs, key)
            q_pi = critic.apply(critic_params, obs, a)
            return losses.sac_actor_loss(q_pi, logp, alpha), logp

        (actor_loss, logp), g = jax.value_and_grad(actor_loss_fn, has_aux=True)(state.actor_params)
        grad_norm = optax.global_norm(g)
        upd, actor_opt = opt(hp.learning_rate).update(g, state.actor_opt)
        actor_params = optax.apply_updates(state.actor_params, upd)
        metrics = {"actor_loss": actor_loss, "entropy": -jnp.mean(logp), "actor_grad_norm": grad_norm}
        return actor_params, actor_opt, logp, metrics

    def alpha_step(state: LearnerState, logp, hp):
        """The temperature's step toward the target entropy (none with ``learn_alpha=False``)."""
        if not config.learn_alpha:
            return state.log_alpha, state.alpha_opt, jnp.zeros(())
        alpha_loss, g = jax.value_and_grad(losses.sac_alpha_loss)(state.log_alpha, logp, hp.target_entropy)
        upd, alpha_opt = opt(hp.alpha_learning_rate).update(g, state.alpha_opt)
        return optax.apply_updates(state.log_alpha, upd), alpha_opt, alpha_loss

    def update(state: LearnerState, batch: Experience, hp: SACHyperparams, key: jax.Array, next_action=None):
        """One SAC gradient step on ``batch`` (leaves ``[N, ...]``, raw observations): critics,
        then actor, then temperature, then a Polyak step of the target critics.

        ``next_action`` (``config.next_action="buffer"``): ``(actions [N, A], use [N])``, the
        stored next actions at which the target critics value s' where ``use`` is true, in place
        of the current policy's sample; the entropy term keeps the policy's own sample at s'."""
        hp = _resolve(hp, action_size)
        k_target, k_actor = jax.random.split(key)
        obs = normalize(state, batch.obs)
        next_obs = normalize(state, batch.next_obs)
        alpha = jnp.exp(state.log_alpha)  # this step's α throughout, the temperature's step after
        critic_params, critic_opt, critic_metrics = critic_step(state, batch, obs, next_obs, hp, alpha, k_target,
                                                                next_action)
        actor_params, actor_opt, logp, actor_metrics = actor_step(state, critic_params, obs, hp, alpha, k_actor)
        # the log-probabilities of the actor's sampled actions, as SB3 does: one actor pass
        # serves both losses
        log_alpha, alpha_opt, alpha_loss = alpha_step(state, logp, hp)
        target_critic_params = optax.incremental_update(critic_params, state.target_critic_params, hp.tau)
        new_state = LearnerState(actor_params, critic_params, target_critic_params, log_alpha, actor_opt,
                                 critic_opt, alpha_opt, state.obs_stats, state.num_updates + 1)
        return new_state, {**critic_metrics, **actor_metrics, "alpha_loss": alpha_loss, "alpha": jnp.exp(log_alpha)}

    return Learner(init=init, act=act, mode=mode, update=update, update_obs_stats=update_obs_stats, config=config)


# ---------------------------------------------------------------------------------------------
# Fused with an env and a replay buffer.


@struct.dataclass
class TrainState:
    learner: LearnerState
    replay: ReplayState
    env_state: Any
    key: jax.Array
    iteration: jax.Array
    env_steps: jax.Array


@struct.dataclass
class _CollectCarry:
    env_state: Any
    key: jax.Array


@struct.dataclass
class _UpdateCarry:
    learner: LearnerState
    key: jax.Array


class Trainer(NamedTuple):
    init: Callable[[jax.Array, SACHyperparams], TrainState]
    iteration: Callable[[TrainState, SACHyperparams], Tuple[TrainState, Dict[str, jax.Array]]]
    run: Callable[..., Tuple[TrainState, Dict[str, jax.Array]]]
    mode: Callable[[TrainState, jax.Array], jax.Array]
    policy_params: Callable[[TrainState], Any]
    learner: Learner
    buffer: ReplayBuffer
    env: BatchedEnv
    config: SACConfig


def make_trainer(env, config: SACConfig, check_memory: bool = True) -> Trainer:
    """SAC fused with ``env`` (unbatched, from ``envs.make``) and a device replay buffer.

    The buffer's size is known here, before anything is allocated or compiled
    (``trainer.buffer.nbytes``); with ``check_memory`` a buffer that would not fit in the
    default device's free memory raises ``ValueError`` naming the size.
    """
    config.validate()
    benv = BatchedEnv(env, config.num_envs, physics_state=config.physics_state)
    learner = make_learner(config, env.observation_size, env.action_size)
    obs_size, act_size = env.observation_size, env.action_size
    f32 = jnp.float32
    item = Experience(
        obs=jax.ShapeDtypeStruct((obs_size,), f32), action=jax.ShapeDtypeStruct((act_size,), f32),
        reward=jax.ShapeDtypeStruct((), f32), next_obs=jax.ShapeDtypeStruct((obs_size,), f32),
        termination=jax.ShapeDtypeStruct((), f32), truncation=jax.ShapeDtypeStruct((), f32),
    )
    # One lane per env where the capacity allows it, so the buffer can be sharded with the envs.
    lanes = config.num_envs if config.buffer_capacity % config.num_envs == 0 else 1
    buffer = ReplayBuffer(config.buffer_capacity, item, lanes=lanes)
    if check_memory:
        buffer.check_fits()
    learning_starts = max(config.batch_size, config.warmup_steps)

    def init(key: jax.Array, hp: SACHyperparams) -> TrainState:
        validate_if_concrete(hp)  # eager calls: refused before anything is compiled
        k_learner, k_env, k_run = jax.random.split(key, 3)
        return strip_weak_types(TrainState(
            learner=learner.init(k_learner, hp),
            replay=buffer.init(),
            env_state=benv.reset(k_env),
            key=k_run,
            iteration=jnp.zeros((), jnp.int32),
            env_steps=jnp.zeros((), jnp.int32),
        ))

    def collect_step(carry: _CollectCarry, learner_state: LearnerState, random_actions: jax.Array | None):
        key, k_act, k_rand = jax.random.split(carry.key, 3)
        action, _ = learner.act(learner_state, carry.env_state.obs, k_act)
        if random_actions is not None:  # None: warmup_actions="policy", the policy acts throughout
            uniform = jax.random.uniform(k_rand, action.shape, minval=-1.0, maxval=1.0)
            action = jnp.where(random_actions, uniform, action)
        nstate = benv.step(carry.env_state, action)
        truncation = nstate.info["truncation"]
        exp = Experience(
            obs=carry.env_state.obs, action=action, reward=nstate.reward, next_obs=nstate.info["final_obs"],
            termination=nstate.done * (1.0 - truncation), truncation=truncation,
        )
        return _CollectCarry(nstate, key), (exp, episode_record(nstate))

    def updates(learner_state: LearnerState, replay: ReplayState, hp, key):
        def one(carry: _UpdateCarry, _):
            key, k_sample, k_update = jax.random.split(carry.key, 3)
            if config.next_action == "buffer":
                batch, successor = buffer.sample_with_successor(replay, k_sample, config.batch_size, config.num_envs)
                # the same env's next transition; after an episode's end it belongs to the next episode
                ended = (batch.termination + batch.truncation) > 0
                next_action = distributed.constrain_batch((successor.action, jnp.logical_not(ended)))
            else:
                batch, next_action = buffer.sample(replay, k_sample, config.batch_size), None
            batch = distributed.constrain_batch(batch)  # on several devices: split the batch
            ls, metrics = learner.update(carry.learner, batch, hp, k_update, next_action)
            return _UpdateCarry(ls, key), metrics

        final, metrics = jax.lax.scan(one, _UpdateCarry(learner_state, key), None, length=config.updates_per_iteration)
        return final.learner, jax.tree_util.tree_map(jnp.mean, metrics)

    def iteration(state: TrainState, hp: SACHyperparams):
        key, k_collect, k_update = jax.random.split(state.key, 3)
        random_actions = state.env_steps < config.warmup_steps if config.warmup_actions == "uniform" else None
        carry, (exp, episodes) = jax.lax.scan(
            lambda c, _: collect_step(c, state.learner, random_actions),
            _CollectCarry(state.env_state, k_collect), None, length=config.steps_per_iteration,
        )
        flat = jax.tree_util.tree_map(lambda x: x.reshape((-1,) + x.shape[2:]), exp)
        replay = buffer.insert(state.replay, exp)  # [steps, envs]: each env writes its own lane
        learner_state = learner.update_obs_stats(state.learner, flat.obs)
        skip_metrics = jax.tree_util.tree_map(
            lambda s: jnp.zeros(s.shape, s.dtype),
            jax.eval_shape(lambda: updates(learner_state, replay, hp, k_update)[1]),
        )
        learner_state, metrics = gated(
            replay.size >= learning_starts,
            lambda ls: updates(ls, replay, hp, k_update),
            lambda ls: (ls, skip_metrics),
            learner_state,
            select=UPDATE_GATES[config.update_gate],
        )
        env_steps = state.env_steps + config.env_steps_per_iteration
        metrics = dict(
            metrics,
            **episode_metrics(episodes),
            reward_mean=jnp.mean(exp.reward),
            env_steps=env_steps,
            replay_size=replay.size,
        )
        ls = learner_state  # zeros in skipped updates (warm-up) count as finite
        metrics.update(nonfinite_flags(
            jnp.stack([metrics["critic_loss"], metrics["actor_loss"], metrics["alpha_loss"]]),
            jnp.stack([metrics["critic_grad_norm"], metrics["actor_grad_norm"]]),
            (ls.actor_params, ls.critic_params, ls.target_critic_params, ls.log_alpha, ls.obs_stats)))
        new_state = TrainState(learner_state, replay, carry.env_state, carry.key, state.iteration + 1, env_steps)
        return new_state, metrics

    def run(state: TrainState, hp: SACHyperparams, num_iterations: int):
        """``num_iterations`` iterations in one ``lax.scan``; metrics are stacked ``[num_iterations]``."""
        return jax.lax.scan(lambda s, _: iteration(s, hp), state, None, length=num_iterations)

    def mode(state: TrainState, obs):
        return learner.mode(state.learner, obs)

    def policy_params(state: TrainState):
        return {"actor_params": state.learner.actor_params, "obs_stats": state.learner.obs_stats}

    return Trainer(init=init, iteration=iteration, run=run, mode=mode, policy_params=policy_params,
                   learner=learner, buffer=buffer, env=benv, config=config)


def describe_buffer(buffer: ReplayBuffer) -> str:
    return (f"replay buffer: {buffer.capacity:,} transitions × {format_bytes(buffer.item_bytes)} = "
            f"{format_bytes(buffer.nbytes)}")
