"""Where rl_jax's PPO compile time goes: the trainer's program split into its parts, each
lowered and compiled in a fresh process (so no cache helps), with optional XLA flag variants.

    python benchmarks/compile_time.py --config ant --out compile_ant.json            # a GPU (4096 envs)
    python benchmarks/compile_time.py --config ant --num-envs 64 --batch-size 64 --minibatches 4   # this CPU

Parts: ``physics`` (a scan of the unbatched env's step over ``rollout_length`` steps, vmapped),
``batched_env`` (the same through ``BatchedEnv``: auto-reset and episode bookkeeping),
``policy_rollout`` (+ the policy choosing the actions, no transitions kept), ``rollout`` (policy + ``BatchedEnv`` + transitions, what ``iteration`` scans), ``learner``
(``learner.update`` on a batch of the rollout's shape), ``run`` (``trainer.run`` of one
iteration: the program the trainer compiles). ``--flags`` adds a variant of ``run`` with
those XLA flags (e.g. ``--xla_gpu_autotune_level=0``).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
PARTS = ("physics", "batched_env", "policy_rollout", "rollout", "learner", "run")


def measure(part: str, args) -> dict:
    import jax

    import envs
    import ppo_vs_brax
    from ppo_stages import stage_functions
    from rl_jax import ppo
    from rl_jax.utils import as_float_arrays

    c = dict(ppo_vs_brax.CONFIGS[args.config])
    for k, v in (("num_envs", args.num_envs), ("batch_size", args.batch_size), ("num_minibatches", args.minibatches)):
        if v:
            c[k] = v
    config, hp = ppo_vs_brax.ours_config(c)
    hp = as_float_arrays(hp)
    env = envs.make(f"brax:{args.config.split('_')[0]}")
    trainer = ppo.make_trainer(env, config)
    state = jax.eval_shape(trainer.init, jax.random.key(0), hp)
    B, T = config.num_envs, config.rollout_length
    stages = stage_functions(trainer, env)
    if part == "learner":
        batch = jax.eval_shape(stages["rollout"], state, state.key)[1][0]
        fn, fargs = jax.jit(trainer.learner.update), (state.learner, batch, hp, jax.random.key(1))
    elif part == "run":
        fn, fargs = jax.jit(trainer.run, static_argnums=2), (state, hp, 1)
    else:
        fn, fargs = jax.jit(stages[part]), (state, state.key)
    t0 = time.perf_counter()
    lowered = fn.lower(*fargs)
    t1 = time.perf_counter()
    lowered.compile()
    t2 = time.perf_counter()
    return {"part": part, "lower_s": t1 - t0, "compile_s": t2 - t1, "device": jax.devices()[0].device_kind,
            "num_envs": B, "rollout_length": T}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="ant", help="one of ppo_vs_brax.CONFIGS")
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--batch-size", type=int, default=None)
    p.add_argument("--minibatches", type=int, default=None)
    p.add_argument("--parts", default=",".join(PARTS))
    p.add_argument("--flags", action="append", default=[], help="XLA_FLAGS for an extra variant of 'run'")
    p.add_argument("--part", default=None, help=argparse.SUPPRESS)  # the child process
    p.add_argument("--out", default=None)
    args = p.parse_args()
    if args.part:
        print("RESULT " + json.dumps(measure(args.part, args)), flush=True)
        return
    env = dict(os.environ, PYTHONPATH=os.pathsep.join(filter(None, [os.path.dirname(HERE), HERE, os.environ.get("PYTHONPATH")])))
    base = [sys.executable, os.path.abspath(__file__), "--config", args.config]
    for k in ("num_envs", "batch_size", "minibatches"):
        if getattr(args, k):
            base += [f"--{k.replace('_', '-')}", str(getattr(args, k))]
    jobs = [(part, "") for part in args.parts.split(",")] + [("run", f) for f in args.flags]
    rows = []
    for part, flags in jobs:
        e = dict(env, XLA_FLAGS=(env.get("XLA_FLAGS", "") + " " + flags).strip()) if flags else env
        proc = subprocess.run(base + ["--part", part], env=e, capture_output=True, text=True)
        line = next((ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")), None)
        if line is None:
            print(f"{part} {flags}: failed\n{proc.stderr[-2000:]}", flush=True)
            continue
        row = dict(json.loads(line[7:]), xla_flags=flags)
        rows.append(row)
        print(f"{part:12s} {flags:34s} lower {row['lower_s']:6.1f} s   compile {row['compile_s']:6.1f} s", flush=True)
        if args.out:
            with open(args.out, "w") as f:
                json.dump({"config": args.config, "rows": rows}, f, indent=1)


if __name__ == "__main__":
    main()
