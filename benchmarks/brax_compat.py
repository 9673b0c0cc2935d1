"""Shared by the benchmarks that run brax's own trainers beside rl_jax.

Importing this module defines ``jax.device_put_replicated`` and ``jax.device_put_sharded``
(which brax 0.14.2's trainers call and jax 0.10 removed) for the single-host case; import it
before ``brax.training``.
"""

from __future__ import annotations

import os
import platform
import time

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
    """Throughput over the second half of the timed segments (equal steps each): total steps
    over total time, so a slow segment weighs by the time it took (a median would hide it).

    The first half is warm-up: brax's trainers compile in their first segment and, on a GPU,
    compile again in their second, so those two can run at a tenth of the later segments' speed.
    """
    steady = sps[len(sps) // 2:] or sps
    return len(steady) / sum(1.0 / x for x in steady)


def versions() -> dict:
    """The installed versions of the packages a benchmark's figures depend on (None where absent).

    The environment can change under a machine as its CPU can (a package upgraded between two sets
    of runs), so every JSON records the versions its figures came from.
    """
    from importlib import metadata
    out = {}
    for name in ("jax", "jaxlib", "mujoco", "mujoco-mjx", "brax", "optax", "flax"):
        try:
            out[name] = metadata.version(name)
        except metadata.PackageNotFoundError:
            out[name] = None
    return out


def meta() -> dict:
    """What every benchmark's JSON records about where and when it ran, to spread into it.

    ``machine`` (:func:`machine`), ``jax`` (the running version, also in ``versions``),
    ``versions`` (:func:`versions`), ``backend`` and ``date`` (UTC, YYYY-MM-DD). The report
    (``suite.py --report``) reads ``machine`` and ``date`` from every file.
    """
    return {"machine": machine(), "jax": jax.__version__, "versions": versions(),
            "backend": jax.default_backend(), "date": time.strftime("%Y-%m-%d", time.gmtime())}


def machine() -> str:
    dev = jax.devices()[0]
    if dev.platform != "cpu":
        return f"{dev.device_kind} ({dev.platform}), host {os.cpu_count()} cores"
    model = platform.processor() or platform.machine()
    fields = {}
    try:  # the first CPU's fields (Linux)
        for line in open("/proc/cpuinfo"):
            if not line.strip():
                break
            k, _, v = line.partition(":")
            fields[k.strip()] = v.strip()
    except OSError:
        pass
    model = fields.get("model name", model)
    if "cpu family" in fields and "model" in fields:
        # under a VM the brand string alone is too vague to tell hosts apart ("Intel(R) Xeon(R)
        # Processor" covers CPUs twofold apart in bare-matmul speed: benchmarks/NOTES.md)
        model += f" (family {fields['cpu family']} model {fields['model']})"
    return f"{model}, {os.cpu_count()} cores, {platform.system()}"


def compare(label: str, env: str, config: dict, timesteps: int, epochs: int, rounds: int, out: str,
            run_brax, run_ours, settings: dict | None = None, more: dict | None = None) -> dict:
    """Runs brax's trainer and ours alternately ``rounds`` times, writes and prints the ratio.

    ``run_*(env, timesteps, epochs, config)`` return dicts with ``steady_sps`` and ``wall_s``.
    ``settings`` (how each side was run, brax's logging among them) goes into the JSON as it is;
    ``more`` names further runners of ours (``{"rl_jax_native": fn}``), each timed in the same
    rounds and given its own ratio against brax. The JSON is rewritten after every run, so a run
    cut short keeps what it finished.
    """
    import json
    import statistics

    runners = {"brax": run_brax, "rl_jax": run_ours, **(more or {})}
    results = {name: [] for name in runners}
    summary = {}

    def write():
        done = {k: statistics.median(x["steady_sps"] for x in v) for k, v in results.items() if v}
        summary.clear()
        summary.update({
            **meta(), "device": str(jax.devices()[0]), "env": env, "config": config, "timesteps_per_run": timesteps,
            "rounds": rounds, "settings": settings or {},
            "statistic": "steady_sps = total steps / total time over the second half of the timed segments",
            "runs": results,
        })
        if "brax" in done and "rl_jax" in done:
            summary.update({"brax_steady_sps": done["brax"], "rl_jax_steady_sps": done["rl_jax"],
                            "ratio_rl_jax_over_brax": done["rl_jax"] / done["brax"]})
        summary["ratios_over_brax"] = {k: v / done["brax"] for k, v in done.items() if k != "brax" and "brax" in done}
        os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
        with open(out, "w") as f:
            json.dump(summary, f, indent=2)
        return done

    for r in range(rounds):
        for name, fn in runners.items():
            res = fn(env, timesteps, epochs, config)
            results[name].append(res)
            write()
            print(f"round {r}: {name:13s} steady {res['steady_sps']:>10,.0f} env steps/s  (wall {res['wall_s']:.1f} s)",
                  flush=True)
    done = write()
    print(f"\n{label} on {env}, {config['num_envs']} envs: " + ", ".join(
        f"{k} {v:,.0f}" for k, v in done.items()) + " env steps/s; " + ", ".join(
        f"{k}/brax {v:.2f}" for k, v in summary["ratios_over_brax"].items()) + f" (wrote {out})")
    return summary


def add_backend_argument(parser) -> None:
    """``--backend``: which env our trainer trains, for ``ppo_vs_brax.py`` and ``sac_vs_brax.py``."""
    parser.add_argument("--backend", default="brax", choices=["brax", "native", "mjx"],
                        help="our side: brax's env through the adapter (default), or our own task of the same "
                             "name on the native or mjx physics backend")


def our_env(env_name: str, backend: str, episode_length: int):
    """The env our trainer trains: brax's ``env_name`` through the ``brax:`` adapter for
    ``backend="brax"``, else our own task of that name on that physics backend."""
    import envs

    if backend == "brax":
        return envs.make(f"brax:{env_name}", episode_length=episode_length)
    return envs.make(env_name, backend=backend, episode_length=episode_length)


def check_backend(parser, args, task_names) -> None:
    """Refuses a ``--backend`` other than brax for a task we do not have; warns where our task of
    that name is not brax's definition (only the speeds then compare)."""
    if args.backend != "brax" and args.env not in task_names:
        parser.error(f"--backend {args.backend} needs our own task named {args.env!r}; ours are {task_names}")
    if args.backend != "brax" and args.env != "inverted_pendulum":
        print(f"note: our {args.env!r} is not brax's definition of it; compare speeds only", flush=True)


def default_out(prefix: str, env: str, backend: str) -> str:
    """``benchmarks/results/<prefix>_<env>[_<backend>]_<cpu|gpu>.json``."""
    suffix = "" if backend == "brax" else "_" + backend
    return os.path.join(os.path.dirname(os.path.abspath(__file__)), "results",
                        f"{prefix}_{env}{suffix}_{jax.default_backend()}.json")
