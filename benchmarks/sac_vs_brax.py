"""rl_jax SAC against brax's own ``sac.train``: same task, same configuration, one run.

Configuration: MuJoCo Playground's SAC for MJX (128 envs, batch 512, 8 gradient updates per
env-batch step, lr 1e-3, γ 0.99, τ 0.005, normalised observations, 256×256 ReLU networks,
8,192 random prefill steps). brax's training step = one step of all envs + ``grad_updates_per_step``
updates; ours: ``steps_per_iteration=1``, ``updates_per_iteration`` = the same. Both train brax's
env on its MJX backend (ours through the ``brax:<name>`` adapter), alternating ``--rounds``
times; the figure to read is the ratio of steady-state training throughputs (env steps per
second after the random prefill, learning included, compilation excluded).

Differences that remain: brax's replay buffer holds ``max_replay_size`` (default
``num_timesteps``) transitions, ours ``buffer_capacity`` (set equal here); brax samples with
replacement from its buffer as ours does. Each trainer keeps its own defaults elsewhere, which
matter for the returns (``returns_vs_brax.py``), not for speed: target entropy (ours −|A|,
brax −|A|/2), warm-up actions (ours uniform, brax its initial policy), the policy's scale (ours
``exp`` of a bounded log-std, brax ``softplus + 0.001``), truncated transitions (ours
bootstraps through them, brax drops them from the critic loss).

    python benchmarks/sac_vs_brax.py                       # inverted_pendulum (CPU-sized)
    python benchmarks/sac_vs_brax.py --env halfcheetah --timesteps 300000   # for a GPU
    python benchmarks/sac_vs_brax.py --backend native   # ours on the native CPU physics (our inverted_pendulum
                                                        # is brax's definition on brax's MJCF)
"""

from __future__ import annotations

import argparse
import functools
import os
import sys
import time

import jax
import numpy as np

import brax_compat  # noqa: F401  (must precede brax.training)
from brax import envs as brax_envs
from brax.training.agents.sac import networks as brax_sac_networks
from brax.training.agents.sac import train as brax_sac

import envs
from rl_jax import sac
from rl_jax.utils import as_float_arrays

CONFIG = dict(num_envs=128, batch_size=512, grad_updates_per_step=8, learning_rate=1e-3, discounting=0.99,
              tau=0.005, reward_scaling=1.0, normalize_observations=True, min_replay_size=8192,
              episode_length=1000)
HIDDEN = (256, 256)
# brax's published SAC configurations (brax's notebooks/training.ipynb) in CONFIG's terms, for
# the tasks it publishes one for; the others take Playground's (CONFIG). τ is brax's default;
# both trainers' replay holds the whole run, as brax's 1,048,576 does for a run of up to that
# many env steps; the run's length (brax's 6,553,600 and 7,864,320) is the comparison's
CONFIGS = {
    "playground": CONFIG,
    "hopper": dict(CONFIG, batch_size=512, grad_updates_per_step=64, learning_rate=6e-4, discounting=0.997,
                   reward_scaling=30.0),
    "walker2d": dict(CONFIG, batch_size=128, grad_updates_per_step=32, learning_rate=6e-4, discounting=0.997,
                     reward_scaling=5.0),
}


class _NoEvaluator:
    """Stands in for brax's ``acting.Evaluator`` when ``--brax-evals skip``: brax's SAC always
    evaluates before and after each epoch (1,000 sequential steps, ~20 s each on a GPU at
    halfcheetah's latency), outside the time its ``training/sps`` counts; skipping them saves
    wall clock and changes no figure."""

    def __init__(self, *args, **kwargs):
        pass

    def run_evaluation(self, policy_params, training_metrics, aggregate_episodes=True):
        return {f"training/{k}" if not k.startswith("training/") else k: v for k, v in training_metrics.items()}


def run_brax(env_name, timesteps, num_epochs, c, evals=True):
    env = brax_envs.get_environment(env_name, backend="mjx")
    sps = []

    def progress(step, metrics):
        if "training/sps" in metrics:
            sps.append(float(metrics["training/sps"]))

    network_factory = functools.partial(brax_sac_networks.make_sac_networks, hidden_layer_sizes=HIDDEN)
    evaluator = brax_sac.acting.Evaluator
    if not evals:
        brax_sac.acting.Evaluator = _NoEvaluator
    t0 = time.perf_counter()
    try:
        brax_sac.train(environment=env, num_timesteps=timesteps, num_evals=num_epochs + 1, progress_fn=progress,
                       network_factory=network_factory, max_replay_size=timesteps, seed=0, num_eval_envs=1,
                       **c)
    finally:
        brax_sac.acting.Evaluator = evaluator
    return {"steady_sps": brax_compat.time_weighted(sps), "epoch_sps": sps, "wall_s": time.perf_counter() - t0,
            "evals": evals}


def ours_config(c, timesteps):
    """brax's SAC configuration ``c`` mapped onto ours: ``(SACConfig, SACHyperparams)``."""
    config = sac.SACConfig(num_envs=c["num_envs"], steps_per_iteration=1, updates_per_iteration=c["grad_updates_per_step"],
                           batch_size=c["batch_size"], buffer_capacity=timesteps, warmup_steps=c["min_replay_size"],
                           actor_hidden=HIDDEN, critic_hidden=HIDDEN, normalize_observations=c["normalize_observations"])
    hp = as_float_arrays(sac.SACHyperparams(learning_rate=c["learning_rate"], alpha_learning_rate=c["learning_rate"],
                                            gamma=c["discounting"], tau=c["tau"], reward_scale=c["reward_scaling"]))
    return config, hp


def iterations_for(c, timesteps):
    """``(prefill iterations, training iterations)`` of ours for ``timesteps`` env steps, as brax counts
    them (its prefill steps count toward ``num_timesteps``)."""
    prefill = -(-c["min_replay_size"] // c["num_envs"])
    return prefill, (timesteps - prefill * c["num_envs"]) // c["num_envs"]


def run_ours(env_name, timesteps, num_epochs, c, backend="brax"):
    """Ours on ``backend``: "brax" (brax's env through the ``brax:<name>`` adapter), or our own
    task of that name on "native" or "mjx" physics."""
    env = brax_compat.our_env(env_name, backend, c["episode_length"])
    config, hp = ours_config(c, timesteps)
    trainer = sac.make_trainer(env, config)
    prefill, iterations = iterations_for(c, timesteps)
    chunk = max(1, iterations // num_epochs)
    t0 = time.perf_counter()
    state = jax.jit(trainer.init)(jax.random.key(0), hp)
    run_prefill = jax.jit(trainer.run, static_argnums=2, donate_argnums=0).lower(state, hp, prefill).compile()
    run = jax.jit(trainer.run, static_argnums=2, donate_argnums=0).lower(state, hp, chunk).compile()
    compile_s = time.perf_counter() - t0
    state, _ = run_prefill(state, hp)
    sps, returns = [], []
    for _ in range(num_epochs):
        t = time.perf_counter()
        state, m = run(state, hp)
        jax.block_until_ready(m)
        sps.append(chunk * c["num_envs"] / (time.perf_counter() - t))
        done = np.asarray(m["episodes"]) > 0
        returns.append(float(np.asarray(m["episode_return"])[done][-1]) if done.any() else float("nan"))
    return {"steady_sps": brax_compat.time_weighted(sps), "epoch_sps": sps, "wall_s": time.perf_counter() - t0,
            "compile_s": compile_s, "training_return_last": returns[-1], "backend": backend,
            "physics": envs.describe_backend(env)}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="inverted_pendulum")
    p.add_argument("--timesteps", type=int, default=8192 + 4 * 128 * 50)
    p.add_argument("--epochs", type=int, default=4, help="timed segments per run (first one is warm-up)")
    p.add_argument("--rounds", type=int, default=2)
    brax_compat.add_backend_argument(p)
    p.add_argument("--also", action="append", default=[], choices=["brax", "native", "mjx"],
                   help="a further backend of ours timed in the same rounds (repeatable): --also native")
    p.add_argument("--brax-evals", default="run", choices=["run", "skip"],
                   help="skip: brax's per-epoch evaluations are not run (they lie outside its timed steps)")
    p.add_argument("--out", default=None)
    args = p.parse_args()
    for backend in [args.backend, *args.also]:
        brax_compat.check_backend(p, argparse.Namespace(env=args.env, backend=backend), envs.names())
    out = args.out or brax_compat.default_out("sac_vs_brax", args.env, args.backend)
    c = dict(CONFIG)
    more = {f"rl_jax_{b}": functools.partial(run_ours, backend=b) for b in args.also}
    brax_compat.compare("SAC", args.env, c, args.timesteps, args.epochs, args.rounds, out,
                        functools.partial(run_brax, evals=args.brax_evals == "run"),
                        functools.partial(run_ours, backend=args.backend), more=more,
                        settings={"rl_jax_backend": args.backend, "brax_evals": args.brax_evals,
                                  "epochs": args.epochs})


if __name__ == "__main__":
    sys.exit(main())
