"""The physics ceiling: vectorized env steps per second with random actions in a compiled scan.

Two figures per task and batch size: ``raw`` (``jax.vmap(env.step)``, no resets) and
``batched`` (rl_jax's :class:`~rl_jax.wrappers.BatchedEnv`, with auto-reset and episode
bookkeeping), so a trainer's throughput can be read against what the physics alone allows.
``raw`` steps every env on past the end of its episode, into states a trainer never visits
(a fallen pole, a cart at its rail): on a task whose episodes random actions end early it can
be the slower of the two, and ``batched`` is then the ceiling to read (benchmarks/NOTES.md).

    python benchmarks/physics_ceiling.py --env brax:ant --num-envs 4096 --steps 100
    python benchmarks/physics_ceiling.py --env hopper --backend mjx   # our task on MJX (default: auto)
"""

from __future__ import annotations

import argparse
import json
import time

import jax

import envs
from rl_jax.wrappers import BatchedEnv

try:
    from brax_compat import meta
except ImportError:  # pragma: no cover
    from benchmarks.brax_compat import meta


def scans(env, benv: BatchedEnv, steps: int):
    """``(raw, batched)``: functions of a ``benv`` state and a key that take ``steps`` random-action
    steps in a ``lax.scan`` and return the last observation; ``raw`` steps ``jax.vmap(env.step)``
    alone (the state's own ``BatchedEnv`` info stripped, no resets), ``batched`` goes through
    ``benv.step`` (auto-reset and episode bookkeeping)."""
    own = ("reset_key", "final_obs", "episode_return", "episode_length", "final_return", "final_length")

    def actions(k):
        return jax.random.uniform(k, (benv.num_envs, env.action_size), minval=-1.0, maxval=1.0)

    def raw(state, key):
        inner = state.replace(info={k: v for k, v in state.info.items() if k not in own})
        return jax.lax.scan(lambda s, k: (jax.vmap(env.step)(s, actions(k)), None), inner,
                            jax.random.split(key, steps))[0].obs

    def batched(state, key):
        return jax.lax.scan(lambda s, k: (benv.step(s, actions(k)), None), state, jax.random.split(key, steps))[0].obs

    return raw, batched


def measure(name: str, num_envs: int, steps: int, repeats: int = 3, backend: str = "auto",
            modes=("raw", "batched")) -> dict:
    env = envs.make(name, backend=backend)
    benv = BatchedEnv(env, num_envs)
    raw, batched = (jax.jit(f) for f in scans(env, benv, steps))
    state = jax.jit(benv.reset)(jax.random.key(0))
    out = {"env": name, "num_envs": num_envs, "steps": steps, "physics": envs.describe_backend(env)}
    for label, fn in ((m, {"raw": raw, "batched": batched}[m]) for m in modes):
        t = time.perf_counter()
        jax.block_until_ready(fn(state, jax.random.key(1)))
        out[f"{label}_compile_s"] = time.perf_counter() - t
        best = float("inf")
        for r in range(repeats):
            t = time.perf_counter()
            jax.block_until_ready(fn(state, jax.random.key(2 + r)))
            best = min(best, time.perf_counter() - t)
        out[f"{label}_sps"] = num_envs * steps / best
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", action="append", default=None)
    p.add_argument("--num-envs", type=int, action="append", default=None)
    p.add_argument("--steps", type=int, default=100)
    p.add_argument("--backend", default="auto", help="physics of our own tasks: auto, native or mjx")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    rows = []
    for name in args.env or ["cartpole"]:
        for n in args.num_envs or [256]:
            r = measure(name, n, args.steps, backend=args.backend)
            rows.append(r)
            print(f"{name:22s} {n:6d} envs ({r['physics']}): raw {r['raw_sps']:>12,.0f} env steps/s, with auto-reset "
                  f"{r['batched_sps']:>12,.0f}", flush=True)
            save(args.out, rows)


def save(out, rows):
    if out:
        with open(out, "w") as f:
            json.dump({**meta(), "device": str(jax.devices()[0]), "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
