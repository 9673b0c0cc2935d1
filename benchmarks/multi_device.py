"""Scaling efficiency of data parallelism: PPO training throughput on N devices against one.

Efficiency = throughput on N devices / (N × throughput on 1 device). ``--scaling weak`` (the
default) keeps ``--num-envs`` per device, so N devices step N times as many envs (what a user
adding devices gets); ``--scaling strong`` keeps the total batch fixed. Rounds alternate
between device counts (1, N, 1, N, ...) so that drift in the machine's speed hits both alike;
each figure is the median over rounds of the steady-state throughput (compilation excluded).

    python benchmarks/multi_device.py --devices 1,2                          # GPUs of one host
    python benchmarks/multi_device.py --devices 1,2 --force-cpu-devices 2    # CPU, forced host devices

Writes ``benchmarks/results/multi_device_<env>_<backend>.json`` (``--out`` to change).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import sys
import time


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="cartpole")
    p.add_argument("--devices", default="1,2", help="comma-separated device counts; the first is the baseline")
    p.add_argument("--force-cpu-devices", type=int, default=0,
                   help="split the CPU into this many XLA host devices (set before JAX starts)")
    p.add_argument("--num-envs", type=int, default=256, help="per device (weak) or in total (strong)")
    p.add_argument("--scaling", choices=("weak", "strong"), default="weak")
    p.add_argument("--rollout-length", type=int, default=32)
    p.add_argument("--epochs", type=int, default=2)
    p.add_argument("--minibatches", type=int, default=4)
    p.add_argument("--hidden", type=int, default=64)
    p.add_argument("--iterations", type=int, default=5, help="iterations per compiled call")
    p.add_argument("--calls", type=int, default=3, help="timed calls per round (after one warm-up call)")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--note", default="", help="recorded with the results (e.g. machine load)")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    if args.force_cpu_devices:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   f" --xla_force_host_platform_device_count={args.force_cpu_devices}")
        os.environ["JAX_PLATFORMS"] = "cpu"
    sys.path.insert(0, os.path.dirname(os.path.dirname(os.path.abspath(__file__))))

    import jax

    import envs
    from rl_jax import distributed, ppo
    from rl_jax.utils import as_float_arrays

    counts = [int(c) for c in args.devices.split(",")]
    env = envs.make(args.env)
    hp = as_float_arrays(ppo.PPOHyperparams(learning_rate=3e-4))
    setups = {}
    for n in counts:
        num_envs = args.num_envs * n if args.scaling == "weak" else args.num_envs
        config = ppo.PPOConfig(num_envs=num_envs, rollout_length=args.rollout_length, num_epochs=args.epochs,
                               num_minibatches=args.minibatches, policy_hidden=(args.hidden,) * 2,
                               value_hidden=(args.hidden,) * 2)
        trainer = ppo.make_trainer(env, config)
        t = time.perf_counter()
        sharded = distributed.Sharded(trainer, distributed.make_mesh(n), hp, args.iterations)
        state = sharded.init(jax.random.key(0), hp)
        compile_s = time.perf_counter() - t
        state, _ = sharded.run(state, hp)  # warm-up
        jax.block_until_ready(state)
        setups[n] = {"sharded": sharded, "state": state, "compile_s": compile_s, "num_envs": num_envs,
                     "steps_per_call": config.batch_size * args.iterations, "sps": []}
        print(f"{n} device(s): {num_envs} envs, compiled in {compile_s:.1f} s", flush=True)

    for r in range(args.rounds):
        for n in counts:
            s = setups[n]
            t = time.perf_counter()
            for _ in range(args.calls):
                s["state"], _ = s["sharded"].run(s["state"], hp)
            jax.block_until_ready(s["state"])
            s["sps"].append(s["steps_per_call"] * args.calls / (time.perf_counter() - t))
            print(f"round {r}: {n} device(s) {s['sps'][-1]:,.0f} env steps/s", flush=True)

    base = statistics.median(setups[counts[0]]["sps"])
    rows = {}
    for n in counts:
        sps = statistics.median(setups[n]["sps"])
        rows[str(n)] = {"num_envs": setups[n]["num_envs"], "steps_per_second": sps, "rounds_sps": setups[n]["sps"],
                        "compile_s": setups[n]["compile_s"],
                        "scaling_efficiency": sps / (n / counts[0] * base)}
        print(f"{n} device(s): {sps:,.0f} env steps/s, efficiency {rows[str(n)]['scaling_efficiency']:.2f}")
    dev = jax.devices()[0]
    result = {
        "machine": f"{platform.machine()}, {os.cpu_count()} cores, {platform.system()}",
        "jax": jax.__version__, "backend": jax.default_backend(), "device_kind": dev.device_kind,
        "forced_cpu_devices": args.force_cpu_devices, "env": args.env, "scaling": args.scaling,
        "config": {k: getattr(args, k) for k in ("num_envs", "rollout_length", "epochs", "minibatches", "hidden",
                                                 "iterations", "calls", "rounds")},
        "note": args.note, "devices": rows,
    }
    out = args.out or os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                                   f"multi_device_{args.env}_{jax.default_backend()}.json")
    with open(out, "w") as f:
        json.dump(result, f, indent=1)
    print("wrote", out)


if __name__ == "__main__":
    main()
