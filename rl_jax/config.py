"""From a preset and ``--set`` overrides to a checked ``(config, hyperparams, env options)``.

Shared by a single training (:mod:`rl_jax.run`) and a sweep (:mod:`rl_jax.sweep`), so both
accept the same keys, coerce values the same way and refuse the same mistakes, before
anything is compiled.
"""

from __future__ import annotations

import ast
import dataclasses
from typing import Any, Dict, List, Optional, Tuple


class UserError(ValueError):
    """A problem with what the user asked for: reported in one line, without a traceback."""


def check_int(flag: str, value: Any, low: int, high: Optional[int] = None) -> None:
    """Raises :class:`UserError` unless ``value`` is an int in ``[low, high)``."""
    ok = isinstance(value, int) and not isinstance(value, bool) and value >= low and (high is None or value < high)
    if not ok:
        allowed = f"an integer >= {low}" if high is None else f"an integer in [{low}, {high})"
        raise UserError(f"{flag} must be {allowed}, got {value!r}")


def parse_set(items: List[str]) -> Dict[str, Any]:
    """``["a=1", "b=(64,64)", "c=linear"]`` -> ``{"a": 1, "b": (64, 64), "c": "linear"}``."""
    out = {}
    for item in items:
        if "=" not in item:
            raise UserError(f"--set expects key=value, got {item!r}")
        key, raw = item.split("=", 1)
        try:
            value = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            try:
                value = float(raw)  # inf, -inf, nan
            except ValueError:
                value = raw
        out[key.strip()] = value
    return out


def _coerce(field: str, value: Any, default: Any) -> Any:
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise UserError(f"--set {field}: expected True or False, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise UserError(f"--set {field}: expected an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UserError(f"--set {field}: expected a number, got {value!r}")
        return float(value)
    if isinstance(default, tuple):
        if isinstance(value, int) and not isinstance(value, bool):
            value = (value,)
        if not isinstance(value, (tuple, list)):
            raise UserError(f"--set {field}: expected a tuple such as (64,64), got {value!r}")
        return tuple(value)
    if isinstance(default, str):
        return str(value)
    return value


def apply_overrides(config, hp, overrides: Dict[str, Any]):
    """Splits ``--set`` values between the static config, the hyperparameters and the env:
    ``(config, hp, env_updates)``; an unknown key raises :class:`UserError` naming the allowed ones."""
    cfg_fields = {f.name: f for f in dataclasses.fields(config)}
    hp_fields = {f.name: f for f in dataclasses.fields(hp)}
    cfg_updates, hp_updates, env_updates = {}, {}, {}
    for key, value in overrides.items():
        if key.startswith("env."):
            env_updates[key[4:]] = value
        elif key in cfg_fields:
            cfg_updates[key] = _coerce(key, value, getattr(config, key))
        elif key in hp_fields:
            default = getattr(hp, key)
            if default is None and value is None:  # back to the algorithm's own default
                hp_updates[key] = None
            else:
                hp_updates[key] = _coerce(key, value, 0.0 if default is None else float(default))
        else:
            allowed = sorted(cfg_fields) + sorted(hp_fields) + ["env.<task field>"]
            raise UserError(f"unknown --set key {key!r}; allowed: {', '.join(allowed)}")
    return dataclasses.replace(config, **cfg_updates), hp.replace(**hp_updates), env_updates


def validate_before_length(config) -> None:
    """``config.validate()`` before the run's length is known: a learning-rate schedule whose
    length is left at 0 counts as set (it becomes the run's number of iterations)."""
    if getattr(config, "lr_schedule", "constant") != "constant":
        config = dataclasses.replace(config, schedule_iterations=max(1, config.schedule_iterations))
    config.validate()


def iteration_words(config) -> str:
    """What one iteration's env steps are made of, for messages."""
    if hasattr(config, "rollout_length"):
        return f"num_envs × rollout_length = {config.num_envs} × {config.rollout_length}"
    return f"num_envs × steps_per_iteration = {config.num_envs} × {config.steps_per_iteration}"


def fit_length(algo: str, config, hp, num_timesteps: int) -> Tuple[Any, int]:
    """``(config, num_iterations)`` for a run of at most ``num_timesteps`` env steps: checks
    the config and hyperparameters, refuses a run shorter than one iteration or past the int32
    step counters, and sets a learning-rate schedule left at length 0 to the run's length."""
    try:
        hp.validate()
        validate_before_length(config)
        per_iteration = config.env_steps_per_iteration
        num_iterations = num_timesteps // per_iteration
        if num_iterations == 0:
            raise UserError(f"--num-timesteps {num_timesteps} is less than one iteration of {algo} "
                            f"({per_iteration} env steps: {iteration_words(config)})")
        if num_iterations * per_iteration >= 2**31:
            raise UserError(f"--num-timesteps {num_timesteps:,} is too large: env step counters are int32 "
                            f"(at most {2**31 - 1:,}); split the run and resume it")
        if getattr(config, "lr_schedule", "constant") != "constant" and config.schedule_iterations == 0:
            config = dataclasses.replace(config, schedule_iterations=num_iterations)
        config.validate()
        if algo == "ppo":
            from rl_jax import ppo

            ppo.check_active_epochs(config, hp)
    except UserError:
        raise
    except ValueError as e:
        raise UserError(str(e)) from None
    return config, num_iterations


def make_env(name: str, env_updates: Dict[str, Any], backend: str = "auto"):
    """The task ``name`` with its ``env.<field>`` overrides on ``backend``; the one place a
    training, a sweep and a saved run's replay build their env."""
    import envs

    updates = dict(env_updates)
    length = updates.pop("episode_length", None)
    try:
        return envs.make(name, backend=backend, episode_length=length, **updates)
    except ValueError as e:
        raise UserError(str(e)) from None


def env_backend(env) -> str:
    """The physics backend an env was built with (``native`` or ``mjx``), for a run's metadata."""
    return str(getattr(env.unwrapped, "backend", "mjx"))
