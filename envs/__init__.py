"""Tasks registered by name.

    env = envs.make("cartpole")                       # our own task; native physics on CPU, MJX elsewhere
    env = envs.make("cartpole", backend="mjx")        # MJX physics on any device
    env = envs.make("hopper", backend="native", num_threads=2)  # MuJoCo's C engine (envs/native.py)
    env = envs.make("hopper", episode_length=500)     # any task field can be overridden
    env = envs.make("brax:ant")                       # a brax env on its MJX backend
    env = envs.make("playground:CartpoleBalance")     # a MuJoCo Playground env (optional package)

``make`` returns an unbatched env with the time limit applied as a truncation
(:class:`envs.base.TimeLimit`). Trainers batch it and reset finished episodes themselves.
"""

from __future__ import annotations

import dataclasses
from typing import Callable, Dict

from envs.base import Env, EnvState, MjxEnv, Task, TaskEnv, TimeLimit, Wrapper

_REGISTRY: Dict[str, Callable[..., Task]] = {}
BACKENDS = ("auto", "mjx", "native")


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


def resolve_backend(backend: str = "auto") -> str:
    """The physics backend ``backend`` stands for: ``"auto"`` is ``"native"`` when JAX's default
    device is the CPU (MuJoCo's C engine is many times faster there) and ``"mjx"`` otherwise."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; allowed: {list(BACKENDS)}")
    if backend == "auto":
        import jax

        return "native" if jax.default_backend() == "cpu" else "mjx"
    return backend


def backend_for(name: str, backend: str = "auto") -> str:
    """The physics that steps the env ``name`` under ``backend``, as its env's ``backend``
    attribute will say: our own tasks' ``"native"`` or ``"mjx"`` (:func:`resolve_backend`);
    ``"brax"`` or ``"playground"`` for their envs, which run on their own MJX pipelines and so
    refuse ``"native"``. Those names are accepted for their own envs, as a run records them."""
    own = name.split(":")[0] if name.startswith(("brax:", "playground:")) else None
    if own is not None and backend == own:
        return own
    resolved = resolve_backend(backend)
    if own is not None:
        if backend == "native":
            raise ValueError(
                f"{name}: brax and Playground envs run on their own MJX pipelines; backend 'native' "
                f"runs our own tasks {names()}; use backend='mjx' or 'auto'"
            )
        return own
    return resolved


def describe_backend(env: Env) -> str:
    """One line naming the physics that steps ``env``, e.g. ``native (MuJoCo 3.3 C engine, 2 threads)``."""
    inner = env.unwrapped
    describe = getattr(inner, "describe", None)
    return describe() if callable(describe) else str(getattr(inner, "backend", type(inner).__name__))


def make(name: str, backend: str = "auto", episode_length: int | None = None,
         num_threads: int | None = None, **overrides) -> Env:
    """Builds the env ``name`` with its time limit.

    Args:
      name: a registered task (see :func:`names`), ``brax:<env>`` or ``playground:<env>``.
      backend: physics backend of our own tasks: ``"native"`` (MuJoCo's C engine called from
        inside the compiled program, CPU; see :mod:`envs.native`), ``"mjx"`` (any JAX device),
        or ``"auto"`` (native on CPU, MJX on an accelerator). brax and Playground envs always
        run on their own MJX pipelines (``"auto"`` or ``"mjx"``).
      episode_length: time limit in env steps (default: the task's own).
      num_threads: threads of the native backend (default: the cores available); results do
        not depend on it. Refused for ``backend="mjx"``.
      **overrides: task fields to change (see :func:`task_fields`).
    """
    if num_threads is not None and backend == "mjx":
        raise ValueError("num_threads applies to the native backend only; got backend='mjx'")
    backend = backend_for(name, backend)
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
        if backend == "native":
            from envs.native import NativeEnv

            env = NativeEnv(task, num_threads=num_threads)
        else:
            env = MjxEnv(task)
        default_length = task.episode_length
    length = default_length if episode_length is None else episode_length
    if not isinstance(length, int) or isinstance(length, bool) or length <= 0:
        raise ValueError(f"episode_length must be a positive integer, got {length!r}")
    return TimeLimit(env, length)


# Our own tasks register themselves on import.
from envs import classic as _classic  # noqa: E402,F401

from envs import locomotion as _locomotion  # noqa: E402,F401

__all__ = ["BACKENDS", "Env", "EnvState", "MjxEnv", "Task", "TaskEnv", "TimeLimit", "Wrapper", "backend_for",
           "describe_backend", "make", "names", "register", "resolve_backend", "task_fields"]
