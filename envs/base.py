"""The env contract, the task/backend split and the MJX physics backend.

Every env here follows one contract (the one brax and MuJoCo Playground envs follow too):

    reset(key) -> EnvState
    step(state, action) -> EnvState

with ``obs``, ``reward``, ``done``, ``info`` (holding ``truncation``) and ``metrics`` in the
state, plus ``observation_size`` and ``action_size``. Envs are unbatched: a trainer vmaps them.

Our own tasks are split in two parts:

* a :class:`Task` says what the MJCF model is, how an episode starts, and how observation,
  reward and termination follow from the physics. It may read only ``qpos``, ``qvel``,
  ``act``, ``time``, ``ctrl`` and ``sensordata`` of the physics state, so that any physics
  backend can run it;
* a backend steps the physics: :class:`MjxEnv` here (MJX, any JAX device) or
  :class:`envs.native.NativeEnv` (MuJoCo's C engine on the host, called from inside the
  compiled program); both are :class:`TaskEnv` subclasses sharing everything but the physics.

Actions are always in ``[-1, 1]^action_size`` and are mapped linearly onto each actuator's
``ctrlrange``; rewards that cost control use the resulting ``ctrl``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import sys
from typing import Any, Dict, Tuple

import jax
import jax.numpy as jnp
import mujoco
from flax import struct


def _import_mjx():
    """``mujoco.mjx``, without the two lines it prints when its optional Warp backend is not
    installed ("Failed to import warp: ..."), which this project never uses; anything else it
    prints is passed on."""
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        from mujoco import mjx
    for line in buf.getvalue().splitlines(keepends=True):
        if not line.startswith(("Failed to import warp:", "Failed to import mujoco_warp:")):
            sys.stdout.write(line)
    return mjx


mjx = _import_mjx()


@struct.dataclass
class EnvState:
    """State of one (unbatched) env.

    Attributes:
      physics: backend physics state (an ``mjx.Data`` for the MJX backend).
      obs: observation, shape ``[observation_size]``.
      reward: reward of the last step, shape ``[]``.
      done: 1.0 when the last step ended the episode (termination or truncation), shape ``[]``.
      metrics: per-step scalars for logging (reward terms, ...).
      info: ``truncation`` (1.0 when the episode was cut by a time limit, not by the task),
        ``steps`` (steps taken in this episode), and anything a wrapper adds.
    """

    physics: Any
    obs: jax.Array
    reward: jax.Array
    done: jax.Array
    metrics: Dict[str, jax.Array] = struct.field(default_factory=dict)
    info: Dict[str, Any] = struct.field(default_factory=dict)


class Env:
    """Base class of every env: the contract, nothing more."""

    observation_size: int
    action_size: int
    episode_length: int | None = None

    def reset(self, key: jax.Array) -> EnvState:
        raise NotImplementedError

    def step(self, state: EnvState, action: jax.Array) -> EnvState:
        raise NotImplementedError

    @property
    def unwrapped(self) -> "Env":
        return self


class Wrapper(Env):
    """Forwards everything to the wrapped env."""

    def __init__(self, env: Env):
        self.env = env

    def __getattr__(self, name):
        if name == "env":  # not set yet: avoid infinite recursion while unpickling
            raise AttributeError(name)
        return getattr(self.env, name)

    @property
    def observation_size(self) -> int:  # type: ignore[override]
        return self.env.observation_size

    @property
    def action_size(self) -> int:  # type: ignore[override]
        return self.env.action_size

    @property
    def unwrapped(self) -> Env:
        return self.env.unwrapped

    def reset(self, key):
        return self.env.reset(key)

    def step(self, state, action):
        return self.env.step(state, action)


class TimeLimit(Wrapper):
    """Ends an episode after ``episode_length`` steps as a *truncation*.

    ``done`` becomes 1 and ``info['truncation']`` becomes 1 unless the task terminated on that
    same step (a termination wins: then the return really ends there).
    """

    def __init__(self, env: Env, episode_length: int):
        super().__init__(env)
        if int(episode_length) <= 0:
            raise ValueError(f"episode_length must be a positive integer, got {episode_length!r}")
        self.episode_length = int(episode_length)

    def reset(self, key):
        state = self.env.reset(key)
        info = dict(state.info)
        info["steps"] = jnp.zeros((), jnp.int32)
        info["truncation"] = jnp.zeros((), jnp.float32)
        return state.replace(info=info)

    def step(self, state, action):
        steps = state.info["steps"] + 1
        nstate = self.env.step(state, action)
        terminated = nstate.done
        hit_limit = (steps >= self.episode_length).astype(jnp.float32)
        truncation = hit_limit * (1.0 - terminated)
        info = dict(nstate.info)
        info["steps"] = steps
        info["truncation"] = truncation
        done = jnp.maximum(terminated, hit_limit)
        return nstate.replace(done=done, info=info)


@dataclasses.dataclass(frozen=True)
class Task:
    """A task definition, independent of the physics backend.

    Subclasses set ``frame_skip`` and ``episode_length`` (as dataclass fields, so they can be
    overridden through ``envs.make(name, **overrides)``) and implement the methods below.
    Methods receive ``phys``: any object with ``qpos``, ``qvel``, ``act``, ``time``, ``ctrl`` and
    ``sensordata`` attributes; they must read nothing else.
    """

    frame_skip: int = 1
    episode_length: int = 1000

    def model(self) -> mujoco.MjModel:
        raise NotImplementedError

    def initial_state(self, key: jax.Array, model: mujoco.MjModel) -> Tuple[jax.Array, jax.Array]:
        """Returns ``(qpos, qvel)`` for a new episode."""
        raise NotImplementedError

    def observation(self, phys) -> jax.Array:
        raise NotImplementedError

    def reward(self, prev, phys, dt: float) -> Tuple[jax.Array, jax.Array, Dict[str, jax.Array]]:
        """Returns ``(reward, terminated, metrics)`` of the step from ``prev`` to ``phys``.

        ``terminated`` is a float 0/1: a true end of the episode (falling over), never a time limit.
        """
        raise NotImplementedError

    def describe(self) -> str:
        return (self.__doc__ or type(self).__name__).strip()


def ctrl_from_action(model: mujoco.MjModel, action: jax.Array) -> jax.Array:
    """Maps actions in [-1, 1] linearly onto each actuator's ctrlrange (unlimited: identity)."""
    lo = jnp.asarray(model.actuator_ctrlrange[:, 0], jnp.float32)
    hi = jnp.asarray(model.actuator_ctrlrange[:, 1], jnp.float32)
    limited = jnp.asarray(model.actuator_ctrllimited.astype(bool) | (lo < hi))
    a = jnp.clip(action, -1.0, 1.0)
    scaled = lo + (a + 1.0) * 0.5 * (hi - lo)
    return jnp.where(limited, scaled, action)


class TaskEnv(Env):
    """Runs a :class:`Task` on some physics backend; subclasses step the physics.

    A subclass sets ``backend`` and implements ``_physics_reset(qpos, qvel)`` (a physics state at
    rest time 0 with ``ctrl`` = 0 and sensors evaluated) and ``_physics_step(prev, ctrl)`` (the
    state after ``frame_skip`` physics steps with ``ctrl`` held). Observation, reward and
    termination come from the task alone, identically on every backend.
    """

    backend = ""

    def __init__(self, task: Task):
        if int(task.frame_skip) <= 0:
            raise ValueError(f"frame_skip must be a positive integer, got {task.frame_skip!r}")
        self.task = task
        self.mj_model = task.model()
        self.frame_skip = int(task.frame_skip)
        self.dt = float(self.mj_model.opt.timestep) * self.frame_skip
        self.action_size = int(self.mj_model.nu)
        self._setup()
        # Observation size from one abstract evaluation: no compilation, no physics run.
        obs = jax.eval_shape(lambda k: self.reset(k).obs, jax.random.key(0))
        if len(obs.shape) != 1:
            raise ValueError(f"{type(task).__name__}.observation must return a vector, got {obs.shape}")
        self.observation_size = int(obs.shape[0])

    def _setup(self) -> None:
        """Backend-specific preparation, run before the first (abstract) reset."""

    def _physics_reset(self, qpos: jax.Array, qvel: jax.Array):
        raise NotImplementedError

    def _physics_step(self, prev, ctrl: jax.Array):
        raise NotImplementedError

    def reset(self, key):
        qpos, qvel = self.task.initial_state(key, self.mj_model)
        data = self._physics_reset(jnp.asarray(qpos, jnp.float32), jnp.asarray(qvel, jnp.float32))
        obs = self.task.observation(data)
        zero = jnp.zeros((), jnp.float32)
        _, _, metrics = self.task.reward(data, data, self.dt)
        metrics = {k: jnp.zeros_like(v, jnp.float32) for k, v in metrics.items()}
        return EnvState(physics=data, obs=obs, reward=zero, done=zero, metrics=metrics, info={})

    def step(self, state, action):
        prev = state.physics
        ctrl = ctrl_from_action(self.mj_model, action)
        data = self._physics_step(prev, ctrl)
        reward, terminated, metrics = self.task.reward(prev, data, self.dt)
        obs = self.task.observation(data)
        return state.replace(
            physics=data,
            obs=obs,
            reward=jnp.asarray(reward, jnp.float32),
            done=jnp.asarray(terminated, jnp.float32),
            metrics={k: jnp.asarray(v, jnp.float32) for k, v in metrics.items()},
        )


class MjxEnv(TaskEnv):
    """Runs a :class:`Task` on MuJoCo MJX (any JAX device, float32); ``physics`` is an ``mjx.Data``."""

    backend = "mjx"

    def _setup(self):
        # On this process's own device: mjx's default, jax.devices()[0], belongs to process 0 when
        # several processes share a run (rl_jax.distributed), and the others could not use it.
        self.sys = mjx.put_model(self.mj_model, device=jax.local_devices()[0])

    def _physics_reset(self, qpos, qvel):
        data = mjx.make_data(self.sys).replace(qpos=qpos, qvel=qvel)
        return mjx.forward(self.sys, data)

    def _physics_step(self, prev, ctrl):
        data = prev.replace(ctrl=ctrl)
        return jax.lax.fori_loop(0, self.frame_skip, lambda _, d: mjx.step(self.sys, d), data)
