"""rl_jax PPO against brax's own ``ppo.train``: same task, same configuration, one run.

Both trainers train brax's ``inverted_pendulum`` (or ``ant``) on its MJX backend (ours through
the ``brax:<name>`` adapter) with brax's published configuration for that task, mapped field by
field (below). They run alternately, ``--rounds`` times each, so that both see the machine in
the same state; the figure to read is the ratio of their steady-state training throughputs
(env steps per second, learning included, compilation excluded).

Mapping of brax's configuration onto ours: brax collects ``batch_size × num_minibatches``
unrolls of ``unroll_length`` steps per training step from ``num_envs`` envs, i.e.
``batch_size × num_minibatches × unroll_length / num_envs`` steps per env, and takes
``num_updates_per_batch`` passes of ``num_minibatches`` minibatches over them. Ours:
``rollout_length`` = that many steps per env, ``num_epochs`` = ``num_updates_per_batch``, the
same ``num_minibatches``, so both take the same number of gradient steps on minibatches of the
same size per env step. Networks (4×32 policy, 5×256 value, swish), learning rate, entropy
cost, γ, λ, clip ε, reward scaling and observation normalisation are the same, and so is the
policy distribution: ``policy_distribution="tanh_normal"``, brax's tanh-squashed Gaussian with a
state-dependent softplus scale (with our default Gaussian, whose samples the env clips, the
trained policy pushes the cart into the rail's limit far more often, and MJX's constraint
solver then costs more per step: benchmarks/NOTES.md). So is brax's scheme for the rest:
LeCun-uniform init in every layer (``kernel_init="lecun_uniform"``), and GAE over
``unroll_length``-step segments, recomputed in every minibatch from the current value network
(``gae_segment_length``, ``recompute_advantages``); with our defaults instead (orthogonal init,
GAE once over the whole rollout) rl_jax learned about half as fast early on (NOTES: "Early
return"). Differences that remain: brax's advantage is ``r + γ G^λ_{t+1} − V(s_t)`` where ours
is GAE's (no measured effect); brax masks truncated steps out where ours bootstraps them;
brax's auto-reset replays each env's first start state, ours resets from the start
distribution; our Adam's ε is 1e-5 where brax's is optax's 1e-8, and ours clips normalised
observations to ±10 where brax's does not clip them (``adam_eps`` and ``obs_clip`` change
either: ``returns_vs_brax.py --ours-set``).

With ``--backend native`` (or ``mjx``) our side trains our own ``inverted_pendulum`` task
(brax's definition on brax's MJCF, ``envs/classic.py``) on that physics backend instead of
brax's env through the adapter: on a CPU, ``native`` is MuJoCo's C engine inside our compiled
loop, against brax's PPO on MJX. (``--env ant --backend native`` trains our ``ant``, which is
Gymnasium's Ant-v5 definition on brax's MJCF, not brax's ant: then only the speeds compare.)

    python benchmarks/ppo_vs_brax.py        # writes benchmarks/results/ppo_vs_brax_inverted_pendulum_cpu.json
    python benchmarks/ppo_vs_brax.py --backend native   # ..._inverted_pendulum_native_cpu.json
    python benchmarks/ppo_vs_brax.py --env ant --timesteps 10000000     # brax's Ant config (for a GPU)
    python benchmarks/ppo_vs_brax.py --env halfcheetah --config halfcheetah_cpu --backend native \
        --timesteps 163840 --epochs 4 --rounds 1    # physics-bound, CPU-sized
"""

from __future__ import annotations

import argparse
import os
import statistics
import sys
import time

import jax
import numpy as np

import brax_compat  # noqa: E402,F401  (must precede brax.training)
import functools  # noqa: E402

from brax import envs as brax_envs  # noqa: E402
from brax.training.agents.ppo import networks as brax_ppo_networks  # noqa: E402
from brax.training.agents.ppo import train as brax_ppo  # noqa: E402

import envs  # noqa: E402
from rl_jax import ppo  # noqa: E402
from rl_jax.utils import as_float_arrays  # noqa: E402

# brax's published configurations (brax training colab) for these tasks.
CONFIGS = {
    "inverted_pendulum": dict(
        num_envs=2048, batch_size=1024, num_minibatches=32, unroll_length=5, num_updates_per_batch=4,
        learning_rate=3e-4, entropy_cost=1e-2, discounting=0.97, reward_scaling=10.0,
        normalize_observations=True, episode_length=1000, clipping_epsilon=0.3, gae_lambda=0.95,
    ),
    "ant": dict(
        num_envs=4096, batch_size=2048, num_minibatches=32, unroll_length=5, num_updates_per_batch=4,
        learning_rate=3e-4, entropy_cost=1e-2, discounting=0.97, reward_scaling=10.0,
        normalize_observations=True, episode_length=1000, clipping_epsilon=0.3, gae_lambda=0.95,
    ),
    # brax's published halfcheetah configuration (for accelerators: 2048 envs, 327,680 env
    # steps per training step), and the same scaled to this 2-core CPU, where brax's MJX
    # halfcheetah steps ~1k env steps/s: 256 envs, batch 256, 8 minibatches (40,960 env steps
    # per training step; everything else as published). A physics-bound configuration: the
    # learner's share is small, so the physics backend decides the speed.
    "halfcheetah": dict(
        num_envs=2048, batch_size=512, num_minibatches=32, unroll_length=20, num_updates_per_batch=8,
        learning_rate=3e-4, entropy_cost=1e-3, discounting=0.95, reward_scaling=1.0,
        normalize_observations=True, episode_length=1000, clipping_epsilon=0.3, gae_lambda=0.95,
    ),
    "humanoid": dict(
        num_envs=2048, batch_size=1024, num_minibatches=32, unroll_length=10, num_updates_per_batch=8,
        learning_rate=3e-4, entropy_cost=1e-3, discounting=0.97, reward_scaling=0.1,
        normalize_observations=True, episode_length=1000, clipping_epsilon=0.3, gae_lambda=0.95,
    ),
}
CONFIGS["halfcheetah_cpu"] = dict(CONFIGS["halfcheetah"], num_envs=256, batch_size=256, num_minibatches=8)
# humanoid's the same way: 256 envs × 160 steps (40,960 env steps per training step, minibatches
# of 1,280), everything else as published
CONFIGS["humanoid_cpu"] = dict(CONFIGS["humanoid"], num_envs=256, batch_size=128)
POLICY_HIDDEN = (32, 32, 32, 32)
VALUE_HIDDEN = (256, 256, 256, 256, 256)


def ours_config(c):
    steps_per_env = c["batch_size"] * c["num_minibatches"] * c["unroll_length"] // c["num_envs"]
    config = ppo.PPOConfig(
        num_envs=c["num_envs"], rollout_length=steps_per_env, num_epochs=c["num_updates_per_batch"],
        num_minibatches=c["num_minibatches"], policy_hidden=POLICY_HIDDEN, value_hidden=VALUE_HIDDEN,
        activation="silu", normalize_observations=c["normalize_observations"],
        policy_distribution="tanh_normal",  # brax's: tanh of a Gaussian with softplus scale
        # brax's scheme for the rest (NOTES: "Early return"): its networks' init, and GAE over
        # unroll_length segments recomputed in every minibatch from the current value network
        kernel_init="lecun_uniform", gae_segment_length=c["unroll_length"], recompute_advantages=True,
    )
    hp = ppo.PPOHyperparams(
        learning_rate=c["learning_rate"], gamma=c["discounting"], gae_lambda=c["gae_lambda"],
        clip_eps=c["clipping_epsilon"], ent_coef=c["entropy_cost"], vf_coef=0.5,
        max_grad_norm=float("inf"), reward_scale=c["reward_scaling"],
    )
    return config, hp


def run_brax(env_name, timesteps, num_epochs, c, log_training_metrics=False):
    """brax's ``ppo.train`` at its own logging default (``log_training_metrics=False``): with it
    on, every training step's episode metrics go to the host through a ``jax.debug.callback``
    inside the compiled loop, which on an H100 cost brax a large share of its Ant throughput
    (``benchmarks/brax_settings.py``)."""
    env = brax_envs.get_environment(env_name, backend="mjx")
    sps = []
    network_factory = functools.partial(
        brax_ppo_networks.make_ppo_networks, policy_hidden_layer_sizes=POLICY_HIDDEN,
        value_hidden_layer_sizes=VALUE_HIDDEN)

    def progress(step, metrics):
        if "training/sps" in metrics:
            sps.append(float(metrics["training/sps"]))

    t0 = time.perf_counter()
    brax_ppo.train(environment=env, num_timesteps=timesteps, num_evals=num_epochs + 1, run_evals=False,
                   log_training_metrics=log_training_metrics, progress_fn=progress, network_factory=network_factory,
                   seed=0, **c)
    wall = time.perf_counter() - t0
    steady = sps[1:] or sps
    steps_per_epoch = c["batch_size"] * c["num_minibatches"] * c["unroll_length"] * int(
        np.ceil(timesteps / (num_epochs * c["batch_size"] * c["num_minibatches"] * c["unroll_length"])))
    # The first epoch includes compilation: its time minus a steady epoch's time.
    compile_s = steps_per_epoch / sps[0] - steps_per_epoch / statistics.median(steady)
    return {"steady_sps": brax_compat.time_weighted(sps), "epoch_sps": sps, "wall_s": wall,
            "compile_s_estimate": compile_s, "log_training_metrics": log_training_metrics,
            "env_steps_per_epoch": steps_per_epoch}


OUR_BACKEND = "brax"  # set by --backend: "brax" (the brax:<env> adapter), "native" or "mjx"


def run_ours(env_name, timesteps, num_epochs, c):
    env = brax_compat.our_env(env_name, OUR_BACKEND, c["episode_length"])
    config, hp = ours_config(c)
    trainer = ppo.make_trainer(env, config)
    hp = as_float_arrays(hp)
    iterations = max(num_epochs, timesteps // config.batch_size)
    chunk = max(1, iterations // num_epochs)
    t0 = time.perf_counter()
    state = jax.jit(trainer.init)(jax.random.key(0), hp)
    run = jax.jit(trainer.run, static_argnums=2, donate_argnums=0).lower(state, hp, chunk).compile()
    compile_s = time.perf_counter() - t0
    sps, returns = [], []
    for _ in range(num_epochs):
        t = time.perf_counter()
        state, m = run(state, hp)
        jax.block_until_ready(m)
        sps.append(chunk * config.batch_size / (time.perf_counter() - t))
        # the last iteration in which an episode ended (a fully balanced pendulum ends none,
        # and episode_return then reads 0); NaN when none ended in the whole chunk
        done = np.asarray(m["episodes"]) > 0
        returns.append(float(np.asarray(m["episode_return"])[done][-1]) if done.any() else float("nan"))
    wall = time.perf_counter() - t0
    return {"steady_sps": brax_compat.time_weighted(sps), "epoch_sps": sps, "wall_s": wall,
            "compile_s": compile_s, "training_return_last": returns[-1]}


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="inverted_pendulum")
    p.add_argument("--timesteps", type=int, default=1_966_080)  # 12 brax training steps
    p.add_argument("--epochs", type=int, default=4, help="timed segments per run (first one is warm-up)")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--num-envs", type=int, default=None)
    p.add_argument("--config", default=None, help=f"one of {sorted(CONFIGS)} (default: --env's)")
    brax_compat.add_backend_argument(p)
    p.add_argument("--brax-log-metrics", action="store_true",
                   help="brax with log_training_metrics=True (a host callback per training step; default off, as brax's)")
    p.add_argument("--out", default=None, help="JSON path (default benchmarks/results/ppo_vs_brax_<env>[_<backend>]_<cpu|gpu>.json)")
    args = p.parse_args()
    global OUR_BACKEND
    OUR_BACKEND = args.backend
    brax_compat.check_backend(p, args, envs.names())
    c = dict(CONFIGS[args.config or args.env])
    args.out = args.out or brax_compat.default_out("ppo_vs_brax", args.env, args.backend)
    if args.num_envs:
        c["num_envs"] = args.num_envs
    run_b = functools.partial(run_brax, log_training_metrics=args.brax_log_metrics)
    brax_compat.compare("PPO", args.env, c, args.timesteps, args.epochs, args.rounds, args.out, run_b, run_ours,
                        settings={"brax_log_training_metrics": args.brax_log_metrics, "epochs": args.epochs})


if __name__ == "__main__":
    sys.exit(main())
