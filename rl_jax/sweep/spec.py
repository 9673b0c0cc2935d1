"""What a sweep runs: :class:`SweepSpec`, read from a mapping, a YAML or a Python file, and checked
before anything is expanded or compiled."""

from __future__ import annotations

import ast
import dataclasses
import json
import math
import os
from typing import Any, Dict, List, Optional, Tuple

import numpy as np

from rl_jax.config import UserError

ALGOS = ("ppo", "sac")
DISTRIBUTIONS = ("uniform", "loguniform", "choice", "randint")
FUSE = ("auto", "all", "none")


class SweepError(UserError):
    """A problem with the sweep specification, found before anything is compiled."""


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
    # False: the preset as its regime defines it, not as tuned for ``env`` (presets.TASKS), so
    # that a study of the algorithm keeps its settings when a task's entry changes
    tuned: bool = True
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
    # physics of our own tasks: "auto" (native on a CPU, MJX elsewhere), "native" or "mjx", as
    # ``rl-jax train --backend``; native on a GPU steps MuJoCo's C engine on the host's cores
    backend: str = "auto"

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
        if not isinstance(self.tuned, bool):
            raise SweepError(f"sweep tuned must be true or false (false: the preset without the task's "
                             f"tuned entry), got {self.tuned!r}")
        if not isinstance(self.checkpoint_every, int) or isinstance(self.checkpoint_every, bool) or self.checkpoint_every < 0:
            raise SweepError(f"sweep checkpoint_every must be an integer >= 0 (compiled calls between chunk "
                             f"checkpoints; 0: none), got {self.checkpoint_every!r}")
        if self.chunk_size is not None and (not isinstance(self.chunk_size, int) or self.chunk_size <= 0):
            raise SweepError(f"sweep chunk_size must be a positive integer, got {self.chunk_size!r}")
        self.validate_fuse()
        self.physics_backend()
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

    def physics_backend(self) -> str:
        """What steps the runs, as for ``rl-jax train`` (``presets.physics``: ``backend``, or
        where it is ``auto`` the task entry's): ``native`` or ``mjx`` for our own tasks."""
        from rl_jax import presets

        try:
            return presets.physics(self.algo, self.preset, self.env, self.backend, self.tuned)
        except ValueError as e:
            raise SweepError(f"sweep backend (--backend; auto: the task entry's, else native on a CPU, mjx elsewhere): "
                             f"{e}") from None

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


def _jsonable(x):
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, tuple):
        return list(x)
    return str(x)
