"""A trained policy as a pure function, loaded from a run directory without the trainer.

    from rl_jax import export
    policy, params = export.load_policy("runs/ppo-cartpole-s0")
    action = policy(params, obs)            # obs [..., obs_size] -> action [..., act_size] in [-1, 1]
    action = jax.jit(policy)(params, obs)   # pure: jit, vmap and grad work as usual

``policy(params, obs)`` is the deterministic policy the run was evaluated with: observation
normalisation with the saved statistics (when the run used it), the policy network, then PPO's
Gaussian mean clipped to [-1, 1] or SAC's tanh-squashed mean. ``params`` is a plain pytree of
nested dicts (``{"params": ..., "obs_stats": {"count", "mean", "m2"}}`` for PPO,
``{"actor_params": ..., "obs_stats": ...}`` for SAC). The training CLI evaluates the run with this
same function, so evaluating a loaded policy reproduces the training-time evaluation.

What is read: ``config.json`` (algorithm, network shapes, observation/action sizes) and the
final ``policy/`` of a finished run or, with ``step`` or for a run that has not finished, the
``policy`` item of a train-state checkpoint (``checkpoints/<iteration>/``).
"""

from __future__ import annotations

import dataclasses
import json
import os
from typing import Any, Callable, Dict, Optional, Tuple

import jax
import jax.numpy as jnp
from flax import serialization

from rl_jax import checkpoint, networks, normalization

Policy = Callable[[Any, jax.Array], jax.Array]


def config_from_dict(algo: str, fields: Dict[str, Any]):
    """The static config of ``algo`` from its JSON form (lists back to tuples)."""
    from rl_jax import ppo, sac

    cls = {"ppo": ppo.PPOConfig, "sac": sac.SACConfig}[algo]
    names = {f.name for f in dataclasses.fields(cls)}
    unknown = sorted(set(fields) - names)
    if unknown:
        raise ValueError(f"{algo} config from the run has unknown field(s) {unknown}")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in fields.items()})


def policy_tree(policy_params: Any) -> Any:
    """``trainer.policy_params(state)`` as the plain nested dicts that are saved and loaded."""
    return serialization.to_state_dict(policy_params)


def _normalizer(config):
    # (a config without obs_clip, SAC's, clips at normalize's default)
    clip = {"clip": config.obs_clip} if hasattr(config, "obs_clip") else {}

    def normalize(params, obs):
        if not config.normalize_observations:
            return obs
        s = params["obs_stats"]
        return normalization.normalize(normalization.RunningStats(s["count"], s["mean"], s["m2"]), obs, **clip)

    return normalize


def make_policy(algo: str, config, action_size: int) -> Policy:
    """The pure deterministic ``policy(params, obs) -> action`` for a run of ``algo`` with ``config``."""
    normalize = _normalizer(config)
    if algo == "ppo":
        from rl_jax import ppo

        net = networks.ppo_policy(config, action_size)

        def policy(params, obs):
            loc, _ = net.apply(params["params"]["policy"], normalize(params, obs))
            return ppo.greedy_action(config, loc)

    elif algo == "sac":
        net = networks.SquashedGaussianPolicy(config.actor_hidden, action_size, config.activation)

        def policy(params, obs):
            loc, _ = net.apply(params["actor_params"], normalize(params, obs))
            return jnp.tanh(loc)

    else:
        raise ValueError(f"unknown algo {algo!r}; allowed: ['ppo', 'sac']")
    return policy


def read_run_config(run_dir: str) -> Dict[str, Any]:
    """``config.json`` of a run directory; ``ValueError`` if ``run_dir`` is not one."""
    path = os.path.join(run_dir, "config.json")
    if not os.path.isfile(path):
        raise ValueError(f"{run_dir!r} is not a run directory: it has no config.json (written by rl-jax train --out)")
    try:
        with open(path) as f:
            run = json.load(f)
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise ValueError(f"{path} cannot be read as a run's config: {e}") from None
    missing = [k for k in ("algo", "env", "env_overrides", "config", "action_size", "seed") if k not in run] \
        if isinstance(run, dict) else ["(not a JSON object)"]
    if missing:
        raise ValueError(f"{path} is not a run's config: it lacks {missing}")
    return run


def _read(where: str, fn, *args):
    """``fn(*args)``, with a damaged file reported as one ``ValueError`` naming ``where``."""
    checkpoint.quiet_aborted_reads()  # before the read: a failed one's late results can come at once
    try:
        return fn(*args)
    except Exception as e:  # orbax and tensorstore raise many types for a damaged file
        raise ValueError(f"{where} cannot be read, the policy there is damaged ({checkpoint.short_error(e)})") from None


def load_policy(run_dir: str, step: Optional[int] = None) -> Tuple[Policy, Any]:
    """``(policy, params)`` of the run in ``run_dir``; see the module docstring.

    ``step`` picks a train-state checkpoint (an iteration count under ``checkpoints/``); by
    default the final ``policy/`` is used, or the latest checkpoint of a run that did not finish.
    """
    run = read_run_config(run_dir)
    final = os.path.join(run_dir, "policy")
    if step is None and os.path.isdir(final) and os.listdir(final):
        params = _read(final, checkpoint.load_tree, final)
    else:
        ckpt_dir = checkpoint.find_checkpoint_dir(run_dir)
        if ckpt_dir is None:
            raise ValueError(f"{run_dir!r} has neither a final policy/ nor checkpoints/ to load a policy from")
        with checkpoint.RunCheckpoints(ckpt_dir, read_only=True) as ckpts:
            steps = ckpts.steps()
            if step is not None and step not in steps:
                raise ValueError(f"{run_dir!r} has no checkpoint at iteration {step}; it has {steps}")
            step = ckpts.latest_step() if step is None else step
            params = _read(os.path.join(ckpt_dir, str(step)), ckpts.policy, step)
    params = jax.tree_util.tree_map(jnp.asarray, params)
    config = config_from_dict(run["algo"], run["config"])
    return make_policy(run["algo"], config, int(run["action_size"])), params
