"""A speed control for this machine: a bare chain of matmuls, the arithmetic the trainers' networks do.

The CPU under a VM can change between days, its brand string and its speed with it
(benchmarks/NOTES.md). Run this beside a benchmark to know which machine a figure came from: 16 products of [10240, 256] × [256, 256] with a tanh between them in one
``lax.scan``, best of 5 calls after two untimed ones.

    python benchmarks/matmul_control.py --out benchmarks/results/cpu/matmul_control.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time

import jax
import jax.numpy as jnp


def measure(rows: int = 10240, width: int = 256, depth: int = 16, repeats: int = 5) -> dict:
    x = jax.random.normal(jax.random.key(0), (rows, width))
    w = jax.random.normal(jax.random.key(1), (depth, width, width)) * width ** -0.5
    f = jax.jit(lambda x, w: jax.lax.scan(lambda h, wi: (jnp.tanh(h @ wi), None), x, w)[0])
    for _ in range(2):
        f(x, w).block_until_ready()
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        f(x, w).block_until_ready()
        times.append(time.perf_counter() - t)
    flop = 2 * rows * width * width * depth
    return {"shape": [rows, width, width, depth], "seconds": times, "gflops_best": flop / min(times) / 1e9}


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    sys.path.insert(0, os.path.dirname(os.path.abspath(__file__)))
    from brax_compat import meta  # noqa: E402  (the same description as every benchmark's JSON)

    res = {**meta(), "time_utc": time.strftime("%H:%M", time.gmtime()), **measure()}
    print(f"{res['gflops_best']:.0f} GFLOP/s (best of {len(res['seconds'])}) on {res['machine']}")
    if args.out:
        with open(args.out, "w") as f:
            json.dump(res, f, indent=1)
    return res


if __name__ == "__main__":
    main()
