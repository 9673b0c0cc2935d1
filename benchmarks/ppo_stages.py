"""Where a PPO iteration's time goes: rollout (policy + physics + auto-reset) against the
learner update (GAE + epochs), timed separately on the same configuration, and optionally the
ops that take the time in one whole iteration (a ``jax.profiler`` trace summarised per op).

    python benchmarks/ppo_stages.py --env brax:inverted_pendulum --num-envs 2048 --rollout-length 80
    python benchmarks/ppo_stages.py --env brax:ant --config ant --trace /tmp/trace --out stages.json
    python benchmarks/ppo_stages.py --env brax:ant --config ant --ablate --trace /tmp/trace   # what keeping costs

Stages, each ``rollout_length`` steps of ``num_envs`` envs: ``physics_only`` (the env's own step,
random actions), ``batched_env`` (+ ``BatchedEnv``'s auto-reset and episode bookkeeping),
``policy_rollout`` (+ the policy choosing the actions), ``rollout`` (+ the transitions kept, what
an iteration scans), ``update`` (the learner on that batch), ``iteration`` (all of it).
``--ablate`` times instead the policy rollout, the rollout and variants keeping less of each
step (:func:`ablations`), and with ``--trace`` the top GPU ops of the policy rollout and the
rollout: what a rollout costs beyond its policy and physics, such as returning the whole env
state (``benchmarks/NOTES.md``).

``--config NAME`` takes one of ``ppo_vs_brax.CONFIGS`` (brax's published settings) mapped by
``ppo_vs_brax.ours_config``, so the stages are those of the configuration the comparison runs;
without it a plain PPOConfig of ``--num-envs`` × ``--rollout-length`` with brax's network sizes.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import time

import jax

import envs
from rl_jax import ppo
from rl_jax.utils import as_float_arrays


def timed(fn, *args, repeats=3):
    out = fn(*args)
    jax.block_until_ready(out)
    out = fn(*args)
    jax.block_until_ready(out)
    best = float("inf")
    for _ in range(repeats):
        t = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - t)
    return best


def stage_functions(trainer, env) -> dict:
    """The rollout's stages as functions of ``(train state, key)``, each one more part of it:
    ``physics`` (random actions, the env's own step), ``batched_env`` (+ ``BatchedEnv``),
    ``policy_rollout`` (+ the policy, the last observation kept), ``rollout`` (the trainer's own:
    + the transitions)."""
    from physics_ceiling import scans

    raw, batched = scans(env, trainer.env, trainer.config.rollout_length)
    learner = trainer.learner

    def policy_rollout(state, key):
        def body(s, k):
            a, _ = learner.act(state.learner, s.obs, k)
            return trainer.env.step(s, learner.env_action(a)), None
        return jax.lax.scan(body, state.env_state, jax.random.split(key, trainer.config.rollout_length))[0].obs

    return {"physics": lambda state, key: raw(state.env_state, key),
            "batched_env": lambda state, key: batched(state.env_state, key),
            "policy_rollout": policy_rollout, "rollout": trainer.rollout}


def ablations(trainer) -> dict:
    """Variants of the rollout that keep less of each step, to find what keeping costs:
    ``rollout_batch_only`` (the trainer's rollout, only the stacked outputs returned),
    ``keep_obs`` (the policy rollout stacking only the observations), ``keep_transition``
    (the whole transition, no episode records), ``keep_no_extras`` (the transition without
    log-prob, loc and scale)."""
    learner, benv, T = trainer.learner, trainer.env, trainer.config.rollout_length

    def scanned(keep):
        def fn(state, key):
            def body(s, k):
                a, ex = learner.act(state.learner, s.obs, k)
                ns = benv.step(s, learner.env_action(a))
                return ns, keep(s, a, ex, ns)
            return jax.lax.scan(body, state.env_state, jax.random.split(key, T))[1]
        return fn

    def transition(s, a, ex, ns, extras=True):
        d = {"obs": s.obs, "action": a, "reward": ns.reward, "next_obs": ns.info["final_obs"],
             "done": ns.done, "truncation": ns.info["truncation"]}
        return {**d, **ex} if extras else d

    return {"rollout_batch_only": lambda state, key: trainer.rollout(state, key)[1],
            "keep_obs": scanned(lambda s, a, ex, ns: s.obs),
            "keep_transition": scanned(transition),
            "keep_no_extras": scanned(lambda s, a, ex, ns: transition(s, a, ex, ns, extras=False))}


def main():
    p = argparse.ArgumentParser()
    p.add_argument("--env", default="brax:inverted_pendulum")
    p.add_argument("--config", default=None, help="one of ppo_vs_brax.CONFIGS (brax's settings, as the comparison maps them)")
    p.add_argument("--num-envs", type=int, default=2048)
    p.add_argument("--rollout-length", type=int, default=80)
    p.add_argument("--epochs", type=int, default=4)
    p.add_argument("--minibatches", type=int, default=32)
    p.add_argument("--ablate", action="store_true", help="time only the rollout and variants that keep less of it")
    p.add_argument("--trace", default=None, help="profile one iteration into this folder and print the top ops")
    p.add_argument("--out", default=None, help="write the figures as JSON here")
    args = p.parse_args()
    env = envs.make(args.env)
    if args.config:
        import ppo_vs_brax  # imports brax's trainers (benchmarks/ on the path)

        config, hp = ppo_vs_brax.ours_config(ppo_vs_brax.CONFIGS[args.config])
        hp = as_float_arrays(hp)
    else:
        config = ppo.PPOConfig(num_envs=args.num_envs, rollout_length=args.rollout_length, num_epochs=args.epochs,
                               num_minibatches=args.minibatches, policy_hidden=(32,) * 4, value_hidden=(256,) * 5,
                               activation="silu")
        hp = as_float_arrays(ppo.PPOHyperparams(max_grad_norm=float("inf")))
    trainer = ppo.make_trainer(env, config)
    state = jax.jit(trainer.init)(jax.random.key(0), hp)
    T, B = config.rollout_length, config.num_envs

    stage = {k: jax.jit(f) for k, f in stage_functions(trainer, env).items()}
    if args.ablate:
        res = {}
        for k, f in {"policy_rollout": stage["policy_rollout"], "rollout": stage["rollout"],
                     **{k: jax.jit(f) for k, f in ablations(trainer).items()}}.items():
            res[f"{k}_s"] = timed(f, state, jax.random.key(7))
            print(f"{k:20s} {res[k + '_s'] * 1e3:9.1f} ms", flush=True)
        if args.trace:
            import trace_summary

            for k in ("policy_rollout", "rollout"):
                with trace_summary.traced(f"{args.trace}/{k}"):
                    jax.block_until_ready(stage[k](state, jax.random.key(7)))
                res[f"top_ops_{k}"] = trace_summary.summarize(f"{args.trace}/{k}", top=25)
                print(f"--- {k}: busy {sum(r['ms'] for r in res[f'top_ops_{k}']):.1f} ms in its top 25 ops")
                trace_summary.print_rows(res[f"top_ops_{k}"])
        out = {"args": vars(args), "config": dataclasses.asdict(config), "device": jax.devices()[0].device_kind, **res}
        if args.out:
            with open(args.out, "w") as f:
                json.dump(out, f, indent=1)
        return
    iteration = jax.jit(trainer.iteration)
    batch = stage["rollout"](state, jax.random.key(1))[1][0]
    update = jax.jit(trainer.learner.update)
    res = {
        "physics_only_s": timed(stage["physics"], state, jax.random.key(2)),
        "batched_env_s": timed(stage["batched_env"], state, jax.random.key(5)),
        "policy_rollout_s": timed(stage["policy_rollout"], state, jax.random.key(6)),
        "rollout_s": timed(stage["rollout"], state, jax.random.key(3)),
        "update_s": timed(update, state.learner, batch, hp, jax.random.key(4)),
        "iteration_s": timed(iteration, state, hp),
    }
    steps = T * B
    for k, v in res.items():
        print(f"{k:16s} {v * 1e3:9.1f} ms   ({steps / v:,.0f} env steps/s)", flush=True)
    out = {"args": vars(args), "config": dataclasses.asdict(config), "device": jax.devices()[0].device_kind,
           "env_steps_per_iteration": steps, **res}
    if args.trace:
        import trace_summary

        jax.block_until_ready(iteration(state, hp))
        with trace_summary.traced(args.trace):
            jax.block_until_ready(iteration(state, hp))
        out["top_ops"] = trace_summary.summarize(args.trace, top=40)
        trace_summary.print_rows(out["top_ops"])
    print(json.dumps({k: v for k, v in out.items() if k != "top_ops"}))
    if args.out:
        with open(args.out, "w") as f:
            json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
