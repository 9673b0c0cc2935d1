"""One SAC gradient update alone, rl_jax's against brax's, on the same batches: which update is
cheaper at the same arithmetic, with no env, no buffer and no trainer around it.

End to end on the 2-core CPU, brax's ``sac.train`` and ours tie or brax leads by a few per cent at
Playground's configuration on ``inverted_pendulum`` (``benchmarks/NOTES.md``), where eight
512-sample updates take ~94 % of an iteration. This times each side's update step alone:

- ``rl_jax``: ``sac.make_learner(...).update`` as the trainer calls it (critic step; actor step
  through the updated critics; temperature step from the actor step's log-probabilities);
- ``brax``: brax's own ``sgd_step`` rebuilt from brax's public modules (``sac.networks``,
  ``sac.losses``, ``training.gradients``, its running-statistics normaliser), in brax's order:
  temperature loss (its own actor pass), critic step, actor step through the critics as they were
  before this step's critic update.

Both on the same ``--updates`` batches of ``--batch-size`` transitions (random observations and
actions, as the work does not depend on the values), in one compiled ``lax.scan`` each, networks
of the same sizes, Adam for all three; timed alternately ``--rounds`` times (in each round a
warm-up call, then the best of 3), so the ratio is taken on one machine at one time.

    python benchmarks/sac_update_vs_brax.py --out sac_update_vs_brax.json   # inverted_pendulum's sizes
    python benchmarks/sac_update_vs_brax.py --obs-size 17 --action-size 6    # halfcheetah's
"""

from __future__ import annotations

import argparse
import json
import statistics
import time

import jax
import jax.numpy as jnp
import optax

import brax_compat  # noqa: F401  (must precede brax.training)
from brax.training import gradients as brax_gradients
from brax.training import types as brax_types
from brax.training.acme import running_statistics, specs
from brax.training.agents.sac import losses as brax_sac_losses
from brax.training.agents.sac import networks as brax_sac_networks

from native_ceiling import _best  # a warm-up call, then the best of n
from rl_jax import sac
from rl_jax.replay import Experience
import sac_vs_brax  # Playground's configuration as the comparison maps it


def batches(key, n, batch, obs_size, act_size):
    ks = jax.random.split(key, 5)
    return dict(obs=jax.random.normal(ks[0], (n, batch, obs_size)),
                action=jax.random.uniform(ks[1], (n, batch, act_size), minval=-1.0, maxval=1.0),
                reward=jax.random.normal(ks[2], (n, batch)),
                next_obs=jax.random.normal(ks[3], (n, batch, obs_size)),
                truncation=(jax.random.uniform(ks[4], (n, batch)) < 1e-3).astype(jnp.float32))


def ours(c, obs_size, act_size):
    config, hp = sac_vs_brax.ours_config(c, 1 << 16)
    learner = sac.make_learner(config, obs_size, act_size)

    def init(key):
        return learner.init(key, hp)

    def run(state, data, key):
        exp = Experience(obs=data["obs"], action=data["action"], reward=data["reward"], next_obs=data["next_obs"],
                         termination=jnp.zeros_like(data["reward"]), truncation=data["truncation"])

        def body(s, xs):
            b, k = xs
            return learner.update(s, b, hp, k)[0], None

        return jax.lax.scan(body, state, (exp, jax.random.split(key, data["reward"].shape[0])))[0]

    return init, run


def brax_side(c, obs_size, act_size):
    """brax's sgd_step, in brax's order, from brax's own modules (no pmap axis: one device)."""
    net = brax_sac_networks.make_sac_networks(obs_size, act_size, running_statistics.normalize,
                                              hidden_layer_sizes=sac_vs_brax.HIDDEN)
    alpha_loss, critic_loss, actor_loss = brax_sac_losses.make_losses(net, c["reward_scaling"], c["discounting"],
                                                                      act_size)
    alpha_opt, policy_opt, q_opt = optax.adam(3e-4), optax.adam(c["learning_rate"]), optax.adam(c["learning_rate"])
    alpha_update = brax_gradients.gradient_update_fn(alpha_loss, alpha_opt, pmap_axis_name=None)
    critic_update = brax_gradients.gradient_update_fn(critic_loss, q_opt, pmap_axis_name=None)
    actor_update = brax_gradients.gradient_update_fn(actor_loss, policy_opt, pmap_axis_name=None)
    tau = c["tau"]

    def init(key):
        kp, kq = jax.random.split(key)
        policy = net.policy_network.init(kp)
        q = net.q_network.init(kq)
        log_alpha = jnp.asarray(0.0, jnp.float32)
        norm = running_statistics.init_state(specs.Array((obs_size,), jnp.dtype("float32")))
        return dict(policy=policy, q=q, target_q=q, log_alpha=log_alpha, norm=norm,
                    policy_opt=policy_opt.init(policy), q_opt=q_opt.init(q), alpha_opt=alpha_opt.init(log_alpha))

    def step(s, t, key):
        k_alpha, k_critic, k_actor = jax.random.split(key, 3)
        _, log_alpha, alpha_os = alpha_update(s["log_alpha"], s["policy"], s["norm"], t, k_alpha,
                                              optimizer_state=s["alpha_opt"])
        alpha = jnp.exp(s["log_alpha"])
        _, q, q_os = critic_update(s["q"], s["policy"], s["norm"], s["target_q"], alpha, t, k_critic,
                                   optimizer_state=s["q_opt"])
        _, policy, policy_os = actor_update(s["policy"], s["norm"], s["q"], alpha, t, k_actor,
                                            optimizer_state=s["policy_opt"])
        target_q = jax.tree_util.tree_map(lambda x, y: x * (1 - tau) + y * tau, s["target_q"], q)
        return dict(s, policy=policy, q=q, target_q=target_q, log_alpha=log_alpha, policy_opt=policy_os, q_opt=q_os,
                    alpha_opt=alpha_os)

    def run(state, data, key):
        t = brax_types.Transition(observation=data["obs"], action=data["action"], reward=data["reward"],
                                  discount=jnp.ones_like(data["reward"]), next_observation=data["next_obs"],
                                  extras={"state_extras": {"truncation": data["truncation"]}, "policy_extras": {}})

        def body(s, xs):
            b, k = xs
            return step(s, b, k), None

        return jax.lax.scan(body, state, (t, jax.random.split(key, data["reward"].shape[0])))[0]

    return init, run


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--obs-size", type=int, default=4, help="default: brax's inverted_pendulum")
    p.add_argument("--action-size", type=int, default=1)
    p.add_argument("--batch-size", type=int, default=sac_vs_brax.CONFIG["batch_size"])
    p.add_argument("--updates", type=int, default=64, help="updates per timed call (one compiled scan)")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--out", default=None)
    args = p.parse_args()
    for name in ("obs_size", "action_size", "batch_size", "updates", "rounds"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')} must be >= 1, got {getattr(args, name)}")

    c = sac_vs_brax.CONFIG
    data = batches(jax.random.key(0), args.updates, args.batch_size, args.obs_size, args.action_size)
    sides = {"rl_jax": ours(c, args.obs_size, args.action_size), "brax": brax_side(c, args.obs_size, args.action_size)}
    compiled, states, compile_s = {}, {}, {}
    for name, (init, run) in sides.items():
        states[name] = jax.jit(init)(jax.random.key(1))
        t = time.perf_counter()
        compiled[name] = jax.jit(run).lower(states[name], data, jax.random.key(2)).compile()
        compile_s[name] = time.perf_counter() - t

    ms = {name: [] for name in sides}
    for r in range(args.rounds):
        for name in sides:
            best = _best(lambda: jax.block_until_ready(compiled[name](states[name], data, jax.random.key(3 + r))), 3)
            ms[name].append(best / args.updates * 1e3)
            print(f"round {r}: {name:7s} {ms[name][-1]:7.3f} ms per update", flush=True)
    med = {name: statistics.median(v) for name, v in ms.items()}
    out = dict(**brax_compat.meta(), args=vars(args), config={k: c[k] for k in
                                                                        ("batch_size", "learning_rate", "tau")},
               hidden=list(sac_vs_brax.HIDDEN), ms_per_update=ms, median_ms_per_update=med, compile_s=compile_s,
               ratio_brax_time_over_rl_jax=med["brax"] / med["rl_jax"])
    print(f"median: rl_jax {med['rl_jax']:.3f} ms, brax {med['brax']:.3f} ms per update; "
          f"brax time / rl_jax time = {out['ratio_brax_time_over_rl_jax']:.3f}", flush=True)
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
