"""Training throughput against the env batch and against the number of vmapped seeds.

For each ``num_envs`` in ``--num-envs``: rl_jax's training throughput (env steps per second,
learning included, compilation excluded), its compile time, its compiled program's memory
(XLA's own accounting of arguments + outputs + temporaries; on a GPU also the allocator's peak),
and the physics ceiling at the same batch (random actions through the same auto-resetting
``BatchedEnv``), so ``overhead = training / physics`` says how much of the physics speed the
trainer keeps. For each ``S`` in ``--seeds``: ``S`` independent runs vmapped in one program
at the first ``num_envs``, counted as ``S × num_envs`` env steps per step.

    python benchmarks/scaling.py --algo ppo --env cartpole --num-envs 16 --num-envs 64 --seeds 1 --seeds 4
"""

from __future__ import annotations

import argparse
import json
import os
import time

import jax
import jax.numpy as jnp

import envs
from rl_jax import ppo, sac
from rl_jax.utils import as_float_arrays

try:  # run as a script (benchmarks/ on sys.path) or imported as benchmarks.scaling
    import brax_compat
    import physics_ceiling
except ImportError:  # pragma: no cover
    from benchmarks import brax_compat, physics_ceiling


def make(algo: str, env, num_envs: int, rollout_length: int):
    if algo == "ppo":
        config = ppo.PPOConfig(num_envs=num_envs, rollout_length=rollout_length, num_epochs=4, num_minibatches=4)
        hp = as_float_arrays(ppo.PPOHyperparams())
        trainer = ppo.make_trainer(env, config)
        return trainer, hp, num_envs * rollout_length
    config = sac.SACConfig(num_envs=num_envs, steps_per_iteration=1, updates_per_iteration=8, batch_size=512,
                           buffer_capacity=max(num_envs * 64, 65536), warmup_steps=0)
    hp = as_float_arrays(sac.SACHyperparams())
    return sac.make_trainer(env, config), hp, num_envs


def memory(compiled) -> int | None:
    try:
        m = compiled.memory_analysis()
        return int(m.argument_size_in_bytes + m.output_size_in_bytes + m.temp_size_in_bytes
                   - m.alias_size_in_bytes)
    except Exception:  # noqa: BLE001 - not every backend reports it
        return None


def device_peak() -> int | None:
    stats = jax.devices()[0].memory_stats() or {}
    return stats.get("peak_bytes_in_use")


def training(algo: str, env_name: str, num_envs: int, seeds: int, iterations: int, rollout_length: int,
             repeats: int = 3) -> dict:
    env = envs.make(env_name)
    trainer, hp, steps_per_iter = make(algo, env, num_envs, rollout_length)

    def init(keys):
        # One compiled init per seed, stacked: jit(vmap(trainer.init)) over 2+ seeds deadlocked in
        # XLA's CPU runtime here (jax 0.10.2; all worker threads idle, the output never ready).
        one = jax.jit(lambda k: trainer.init(k, hp))
        return jax.tree_util.tree_map(lambda *xs: jnp.stack(xs), *[one(k) for k in keys])

    def run(state):
        return jax.vmap(lambda s: trainer.run(s, hp, iterations))(state)

    keys = jax.random.split(jax.random.key(0), seeds)
    t = time.perf_counter()
    state = init(keys)
    compiled = jax.jit(run, donate_argnums=0).lower(state).compile()
    compile_s = time.perf_counter() - t
    state, m = compiled(state)  # warm-up
    jax.block_until_ready(m)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        state, m = compiled(state)
        jax.block_until_ready(m)
        best = min(best, time.perf_counter() - t)
    return {"algo": algo, "env": env_name, "num_envs": num_envs, "seeds": seeds,
            "sps": seeds * iterations * steps_per_iter / best, "compile_s": compile_s,
            "program_bytes": memory(compiled), "device_peak_bytes": device_peak()}


def physics(env_name: str, num_envs: int, steps: int) -> float:
    """The physics ceiling at this batch: random actions through the same auto-resetting env."""
    return physics_ceiling.measure(env_name, num_envs, steps, modes=("batched",))["batched_sps"]


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algo", choices=("ppo", "sac"), default="ppo")
    p.add_argument("--env", default="cartpole")
    p.add_argument("--num-envs", type=int, action="append", default=None)
    p.add_argument("--seeds", type=int, action="append", default=None)
    p.add_argument("--iterations", type=int, default=None,
                   help="iterations per timed call (default: PPO 4, SAC 64)")
    p.add_argument("--rollout-length", type=int, default=64, help="PPO steps per env per iteration")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    iterations = args.iterations or (4 if args.algo == "ppo" else 64)
    num_envs = args.num_envs or [16, 64, 256]
    rows = []

    def save():
        if args.out:
            os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
            with open(args.out, "w") as f:
                json.dump({**brax_compat.meta(), "iterations_per_call": iterations, "rows": rows}, f, indent=2)

    for n in num_envs:
        r = training(args.algo, args.env, n, 1, iterations, args.rollout_length)
        steps = args.rollout_length if args.algo == "ppo" else iterations
        r["physics_sps"] = physics(args.env, n, steps)
        r["overhead"] = r["sps"] / r["physics_sps"]
        rows.append(r)
        save()
        print(f"{args.algo} {args.env} {n:6d} envs: {r['sps']:>11,.0f} env steps/s training, physics "
              f"{r['physics_sps']:>11,.0f} (keeps {100 * r['overhead']:.0f} %), compile {r['compile_s']:.1f} s",
              flush=True)
    for s in args.seeds or []:
        r = training(args.algo, args.env, num_envs[0], s, iterations, args.rollout_length)
        rows.append(r)
        save()
        print(f"{args.algo} {args.env} {num_envs[0]:6d} envs x {s:3d} seeds: {r['sps']:>11,.0f} env steps/s",
              flush=True)


if __name__ == "__main__":
    main()
