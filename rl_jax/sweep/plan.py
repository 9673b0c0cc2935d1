"""How many runs a compiled program trains at once: one run's footprint against a memory budget
per device, and how many iterations one compiled call holds."""

from __future__ import annotations

import math

import numpy as np


def _tree_bytes(tree) -> int:
    import jax

    total = 0
    for leaf in jax.tree_util.tree_leaves(tree):
        dtype = leaf.dtype
        if jax.dtypes.issubdtype(dtype, jax.dtypes.prng_key):
            itemsize = 8
        else:
            itemsize = np.dtype(dtype).itemsize
        total += int(np.prod(leaf.shape, dtype=np.int64)) * itemsize
    return total


def estimate_run_bytes(algo: str, trainer, config, hp, segment_iterations: int) -> int:
    """Bytes one run needs on the device: its train state twice (input and output of a call),
    the metrics of one compiled call, and an estimate of one iteration's temporaries (PPO: the
    rollout batch and its shuffled copies, and the network activations over it; SAC: the sampled
    batch and the networks' activations over it)."""
    import jax

    key = jax.random.key(0)
    state = jax.eval_shape(trainer.init, key, hp)
    _, metrics = jax.eval_shape(lambda s: trainer.run(s, hp, segment_iterations), state)
    obs, act = trainer.env.observation_size, trainer.env.action_size
    if algo == "ppo":
        n = config.batch_size
        transitions = n * (2 * obs + 3 * act + 8) * 4
        activations = n * (sum(config.policy_hidden) + sum(config.value_hidden)) * 4
        temporaries = 4 * transitions + 3 * activations
    else:
        n = config.batch_size
        transitions = n * (2 * obs + act + 4) * 4
        activations = n * (sum(config.actor_hidden) + config.num_critics * sum(config.critic_hidden)) * 4
        temporaries = 4 * transitions + 6 * activations
    return 2 * _tree_bytes(state) + _tree_bytes(metrics) + temporaries


def default_memory_budget(num_devices: int = 1, fraction_gpu: float = 0.8, fraction_host: float = 0.5) -> int:
    """Memory one device may use for a chunk: a fraction of the free memory of the fullest of the
    first ``num_devices`` devices; on the CPU backend, whose devices share the host's memory, a
    fraction of the host's available memory divided among the ``num_devices`` devices."""
    import jax

    free = []
    for d in jax.local_devices()[:num_devices]:
        stats = d.memory_stats() or {}
        if "bytes_limit" in stats:
            free.append(stats["bytes_limit"] - stats.get("bytes_in_use", 0))
    if free:
        return int(min(free) * fraction_gpu)
    try:
        with open("/proc/meminfo") as f:
            for line in f:
                if line.startswith("MemAvailable:"):
                    return int(int(line.split()[1]) * 1024 * fraction_host / num_devices)
    except OSError:
        pass
    return 4 * 2**30 // num_devices


def plan_chunk_size(num_runs: int, run_bytes: int, budget: int, num_devices: int = 1) -> int:
    """Runs per chunk: as many as fit in ``budget`` on each of ``num_devices`` devices (at least
    one per device), spread evenly, so the chunks of a group are as equal as possible and little
    padding is wasted. The chunk is a multiple of ``num_devices`` (every device runs the same
    number of runs); a group with fewer runs than that is padded up to it."""
    per_device = math.ceil(num_runs / num_devices)
    fit = max(1, int(budget // max(1, run_bytes)))
    if fit >= per_device:
        return per_device * num_devices
    num_chunks = math.ceil(per_device / fit)
    return math.ceil(per_device / num_chunks) * num_devices


def _segment_length(num_iterations: int, segments: int) -> int:
    from rl_jax.utils import divisor_at_most

    return divisor_at_most(num_iterations, max(1, num_iterations // max(1, segments)))
