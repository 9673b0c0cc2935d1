"""The PPO learner update alone, under variants that each change one thing, to find what bounds it.

On an H100 at brax's Ant configuration the update takes ~85 ms of a 330 ms iteration, while the
physics (with auto-reset) takes ~205 ms: so "PPO ≥ 75 % of the physics speed" needs the update
under ~45 ms even with a free rollout (``benchmarks/NOTES.md``). This times the update on a
synthetic batch of that configuration's shape (no env: random observations, rewards and 0.1 %
truncations; the update's work does not depend on the values) under:

- ``base``: the trainer's update as it is;
- ``flat_adam``: Adam over one flat parameter vector (``optax.flatten``): fewer, larger kernels;
- ``plain_gae``: GAE once per batch instead of recomputed in every minibatch
  (``recompute_advantages=False``, ours' default scheme; brax's recomputes);
- ``highest``: float32 matmuls at full precision (``jax.default_matmul_precision("highest")``): how
  much the TF32 default gains;
- ``bf16``: bfloat16 matmul inputs (``"bfloat16"``): what lower precision would gain (it changes
  the numerics; informative only);
- ``floor``: the value and policy networks' forward and backward on the same minibatches with a
  plain SGD step and nothing else: the matmul floor of the update's gradient steps;
- ``unroll``: every ``lax.scan`` in the update (epochs, minibatches, GAE) unrolled 8 steps per loop
  iteration, so the 4 × 32 gradient steps run as 16 loop iterations instead of 128: what a loop
  iteration's own cost (on a GPU, its launch and the predicate's trip to the host) adds.

Each variant's JSON entry also counts the ``while`` loops in its lowered program's text (a function
used in several places counts once; a scan no longer than its unroll has none).

    python benchmarks/learner_variants.py --num-envs 256 --rollout-length 20 --minibatches 8   # CPU-sized
    python benchmarks/learner_variants.py --out learner_variants.json                          # brax's Ant shape
"""

from __future__ import annotations

import argparse
import contextlib
import dataclasses
import json
import time
from unittest import mock

import jax
import jax.numpy as jnp
import optax

from rl_jax import distributions, networks, ppo
from rl_jax.types import Transition
from rl_jax.utils import as_float_arrays
import ppo_vs_brax  # brax's published configurations, as the comparisons map them (imports brax)
from ppo_stages import timed  # best of 3 after two untimed calls (benchmarks/ on the path)

VARIANTS = ("base", "flat_adam", "plain_gae", "highest", "bf16", "floor", "unroll")
UNROLL = 8


def synthetic_batch(key, T, B, obs_size, act_size) -> Transition:
    ks = jax.random.split(key, 5)
    obs = jax.random.normal(ks[0], (T, B, obs_size))
    action = jax.random.normal(ks[1], (T, B, act_size))
    loc, scale = jnp.zeros_like(action), jnp.ones_like(action)
    return Transition(obs=obs, action=action, reward=jax.random.normal(ks[2], (T, B)),
                      next_obs=jax.random.normal(ks[3], (T, B, obs_size)), termination=jnp.zeros((T, B)),
                      truncation=(jax.random.uniform(ks[4], (T, B)) < 1e-3).astype(jnp.float32),
                      log_prob=distributions.log_prob(action, loc, scale), loc=loc, scale=scale)


def floor_update(config: ppo.PPOConfig, obs_size: int, act_size: int):
    """Forward and backward of both networks on every minibatch, plain SGD, nothing else."""
    policy_net = networks.ppo_policy(config, act_size)
    value_net = networks.ValueNet(config.value_hidden, config.activation, config.kernel_init)
    n, m = config.batch_size, config.num_minibatches
    dummy = jnp.zeros((obs_size,))
    params = {"policy": policy_net.init(jax.random.key(0), dummy), "value": value_net.init(jax.random.key(1), dummy)}

    def loss(p, obs, act):
        loc, scale = policy_net.apply(p["policy"], obs)
        return jnp.mean(value_net.apply(p["value"], obs) ** 2) + jnp.mean((loc - act) ** 2 + scale)

    def update(params, batch: Transition, key):
        obs = batch.obs.reshape(n, obs_size)
        act = batch.action.reshape(n, act_size)

        def epoch(p, k):
            perm = jax.random.permutation(k, n)
            mbs = (obs[perm].reshape(m, n // m, obs_size), act[perm].reshape(m, n // m, act_size))

            def step(p, mb):
                g = jax.grad(loss)(p, *mb)
                return jax.tree_util.tree_map(lambda a, b: a - 1e-4 * b, p, g), None
            return jax.lax.scan(step, p, mbs)[0], None
        return jax.lax.scan(epoch, params, jax.random.split(key, config.num_epochs))[0]

    return params, update


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--num-envs", type=int, default=None, help="default: brax's Ant configuration's (4096)")
    p.add_argument("--rollout-length", type=int, default=None, help="default: the configuration's (80)")
    p.add_argument("--minibatches", type=int, default=None, help="default: the configuration's (32)")
    p.add_argument("--epochs", type=int, default=None, help="default: the configuration's (4)")
    p.add_argument("--obs-size", type=int, default=27, help="brax's ant: 27")
    p.add_argument("--action-size", type=int, default=8, help="brax's ant: 8")
    p.add_argument("--variants", default=",".join(VARIANTS))
    p.add_argument("--out", default=None)
    args = p.parse_args()
    variants = [v.strip() for v in args.variants.split(",") if v.strip()]
    bad = [v for v in variants if v not in VARIANTS]
    if bad:
        p.error(f"--variants: unknown {bad}; allowed: {list(VARIANTS)}")
    config, hp = ppo_vs_brax.ours_config(ppo_vs_brax.CONFIGS["ant"])
    sizes = {"num_envs": args.num_envs, "rollout_length": args.rollout_length,
             "num_minibatches": args.minibatches, "num_epochs": args.epochs}
    config = dataclasses.replace(config, **{k: v for k, v in sizes.items() if v is not None})
    hp = as_float_arrays(hp)
    batch = synthetic_batch(jax.random.key(2), config.rollout_length, config.num_envs, args.obs_size, args.action_size)
    out = {**ppo_vs_brax.brax_compat.meta(), "device": jax.devices()[0].device_kind,
           "args": vars(args), "config": dataclasses.asdict(config), "update_s": {}}
    adam = ppo._optimizer
    scan = jax.lax.scan

    def unrolled_scan(*a, **kw):  # every scan traced under the patch; one that sets its own unroll keeps it
        kw.setdefault("unroll", UNROLL)
        return scan(*a, **kw)
    for i, v in enumerate(variants):
        ctx = {"highest": lambda: jax.default_matmul_precision("highest"),
               "bf16": lambda: jax.default_matmul_precision("bfloat16"),
               "flat_adam": lambda: mock.patch.object(ppo, "_optimizer",
                                                      lambda c, h: optax.flatten(adam(c, h))),
               "unroll": lambda: mock.patch.object(jax.lax, "scan", unrolled_scan)}.get(v, contextlib.nullcontext)
        with ctx():
            t0 = time.perf_counter()
            if v == "floor":
                params, upd = floor_update(config, args.obs_size, args.action_size)
                fn, fargs = jax.jit(upd), (params, batch, jax.random.key(4))
            else:
                cfg = dataclasses.replace(config, recompute_advantages=False) if v == "plain_gae" else config
                learner = ppo.make_learner(cfg, args.obs_size, args.action_size)
                state = jax.jit(learner.init)(jax.random.key(0), hp)
                fn, fargs = jax.jit(learner.update), (state, batch, hp, jax.random.key(4))
            lowered = fn.lower(*fargs)
            loops = lowered.as_text().count("stablehlo.while")
            compiled = lowered.compile()
            compile_s = time.perf_counter() - t0
            s = timed(compiled, *fargs)
        # a variant named twice (--variants base,floor,base) is kept as base, base#2, ...: a repeat
        # measures the run-to-run spread, and must not overwrite the first
        n = variants[:i + 1].count(v)
        name = v if n == 1 else f"{v}#{n}"
        out["update_s"][name] = {"s": s, "compile_s": compile_s, "while_loops": loops}
        base = out["update_s"].get("base", {}).get("s")
        rel = f"  ({s / base:.2f}× base)" if base else ""
        print(f"{name:10s} {s * 1e3:9.2f} ms   compile {compile_s:5.1f} s   {loops:2d} while loops{rel}", flush=True)
        if args.out:
            with open(args.out, "w") as f:
                json.dump(out, f, indent=1)
    return out


if __name__ == "__main__":
    main()
