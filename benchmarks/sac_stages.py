"""Where a SAC iteration's time goes: the env step (policy + physics + buffer write) against
the gradient updates, and optionally the ops that take the time (a ``jax.profiler`` trace of
whole iterations, summarised per op).

    python benchmarks/sac_stages.py --env brax:inverted_pendulum
    python benchmarks/sac_stages.py --env brax:halfcheetah --trace /tmp/trace --out stages.json   # a GPU

The configuration is ``sac_vs_brax.CONFIG`` (Playground's: 128 envs, batch 512, 8 updates per
env-batch step) mapped by ``sac_vs_brax.ours_config``. Timed, after a random prefill: ``--chunk``
whole iterations in one compiled scan with ``updates_per_iteration`` 8 and 1 (their difference is
7 updates inside the loop), and the same number of learner updates alone on batches sampled
from the filled buffer.
"""

from __future__ import annotations

import argparse
import dataclasses
import json

import jax

import envs
from native_ceiling import _best  # a warm-up call, then the best of n
from rl_jax import sac


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="brax:inverted_pendulum")
    p.add_argument("--chunk", type=int, default=50, help="iterations per timed call")
    p.add_argument("--trace", default=None, help="profile one timed call into this folder and print the top ops")
    p.add_argument("--update-gate", default=None, choices=list(sac.UPDATE_GATES),
                   help="SACConfig.update_gate (default: the config's own, auto)")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    import brax_compat
    import sac_vs_brax  # imports brax's trainers (benchmarks/ on the path)

    env = envs.make(args.env)
    out = {**brax_compat.meta(), "args": vars(args), "device": jax.devices()[0].device_kind}
    c = dict(sac_vs_brax.CONFIG)
    prefill = -(-c["min_replay_size"] // c["num_envs"])
    # every timed call starts again from the prefilled state, so it writes at most `chunk` rows
    # after the prefill's: the buffer never wraps (as in sac_vs_brax, capacity = the run's steps)
    capacity = (prefill + args.chunk) * c["num_envs"]
    for updates in (c["grad_updates_per_step"], 1):
        config, hp = sac_vs_brax.ours_config(dict(c, grad_updates_per_step=updates), capacity)
        if args.update_gate:
            config = dataclasses.replace(config, update_gate=args.update_gate)
        trainer = sac.make_trainer(env, config)
        state = jax.jit(trainer.init)(jax.random.key(0), hp)
        run = jax.jit(trainer.run, static_argnums=2)
        state, _ = run(state, hp, prefill)
        ms = _best(lambda: jax.block_until_ready(run(state, hp, args.chunk)), 3) / args.chunk * 1e3
        out[f"iteration_ms_{updates}_updates"] = ms
        print(f"iteration with {updates} updates: {ms:8.2f} ms ({c['num_envs'] / ms * 1e3:,.0f} env steps/s)", flush=True)
        out[f"config_{updates}_updates"] = dataclasses.asdict(config)
        if updates == c["grad_updates_per_step"]:
            main_state, main_trainer, main_run = state, trainer, run

    n = args.chunk * c["grad_updates_per_step"]

    @jax.jit
    def updates_alone(state, hp, key):
        def body(ls, k):
            k_sample, k_update = jax.random.split(k)
            batch = main_trainer.buffer.sample(state.replay, k_sample, c["batch_size"])
            return main_trainer.learner.update(ls, batch, hp, k_update)[0], None
        return jax.lax.scan(body, state.learner, jax.random.split(key, n))[0]

    ms = _best(lambda: jax.block_until_ready(updates_alone(main_state, hp, jax.random.key(1))), 3) / n * 1e3
    out["update_alone_ms"] = ms
    per_update_in_loop = (out[f"iteration_ms_{c['grad_updates_per_step']}_updates"] - out["iteration_ms_1_updates"]) / (
        c["grad_updates_per_step"] - 1)
    out["update_in_loop_ms"] = per_update_in_loop
    out["env_step_and_rest_ms"] = out["iteration_ms_1_updates"] - per_update_in_loop
    print(f"one update alone {ms:.3f} ms; inside the loop {per_update_in_loop:.3f} ms; "
          f"env step + buffer + rest {out['env_step_and_rest_ms']:.3f} ms", flush=True)
    if args.trace:
        import trace_summary

        with trace_summary.traced(args.trace):
            jax.block_until_ready(main_run(main_state, hp, args.chunk))
        out["top_ops"] = trace_summary.summarize(args.trace, top=40)
        trace_summary.print_rows(out["top_ops"])
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
