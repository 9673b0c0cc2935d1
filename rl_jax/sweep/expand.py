"""A spec expanded into configurations (one per grid point × random sample), each resolved and
checked, and PPO configurations fused into shared programs where only traced values tell them apart."""

from __future__ import annotations

import dataclasses
import hashlib
import itertools
import json
from typing import Any, Dict, List, Tuple

import numpy as np

from rl_jax.config import UserError
from rl_jax.sweep.spec import SweepError, SweepSpec, _jsonable, _parse_distribution, _sample


@dataclasses.dataclass
class Configuration:
    """One point of the sweep: the values that vary, and what they resolve to."""

    config_id: str
    params: Dict[str, Any]  # the grid/random values of this configuration
    config: Any  # PPOConfig / SACConfig
    hp: Any  # PPOHyperparams / SACHyperparams with plain floats
    env_updates: Dict[str, Any]
    num_iterations: int
    # what its compiled program trains: ``config`` and ``hp`` themselves unless the sweep fused
    # this configuration's program with others' (see ``fuse``); results are reported against
    # ``config`` and ``hp``
    program_config: Any = None
    program_hp: Any = None
    fused: Tuple[str, ...] = ()  # the static fields traced in its program

    def __post_init__(self):
        if self.program_config is None:
            self.program_config = self.config
        if self.program_hp is None:
            self.program_hp = self.hp

    @property
    def static_key(self) -> str:
        """What shapes this configuration's compiled program: runs with the same key share it.
        (Hyperparameters left unset, such as PPO's ``active_epochs``, are no argument of it.)"""
        unset = sorted(k for k, v in dataclasses.asdict(self.program_hp).items() if v is None and k not in _FILLED)
        return json.dumps([dataclasses.asdict(self.program_config), self.env_updates, unset], sort_keys=True,
                          default=_jsonable)


# optional hyperparameters every run gets a value for when batched (SAC's target entropy: -|A|)
_FILLED = ("target_entropy",)


def expand(spec: SweepSpec) -> List[Configuration]:
    """Every configuration of ``spec``, resolved and validated (no compilation)."""
    from rl_jax import presets
    from rl_jax.config import apply_overrides, fit_length

    spec.validate()
    try:
        base_config, base_hp = presets.get(spec.algo, spec.preset, spec.env if spec.tuned else None)
    except ValueError as e:
        raise SweepError(str(e)) from None
    points = [dict(zip(g, values)) for g in spec.grids for values in itertools.product(*g.values())]
    if spec.random:
        rng = np.random.default_rng(spec.search_seed)
        dists = {k: _parse_distribution(k, v) for k, v in spec.random.items()}
        samples = [{k: _sample(rng, *d) for k, d in dists.items()} for _ in range(spec.num_samples)]
        points = [dict(p, **s) for p in points for s in samples]
    out, seen = [], set()
    for params in points:
        overrides = dict(spec.set, **params)
        try:
            config, hp, env_updates = apply_overrides(base_config, base_hp, overrides)
            config, num_iterations = fit_length(spec.algo, config, hp, spec.num_timesteps)
        except UserError as e:
            raise SweepError(f"configuration {params}: {e}") from None
        payload = {
            "algo": spec.algo, "env": spec.env, "preset": spec.preset, "num_timesteps": spec.num_timesteps,
            "eval_episodes": spec.eval_episodes,
            "config": _without_later_defaults(dataclasses.asdict(config)),
            "hp": _without_later_defaults(dataclasses.asdict(hp)),
            "env_updates": env_updates,
        }
        digest = hashlib.sha1(json.dumps(payload, sort_keys=True, default=_jsonable).encode()).hexdigest()[:10]
        if digest in seen:
            continue  # a repeated point (e.g. the same random choice twice) is one configuration
        seen.add(digest)
        out.append(Configuration(digest, params, config, hp, env_updates, num_iterations))
    return _fill_unset(spec.algo, out)


# Optional hyperparameters whose unset value a traced one stands for: PPO's target_kl unset (no
# check) trains as inf (a check that never stops), bit for bit.
_UNSET_AS = {"ppo": {"target_kl": float("inf")}}


def _fill_unset(algo: str, configs: List[Configuration]) -> List[Configuration]:
    """Where some configurations set such a hyperparameter and others leave it unset, the
    unset ones' programs get its stand-in, so that they share one compiled program."""
    for k, off in _UNSET_AS.get(algo, {}).items():
        if len({getattr(c.program_hp, k) is None for c in configs}) > 1:
            for c in configs:
                if getattr(c.program_hp, k) is None:
                    c.program_hp = c.program_hp.replace(**{k: off})
    return configs


# Fields added after sweeps had been written, at their defaults: left out of a configuration's
# id, so that those sweeps keep their ids and resume instead of starting again.
_LATER_DEFAULTS = {"next_action": "policy", "normalize_rewards": False, "active_epochs": None, "target_kl": None,
                   "obs_clip": 10.0, "behaviour_stats": "collected"}


def _without_later_defaults(fields: dict) -> dict:
    return {k: v for k, v in fields.items() if not (k in _LATER_DEFAULTS and v == _LATER_DEFAULTS[k])}


def fuse_enabled(spec: "SweepSpec") -> bool:
    """``fuse`` resolved: ``auto`` fuses off the CPU backend only. A fused program computes all
    its runs' epochs (the most any run has) and every objective's terms: on a GPU, whose step
    time hardly grows with the number of runs, one program instead of several saves most of
    the time; on a CPU, whose time grows with the work, it costs more than the compiles it saves."""
    import jax

    if spec.fuse == "auto":
        return jax.default_backend() != "cpu"
    return spec.fuse == "all"


def fuse(spec: "SweepSpec", configs: List[Configuration]) -> List[Configuration]:
    """Trains PPO configurations that differ only in ``objective`` and/or ``num_epochs`` in one
    compiled program (``spec.fuse``; rewritten in place, each keeping its own ``config``/``hp``):

    * objectives: ``clip``, ``kl_fixed``, ``is`` and ``clip_kl`` are all ``clip_kl`` with some
      traced values set (``rl_jax.losses.AS_CLIP_KL``: ε = ∞ turns clipping off, β = 0 the
      penalty), so the program trains ``clip_kl`` and each run carries its own ε and β.
      ``kl_adaptive`` (β changes between updates) is ``clip_kl`` with ε = ∞ and
      ``adapt_kl_beta`` = 1; the other runs of its program get ``adapt_kl_beta`` = 0;
    * ``num_epochs``: the program loops over the largest, and each run's ``active_epochs`` skips
      the epochs after its own (its result is that of its own ``num_epochs``: an epoch's random
      keys do not depend on how many epochs follow). Not with a learning-rate schedule, whose
      length counts epochs.

    A fused run trains as its own program would, up to float rounding, except metrics that
    name the program's objective (``clip_fraction`` is 0 where ε = ∞, ``kl_beta`` 0 where β = 0).
    """
    if spec.algo != "ppo" or not fuse_enabled(spec):
        return configs
    groups: Dict[str, List[Configuration]] = {}
    for c in configs:
        groups.setdefault(_fusion_key(c), []).append(c)
    for members in groups.values():
        _fuse_group(members)
    return configs


def _fusion_key(c: Configuration) -> str:
    """What configurations must share to fuse: everything but their fusable static fields."""
    from rl_jax import losses

    cfg = c.config
    fusable = []
    if cfg.objective in losses.AS_CLIP_KL:
        fusable.append("objective")
    if cfg.lr_schedule == "constant":
        fusable.append("num_epochs")
    blank = dataclasses.replace(cfg, **{k: None for k in fusable})
    return json.dumps([dataclasses.asdict(blank), c.env_updates, c.num_iterations, fusable], sort_keys=True,
                      default=_jsonable)


def _fuse_group(members: List[Configuration]) -> None:
    """Sets the program config and hyperparameters of configurations of one fusion key."""
    from rl_jax import losses

    objectives = {c.config.objective for c in members}
    epochs = {c.config.num_epochs for c in members}
    fuse_objective = len(objectives) > 1 and objectives <= set(losses.AS_CLIP_KL)
    fuse_epochs = len(epochs) > 1 and all(c.config.lr_schedule == "constant" and c.hp.active_epochs is None
                                          for c in members)  # (a run's own active_epochs: left static)
    for c in members:
        cfg, hp, fused = c.config, c.program_hp, []  # (program_hp: hp, or hp with _fill_unset's stand-ins)
        if fuse_objective:
            if "kl_adaptive" in objectives and hp.adapt_kl_beta is None:  # every run carries the flag
                hp = hp.replace(adapt_kl_beta=0.0)  # (one pytree to stack); a value the user set stays
            hp = hp.replace(**losses.AS_CLIP_KL[cfg.objective])
            cfg = dataclasses.replace(cfg, objective="clip_kl")
            fused.append("objective")
        if fuse_epochs:
            hp = hp.replace(active_epochs=float(cfg.num_epochs))
            cfg = dataclasses.replace(cfg, num_epochs=max(epochs))
            fused.append("num_epochs")
        c.program_config, c.program_hp, c.fused = cfg, hp, tuple(fused)


def classify_fields(spec: SweepSpec) -> Dict[str, List[str]]:
    """Which varied fields are static (separate programs) and which are traced (vmapped)."""
    from rl_jax import presets

    _, hp = presets.get(spec.algo, spec.preset)
    hp_names = {f.name for f in dataclasses.fields(hp)}
    varied = spec.varied
    return {"traced": [k for k in varied if k in hp_names], "static": [k for k in varied if k not in hp_names]}
