"""What keeping only the live physics fields buys a trainer (``physics_state="live"`` against
``"full"``, rl_jax.wrappers), side by side in one process on the comparison configurations:

    python benchmarks/physics_state.py --out physics_state.json            # a GPU: PPO ant, SAC halfcheetah
    python benchmarks/physics_state.py --ppo brax:inverted_pendulum:inverted_pendulum --sac none   # small, CPU

PPO: ``ppo_vs_brax.CONFIGS[name]`` (brax's published settings) as ``ppo_vs_brax.ours_config``
maps them; the rollout alone and a whole iteration, each the best of 3 after two warm-up calls.
SAC: ``sac_vs_brax.CONFIG`` (Playground's: 128 envs, 8 updates of batch 512 per env-batch step);
``--chunk`` iterations in one compiled call after a random prefill, per iteration.
Results are written after each measurement, so a run cut short keeps what it measured.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax

import envs
from ppo_stages import timed
from rl_jax import ppo, sac
from rl_jax.utils import as_float_arrays

MODES = ("full", "live")


def ppo_rows(env_name, config_name, out, save):
    import ppo_vs_brax

    env = envs.make(env_name)
    base, hp = ppo_vs_brax.ours_config(ppo_vs_brax.CONFIGS[config_name])
    hp = as_float_arrays(hp)
    for mode in MODES:
        trainer = ppo.make_trainer(env, dataclasses.replace(base, physics_state=mode))
        state = jax.jit(trainer.init)(jax.random.key(0), hp)
        t = time.perf_counter()
        rollout = jax.jit(trainer.rollout)
        jax.block_until_ready(rollout(state, jax.random.key(1)))
        row = {"algo": "ppo", "env": env_name, "config": config_name, "physics_state": mode,
               "live_fields": trainer.env.live_physics(state.env_state, jax.numpy.zeros((base.num_envs, env.action_size))),
               "rollout_compile_s": time.perf_counter() - t,
               "rollout_s": timed(rollout, state, jax.random.key(1)),
               "iteration_s": timed(jax.jit(trainer.iteration), state, hp)}
        row["live_fields"] = None if row["live_fields"] is None else [sum(row["live_fields"]), len(row["live_fields"])]
        row["env_steps_per_second"] = base.batch_size / row["iteration_s"]
        out.append(row)
        print(f"ppo {env_name} {mode:5s}: rollout {row['rollout_s'] * 1e3:8.1f} ms, iteration {row['iteration_s'] * 1e3:8.1f} ms "
              f"({row['env_steps_per_second']:,.0f} env steps/s; live fields {row['live_fields']})", flush=True)
        save()


def sac_rows(env_name, chunk, out, save):
    import sac_vs_brax
    from native_ceiling import _best

    env = envs.make(env_name)
    c = dict(sac_vs_brax.CONFIG)
    prefill = -(-c["min_replay_size"] // c["num_envs"])
    base, hp = sac_vs_brax.ours_config(c, (prefill + chunk) * c["num_envs"])
    for mode in MODES:
        trainer = sac.make_trainer(env, dataclasses.replace(base, physics_state=mode))
        state = jax.jit(trainer.init)(jax.random.key(0), hp)
        run = jax.jit(trainer.run, static_argnums=2)
        t = time.perf_counter()
        state, _ = run(state, hp, prefill)
        jax.block_until_ready(state)
        compile_s = time.perf_counter() - t
        ms = _best(lambda: jax.block_until_ready(run(state, hp, chunk)), 3) / chunk * 1e3
        row = {"algo": "sac", "env": env_name, "physics_state": mode, "prefill_call_s": compile_s,
               "iteration_ms": ms, "env_steps_per_second": c["num_envs"] / ms * 1e3}
        out.append(row)
        print(f"sac {env_name} {mode:5s}: iteration {ms:8.2f} ms ({row['env_steps_per_second']:,.0f} env steps/s)", flush=True)
        save()


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--ppo", default="brax:ant:ant", help="ENV:CONFIG (a ppo_vs_brax config), or none")
    p.add_argument("--sac", default="brax:halfcheetah", help="env for sac_vs_brax's config, or none")
    p.add_argument("--chunk", type=int, default=30)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    rows: list = []
    import brax_compat  # (benchmarks/ on the path, as for ppo_stages above)

    meta = {**brax_compat.meta(), "device": jax.devices()[0].device_kind, "args": vars(args)}

    def save():
        if args.out:
            with open(args.out, "w") as f:
                json.dump({**meta, "rows": rows}, f, indent=1)

    if args.ppo != "none":
        env_name, config_name = args.ppo.rsplit(":", 1)
        ppo_rows(env_name, config_name, rows, save)
    if args.sac != "none":
        sac_rows(args.sac, args.chunk, rows, save)


if __name__ == "__main__":
    main()
