"""Thin adapters that put brax and MuJoCo Playground envs behind our env contract.

    env, default_length = make_brax("ant", exclude_current_positions_from_observation=False)
    env, default_length = make_playground("CartpoleBalance", ctrl_dt=0.02)

``envs.make("brax:<name>")`` and ``envs.make("playground:<name>")`` call these and add the time
limit (:class:`envs.base.TimeLimit`), as for our own tasks.

Both libraries already follow the same contract (``reset(key) -> State``, ``step(state, action)
-> State``, a state holding obs, reward, done, metrics and info); only the name of the physics
field differs (brax: ``pipeline_state``; Playground: ``data``; ours: ``physics``). The adapters
rename it on the way in and out and cast ``reward``/``done`` to float32; nothing else changes.
In particular actions go through unchanged, not rescaled by :func:`envs.base.ctrl_from_action`:
both libraries define the meaning of an action in [-1, 1] themselves (brax's humanoid,
humanoidstandup, inverted_pendulum and pusher rescale it onto their ctrlranges, brax's other
envs have ctrlranges of [-1, 1]), and their control costs are their own. The raw env is
wrapped, without brax's or Playground's episode/auto-reset wrappers: truncation and resets
belong to our wrappers and trainers.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any, Dict, Tuple

import jax
import jax.numpy as jnp

from envs.base import Env, EnvState

BRAX_EPISODE_LENGTH = 1000
PLAYGROUND_EPISODE_LENGTH = 1000

_PLAYGROUND_MISSING = "playground:{name} needs the optional package mujoco_playground (pip install playground)"


def _f32(x):
    return jnp.asarray(x, jnp.float32)


class BraxEnv(Env):
    """A brax ``PipelineEnv`` (MJX backend) behind our contract; ``physics`` = brax's pipeline_state."""

    backend = "brax"

    def __init__(self, env, name: str):
        self.brax_env = env
        self.name = name
        # brax's own observation_size runs an un-jitted reset (about 15 s of op-by-op MJX on CPU);
        # an abstract evaluation gives the shape for free
        obs = jax.eval_shape(env.reset, jax.random.key(0)).obs
        if not hasattr(obs, "shape") or len(obs.shape) != 1:
            raise ValueError(f"brax:{name} has a structured observation ({obs}); only vectors are supported")
        self.observation_size = int(obs.shape[0])
        self.action_size = int(env.action_size)
        self.dt = float(env.dt)

    def _ours(self, s) -> EnvState:
        return EnvState(
            physics=s.pipeline_state,
            obs=s.obs,
            reward=_f32(s.reward),
            done=_f32(s.done),
            metrics=dict(s.metrics),
            info=dict(s.info),
        )

    def reset(self, key):
        return self._ours(self.brax_env.reset(key))

    def step(self, state, action):
        from brax.envs.base import State

        # fresh dicts: brax envs update state.metrics in place. A step starts undone: brax's envs
        # that never end an episode themselves (halfcheetah, reacher, pusher, swimmer,
        # humanoidstandup) return the done they are given, so the previous step's time limit
        # would mark every later step a termination (brax's own AutoResetWrapper clears it too)
        s = State(
            pipeline_state=state.physics,
            obs=state.obs,
            reward=state.reward,
            done=jnp.zeros_like(state.done),
            metrics=dict(state.metrics),
            info=dict(state.info),
        )
        return self._ours(self.brax_env.step(s, action))


def make_brax(name: str, **overrides) -> Tuple[Env, int]:
    """brax's env ``name`` on its MJX backend, ``overrides`` passed to its constructor.

    Returns ``(env, 1000)``: brax's locomotion envs use 1000-step episodes.
    """
    import brax.envs

    known = sorted(brax.envs._envs)  # brax's registry (no public accessor in brax 0.14)
    if name not in known:
        raise ValueError(f"unknown brax env {name!r}; brax provides {known}")
    if "backend" in overrides:
        raise ValueError("brax envs always run on brax's 'mjx' backend here; do not pass backend=")
    try:
        env = brax.envs.get_environment(name, backend="mjx", **overrides)
    except TypeError as e:  # an unknown keyword of the env's constructor
        raise ValueError(f"brax:{name} rejected the options {sorted(overrides)}: {e}") from e
    return BraxEnv(env, name), BRAX_EPISODE_LENGTH


class PlaygroundEnv(Env):
    """A MuJoCo Playground ``MjxEnv`` behind our contract; ``physics`` = Playground's ``data``.

    A Playground env whose observation is a dict (``{"state": ..., "privileged_state": ...}``)
    is exposed through its ``"state"`` entry; the whole dict rides along in
    ``info["playground_obs"]`` so that the env gets it back unchanged on the next step.
    """

    backend = "playground"

    def __init__(self, env, name: str):
        self.playground_env = env
        self.name = name
        size = env.observation_size
        self._obs_key = None
        if isinstance(size, Mapping):
            if "state" not in size:
                raise ValueError(
                    f"playground:{name} has a dict observation without a 'state' entry ({dict(size)})"
                )
            self._obs_key = "state"
            shape = tuple(size["state"])
            if len(shape) != 1:
                raise ValueError(f"playground:{name}: obs['state'] has shape {shape}, not a vector")
            size = shape[0]
        self.observation_size = int(size)
        self.action_size = int(env.action_size)
        self.dt = float(env.dt)

    def _ours(self, s) -> EnvState:
        info: Dict[str, Any] = dict(s.info)
        obs = s.obs
        if self._obs_key is not None:
            info["playground_obs"] = obs
            obs = obs[self._obs_key]
        return EnvState(
            physics=s.data,
            obs=obs,
            reward=_f32(s.reward),
            done=_f32(s.done),
            metrics=dict(s.metrics),
            info=info,
        )

    def reset(self, key):
        return self._ours(self.playground_env.reset(key))

    def step(self, state, action):
        from mujoco_playground import State

        info = dict(state.info)
        obs = info.pop("playground_obs") if self._obs_key is not None else state.obs
        s = State(  # a step starts undone, as for brax's envs above
            data=state.physics,
            obs=obs,
            reward=state.reward,
            done=jnp.zeros_like(state.done),
            metrics=dict(state.metrics),
            info=info,
        )
        return self._ours(self.playground_env.step(s, action))


def make_playground(name: str, **overrides) -> Tuple[Env, int]:
    """MuJoCo Playground's env ``name``; ``overrides`` update its config (dotted keys allowed).

    Returns ``(env, episode_length)`` with the episode length of the env's (overridden) config.
    Needs the optional package ``mujoco_playground``.
    """
    try:
        from mujoco_playground import registry
    except ImportError as e:
        raise ImportError(_PLAYGROUND_MISSING.format(name=name)) from e
    if name not in registry.ALL_ENVS:
        raise ValueError(f"unknown playground env {name!r}; Playground provides {sorted(registry.ALL_ENVS)}")
    config = registry.get_default_config(name)
    if overrides:
        try:
            config.update_from_flattened_dict(dict(overrides))
        except (AttributeError, KeyError) as e:
            raise ValueError(f"playground:{name} has no config option among {sorted(overrides)}: {e}") from e
    env = registry.load(name, config=config)
    # Playground's suites all set episode_length (1000); 1000 stands in should a config lack it
    length = config.get("episode_length", PLAYGROUND_EPISODE_LENGTH)
    return PlaygroundEnv(env, name), int(length)
