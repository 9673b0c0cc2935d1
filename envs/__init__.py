"""Tasks registered by name.

    env = envs.make("cartpole")                       # our own task, MJX physics
    env = envs.make("hopper", episode_length=500)     # any task field can be overridden
    env = envs.make("brax:ant")                       # a brax env on its MJX backend
    env = envs.make("playground:CartpoleBalance")     # a MuJoCo Playground env (optional package)

``make`` returns an unbatched env with the time limit applied as a truncation
(:class:`envs.base.TimeLimit`). Trainers batch it and reset finished episodes themselves.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Dict

from envs.base import Env, EnvState, MjxEnv, Task, TimeLimit, Wrapper

_REGISTRY: Dict[str, Callable[..., Task]] = {}
BACKENDS = ("mjx",)


def register(name: str, task_cls: Callable[..., Task]) -> None:
    """Registers a :class:`Task` dataclass (or a factory returning one) under ``name``."""
    _REGISTRY[name] = task_cls


def names() -> list[str]:
    """Names of our own registered tasks (adapters ``brax:<name>``/``playground:<name>`` aside)."""
    return sorted(_REGISTRY)


def task_fields(name: str) -> Dict[str, object]:
    """The overridable fields of a registered task and their defaults."""
    cls = _lookup(name)
    return {f.name: f.default for f in dataclasses.fields(cls)}


def _lookup(name: str):
    if name not in _REGISTRY:
        raise ValueError(
            f"unknown env {name!r}; registered tasks are {names()}, "
            "or use 'brax:<name>' or 'playground:<name>'"
        )
    return _REGISTRY[name]


def make(name: str, backend: str = "mjx", episode_length: int | None = None, **overrides) -> Env:
    """Builds the env ``name`` with its time limit.

    Args:
      name: a registered task (see :func:`names`), ``brax:<env>`` or ``playground:<env>``.
      backend: physics backend; ``"mjx"``.
      episode_length: time limit in env steps (default: the task's own).
      **overrides: task fields to change (see :func:`task_fields`).
    """
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; allowed: {list(BACKENDS)}")
    if name.startswith("brax:"):
        from envs import adapters

        env, default_length = adapters.make_brax(name[len("brax:"):], **overrides)
    elif name.startswith("playground:"):
        from envs import adapters

        env, default_length = adapters.make_playground(name[len("playground:"):], **overrides)
    else:
        cls = _lookup(name)
        allowed = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(overrides) - allowed)
        if unknown:
            raise ValueError(
                f"unknown option(s) {unknown} for env {name!r}; allowed: {sorted(allowed)}"
            )
        task = cls(**overrides)
        env = MjxEnv(task)
        default_length = task.episode_length
    length = default_length if episode_length is None else episode_length
    if not isinstance(length, int) or isinstance(length, bool) or length <= 0:
        raise ValueError(f"episode_length must be a positive integer, got {length!r}")
    return TimeLimit(env, length)


# Our own tasks register themselves on import.
from envs import classic as _classic  # noqa: E402,F401

from envs import locomotion as _locomotion  # noqa: E402,F401

__all__ = ["Env", "EnvState", "MjxEnv", "Task", "TimeLimit", "Wrapper", "make", "names", "register", "task_fields"]
