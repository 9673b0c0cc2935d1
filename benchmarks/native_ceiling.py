"""The native backend against its physical limit: env steps/s inside a compiled scan vs raw
``mujoco.rollout`` for the same model, batch and thread count (target: >= 70 %).

For every task and batch size, three figures, each the best of ``--repeats`` timed calls after
a warm-up call (so no compilation and no weak-type recompilation is timed):

* ``rollout``: ``mujoco.rollout.Rollout(nthread=N).rollout`` called from Python in a loop,
  ``--steps`` env steps of ``frame_skip`` substeps each, state fed back, fixed random controls,
  outputs preallocated: what MuJoCo alone does, the ceiling;
* ``native``: ``jax.lax.scan`` over ``--steps`` of ``jax.vmap(env.step)`` on the native
  backend with random actions drawn inside the scan (observations, rewards and terminations
  included, no auto-reset), one compiled call;
* ``mjx`` (with ``--mjx``): the same scan on the MJX backend, for the CPU table.

    python benchmarks/native_ceiling.py                       # every task, batches 64..4096
    python benchmarks/native_ceiling.py --env hopper --num-envs 256 --mjx
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import mujoco
import numpy as np
from mujoco import rollout as mj_rollout

sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

import envs  # noqa: E402
from envs.native import available_cores  # noqa: E402

BATCHES = (64, 256, 1024, 4096)


def _best(fn, repeats):
    fn()  # warm-up
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t)
    return best


def raw_rollout_sps(env, num_envs, steps, threads, repeats):
    inner = env.unwrapped
    m = inner.mj_model
    nthread = threads if threads > 1 else 0
    pool = mj_rollout.Rollout(nthread=nthread)
    datas = [mujoco.MjData(m) for _ in range(max(1, nthread))]
    models = [m] * num_envs
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS
    nstate = mujoco.mj_stateSize(m, full)
    d = mujoco.MjData(m)
    state0 = np.empty(nstate)
    mujoco.mj_getState(m, d, state0, full)
    rng = np.random.default_rng(0)
    lo, hi = m.actuator_ctrlrange[:, 0], m.actuator_ctrlrange[:, 1]
    control = rng.uniform(lo, hi, size=(steps, num_envs, inner.frame_skip, m.nu))
    out_state = np.empty((num_envs, inner.frame_skip, nstate))
    out_sens = np.empty((num_envs, inner.frame_skip, m.nsensordata)) if m.nsensordata else None
    start = np.tile(state0, (num_envs, 1))

    def run():
        s = start
        for t in range(steps):
            pool.rollout(models, datas, s, control[t], control_spec=mujoco.mjtState.mjSTATE_CTRL,
                         skip_checks=True, nstep=inner.frame_skip, state=out_state, sensordata=out_sens)
            s = np.ascontiguousarray(out_state[:, -1])

    sps = num_envs * steps / _best(run, repeats)
    pool.close()
    return sps


def scan_sps(env, num_envs, steps, repeats):
    step = jax.vmap(env.step)

    @jax.jit
    def run(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            return step(s, a), None

        return jax.lax.scan(body, state, jax.random.split(key, steps))[0].obs

    state = jax.jit(jax.vmap(env.reset))(jax.random.split(jax.random.key(0), num_envs))
    key = jax.random.key(1)
    t = time.perf_counter()
    jax.block_until_ready(run(state, key))
    compile_s = time.perf_counter() - t
    best = _best(lambda: jax.block_until_ready(run(state, key)), repeats)
    assert run._cache_size() == 1, "recompiled: the timing would include compilation"
    return num_envs * steps / best, compile_s


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", action="append", default=None, help="task (repeatable; default: all)")
    p.add_argument("--num-envs", type=int, action="append", default=None,
                   help=f"batch size (repeatable; default: {BATCHES})")
    p.add_argument("--steps", type=int, default=50, help="env steps per timed call")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=None, help="default: the cores available")
    p.add_argument("--mjx", action="store_true", help="also time the MJX backend (slow to compile on CPU)")
    p.add_argument("--out", default=None, help="JSON path (default benchmarks/results/native_ceiling_<backend>.json)")
    args = p.parse_args()
    threads = args.threads or available_cores()
    rows = []
    print(f"native backend, {threads} threads, MuJoCo {mujoco.__version__}, jax {jax.__version__} "
          f"on {jax.default_backend()}; {args.steps} env steps per call, best of {args.repeats}", flush=True)
    for name in args.env or envs.names():
        for n in args.num_envs or BATCHES:
            native = envs.make(name, backend="native", num_threads=threads)
            row = {"env": name, "num_envs": n, "threads": threads, "steps": args.steps,
                   "frame_skip": native.unwrapped.frame_skip}
            row["rollout_sps"] = raw_rollout_sps(native, n, args.steps, threads, args.repeats)
            row["native_sps"], row["native_compile_s"] = scan_sps(native, n, args.steps, args.repeats)
            row["native_over_rollout"] = row["native_sps"] / row["rollout_sps"]
            line = (f"{name:17s} {n:5d} envs: rollout {row['rollout_sps']:>11,.0f}  native in scan "
                    f"{row['native_sps']:>11,.0f} ({100 * row['native_over_rollout']:5.1f} %)")
            if args.mjx:
                row["mjx_sps"], row["mjx_compile_s"] = scan_sps(envs.make(name, backend="mjx"), n, args.steps,
                                                                args.repeats)
                line += f"  mjx {row['mjx_sps']:>10,.0f}"
            print(line + " env steps/s", flush=True)
            rows.append(row)
    out = args.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                   f"native_ceiling_{jax.default_backend()}.json")
    with open(out, "w") as f:
        json.dump({"machine_cores": os.cpu_count(), "mujoco": mujoco.__version__, "jax": jax.__version__,
                   "date": time.strftime("%Y-%m-%d"), "rows": rows}, f, indent=2)
    print(f"wrote {out}")


if __name__ == "__main__":
    main()
