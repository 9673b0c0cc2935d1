"""Sweeps: many training runs of one algorithm on one task, in as few compiled programs as possible.

A :class:`SweepSpec` names an algorithm, a task, a preset, base overrides, a grid and/or a random
search over fields, a number of timesteps and a list of seeds. ``run_sweep(spec, out)``:

1. expands the spec into *configurations* (one per grid point × random sample) and *runs*
   (configuration × seed), and checks every value before anything is compiled;
2. groups the runs by their **static** values (fields of the algorithm's config, such as
   ``num_epochs`` or ``objective``, and task fields ``env.<name>``): those change array shapes or
   program structure, so each group is its own compiled program. Within a group every
   **traced** hyperparameter (fields of ``PPOHyperparams`` / ``SACHyperparams``) and the seed are
   batched: the runs of a group train side by side under one ``jax.vmap``. With ``fuse`` (by
   default off the CPU), PPO runs that differ only in ``objective`` or
   ``num_epochs`` share a group: see :func:`fuse`;
3. splits a group into chunks of at most ``chunk_size`` runs, and places each chunk's runs
   across ``devices`` local devices (default: all): the stacked train states, the batched
   hyperparameters and the metrics have their leading run axis split over a 1-D device mesh
   (axis ``"run"``), so each of ``N`` devices trains ``chunk / N`` runs and ``N`` devices train
   ``N`` times as many runs at once, with no communication between them. The chunk size is a
   multiple of ``N``, computed from the footprint of one run (its train state, from
   ``jax.eval_shape``, plus an estimate of one iteration's temporaries) against a memory budget
   *per device* (a fraction of the device's free memory; on the CPU backend, whose devices share
   the host's memory, a fraction of it divided among the ``N`` devices), then checked against the
   compiled program's own ``memory_analysis()`` (one device's share): a program that would not
   fit is compiled again with fewer runs. A given ``chunk_size`` is rounded up to a multiple of
   ``N``. Every chunk of a group has the same size (the last one, and a group of fewer than ``N``
   runs, is padded with copies of its last run whose results are dropped), so one compilation
   serves all chunks;
   compiled programs are also kept in a process-wide cache, keyed by everything that shapes
   them, and reused by later sweeps in the same process (all hyperparameters are batched
   arguments, so two sweeps that vary different hyperparameters share a program);
4. writes each finished run's metrics (``metrics.jsonl``, ``metrics.csv``, TensorBoard events in
   ``tb/``) and then its ``result.json`` (written atomically: a run is finished exactly when that
   file exists), and each finished configuration's ``result.json``; a sweep started again in the
   same folder skips every finished run, so an interrupted sweep resumes where it stopped;
   inside a chunk, ``checkpoint_every`` (and a ``run_sweep(max_seconds=...)`` budget running out)
   saves the chunk's whole state under ``partial/``, and the next call goes on from it (on the
   same physics backend only: a chunk saved on one backend is refused on another, see
   ``_check_partials``);
5. writes the table ``results.csv`` / ``results.json`` (per configuration: mean, standard
   deviation and interquartile mean across seeds), ``best.json`` and ``curves.png`` (mean
   return against env steps with a band of ± one standard deviation across seeds).

A run with seed ``s`` uses the keys ``rl-jax train --seed s`` uses, so it trains exactly as that
single run would (up to float reassociation under ``vmap``), on any number of devices: a run's
folder does not depend on where it ran, so a sweep can resume on another device count.

The score of a run is its mean evaluation return (deterministic policy, ``eval_episodes``
episodes) when ``eval_episodes > 0``, else ``final_return``: the mean training episode return
over the last 10 % of iterations. The best configuration is the one with the highest IQM of the
score across seeds.
"""

from __future__ import annotations

import ast
import csv
import dataclasses
import hashlib
import itertools
import json
import math
import os
import shutil
import time
import warnings
from typing import Any, Callable, Dict, List, Optional, Sequence, Tuple

import numpy as np

ALGOS = ("ppo", "sac")
DISTRIBUTIONS = ("uniform", "loguniform", "choice", "randint")
FINAL_FRACTION = 0.1  # final_return averages the last 10 % of iterations


from rl_jax.config import UserError, make_env


class SweepError(UserError):
    """A problem with the sweep specification, found before anything is compiled."""


# ---------------------------------------------------------------------------------------------
# Specification.


@dataclasses.dataclass
class SweepSpec:
    """What to run. ``grid`` maps a field to a list of values (or is a list of such mappings:
    the union of their products, for points that are not one product, such as a KL penalty at
    several β beside clipping at one ε); ``random`` maps a field to a
    distribution (``"loguniform(1e-4, 1e-2)"``, ``"uniform(0.9, 1)"``, ``"choice(1, 5, 50)"``,
    ``"randint(2, 8)"``) sampled ``num_samples`` times. Grid and random search combine as a
    product. Fields are any ``--set`` key of ``rl-jax train``: a config field, a hyperparameter
    or ``env.<task field>``."""

    algo: str = "ppo"
    env: str = "cartpole"
    preset: str = "quick"
    num_timesteps: int = 100_000
    seeds: Tuple[int, ...] = (0,)
    set: Dict[str, Any] = dataclasses.field(default_factory=dict)
    grid: Any = dataclasses.field(default_factory=dict)  # Dict[str, List] or a list of them
    random: Dict[str, Any] = dataclasses.field(default_factory=dict)
    num_samples: int = 0
    search_seed: int = 0
    eval_episodes: int = 0
    segments: int = 10  # compiled calls per run: progress lines and the wall-clock resolution
    chunk_size: Optional[int] = None  # runs per compiled program; None: from the memory budget
    memory_budget: Optional[int] = None  # bytes per device; None: a fraction of the device's free memory
    devices: Optional[int] = None  # local devices the runs of a chunk are split over; None: all
    tensorboard: bool = True
    # save a running chunk's whole state every this many compiled calls (0: never), so that a
    # sweep stopped mid-chunk (a killed job, a run_sweep max_seconds budget) resumes inside it
    checkpoint_every: int = 0
    # train PPO runs that differ only in objective or num_epochs in one compiled program:
    # "auto" (off the CPU), "all" or "none"; see ``fuse``
    fuse: str = "auto"

    @classmethod
    def from_dict(cls, d: Dict[str, Any]) -> "SweepSpec":
        names = [f.name for f in dataclasses.fields(cls)]
        unknown = sorted(set(d) - set(names))
        if unknown:
            raise SweepError(f"unknown sweep field(s) {unknown}; allowed: {', '.join(names)}")
        d = dict(d)
        if "seeds" in d:
            d["seeds"] = parse_seeds(d["seeds"])
        if "memory_budget" in d and d["memory_budget"] is not None:
            d["memory_budget"] = parse_bytes(d["memory_budget"])
        for key in ("set", "random"):
            if key in d and d[key] is None:
                d[key] = {}
            if key in d and not isinstance(d[key], dict):
                raise SweepError(f"sweep field {key!r} must be a mapping of field -> value(s), got {d[key]!r}")
        d["set"] = {k: literal(v) for k, v in d.get("set", {}).items()}
        if "grid" in d and d["grid"] is None:
            d["grid"] = {}
        raw = d.get("grid", {})
        if isinstance(raw, (list, tuple)):
            if not raw or not all(isinstance(g, dict) for g in raw):
                raise SweepError(f"sweep field 'grid' must be a mapping of field -> values or a non-empty list of "
                                 f"such mappings, got {raw!r}")
            d["grid"] = [_parse_grid(g) for g in raw]
        else:
            d["grid"] = _parse_grid(raw)
        return cls(**d).validate()

    @property
    def grids(self) -> List[Dict[str, List[Any]]]:
        """``grid`` as a list of mappings (one for a plain grid)."""
        return list(self.grid) if isinstance(self.grid, (list, tuple)) else [self.grid]

    @property
    def varied(self) -> List[str]:
        """Every field a grid or the random search varies, in order."""
        names = [k for g in self.grids for k in g] + list(self.random)
        return list(dict.fromkeys(names))

    def validate(self) -> "SweepSpec":
        if self.algo not in ALGOS:
            raise SweepError(f"sweep algo must be one of {list(ALGOS)}, got {self.algo!r}")
        for name in ("num_timesteps", "segments"):
            v = getattr(self, name)
            if not isinstance(v, int) or isinstance(v, bool) or v <= 0:
                raise SweepError(f"sweep {name} must be a positive integer, got {v!r}")
        if not isinstance(self.eval_episodes, int) or self.eval_episodes < 0:
            raise SweepError(f"sweep eval_episodes must be an integer >= 0, got {self.eval_episodes!r}")
        if not self.seeds:
            raise SweepError("sweep seeds must name at least one seed")
        if len(set(self.seeds)) != len(self.seeds):
            raise SweepError(f"sweep seeds must be distinct, got {list(self.seeds)}")
        if not isinstance(self.checkpoint_every, int) or isinstance(self.checkpoint_every, bool) or self.checkpoint_every < 0:
            raise SweepError(f"sweep checkpoint_every must be an integer >= 0 (compiled calls between chunk "
                             f"checkpoints; 0: none), got {self.checkpoint_every!r}")
        if self.chunk_size is not None and (not isinstance(self.chunk_size, int) or self.chunk_size <= 0):
            raise SweepError(f"sweep chunk_size must be a positive integer, got {self.chunk_size!r}")
        self.validate_fuse()
        self.num_devices()
        if not isinstance(self.grid, (dict, list, tuple)) or (not isinstance(self.grid, dict) and not self.grid):
            raise SweepError(f"sweep grid must be a mapping of field -> values or a non-empty list of them, "
                             f"got {self.grid!r}")
        for g in self.grids:
            if not isinstance(g, dict):
                raise SweepError(f"each grid of a list of grids must be a mapping of field -> values, got {g!r}")
            for k, v in g.items():
                if not isinstance(v, list) or not v:
                    raise SweepError(f"sweep grid {k!r} must be a non-empty list of values, got {v!r}")
        both = sorted({k for g in self.grids for k in g} & set(self.random))
        if both:
            raise SweepError(f"sweep fields {both} are in both grid and random; give each field one of them")
        if self.random and (not isinstance(self.num_samples, int) or self.num_samples <= 0):
            raise SweepError(f"a random search needs num_samples > 0, got {self.num_samples!r}")
        for k, v in self.random.items():
            _parse_distribution(k, v)
        return self

    def validate_fuse(self) -> None:
        if self.fuse not in FUSE:
            raise SweepError(f"sweep fuse must be one of {list(FUSE)} (auto: fuse off the CPU), got {self.fuse!r}")

    def num_devices(self) -> int:
        """The number of devices the sweep runs on: ``devices``, or every local device."""
        import jax

        local = jax.local_device_count()
        if self.devices is None:
            return local
        if not isinstance(self.devices, int) or isinstance(self.devices, bool) or not 1 <= self.devices <= local:
            raise SweepError(f"sweep devices (--devices) must be an integer in [1, {local}] (the {jax.default_backend()} "
                             f"devices this process sees), got {self.devices!r}")
        return self.devices

    def to_json(self) -> Dict[str, Any]:
        return json.loads(json.dumps(dataclasses.asdict(self), default=_jsonable))


def _parse_grid(raw: Any) -> Dict[str, List[Any]]:
    if not isinstance(raw, dict):
        raise SweepError(f"sweep field 'grid' must be a mapping of field -> value(s), got {raw!r}")
    grid = {}
    for k, v in raw.items():
        values = split_values(v) if isinstance(v, str) else list(v if isinstance(v, (list, tuple)) else [v])
        grid[k] = [literal(x) for x in values]
    return grid


def literal(raw: Any) -> Any:
    """``"1e-3"`` -> 0.001, ``"(64,64)"`` -> (64, 64), ``"True"`` -> True, ``"inf"`` -> inf,
    ``"clip"`` -> "clip"; non-strings pass through (lists become tuples)."""
    if isinstance(raw, list):
        return tuple(raw)
    if not isinstance(raw, str):
        return raw
    try:
        value = ast.literal_eval(raw.strip())
    except (ValueError, SyntaxError):
        try:
            return float(raw)
        except ValueError:
            return raw.strip()
    return tuple(value) if isinstance(value, list) else value


def split_values(raw: str) -> List[str]:
    """Splits ``"1e-3,3e-4"`` at top-level commas (``"(64,64),(32,32)"`` gives two tuples)."""
    out, depth, cur = [], 0, ""
    for ch in raw:
        if ch in "([":
            depth += 1
        elif ch in ")]":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [x.strip() for x in out if x.strip()]


def parse_seeds(raw: Any) -> Tuple[int, ...]:
    """``4`` or ``"4"`` -> seeds 0..3; ``"0,5,7"`` or ``[0, 5, 7]`` -> those seeds."""
    if isinstance(raw, str):
        parts = split_values(raw)
        raw = int(parts[0]) if len(parts) == 1 else [int(p) for p in parts]
    if isinstance(raw, bool):
        raise SweepError(f"seeds must be a count or a list of integers, got {raw!r}")
    if isinstance(raw, int):
        if raw <= 0:
            raise SweepError(f"seeds must be a positive count or a list of integers, got {raw!r}")
        return tuple(range(raw))
    try:
        seeds = tuple(int(s) for s in raw)
    except (TypeError, ValueError):
        raise SweepError(f"seeds must be a count or a list of integers, got {raw!r}") from None
    return seeds


def parse_bytes(raw: Any) -> int:
    """``"2GB"``, ``"512MiB"``, ``1e9`` -> bytes."""
    if isinstance(raw, (int, float)) and not isinstance(raw, bool):
        return int(raw)
    s = str(raw).strip().upper().replace("IB", "B")
    units = {"KB": 2**10, "MB": 2**20, "GB": 2**30, "TB": 2**40, "B": 1}
    for unit, mult in units.items():
        if s.endswith(unit):
            try:
                return int(float(s[: -len(unit)]) * mult)
            except ValueError:
                break
    try:
        return int(float(s))
    except ValueError:
        raise SweepError(f"memory_budget must be a size such as 2GB or 512MB, got {raw!r}") from None


def _parse_distribution(field: str, raw: Any) -> Tuple[str, List[Any]]:
    if isinstance(raw, dict) and len(raw) == 1:
        (name, args), = raw.items()
        args = list(args) if isinstance(args, (list, tuple)) else [args]
    elif isinstance(raw, str) and "(" in raw and raw.strip().endswith(")"):
        name, rest = raw.split("(", 1)
        args = split_values(rest.strip()[:-1])
    else:
        raise SweepError(f"random {field!r}: expected one of {list(DISTRIBUTIONS)} such as "
                         f"'loguniform(1e-4,1e-2)', got {raw!r}")
    name = name.strip()
    args = [literal(a) for a in args]
    if name not in DISTRIBUTIONS:
        raise SweepError(f"random {field!r}: distribution must be one of {list(DISTRIBUTIONS)}, got {name!r}")
    if name == "choice":
        if not args:
            raise SweepError(f"random {field!r}: choice needs at least one value")
    else:
        if len(args) != 2 or not all(isinstance(a, (int, float)) and not isinstance(a, bool) for a in args):
            raise SweepError(f"random {field!r}: {name} needs two numbers (low, high), got {args}")
        if args[0] > args[1]:
            raise SweepError(f"random {field!r}: {name} needs low <= high, got {args}")
        if name == "loguniform" and args[0] <= 0:
            raise SweepError(f"random {field!r}: loguniform needs low > 0, got {args}")
        if name == "randint" and not all(isinstance(a, int) for a in args):
            raise SweepError(f"random {field!r}: randint needs integers, got {args}")
    return name, args


def _sample(rng: np.random.Generator, name: str, args: List[Any]) -> Any:
    if name == "uniform":
        return float(rng.uniform(args[0], args[1]))
    if name == "loguniform":
        return float(math.exp(rng.uniform(math.log(args[0]), math.log(args[1]))))
    if name == "randint":
        return int(rng.integers(args[0], args[1] + 1))
    return args[int(rng.integers(len(args)))]


def load_spec(path: str) -> Dict[str, Any]:
    """A sweep spec from a YAML file (a mapping) or a Python file defining ``SPEC`` (a dict)."""
    if not os.path.exists(path):
        raise SweepError(f"spec file {path!r} does not exist")
    if path.endswith((".yaml", ".yml")):
        import yaml

        with open(path) as f:
            d = yaml.safe_load(f) or {}
    elif path.endswith(".py"):
        import runpy

        d = runpy.run_path(path).get("SPEC")
        if d is None:
            raise SweepError(f"spec file {path!r} must define SPEC = dict(algo=..., env=..., grid=...)")
        if isinstance(d, SweepSpec):
            d = dataclasses.asdict(d)
    else:
        raise SweepError(f"spec file {path!r} must end in .yaml, .yml or .py")
    if not isinstance(d, dict):
        raise SweepError(f"spec file {path!r} must hold a mapping, got {type(d).__name__}")
    return d


# ---------------------------------------------------------------------------------------------
# Expansion into configurations and runs.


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


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, tuple):
        return list(x)
    return str(x)


def _module(algo: str):
    from rl_jax import ppo, sac

    return {"ppo": ppo, "sac": sac}[algo]


def expand(spec: SweepSpec) -> List[Configuration]:
    """Every configuration of ``spec``, resolved and validated (no compilation)."""
    from rl_jax import presets
    from rl_jax.config import apply_overrides, fit_length

    spec.validate()
    try:
        base_config, base_hp = presets.get(spec.algo, spec.preset)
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
            # (SAC's next_action and PPO's active_epochs at their defaults are left out, so
            # configuration ids stay those of sweeps written before the fields existed)
            "eval_episodes": spec.eval_episodes,
            "config": {k: v for k, v in dataclasses.asdict(config).items() if not (k == "next_action" and v == "policy")},
            "hp": {k: v for k, v in dataclasses.asdict(hp).items() if not (k == "active_epochs" and v is None)},
            "env_updates": env_updates,
        }
        digest = hashlib.sha1(json.dumps(payload, sort_keys=True, default=_jsonable).encode()).hexdigest()[:10]
        if digest in seen:
            continue  # a repeated point (e.g. the same random choice twice) is one configuration
        seen.add(digest)
        out.append(Configuration(digest, params, config, hp, env_updates, num_iterations))
    return out


FUSE = ("auto", "all", "none")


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
    from rl_jax import losses

    if spec.algo != "ppo" or not fuse_enabled(spec):
        return configs

    def neutral(c: Configuration):
        cfg = c.config
        fusable = []
        if cfg.objective in losses.AS_CLIP_KL:
            fusable.append("objective")
        if cfg.lr_schedule == "constant":
            fusable.append("num_epochs")
        blank = dataclasses.replace(cfg, **{k: None for k in fusable})
        return json.dumps([dataclasses.asdict(blank), c.env_updates, c.num_iterations, fusable], sort_keys=True,
                          default=_jsonable)

    groups: Dict[str, List[Configuration]] = {}
    for c in configs:
        groups.setdefault(neutral(c), []).append(c)
    for members in groups.values():
        objectives = {c.config.objective for c in members}
        epochs = {c.config.num_epochs for c in members}
        fuse_objective = len(objectives) > 1 and objectives <= set(losses.AS_CLIP_KL)
        fuse_epochs = len(epochs) > 1 and all(c.config.lr_schedule == "constant" and c.hp.active_epochs is None
                                              for c in members)  # (a run's own active_epochs: left static)
        for c in members:
            cfg, hp, fused = c.config, c.hp, []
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
    return configs


def _finite_or_str(d: Dict[str, Any]) -> Dict[str, Any]:
    """inf as the string "inf" (strict JSON has no Infinity)."""
    return {k: (str(v) if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def classify_fields(spec: SweepSpec) -> Dict[str, List[str]]:
    """Which varied fields are static (separate programs) and which are traced (vmapped)."""
    from rl_jax import presets

    _, hp = presets.get(spec.algo, spec.preset)
    hp_names = {f.name for f in dataclasses.fields(hp)}
    varied = spec.varied
    return {"traced": [k for k in varied if k in hp_names], "static": [k for k in varied if k not in hp_names]}


# ---------------------------------------------------------------------------------------------
# Memory footprint and chunking.


def _tree_bytes(tree) -> int:
    import jax

    total = 0
    for leaf in jax.tree_util.tree_leaves(tree):
        dtype = leaf.dtype
        if jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
            itemsize = 8
        else:
            itemsize = np.dtype(dtype).itemsize
        total += int(np.prod(leaf.shape, dtype=np.int64)) * itemsize
    return total


def estimate_run_bytes(algo: str, trainer, config, hp, segment_iterations: int) -> int:
    """Bytes one run needs on the device: its train state twice (input and output of a call),
    the metrics of one compiled call, and an estimate of one iteration's temporaries (PPO: the
    rollout batch and its shuffled copies, and the network activations over it; SAC: the sampled
    batch and the networks' activations over it)."""
    import jax

    key = jax.random.key(0)
    state = jax.eval_shape(trainer.init, key, hp)
    _, metrics = jax.eval_shape(lambda s: trainer.run(s, hp, segment_iterations), state)
    obs, act = trainer.env.observation_size, trainer.env.action_size
    if algo == "ppo":
        n = config.batch_size
        transitions = n * (2 * obs + 3 * act + 8) * 4
        activations = n * (sum(config.policy_hidden) + sum(config.value_hidden)) * 4
        temporaries = 4 * transitions + 3 * activations
    else:
        n = config.batch_size
        transitions = n * (2 * obs + act + 4) * 4
        activations = n * (sum(config.actor_hidden) + config.num_critics * sum(config.critic_hidden)) * 4
        temporaries = 4 * transitions + 6 * activations
    return 2 * _tree_bytes(state) + _tree_bytes(metrics) + temporaries


def default_memory_budget(num_devices: int = 1, fraction_gpu: float = 0.8, fraction_host: float = 0.5) -> int:
    """Memory one device may use for a chunk: a fraction of the free memory of the fullest of the
    first ``num_devices`` devices; on the CPU backend, whose devices share the host's memory, a
    fraction of the host's available memory divided among the ``num_devices`` devices."""
    import jax

    free = []
    for d in jax.local_devices()[:num_devices]:
        stats = d.memory_stats() or {}
        if "bytes_limit" in stats:
            free.append(stats["bytes_limit"] - stats.get("bytes_in_use", 0))
    if free:
        return int(min(free) * fraction_gpu)
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(int(line.split()[1]) * 1024 * fraction_host / num_devices)
    except OSError:
        pass
    return 4 * 2**30 // num_devices


def plan_chunk_size(num_runs: int, run_bytes: int, budget: int, num_devices: int = 1) -> int:
    """Runs per chunk: as many as fit in ``budget`` on each of ``num_devices`` devices (at least
    one per device), spread evenly, so the chunks of a group are as equal as possible and little
    padding is wasted. The chunk is a multiple of ``num_devices`` (every device runs the same
    number of runs); a group with fewer runs than that is padded up to it."""
    per_device = math.ceil(num_runs / num_devices)
    fit = max(1, int(budget // max(1, run_bytes)))
    if fit >= per_device:
        return per_device * num_devices
    num_chunks = math.ceil(per_device / fit)
    return math.ceil(per_device / num_chunks) * num_devices


def _measured_bytes(compiled) -> Optional[int]:
    try:
        ma = compiled.memory_analysis()
    except Exception:  # not every backend reports it
        return None
    if ma is None:
        return None
    return int(ma.argument_size_in_bytes + ma.output_size_in_bytes + ma.temp_size_in_bytes - ma.alias_size_in_bytes)


# ---------------------------------------------------------------------------------------------
# Compiled programs, cached across sweeps in one process.


@dataclasses.dataclass
class Program:
    trainer: Any
    env: Any
    chunk: int
    segment_iterations: int
    init: Callable  # one run's init, unbatched (runs are initialised one by one and stacked)
    run: Callable  # the vmapped run of ``chunk`` runs, split over the devices of ``sharding``
    evaluate: Dict[int, Callable]  # by number of episodes
    compile_seconds: float
    measured_bytes: Optional[int]  # per device
    sharding: Any  # NamedSharding of the leading run axis over the sweep's 1-D device mesh

    @property
    def num_devices(self) -> int:
        return self.sharding.mesh.size

    def place(self, tree):
        """``tree`` (leaves with a leading run axis of ``chunk``) split over the devices."""
        from rl_jax import distributed

        return distributed.place(tree, self.sharding)


_PROGRAMS: Dict[Any, Program] = {}


def clear_program_cache() -> None:
    _PROGRAMS.clear()
    _INITS.clear()


def _batched_hp(algo: str, hps: Sequence[Any], action_size: int):
    """Every hyperparameter as a float32 array with a leading run axis."""
    import jax.numpy as jnp

    if algo == "sac":
        hps = [h.replace(target_entropy=-float(action_size)) if h.target_entropy is None else h for h in hps]
    fields = [f.name for f in dataclasses.fields(hps[0])]
    unset = {k for k in fields if getattr(hps[0], k) is None}  # e.g. PPO's active_epochs: all runs alike
    if any((getattr(h, k) is None) != (k in unset) for h in hps for k in fields):
        raise ValueError("the runs of one program must all set, or all leave unset, each optional hyperparameter")
    return hps[0].replace(**{k: jnp.asarray(np.array([float(getattr(h, k)) for h in hps], np.float32))
                             for k in fields if k not in unset})


def _keys(seeds: Sequence[int], stream: int):
    import jax
    import jax.numpy as jnp

    return jnp.stack([jax.random.fold_in(jax.random.key(int(s)), stream) for s in seeds])


# Fields of the PPO config that shape the update but not the initial train state: programs that
# differ only in these share one compiled init (is_collapse's six programs, for example).
_PPO_UPDATE_ONLY = ("num_epochs", "num_minibatches", "objective", "clip_value", "normalize_advantages")
_INITS: Dict[Any, Callable] = {}


def _init_function(spec: SweepSpec, conf: Configuration, trainer) -> Callable:
    import jax

    fields = dataclasses.asdict(conf.program_config)
    if spec.algo == "ppo":
        fields = {k: v for k, v in fields.items() if k not in _PPO_UPDATE_ONLY}
    key = (spec.algo, spec.env, json.dumps([fields, conf.env_updates], sort_keys=True, default=_jsonable))
    if key not in _INITS:
        _INITS[key] = jax.jit(trainer.init)
    return _INITS[key]


def _make_evaluate(env, trainer, episodes: int, sharding) -> Callable:
    """``evaluate(states, keys)`` of a chunk, each device evaluating its own runs."""
    import jax

    from rl_jax import distributed, evaluation

    max_steps = evaluation.step_cap(env)
    fn = jax.vmap(lambda s, k: evaluation.evaluate(env, lambda o: trainer.mode(s, o), k, episodes, max_steps))
    fn = distributed.per_device(fn, sharding.mesh, check_vma=False)
    return jax.jit(fn, in_shardings=(sharding, sharding), out_shardings=sharding)


def _get_program(spec: SweepSpec, conf: Configuration, chunk: int, seg: int, budget: int, log,
                 num_devices: int = 1) -> Program:
    """The compiled program for ``chunk`` runs (a multiple of ``num_devices``) whose leading run
    axis is split over a 1-D mesh of ``num_devices`` local devices: each device trains
    ``chunk / num_devices`` runs, with no communication between them. ``budget`` is per device."""
    import jax
    from jax.sharding import NamedSharding, PartitionSpec as P

    from rl_jax import distributed

    n = num_devices
    if chunk % n:
        raise ValueError(f"chunk ({chunk}) must be a multiple of the number of devices ({n})")
    mesh = distributed.make_mesh(n, axis=distributed.SWEEP_AXIS)
    by_run = NamedSharding(mesh, P(distributed.SWEEP_AXIS))
    while True:
        cache_key = (spec.algo, spec.env, conf.static_key, chunk, seg, n)
        if cache_key in _PROGRAMS:
            program = _PROGRAMS[cache_key]
            if spec.eval_episodes and spec.eval_episodes not in program.evaluate:
                program.evaluate[spec.eval_episodes] = _make_evaluate(program.env, program.trainer, spec.eval_episodes,
                                                                      program.sharding)
            return program
        t0 = time.perf_counter()
        env = make_env(spec.env, conf.env_updates)
        trainer = _module(spec.algo).make_trainer(env, conf.program_config)
        hp = _batched_hp(spec.algo, [conf.program_hp] * chunk, env.action_size)
        keys = _keys(range(chunk), 0)
        # Runs are initialised one by one and stacked: jit(vmap(init)) of the PPO trainer hung
        # (never finished, 0 % CPU) on jax 0.10.2 CPU for 3 runs × 16 cartpole envs.
        init = _init_function(spec, conf, trainer)
        state_shape = jax.eval_shape(jax.vmap(trainer.init), keys, hp)
        # every leaf of the states, the hyperparameters and the metrics has the run axis first
        runs = distributed.per_device(jax.vmap(lambda s, h: trainer.run(s, h, seg)), mesh, check_vma=False)
        run = (jax.jit(runs, in_shardings=(by_run, by_run), out_shardings=(by_run, by_run), donate_argnums=0)
               .lower(state_shape, hp).compile())
        measured = _measured_bytes(run)  # of one device's part of the program
        if measured is not None and measured > budget and chunk > n:
            smaller = max(n, int(chunk * budget / measured) // n * n)
            log(f"  compiled program for {chunk} runs needs {measured / 2**20:.1f} MiB per device > budget "
                f"{budget / 2**20:.1f} MiB; recompiling for {smaller} runs")
            chunk = smaller
            continue
        evaluate = {}
        if spec.eval_episodes:
            evaluate[spec.eval_episodes] = _make_evaluate(env, trainer, spec.eval_episodes, by_run)
        program = Program(trainer, env, chunk, seg, init, run, evaluate, time.perf_counter() - t0, measured, by_run)
        _PROGRAMS[cache_key] = program
        return program


# ---------------------------------------------------------------------------------------------
# Files.


def atomic_write_json(path: str, obj: Any) -> None:
    """Writes ``obj`` to ``path`` so that a reader sees the old file or the whole new one."""
    tmp = f"{path}.tmp.{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2, default=_jsonable)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _read_json(path: str) -> Optional[Any]:
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError):
        return None


def config_dir(out: str, config_id: str) -> str:
    return os.path.join(out, "runs", config_id)


def run_dir(out: str, config_id: str, seed: int) -> str:
    return os.path.join(config_dir(out, config_id), f"seed{seed}")


def load_run_metrics(path: str) -> Dict[str, np.ndarray]:
    """A finished run's ``metrics.csv`` as ``{column: [iterations]}``."""
    with open(os.path.join(path, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def forward_fill(x: np.ndarray) -> np.ndarray:
    """NaNs (iterations where no episode ended) take the last finite value before them."""
    x = np.array(x, dtype=np.float64)
    last = np.nan
    for i in range(len(x)):
        if np.isfinite(x[i]):
            last = x[i]
        else:
            x[i] = last
    return x


def final_return(episode_return: np.ndarray, fraction: float = FINAL_FRACTION) -> float:
    """Mean training episode return over the last ``fraction`` of iterations (NaN-aware)."""
    r = np.asarray(episode_return, np.float64)
    k = max(1, int(math.ceil(len(r) * fraction)))
    tail = r[-k:]
    if np.isfinite(tail).any():
        return float(np.nanmean(tail))
    filled = forward_fill(r)
    return float(filled[-1])


def iqm(x: Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle 50 % (``floor(n/4)`` dropped at each end)."""
    x = np.sort(np.asarray(x, np.float64))
    k = int(len(x) * 0.25)
    return float(np.mean(x[k: len(x) - k]))


def aggregate(values: Sequence[float]) -> Dict[str, float]:
    v = np.asarray(values, np.float64)
    return {"mean": float(np.mean(v)), "std": float(np.std(v)), "iqm": iqm(v),
            "min": float(np.min(v)), "max": float(np.max(v))}


# ---------------------------------------------------------------------------------------------
# The sweep.


@dataclasses.dataclass
class SweepResult:
    out: str
    rows: List[Dict[str, Any]]  # one per configuration, in spec order
    best: Optional[Dict[str, Any]]
    ran: List[Tuple[str, int]]  # (config_id, seed) trained by this call
    skipped: List[Tuple[str, int]]  # already finished before this call
    programs: List[Dict[str, Any]]
    configurations: List[Configuration]
    # why it stopped early: "inside_chunk" (max_seconds; the chunk's state saved), "not_started"
    # (max_seconds passed before the next chunk), "max_chunks"; None: it ran to the end
    stopped: Optional[str] = None
    # the physics this call steps its pending runs with (envs.describe_backend), e.g. "native
    # (MuJoCo 4.1.0 C engine, 2 threads)": `auto` picks MuJoCo's C engine on a CPU and MJX
    # elsewhere; "" when every run had finished before (runs trained elsewhere are not described)
    physics: str = ""
    # training seconds that the chunks this call finished, resumed part way, had done in the
    # earlier calls that saved them (this call's own time leaves them out)
    resumed_seconds: float = 0.0
    # training seconds this call spent in a chunk it stopped part way (the call that finishes the
    # chunk counts them in its resumed_seconds)
    unfinished_seconds: float = 0.0


def run_sweep(spec: SweepSpec, out: str, log: Callable[[str], None] = print,
              max_chunks: Optional[int] = None, max_seconds: Optional[float] = None,
              start_late: bool = True) -> SweepResult:
    """Runs (or resumes) ``spec`` into the folder ``out``; see the module docstring.

    ``max_chunks`` stops after that many compiled chunks, ``max_seconds`` after the first
    compiled call that ends past that many seconds of this call (a budgeted job, e.g. one
    time-limited GPU session, resumes later). A chunk stopped by ``max_seconds`` saves its
    state first (``<out>/partial/``, as ``checkpoint_every`` does), and the next call goes on
    inside it from that point: the same results as an uninterrupted sweep. Once past
    ``max_seconds`` no further chunk is compiled or started, except a first one when
    ``start_late`` (so every call makes progress; a caller running several sweeps passes False
    once an earlier one trained)."""
    t_start = time.perf_counter()
    deadline = None if max_seconds is None else t_start + max_seconds
    import jax

    from rl_jax.logging import RunLogger

    spec.validate()
    num_devices = spec.num_devices()
    configs = fuse(spec, expand(spec))
    os.makedirs(out, exist_ok=True)
    atomic_write_json(os.path.join(out, "sweep.json"), dict(spec.to_json(), devices=num_devices))
    kinds = classify_fields(spec)
    runs = [(c, s) for c in configs for s in spec.seeds]
    pending = [(c, s) for c, s in runs if not os.path.exists(os.path.join(run_dir(out, c.config_id, s), "result.json"))]
    skipped = [(c.config_id, s) for c, s in runs if (c, s) not in pending]
    groups: Dict[str, List[Tuple[Configuration, int]]] = {}
    for c, s in pending:
        groups.setdefault(c.static_key, []).append((c, s))
    fused = sorted({f for c in configs for f in c.fused})
    # a field stays static where some of its values cannot fuse (num_epochs under a schedule)
    static = [k for k in kinds["static"] if not all(k in c.fused for c in configs)]
    import envs

    physics = ""
    if pending:
        record = _physics_record(make_env(spec.env, pending[0][0].env_updates))
        physics = record["physics"]
        # before anything compiles: a chunk saved part way by a call under other physics
        _check_partials(out, record, log)
    on = f"; physics {physics}" if physics else ""
    log(f"sweep: {spec.algo} on {spec.env} (preset {spec.preset}{on}), {len(configs)} configurations × "
        f"{len(spec.seeds)} seeds = {len(runs)} runs; static (separate programs): {static or 'none'}, "
        f"traced (vmapped): {kinds['traced'] + fused or 'none'} and the seed"
        + (f" ({', '.join(fused)} fused into shared programs)" if fused else "")
        + f"; runs split over {num_devices} {jax.default_backend()} device{'s' if num_devices > 1 else ''}")
    if skipped:
        log(f"resuming in {out}: {len(skipped)} runs already finished, {len(pending)} to run")
    for c in configs:
        os.makedirs(config_dir(out, c.config_id), exist_ok=True)
        if not os.path.exists(os.path.join(config_dir(out, c.config_id), "config.json")):
            atomic_write_json(os.path.join(config_dir(out, c.config_id), "config.json"), {
                "config_id": c.config_id, "params": c.params, "algo": spec.algo, "env": spec.env,
                "preset": spec.preset, "num_timesteps": spec.num_timesteps,
                "env_steps": c.num_iterations * c.config.env_steps_per_iteration,
                "config": dataclasses.asdict(c.config), "hyperparams": dataclasses.asdict(c.hp),
                "env_overrides": c.env_updates,
                **({"fused": list(c.fused), "program_config": dataclasses.asdict(c.program_config),
                    "program_hyperparams": _finite_or_str(dataclasses.asdict(c.program_hp))} if c.fused else {}),
            })
    budget = spec.memory_budget or default_memory_budget(num_devices)  # per device
    ran: List[Tuple[str, int]] = []
    programs: List[Dict[str, Any]] = []
    chunks_done = 0
    seconds = {"resumed": 0.0, "unfinished": 0.0}  # see SweepResult
    stop = False
    started = False  # a chunk of this call has started
    stopped = None

    def too_late() -> bool:
        nonlocal stopped
        if deadline is None or time.perf_counter() < deadline or (start_late and not started):
            return False
        left = len(pending) - len(ran)
        log(f"stopping: this call's time budget ({max_seconds:g} s of this sweep) was spent before {left} more "
            "runs started; run again to resume")
        stopped = "not_started"
        return True

    for gi, members in enumerate(groups.values()):
        if stop or too_late():
            break
        conf0 = members[0][0]
        num_it = conf0.num_iterations
        seg = _segment_length(num_it, spec.segments)
        if spec.chunk_size:
            # fixed: the same program serves sweeps of any size (padded), rounded up to a
            # multiple of the device count so that every device runs as many runs
            chunk = math.ceil(spec.chunk_size / num_devices) * num_devices
            if chunk != spec.chunk_size:
                log(f"group {gi + 1}/{len(groups)}: chunk_size {spec.chunk_size} rounded up to {chunk}, "
                    f"a multiple of {num_devices} devices")
        else:
            env = make_env(spec.env, conf0.env_updates)
            trainer = _module(spec.algo).make_trainer(env, conf0.program_config)
            hp1 = _batched_hp(spec.algo, [conf0.program_hp], env.action_size)
            hp1 = jax.tree_util.tree_map(lambda x: x[0], hp1)
            run_bytes = estimate_run_bytes(spec.algo, trainer, conf0.program_config, hp1, seg)
            chunk = plan_chunk_size(len(members), run_bytes, budget, num_devices)
            log(f"group {gi + 1}/{len(groups)}: one run needs about {run_bytes / 2**20:.2f} MiB; budget "
                f"{budget / 2**20:.0f} MiB per device × {num_devices} -> chunks of {chunk} runs")
        program = _get_program(spec, conf0, chunk, seg, budget, log, num_devices)
        chunk = program.chunk
        programs.append({"static": {k: conf0.params[k] for k in static if k in conf0.params and k not in conf0.fused},
                         "fused": {f: sorted({c.params[f] for c, _ in members if f in c.params}, key=str)
                                   for f in conf0.fused},
                         "runs": len(members), "chunk": chunk, "devices": num_devices,
                         "compile_seconds": program.compile_seconds, "measured_bytes": program.measured_bytes})
        label = " ".join(str(x) for x in (programs[-1]["static"], programs[-1]["fused"] and
                                           f"fused {programs[-1]['fused']}") if x)
        log(f"group {gi + 1}/{len(groups)} {label}: {len(members)} runs in "
            f"{math.ceil(len(members) / chunk)} chunks of {chunk} ({chunk // num_devices} per device on "
            f"{num_devices} devices); {num_it} iterations in {num_it // seg} calls of {seg}; program ready in "
            f"{program.compile_seconds:.1f} s")
        for start in range(0, len(members), chunk):
            if max_chunks is not None and chunks_done >= max_chunks:
                stop, stopped = True, "max_chunks"
                log(f"stopping after {chunks_done} chunks (max_chunks); run again to resume")
                break
            part = members[start:start + chunk]
            if too_late():
                stop = True
                break
            started = True
            if not _run_chunk(spec, out, program, part, num_it, log, RunLogger, deadline, seconds):
                stop, stopped = True, "inside_chunk"
                log(f"stopping: max_seconds ({max_seconds:g} s) reached inside a chunk, whose state is saved; "
                    "run again to resume")
                break
            ran.extend((c.config_id, s) for c, s in part)
            chunks_done += 1
            for c in {c.config_id: c for c, _ in part}.values():
                _write_config_result(spec, out, c)
    rows, best = write_tables(spec, out, configs)
    return SweepResult(out, rows, best, ran, skipped, programs, configs, stopped, physics, seconds["resumed"],
                       seconds["unfinished"])


def _segment_length(num_iterations: int, segments: int) -> int:
    from rl_jax.utils import divisor_at_most

    return divisor_at_most(num_iterations, max(1, num_iterations // max(1, segments)))


def _partial_dir(out: str, padded, program: "Program", num_iterations: int) -> str:
    """Where a running chunk's checkpoint lives: named by its runs and program shape."""
    conf0 = padded[0][0]
    # a fused program's state has other shapes than its runs' own programs would: its own folder
    # (an unfused chunk keeps the name earlier versions gave it)
    ident = json.dumps([[c.config_id, s] for c, s in padded] + [program.chunk, program.segment_iterations,
                                                                 num_iterations] + ([conf0.static_key] if conf0.fused else []))
    return os.path.join(out, "partial", hashlib.sha1(ident.encode()).hexdigest()[:16])


PHYSICS_FILE = "physics.json"


def _physics_record(env) -> Dict[str, str]:
    """What steps ``env``: its backend (``native``, ``mjx``, ``brax``, ...) and its one-line description."""
    import envs

    inner = env.unwrapped
    return {"backend": str(getattr(inner, "backend", "") or type(inner).__name__),
            "physics": envs.describe_backend(env)}


def _check_partials(out: str, record: Dict[str, str], log) -> None:
    """Refuses to resume a chunk saved part way (``<out>/partial/``) under another physics backend
    than this call's: MuJoCo's float64 C engine on a CPU and MJX's float32 on a GPU are different
    dynamics, and a run trained half on each belongs to neither experiment. A description that
    differs within one backend (thread count, MuJoCo version) is logged, not refused."""
    root = os.path.join(out, "partial")
    if not os.path.isdir(root):
        return
    for name in sorted(os.listdir(root)):
        path = os.path.join(root, name)
        if not os.path.isdir(path):
            continue
        saved = _read_json(os.path.join(path, PHYSICS_FILE))
        if saved is None:
            log(f"note: {path} was saved by an rl_jax that did not record its physics; resuming it under "
                f"{record['physics']}")
        elif saved.get("backend") != record["backend"]:
            raise SweepError(
                f"{path} holds a chunk saved part way under physics {saved.get('physics')!r} (backend "
                f"{saved.get('backend')!r}); this call steps {record['physics']!r} (backend {record['backend']!r}). "
                "A run trained half on each belongs to neither experiment: resume it where its backend runs, or "
                f"delete {path} to train that chunk again from its start here")
        elif saved.get("physics") != record["physics"]:
            log(f"note: resuming {path}, saved under {saved.get('physics')}, under {record['physics']}")


def _save_partial(path: str, state, pieces, times, physics: Optional[Dict[str, str]] = None) -> None:
    """Saves a running chunk after the compiled calls timed in ``times`` (one entry per call,
    earlier invocations' included). ``pieces`` hold the metrics of those calls but not one piece
    per call: a resumed chunk's saved calls come back as one, so the count is ``len(times)``."""
    from rl_jax.checkpoint import RunCheckpoints

    os.makedirs(path, exist_ok=True)
    if physics is not None:
        atomic_write_json(os.path.join(path, PHYSICS_FILE), physics)
    # the metrics of the calls so far first (atomically), then the state: a state on disk
    # always has its metrics beside it
    calls_done = len(times)
    tmp = os.path.join(path, "metrics.tmp.npz")
    np.savez(tmp, **{k: np.concatenate([np.asarray(p[k]) for p in pieces], axis=1) for k in pieces[0]})
    os.replace(tmp, os.path.join(path, "metrics.npz"))
    with RunCheckpoints(os.path.join(path, "checkpoints"), max_to_keep=1) as ckpt:
        # (the "policy" item must hold a leaf: the call count serves; a chunk's runs keep no policy)
        ckpt.save(calls_done, state, {"calls_done": np.int32(calls_done)},
                  {"calls_done": calls_done, "times": list(times)})


def _load_partial(path: str, like, seg: int):
    """``(state, metrics so far, times, compiled calls done)`` of a saved running chunk, or None."""
    from rl_jax.checkpoint import RunCheckpoints

    if not os.path.isdir(os.path.join(path, "checkpoints")) or not os.path.exists(os.path.join(path, "metrics.npz")):
        return None
    with RunCheckpoints(os.path.join(path, "checkpoints"), read_only=True) as ckpt:
        step = ckpt.latest_step()
        if step is None:
            return None
        meta = ckpt.meta(step)
        state = ckpt.restore_state(step, like)
    with np.load(os.path.join(path, "metrics.npz")) as z:
        metrics = {k: z[k][:, : step * seg] for k in z.files}  # (a crash may leave one call more)
    short = {k: v.shape[1] for k, v in metrics.items() if v.shape[1] != step * seg}
    if len(meta["times"]) != step or short:
        # (rl_jax before 2026-12-17 saved a chunk resumed twice with too small a count: more call
        # times than calls, the state and the metrics of the later call)
        raise SweepError(
            f"{path} holds a chunk saved after {step} compiled calls of {seg} iterations, but with "
            f"{len(meta['times'])} call times and metrics of {short or step * seg} iterations; it cannot be resumed "
            f"as saved: delete {path} to train that chunk again from its start")
    return state, [metrics], list(meta["times"]), step


def _run_chunk(spec, out, program: Program, part, num_iterations, log, RunLogger, deadline,
               seconds: Dict[str, float]) -> bool:
    """Trains one chunk and writes its runs' results; False if it stopped at ``deadline``
    (its state saved for the next call) instead. A chunk resumed part way and finished here
    adds the training seconds of its earlier calls to ``seconds["resumed"]``; one stopped part
    way adds this call's training in it to ``seconds["unfinished"]``."""
    import jax

    chunk = program.chunk
    padded = list(part) + [part[-1]] * (chunk - len(part))
    hp = _batched_hp(spec.algo, [c.program_hp for c, _ in padded], program.env.action_size)
    seeds = [s for _, s in padded]
    t0 = time.perf_counter()
    keys = _keys(seeds, 0)
    states = [program.init(keys[i], jax.tree_util.tree_map(lambda x: x[i], hp)) for i in range(chunk)]
    # stacked along the run axis, then split over the devices: chunk / N runs on each
    state = program.place(jax.tree_util.tree_map(lambda *xs: jax.numpy.stack(xs), *states))
    hp = program.place(hp)
    jax.block_until_ready(state)
    init_s = time.perf_counter() - t0
    seg = program.segment_iterations
    pieces, times, first = [], [], 0
    partial = _partial_dir(out, padded, program, num_iterations)
    saved = _load_partial(partial, state, seg)
    if saved is not None:
        restored, pieces, times, first = saved
        state = program.place(restored)
        log(f"  [{len(part)} runs] resuming inside the chunk at call {first}/{num_iterations // seg} "
            f"(checkpoint in {partial})")
    t_train = time.perf_counter() - (times[-1] if times else 0.0)
    calls = num_iterations // seg
    latest = np.full(len(part), np.nan)
    for p in pieces:  # a resumed chunk's progress line starts from its saved calls' episodes
        latest = _latest_returns(latest, p, len(part))
    for j in range(first, calls):
        state, metrics = program.run(state, hp)
        metrics = jax.device_get(metrics)
        times.append(time.perf_counter() - t_train)
        pieces.append(metrics)
        late = deadline is not None and time.perf_counter() >= deadline and j + 1 < calls
        if late or (spec.checkpoint_every and (j + 1) % spec.checkpoint_every == 0 and j + 1 < calls):
            _save_partial(partial, state, pieces, times, _physics_record(program.env))
        if late:
            seconds["unfinished"] += times[-1] - (times[first - 1] if first else 0.0)
            return False
        latest = _latest_returns(latest, metrics, len(part))
        shown = (f"mean return {np.nanmean(latest):.1f} (latest finished episodes of "
                 f"{int(np.isfinite(latest).sum())}/{len(part)} runs)" if np.isfinite(latest).any()
                 else "no episode finished yet")
        log(f"  [{len(part)} runs] iteration {(j + 1) * seg}/{num_iterations}, env steps "
            f"{int(np.asarray(metrics['env_steps'])[0, -1]):,}: {shown} ({times[-1]:.1f} s)")
    train_s = times[-1]
    if first:
        seconds["resumed"] += float(times[first - 1])
    metrics = {k: np.concatenate([np.asarray(p[k]) for p in pieces], axis=1) for k in pieces[0]}
    # wall-clock seconds at the end of each iteration, interpolated within each compiled call
    wall = np.concatenate([np.linspace(t_prev, t, seg + 1)[1:] for t_prev, t in zip([0.0] + times[:-1], times)])
    ev = None
    if spec.eval_episodes:
        ev = jax.device_get(program.evaluate[spec.eval_episodes](state, program.place(_keys(seeds, 1))))
    for i, (c, s) in enumerate(part):
        d = run_dir(out, c.config_id, s)
        if os.path.exists(d):
            shutil.rmtree(d)  # a partial run from an interrupted sweep
        logger = RunLogger(d, tensorboard=spec.tensorboard)
        logger.log_chunk({k: v[i] for k, v in metrics.items()}, extra={"wall_seconds": wall})
        rows = logger.rows
        if ev is not None:
            logger.log_scalars("eval", {"return_mean": float(np.mean(ev["return"][i]))}, int(rows[-1]["env_steps"]))
        logger.close()
        returns = np.array([r["episode_return"] for r in rows])
        result = {
            "config_id": c.config_id, "seed": s, "params": c.params,
            "env_steps": int(rows[-1]["env_steps"]), "iterations": len(rows),
            "final_return": final_return(returns),
            "max_return": float(np.nanmax(returns)) if np.isfinite(returns).any() else float("nan"),
            "train_seconds_chunk": train_s, "init_seconds_chunk": init_s, "runs_in_chunk": len(part),
            "chunk_size": chunk, "devices": program.num_devices,
            # how it trained: in a program fused with other configurations' (see fuse), or its own
            "fused": list(c.fused),
        }
        if ev is not None:
            result["eval_return"] = float(np.mean(ev["return"][i]))
            result["eval_return_std"] = float(np.std(ev["return"][i]))
            result["eval_length_mean"] = float(np.mean(ev["length"][i]))
        result["score"] = result.get("eval_return", result["final_return"])
        atomic_write_json(os.path.join(d, "result.json"), result)
    if os.path.exists(partial):
        shutil.rmtree(partial)  # the chunk's runs are finished
    return True


def _latest_returns(latest: np.ndarray, metrics: Dict[str, Any], n: int) -> np.ndarray:
    """Each run's return over the episodes of its last iteration that finished any, in this call's
    metrics (iterations on axis 1), else ``latest``: the progress line's figure. Long episodes
    (1000 steps in halfcheetah) finish in few iterations, so the last iteration alone is mostly empty."""
    done = np.asarray(metrics["episodes"])[:n] > 0
    rets = np.asarray(metrics["episode_return"])[:n]
    any_done = done.any(axis=1)
    last = done.shape[1] - 1 - np.argmax(done[:, ::-1], axis=1)
    return np.where(any_done, rets[np.arange(n), last], latest)


def _write_config_result(spec: SweepSpec, out: str, c: Configuration) -> Optional[Dict[str, Any]]:
    results = [_read_json(os.path.join(run_dir(out, c.config_id, s), "result.json")) for s in spec.seeds]
    if any(r is None for r in results):
        return None
    row: Dict[str, Any] = {"config_id": c.config_id, **{k: v for k, v in c.params.items()},
                           "seeds": len(results), "env_steps": results[0]["env_steps"]}
    keys = ["score", "final_return", "max_return"] + (["eval_return"] if "eval_return" in results[0] else [])
    for key in keys:
        stats = aggregate([r[key] for r in results])
        for stat, v in stats.items():
            row[f"{key}_{stat}"] = v
    row["per_seed_score"] = [r["score"] for r in results]
    atomic_write_json(os.path.join(config_dir(out, c.config_id), "result.json"), row)
    return row


def write_tables(spec: SweepSpec, out: str, configs: List[Configuration]):
    """``results.csv``/``results.json``, ``best.json`` and ``curves.png`` from the finished configurations."""
    rows = []
    for c in configs:
        row = _write_config_result(spec, out, c)  # from the run files: the seeds may have changed
        if row is not None:
            rows.append(row)
    finished = len(rows) == len(configs)
    best = max(rows, key=lambda r: (np.nan_to_num(r["score_iqm"], nan=-np.inf), r["score_mean"])) if rows else None
    summary = {"finished_configurations": len(rows), "configurations": len(configs), "complete": finished,
               "score": "eval_return" if spec.eval_episodes else "final_return",
               "best_by": "score_iqm", "rows": rows}
    atomic_write_json(os.path.join(out, "results.json"), summary)
    if rows:
        columns = []
        for r in rows:
            for k in r:
                if k not in columns and k != "per_seed_score":
                    columns.append(k)
        tmp = os.path.join(out, "results.csv.tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow({k: (json.dumps(v) if isinstance(v, (list, tuple)) else v) for k, v in r.items()})
        os.replace(tmp, os.path.join(out, "results.csv"))
        atomic_write_json(os.path.join(out, "best.json"), {**best, "complete": finished})
        curves = []
        for c in configs:
            if not any(r["config_id"] == c.config_id for r in rows):
                continue
            ms = [load_run_metrics(run_dir(out, c.config_id, s)) for s in spec.seeds]
            label = ", ".join(f"{k}={_fmt(v)}" for k, v in c.params.items()) or c.config_id
            curves.append((label, ms[0]["env_steps"], np.stack([forward_fill(m["episode_return"]) for m in ms])))
        plot_curves(curves, os.path.join(out, "curves.png"), "env steps", "episode return (training)",
                    f"{spec.algo} on {spec.env}: mean ± std over {len(spec.seeds)} seeds")
    return rows, best


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def plot_curves(curves, path: str, xlabel: str, ylabel: str, title: str, logx: bool = False,
                max_curves: int = 12, ax=None) -> str:
    """``curves``: ``[(label, x [T], y [seeds, T])]``; draws the mean with a ± std band per curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(7, 4.5))
    if len(curves) > max_curves:  # keep the best ones readable
        curves = sorted(curves, key=lambda c: -np.nanmean(c[2][:, -max(1, c[2].shape[1] // 10):]))[:max_curves]
    for label, x, y in curves:
        y = np.asarray(y, np.float64)
        with warnings.catch_warnings():  # iterations before any episode ended are NaN for every seed
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(y, axis=0) if np.isfinite(y).any() else y[0]
            std = np.nanstd(y, axis=0) if np.isfinite(y).any() else np.zeros_like(mean)
        (line,) = ax.plot(x, mean, lw=1.5, label=label)
        ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2, lw=0)
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    if own:
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
    return path
