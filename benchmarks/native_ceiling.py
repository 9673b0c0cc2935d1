"""The native backend against its physical limit: env steps/s inside a compiled scan vs raw
``mujoco.rollout`` for the same model, batch and thread count (target: >= 70 %).

For every task and batch size, three figures, each the best of ``--repeats`` timed calls after
a warm-up call (so no compilation and no weak-type recompilation is timed):

* ``rollout``: ``mujoco.rollout.Rollout(nthread=N).rollout`` called from Python in a loop,
  ``--steps`` env steps of ``frame_skip`` substeps each, state fed back, outputs preallocated,
  from the very start states and with the very controls the scan uses (so both do the same
  physics work; the script checks that their final float64 states are equal): what MuJoCo
  alone does, the ceiling;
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


def raw_rollout_sps(env, state, ctrl, threads, repeats):
    """``mujoco.rollout`` alone from the same start states with the same controls as the scan.

    Returns the throughput and the final float64 states (which must equal the scan's).
    """
    inner = env.unwrapped
    m = inner.mj_model
    num_envs = state.obs.shape[0]
    steps = ctrl.shape[0]
    nthread = threads if threads > 1 else 0
    pool = mj_rollout.Rollout(nthread=nthread)
    datas = [mujoco.MjData(m) for _ in range(max(1, nthread))]
    models = [m] * num_envs
    nstate = mujoco.mj_stateSize(m, mujoco.mjtState.mjSTATE_FULLPHYSICS)
    control = np.repeat(np.asarray(ctrl, np.float64)[:, :, None, :], inner.frame_skip, axis=2)  # [steps, envs, substeps, nu]
    out_state = np.empty((num_envs, inner.frame_skip, nstate))
    out_sens = np.empty((num_envs, inner.frame_skip, m.nsensordata)) if m.nsensordata else None
    start = np.ascontiguousarray(np.asarray(state.physics.full_state)).view(np.float64)
    final = {}

    def run():
        s = start
        for t in range(steps):
            pool.rollout(models, datas, s, control[t], control_spec=mujoco.mjtState.mjSTATE_CTRL,
                         skip_checks=True, nstep=inner.frame_skip, state=out_state, sensordata=out_sens)
            s = np.ascontiguousarray(out_state[:, -1])
        final["state"] = s

    sps = num_envs * steps / _best(run, repeats)
    pool.close()
    return sps, final["state"]


def scan_sps(env, state, key, steps, repeats):
    num_envs = state.obs.shape[0]
    step = jax.vmap(env.step)

    @jax.jit
    def run(state, key):
        def body(s, k):
            a = jax.random.uniform(k, (num_envs, env.action_size), minval=-1.0, maxval=1.0)
            s = step(s, a)
            return s, s.physics.ctrl  # the applied controls, for the raw rollout to replay

        final, ctrl = jax.lax.scan(body, state, jax.random.split(key, steps))
        return final.physics, ctrl

    t = time.perf_counter()
    final = jax.block_until_ready(run(state, key))
    compile_s = time.perf_counter() - t
    best = _best(lambda: jax.block_until_ready(run(state, key)), repeats)
    assert run._cache_size() == 1, "recompiled: the timing would include compilation"
    return num_envs * steps / best, compile_s, final


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", action="append", default=None, help="task (repeatable; default: all)")
    p.add_argument("--num-envs", type=int, action="append", default=None,
                   help=f"batch size (repeatable; default: {BATCHES})")
    p.add_argument("--steps", type=int, default=None,
                   help="env steps per timed call (default: max(50, 25600 / num_envs), so that a call of a "
                        "small batch is not over in a few ms, where the scheduler's noise decides the ratio)")
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--threads", type=int, default=None, help="default: the cores available")
    p.add_argument("--mjx", action="store_true", help="also time the MJX backend (slow to compile on CPU)")
    p.add_argument("--out", default=None, help="JSON path (default benchmarks/results/native_ceiling_<backend>.json)")
    args = p.parse_args()
    threads = args.threads or available_cores()
    rows = []
    out = args.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                   f"native_ceiling_{jax.default_backend()}.json")
    print(f"native backend, {threads} threads, MuJoCo {mujoco.__version__}, jax {jax.__version__} "
          f"on {jax.default_backend()}; {args.steps or 'max(50, 25600 / num_envs)'} env steps per call, "
          f"best of {args.repeats}", flush=True)
    for name in args.env or envs.names():
        for n in args.num_envs or BATCHES:
            native = envs.make(name, backend="native", num_threads=threads)
            steps = args.steps or max(50, -(-25600 // n))
            row = {"env": name, "num_envs": n, "threads": threads, "steps": steps,
                   "frame_skip": native.unwrapped.frame_skip}
            state = jax.jit(jax.vmap(native.reset))(jax.random.split(jax.random.key(0), n))
            key = jax.random.key(1)
            row["native_sps"], row["native_compile_s"], (final, ctrl) = scan_sps(native, state, key, steps,
                                                                                 args.repeats)
            row["rollout_sps"], raw_final = raw_rollout_sps(native, state, ctrl, threads, args.repeats)
            # the same computation: the scan's float64 states equal the raw rollout's
            np.testing.assert_array_equal(np.asarray(final.full_state).view(np.float64), raw_final)
            row["native_over_rollout"] = row["native_sps"] / row["rollout_sps"]
            line = (f"{name:17s} {n:5d} envs: rollout {row['rollout_sps']:>11,.0f}  native in scan "
                    f"{row['native_sps']:>11,.0f} ({100 * row['native_over_rollout']:5.1f} %)")
            if args.mjx:
                mjx = envs.make(name, backend="mjx")
                mjx_state = jax.jit(jax.vmap(mjx.reset))(jax.random.split(jax.random.key(0), n))
                row["mjx_sps"], row["mjx_compile_s"], _ = scan_sps(mjx, mjx_state, key, steps, args.repeats)
                line += f"  mjx {row['mjx_sps']:>10,.0f}"
            print(line + " env steps/s", flush=True)
            rows.append(row)
            save(out, rows)  # after every row, so a run stopped at its time limit keeps what it measured
    print(f"wrote {out}")


def save(out, rows):
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from brax_compat import meta

    with open(out, "w") as f:
        json.dump({**meta(), "machine_cores": os.cpu_count(), "rows": rows}, f, indent=2)


if __name__ == "__main__":
    main()
