"""Compiled programs of a chunk of runs, split over a 1-D device mesh, cached across sweeps in one
process: every hyperparameter is a batched argument, so sweeps that vary different ones share a program."""

from __future__ import annotations

import dataclasses
import json
import time
from typing import Any, Callable, Dict, Optional, Sequence

import numpy as np

from rl_jax.config import make_env
from rl_jax.sweep.expand import Configuration
from rl_jax.sweep.spec import SweepSpec, _jsonable


def _measured_bytes(compiled) -> Optional[int]:
    try:
        ma = compiled.memory_analysis()
    except Exception:  # not every backend reports it
        return None
    if ma is None:
        return None
    return int(ma.argument_size_in_bytes + ma.output_size_in_bytes + ma.temp_size_in_bytes - ma.alias_size_in_bytes)


@dataclasses.dataclass
class Program:
    """The compiled program of ``chunk`` runs of one group, and what its chunks are trained with."""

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


def make_trainer(spec: SweepSpec, conf: Configuration):
    """``(env, trainer)`` of the program that trains ``conf``."""
    from rl_jax import ppo, sac

    env = make_env(spec.env, conf.env_updates, spec.physics_backend())
    return env, {"ppo": ppo, "sac": sac}[spec.algo].make_trainer(env, conf.program_config)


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
    key = (spec.algo, spec.env, spec.physics_backend(),
           json.dumps([fields, conf.env_updates], sort_keys=True, default=_jsonable))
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
        cache_key = (spec.algo, spec.env, spec.physics_backend(), conf.static_key, chunk, seg, n)
        if cache_key in _PROGRAMS:
            program = _PROGRAMS[cache_key]
            if spec.eval_episodes and spec.eval_episodes not in program.evaluate:
                program.evaluate[spec.eval_episodes] = _make_evaluate(program.env, program.trainer, spec.eval_episodes,
                                                                      program.sharding)
            return program
        t0 = time.perf_counter()
        env, trainer = make_trainer(spec, conf)
        hp = _batched_hp(spec.algo, [conf.program_hp] * chunk, env.action_size)
        keys = _keys(range(chunk), 0)
        # runs are initialised one by one and stacked, not by jit(vmap(init)): that never
        # finished compiling for the PPO trainer on the CPU runtime (benchmarks/NOTES.md)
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
