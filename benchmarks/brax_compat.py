"""Shared by the benchmarks that run brax's own trainers beside rl_jax.

Importing this module defines ``jax.device_put_replicated`` and ``jax.device_put_sharded``
(which brax 0.14.2's trainers call and jax 0.10 removed) for the single-host case; import it
before ``brax.training``.
"""

from __future__ import annotations

import os
import platform

import jax
import numpy as np

if not hasattr(jax, "device_put_replicated"):
    def _device_put_sharded(shards, devices):
        def stack(*xs):
            return jax.pmap(lambda v: v, devices=devices)(np.stack([np.asarray(v) for v in xs]))
        return jax.tree_util.tree_map(stack, *shards)

    def _device_put_replicated(x, devices):
        return _device_put_sharded([x] * len(devices), devices)

    jax.device_put_sharded = _device_put_sharded
    jax.device_put_replicated = _device_put_replicated


def time_weighted(sps):
    """Throughput over the timed segments after the first (equal steps each): total steps over
    total time, so a slow segment weighs by the time it took (a median would hide it)."""
    steady = sps[1:] or sps
    return len(steady) / sum(1.0 / x for x in steady)


def machine() -> str:
    dev = jax.devices()[0]
    if dev.platform != "cpu":
        return f"{dev.device_kind} ({dev.platform}), host {os.cpu_count()} cores"
    model = platform.processor() or platform.machine()
    try:
        for line in open("/proc/cpuinfo"):
            if line.startswith("model name"):
                model = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    return f"{model}, {os.cpu_count()} cores, {platform.system()}"
