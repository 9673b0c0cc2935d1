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

``BatchedEnv(env, num_envs, physics_state="live")`` keeps current only the fields of the physics
state that a later step reads (the trainers' ``physics_state`` config: ``"auto"`` is ``"live"``
off the CPU, ``"full"`` on it). A physics engine's state holds many results that
the next step recomputes from scratch instead of reading (MJX's ``Data``: contacts, constraint
Jacobians, body velocities, mass matrix...). When a trainer carries the whole state through a
compiled loop and returns it, the compiler must compute every one of them on every step; a
``live`` step passes those fields through unchanged from the state it stepped from, so their
computation is dead code and the compiler drops it. Which fields are read is found once per
state shape by dead-code elimination on the traced step (a fixed point: a field is live if a
live output of the step, or the observation, reward, done or info, depends on it). The live
fields, observation, reward, done and info of each step are those of the full step (equal up to
float rounding, as the compiler may fuse the smaller program differently, so over a long run
trajectories may drift apart as after any recompilation); the others keep the values they had
in the state the loop started from (``BatchedEnv.reset``, or a restored checkpoint): an
episode's auto-reset does not refresh them. On a GPU the smaller program is the faster one
(PPO's rollout of thousands of MJX envs loses about a quarter of its time); on a CPU it can be
slower, the compiler recomputing inside fusions values that the full program stored once
(``benchmarks/NOTES.md`` has the measurements), hence ``"auto"`` (also full for the native
backend, whose host callback returns every field at once). Where the analysis cannot run (a jax without its dead-code pass), the step is the full
one, with a warning.
"""

from __future__ import annotations

import warnings

import jax
import jax.numpy as jnp

from envs.base import Env, EnvState
from rl_jax.utils import strip_weak_types


PHYSICS_STATES = ("full", "live", "auto")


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
    return distributed.per_device(fn, mesh)


def _select(mask: jax.Array, on_true, on_false):
    """Per-env ``where`` over matching pytrees whose leaves have a leading env axis."""

    def sel(a, b):
        m = mask.reshape(mask.shape + (1,) * (a.ndim - 1)).astype(bool)
        return jnp.where(m, a, b)

    return jax.tree_util.tree_map(sel, on_true, on_false)


class BatchedEnv:
    """``num_envs`` copies of ``env`` stepped together; see the module docstring."""

    def __init__(self, env: Env, num_envs: int, physics_state: str = "full"):
        if int(num_envs) <= 0:
            raise ValueError(f"num_envs must be a positive integer, got {num_envs!r}")
        if physics_state not in PHYSICS_STATES:
            raise ValueError(f"physics_state must be one of {list(PHYSICS_STATES)}, got {physics_state!r}")
        self.env = env
        self.num_envs = int(num_envs)
        self.physics_state = physics_state
        self._live = {}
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
        """``action`` is ``[num_envs, action_size]``; with ``physics_state="live"`` the physics
        fields no later step reads are passed through from ``state`` (module docstring)."""
        nstate = self._full_step(state, action)
        if not self.live:
            return nstate
        live = self.live_physics(state, action)
        if live is None:
            return nstate
        old, treedef = jax.tree_util.tree_flatten(state.physics)
        new = jax.tree_util.tree_leaves(nstate.physics)
        return nstate.replace(physics=jax.tree_util.tree_unflatten(
            treedef, [n if keep else o for n, o, keep in zip(new, old, live)]))

    @property
    def live(self) -> bool:
        """Whether steps keep only the live physics fields current (``"auto"``: off the CPU)."""
        if self.physics_state == "auto":
            # the native backend's callback returns every field at once: nothing for XLA to drop
            native = getattr(getattr(self.env, "unwrapped", self.env), "backend", None) == "native"
            return jax.default_backend() != "cpu" and not native
        return self.physics_state == "live"

    def live_physics(self, state: EnvState, action: jax.Array) -> list[bool] | None:
        """Per leaf of ``state.physics`` (flattened order): whether a later step reads it; ``None``
        where that cannot be found (then every field is kept current)."""
        spec = jax.tree_util.tree_map(lambda x: jax.ShapeDtypeStruct(jnp.shape(x), jnp.result_type(x)), (state, action))
        key = (jax.tree_util.tree_structure(spec), tuple((x.shape, x.dtype) for x in jax.tree_util.tree_leaves(spec)))
        if key not in self._live:
            live, why = _live_physics(self._full_step, *spec)
            if live is None and why:
                warnings.warn(f"BatchedEnv(physics_state={self.physics_state!r}): the live physics fields could not be "
                              f"found ({why}); every field is kept current (the full step)", RuntimeWarning, stacklevel=2)
            self._live[key] = live
        return self._live[key]

    def _full_step(self, state: EnvState, action: jax.Array) -> EnvState:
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


def _used_inputs(jaxpr, used_outputs: list[bool]) -> list[bool]:
    """Which of ``jaxpr``'s inputs the outputs flagged in ``used_outputs`` depend on (jax's own
    dead-code pass, a private API: any failure makes the step the full one)."""
    from jax._src.interpreters import partial_eval as pe

    return pe.dce_jaxpr(jaxpr, used_outputs)[1]


def _live_physics(step, state, action) -> tuple[list[bool] | None, str]:
    """The fixed point of dead-code elimination over ``step``'s traced program: which leaves of
    ``state.physics`` the step's non-physics outputs and its live physics outputs depend on.
    Returns ``(mask, "")``, or ``(None, why)`` where it cannot be found (``why`` empty when the
    step's output state is unlike its input, so nothing could be passed through anyway)."""
    try:
        closed, out = jax.make_jaxpr(step, return_shape=True)(state, action)
    except Exception as e:  # noqa: BLE001 - no analysis: the full step
        return None, f"{type(e).__name__}: {e}"
    flat_in = jax.tree_util.tree_leaves(state)
    if jax.tree_util.tree_structure(out) != jax.tree_util.tree_structure(state) or any(
            (a.shape, a.dtype) != (b.shape, b.dtype) for a, b in zip(jax.tree_util.tree_leaves(out), flat_in)):
        return None, ""  # an output state unlike the input: nothing can be passed through
    # the physics leaves' position among the flattened state's leaves (every other leaf is a
    # ShapeDtypeStruct, never True)
    is_phys = [m is True for m in jax.tree_util.tree_leaves(
        state.replace(physics=jax.tree_util.tree_map(lambda _: True, state.physics)), is_leaf=lambda x: x is True)]
    n_in = len(flat_in) + len(jax.tree_util.tree_leaves(action))
    if (sum(is_phys) != len(jax.tree_util.tree_leaves(state.physics)) or len(is_phys) != len(flat_in)
            or len(closed.jaxpr.invars) != n_in or len(closed.jaxpr.outvars) != len(flat_in)):
        return None, "the traced step's inputs and outputs do not line up with the state's leaves"
    live = [not p for p in is_phys]  # output i is the state's leaf i
    try:
        while True:
            used = _used_inputs(closed.jaxpr, live)
            if len(used) != n_in:
                return None, f"dce_jaxpr returned {len(used)} input flags for {n_in} inputs"
            grown = [keep or u for keep, u in zip(live, used[:len(flat_in)])]
            if grown == live:
                break
            live = grown
    except Exception as e:  # noqa: BLE001
        return None, f"{type(e).__name__}: {e}"
    return [keep for keep, p in zip(live, is_phys) if p], ""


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
