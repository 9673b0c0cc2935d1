"""Where the first PPO update's KL comes from: brax's configuration (scaled to the CPU) on our
halfcheetah, its first iterations' KL from the collecting policy under brax's initialisation and
ours, and with a learning rate of 1e-12, at which only the observation statistics (folded in
before the update's steps) can move the policy. ``--variants behaviour`` compares instead, under
brax's initialisation, the behaviour policy taken under the statistics it collected with
(``behaviour_stats="collected"``) and under the updated ones (``"updated"``), and ours.

    python benchmarks/first_update_kl.py --out benchmarks/results/cpu/first_update_kl_halfcheetah.json
    python benchmarks/first_update_kl.py --variants behaviour --config humanoid_cpu --env humanoid \
        --iterations 10 --out benchmarks/results/cpu/first_update_kl_behaviour_humanoid.json

Per run and iteration: ``kl`` (the mean over the update's minibatches of KL(π_old || π) before
each step), ``policy_kl`` (after the update, over the batch), ``clip_fraction``, ``entropy``,
and with ``"updated"`` ``stats_kl`` (how far the updated statistics moved the collecting policy).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import os
import sys

import jax
import numpy as np

sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
import brax_compat  # noqa: E402
import envs  # noqa: E402
import ppo_vs_brax  # noqa: E402
from rl_jax import ppo  # noqa: E402
from rl_jax.utils import as_float_arrays  # noqa: E402

VARIANTS = {  # (kernel_init, learning_rate or None: the configuration's, behaviour_stats)
    "init": [("lecun_uniform", 1e-12, "collected"), ("lecun_uniform", None, "collected"),
             ("orthogonal", 1e-12, "collected"), ("orthogonal", None, "collected")],
    "behaviour": [("lecun_uniform", None, "collected"), ("lecun_uniform", None, "updated"),
                  ("orthogonal", None, "collected")],
}


def first_iterations(env, c, kernel, lr, behaviour, seeds, iterations):
    config, hp = ppo_vs_brax.ours_config(c)
    config = dataclasses.replace(config, kernel_init=kernel, behaviour_stats=behaviour)
    hp = as_float_arrays(hp if lr is None else hp.replace(learning_rate=lr))
    trainer = ppo.make_trainer(env, config)
    init, run = jax.jit(trainer.init), jax.jit(lambda s, h: trainer.run(s, h, iterations))
    out = []
    for seed in seeds:
        _, m = run(init(jax.random.key(seed), hp), hp)
        out.append({"seed": seed, **{k: [round(float(x), 5) for x in np.asarray(m[k])]
                                     for k in ("kl", "policy_kl", "clip_fraction", "entropy", "stats_kl") if k in m}})
    return out


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--config", default="halfcheetah_cpu", choices=sorted(ppo_vs_brax.CONFIGS))
    p.add_argument("--env", default="halfcheetah")
    p.add_argument("--seeds", type=int, default=2)
    p.add_argument("--iterations", type=int, default=3)
    p.add_argument("--variants", default="init", choices=sorted(VARIANTS))
    p.add_argument("--out", default=None)
    args = p.parse_args()
    if args.seeds < 1 or args.iterations < 1:
        p.error("--seeds and --iterations must be positive")
    c = ppo_vs_brax.CONFIGS[args.config]
    env = envs.make(args.env, episode_length=c["episode_length"])
    runs = []
    for kernel, lr, behaviour in VARIANTS[args.variants]:
        rows = first_iterations(env, c, kernel, lr, behaviour, range(args.seeds), args.iterations)
        runs.append({"kernel_init": kernel, "learning_rate": lr or c["learning_rate"], "behaviour_stats": behaviour,
                     "seeds": rows})
        kl = ", ".join(f"{r['kl'][0]:.3f}" for r in rows)
        after = ", ".join(f"{r['policy_kl'][0]:.4f}" for r in rows)
        entropy = "; ".join(" ".join(f"{x:.2f}" for x in r["entropy"]) for r in rows)
        print(f"{kernel:14s} lr {lr or c['learning_rate']:g} {behaviour}: first iteration's kl {kl}, "
              f"policy_kl {after}; entropy by iteration {entropy}", flush=True)
    result = {**brax_compat.meta(), "config": args.config, "env": args.env, "iterations": args.iterations,
              "variants": args.variants, "runs": runs}
    if args.out:
        os.makedirs(os.path.dirname(os.path.abspath(args.out)), exist_ok=True)
        with open(args.out, "w") as f:
            json.dump(result, f, indent=2)


if __name__ == "__main__":
    sys.exit(main())
