"""Data parallelism: PPO or SAC training throughput on N devices against one, and the return.

Efficiency = throughput on N devices / (N × throughput on 1 device). ``--scaling weak`` (the
default) keeps ``--num-envs`` per device, so N devices step N times as many envs (what a user
adding devices gets); ``--scaling strong`` keeps the total batch fixed, so every device count
runs the same configuration (and, up to float rounding, the same training). Rounds alternate
between device counts (1, N, 1, N, ...) so that drift in the machine's speed hits both alike;
each figure is the median over rounds of the steady-state throughput (compilation excluded).

``--config`` picks what is trained:

- ``small`` (default): a small PPO (``--num-envs``, ``--rollout-length``, ``--epochs``,
  ``--minibatches``, ``--hidden``), or SAC's ``quick`` preset with ``--num-envs`` envs;
- a benchmark configuration of the suite, mapped onto ours as the comparisons with brax map it
  (imports brax): PPO ``ant``, ``halfcheetah``, ``inverted_pendulum`` (brax's published ones,
  ``ppo_vs_brax.CONFIGS``), SAC ``playground`` (MuJoCo Playground's, ``sac_vs_brax.CONFIG``).
  Under weak scaling N devices step N × its ``num_envs`` (PPO: N × its batch, the same
  minibatch count; SAC: the same 512-sample updates per env-batch step).

``--seeds S --eval-timesteps T`` then trains every device count from scratch for T env steps
per seed (the same seeds) and evaluates each final policy with the same code
(:func:`rl_jax.evaluation.evaluate`, deterministic actions, ``--episodes`` episodes from the
same start states): the return at equal env steps against the one-device run.

    python benchmarks/multi_device.py --devices 1,2                          # GPUs of one host
    python benchmarks/multi_device.py --devices 1,2 --force-cpu-devices 2    # CPU, forced host devices
    python benchmarks/multi_device.py --algo ppo --config ant --env brax:ant --devices 1,2,4,8 \\
        --scaling strong --seeds 3 --eval-timesteps 5242880                  # brax's Ant config on 8 GPUs
    python benchmarks/multi_device.py --algo sac --config playground --env brax:halfcheetah \\
        --devices 1,2,4,8 --scaling strong --iterations 73 --seeds 3 --eval-timesteps 74752   # 8 calls of 73 × 128

Writes ``benchmarks/results/multi_device_<env>_<backend>.json`` (``--out`` to change); with
``--algo sac`` or a ``--config`` the name says so.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time

SAC_CONFIGS = ("playground",)


def parse(argv=None):
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algo", choices=("ppo", "sac"), default="ppo")
    p.add_argument("--config", default="small",
                   help="small (default), or a suite configuration: PPO ant, halfcheetah, halfcheetah_cpu, "
                        "inverted_pendulum; SAC playground")
    p.add_argument("--env", default="cartpole")
    p.add_argument("--devices", default="1,2", help="comma-separated device counts; the first is the baseline")
    p.add_argument("--force-cpu-devices", type=int, default=0,
                   help="split the CPU into this many XLA host devices (set before JAX starts)")
    p.add_argument("--num-envs", type=int, default=None,
                   help="small config: envs per device (weak) or in total (strong); default PPO 256, SAC 16")
    p.add_argument("--scaling", choices=("weak", "strong"), default="weak")
    p.add_argument("--rollout-length", type=int, default=None, help="small PPO: steps per env per iteration (32)")
    p.add_argument("--epochs", type=int, default=None, help="small PPO: epochs per iteration (2)")
    p.add_argument("--minibatches", type=int, default=None, help="small PPO: minibatches per epoch (4)")
    p.add_argument("--hidden", type=int, default=None, help="small PPO: width of both 2-layer networks (64)")
    p.add_argument("--iterations", type=int, default=None, help="iterations per compiled call (PPO 5, SAC 50)")
    p.add_argument("--calls", type=int, default=3, help="timed calls per round (after the warm-up calls)")
    p.add_argument("--rounds", type=int, default=2)
    p.add_argument("--seeds", type=int, default=0, help="seeds of the return at equal env steps (0: not measured)")
    p.add_argument("--eval-timesteps", type=int, default=0, help="env steps each of those runs trains for")
    p.add_argument("--episodes", type=int, default=16, help="evaluation episodes per trained policy")
    p.add_argument("--note", default="", help="recorded with the results (e.g. machine load)")
    p.add_argument("--out", default=None)
    args = p.parse_args(argv)
    # every check before JAX starts or anything compiles
    allowed = ["small", *(SAC_CONFIGS if args.algo == "sac" else
                          ("ant", "halfcheetah", "halfcheetah_cpu", "inverted_pendulum"))]
    if args.config not in allowed:
        p.error(f"--config: {args.config!r} is not a {args.algo} configuration; allowed: {allowed}")
    try:
        args.counts = [int(c) for c in args.devices.split(",")]
    except ValueError:
        p.error(f"--devices: comma-separated positive integers, got {args.devices!r}")
    if not args.counts or min(args.counts) < 1 or len(set(args.counts)) != len(args.counts):
        p.error(f"--devices: distinct positive integers, got {args.devices!r}")
    for name in ("calls", "rounds", "episodes"):
        if getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')}: must be at least 1, got {getattr(args, name)}")
    small_ppo = ("rollout_length", "epochs", "minibatches", "hidden")
    for name in ("num_envs", "iterations", *small_ppo):
        if getattr(args, name) is not None and getattr(args, name) < 1:
            p.error(f"--{name.replace('_', '-')}: must be at least 1, got {getattr(args, name)}")
    if args.force_cpu_devices < 0:
        p.error(f"--force-cpu-devices: 0 (the machine's own devices) or more, got {args.force_cpu_devices}")
    if args.seeds < 0 or args.eval_timesteps < 0 or (args.seeds > 0) != (args.eval_timesteps > 0):
        p.error("--seeds and --eval-timesteps: give both (positive) to measure the return, or neither")
    if args.config != "small" and args.num_envs is not None:
        p.error(f"--num-envs: only for --config small (--config {args.config} sets its own num_envs)")
    given = [n for n in small_ppo if getattr(args, n) is not None]
    if given and (args.algo, args.config) != ("ppo", "small"):
        p.error(f"--{given[0].replace('_', '-')}: only for the small PPO (--algo ppo --config small)")
    for name, default in zip(small_ppo, (32, 2, 4, 64)):
        setattr(args, name, getattr(args, name) or default)
    args.iterations = args.iterations or (5 if args.algo == "ppo" else 50)
    return args


def setup(args, n):
    """``(trainer, hp, config, env, env steps per iteration, iterations before the timed calls)`` for
    n devices (nothing compiled yet); ``env`` is the task with the trainer's time limit."""
    from rl_jax import ppo, presets, sac
    from rl_jax.utils import as_float_arrays
    import dataclasses

    import envs

    k = n if args.scaling == "weak" else 1
    if args.algo == "ppo":
        if args.config == "small":
            config = ppo.PPOConfig(num_envs=(args.num_envs or 256) * k, rollout_length=args.rollout_length,
                                   num_epochs=args.epochs, num_minibatches=args.minibatches,
                                   policy_hidden=(args.hidden,) * 2, value_hidden=(args.hidden,) * 2)
            hp, episode_length = ppo.PPOHyperparams(learning_rate=3e-4), None
        else:
            import ppo_vs_brax  # noqa: E402  (imports brax)
            c = dict(ppo_vs_brax.CONFIGS[args.config])
            c.update(num_envs=c["num_envs"] * k, batch_size=c["batch_size"] * k)
            config, hp = ppo_vs_brax.ours_config(c)
            episode_length = c["episode_length"]
        env = envs.make(args.env, episode_length=episode_length)
        return ppo.make_trainer(env, config), as_float_arrays(hp), config, env, config.batch_size, 0
    if args.config == "small":
        config, hp = presets.get("sac", "quick")
        num_envs = (args.num_envs or 16) * k
        config = dataclasses.replace(config, num_envs=num_envs, batch_size=config.batch_size * k,
                                     warmup_steps=min(config.warmup_steps, 64 * num_envs))
        episode_length = None
    else:
        import sac_vs_brax  # noqa: E402  (imports brax)
        # weak scaling: N × the envs and N × each update's batch (the same work per device, the
        # same samples per env step); strong: Playground's configuration as it is
        c = dict(sac_vs_brax.CONFIG, num_envs=sac_vs_brax.CONFIG["num_envs"] * k,
                 batch_size=sac_vs_brax.CONFIG["batch_size"] * k)
        config, hp = sac_vs_brax.ours_config(c, 1 << 20)  # Playground's replay size
        episode_length = c["episode_length"]
    # one replay-buffer shard per device: the capacity a multiple of num_envs
    config = dataclasses.replace(config, buffer_capacity=-(-config.buffer_capacity // config.num_envs) * config.num_envs)
    env = envs.make(args.env, episode_length=episode_length)
    steps = config.num_envs * config.steps_per_iteration
    # iterations without updates: the first to update is the one whose transitions fill the buffer
    # to max(batch_size, warmup_steps); the timed calls start after them
    warmup_iterations = -(-max(config.warmup_steps, config.batch_size) // steps) - 1
    return sac.make_trainer(env, config), as_float_arrays(hp), config, env, steps, warmup_iterations


def _plain(config) -> dict:
    """A config dataclass as JSON: what actually ran."""
    import dataclasses

    def one(v):
        if isinstance(v, (bool, int, float, str)) or v is None:
            return v
        return list(v) if isinstance(v, tuple) else str(v)
    return {f.name: one(getattr(config, f.name)) for f in dataclasses.fields(config)}


def _setups(args) -> dict:
    """Every device count's trainer, built and checked before anything compiles."""
    import jax

    from rl_jax import distributed

    if max(args.counts) > jax.local_device_count():
        sys.exit(f"--devices: at most {jax.local_device_count()} ({jax.default_backend()} devices here), "
                 f"got {args.devices}")
    # every configuration built and checked before anything compiles
    setups = {}
    for n in args.counts:
        trainer, hp, config, env, steps_per_iteration, warmup_iterations = setup(args, n)
        try:
            distributed.check_config(config, distributed.make_mesh(n), trainer)
        except ValueError as e:
            sys.exit(f"{n} device(s): {e}")
        per_call = steps_per_iteration * args.iterations
        calls = args.eval_timesteps // per_call
        if args.seeds and (args.eval_timesteps % per_call or calls < 1):
            sys.exit(f"--eval-timesteps: {args.eval_timesteps:,} must be a multiple of the env steps per call on "
                     f"{n} device(s), {per_call:,} ({steps_per_iteration:,} per iteration × --iterations "
                     f"{args.iterations}), so that every device count trains for the same env steps")
        if args.seeds and args.algo == "sac" and calls * args.iterations <= warmup_iterations:
            sys.exit(f"--eval-timesteps: {args.eval_timesteps:,} env steps end before SAC's first update on {n} "
                     f"device(s) (after {warmup_iterations * steps_per_iteration:,} env steps)")
        setups[n] = {"trainer": trainer, "hp": hp, "config": config, "env": env, "warmup_iterations": warmup_iterations,
                     "steps_per_call": per_call, "eval_calls": calls, "sps": []}

    return setups


def _header(args, setups: dict, here: str):
    """``(result, out)``: the JSON's fields that the runs do not change, and its path."""
    import jax

    dev = jax.devices()[0]
    from brax_compat import meta  # (jax only: brax itself is imported by the suite's configs)

    rows = {str(n): {"num_envs": s["config"].num_envs, "config": _plain(s["config"])} for n, s in setups.items()}
    result = {
        **meta(), "device_kind": dev.device_kind, "forced_cpu_devices": args.force_cpu_devices, "algo": args.algo,
        "config_name": args.config, "env": args.env, "scaling": args.scaling,
        "run": {k: getattr(args, k) for k in ("iterations", "calls", "rounds", "seeds", "eval_timesteps", "episodes")},
        "evaluation": ("rl_jax.evaluation.evaluate, deterministic actions, the same start states for every policy"
                       if args.seeds else None),
        "note": args.note, "devices": rows,
    }
    default = (args.algo, args.config, args.scaling) == ("ppo", "small", "weak")
    name = f"multi_device_{args.env.replace(':', '_')}" + (
        "" if default else f"_{args.algo}_{args.config}_{args.scaling}_{'-'.join(map(str, args.counts))}")
    out = args.out or os.path.join(here, "results", f"{name}_{jax.default_backend()}.json")
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    return result, out


def _compile(args, setups: dict, rows: dict) -> None:
    """Each device count's program compiled, and run through the warm-up (and SAC's prefill)."""
    import jax

    from rl_jax import distributed

    for n, s in setups.items():
        t = time.perf_counter()
        s["sharded"] = distributed.Sharded(s["trainer"], distributed.make_mesh(n), s["hp"], args.iterations)
        s["state"] = s["sharded"].init(jax.random.key(0), s["hp"])
        rows[str(n)]["compile_s"] = time.perf_counter() - t
        for _ in range(max(1, -(-s["warmup_iterations"] // args.iterations))):  # warm-up (and SAC's prefill)
            s["state"], _ = s["sharded"].run(s["state"], s["hp"])
        jax.block_until_ready(s["state"])
        print(f"{n} device(s): {s['config'].num_envs} envs, {s['steps_per_call']:,} env steps per call, compiled "
              f"in {rows[str(n)]['compile_s']:.1f} s", flush=True)


def _time_rounds(args, setups: dict, rows: dict, write) -> None:
    """The device counts timed in turn, ``args.rounds`` times."""
    import jax

    base_n = args.counts[0]
    for r in range(args.rounds):
        for n, s in setups.items():
            t = time.perf_counter()
            for _ in range(args.calls):
                s["state"], _ = s["sharded"].run(s["state"], s["hp"])
            jax.block_until_ready(s["state"])
            s["sps"].append(s["steps_per_call"] * args.calls / (time.perf_counter() - t))
            print(f"round {r}: {n} device(s) {s['sps'][-1]:,.0f} env steps/s", flush=True)
            base = statistics.median(setups[base_n]["sps"])
            sps = statistics.median(s["sps"])
            rows[str(n)].update(steps_per_second=sps, rounds_sps=s["sps"],
                                scaling_efficiency=sps / (n / base_n * base))
        write()
    for n in args.counts:
        print(f"{n} device(s): {rows[str(n)]['steps_per_second']:,.0f} env steps/s, efficiency "
              f"{rows[str(n)]['scaling_efficiency']:.2f}")


def _returns_at_equal_steps(args, setups: dict, rows: dict, write) -> None:
    """The return at equal env steps: every device count trains the same seeds for the same env steps."""
    import functools

    import jax
    import numpy as np

    from rl_jax import distributed, evaluation

    base_n = args.counts[0]
    eval_env = setups[base_n]["env"]  # the task with the trainers' time limit (the same for every count)
    learner = setups[base_n]["trainer"].learner  # every count's learner state has its structure

    @jax.jit  # compiled once: the learner state is an argument
    def score(learner_state, key):
        return evaluation.evaluate(eval_env, functools.partial(learner.mode, learner_state), key, args.episodes,
                                   eval_env.episode_length)

    for n, s in setups.items():
        del s["state"]  # the timing run's state (donated buffers aside, free its memory)
        runs = rows[str(n)]["returns"] = []
        for seed in range(args.seeds):
            t = time.perf_counter()
            state = s["sharded"].init(jax.random.key(seed), s["hp"])
            for _ in range(s["eval_calls"]):
                state, _ = s["sharded"].run(state, s["hp"])
            jax.block_until_ready(state)
            wall = time.perf_counter() - t
            res = score(distributed.gather(state.learner), jax.random.key(12345))
            params = jax.device_get(distributed.gather(s["trainer"].policy_params(state)))
            run = {"seed": seed, "eval_return": float(np.mean(np.asarray(res["return"]))),
                   "env_steps": int(state.env_steps), "wall_s": wall,
                   # 64 of the trained policy's parameters, to tell float rounding from another training
                   "policy_sample": _sample(params)}
            if hasattr(state.learner, "num_updates"):  # SAC
                run["updates"] = int(state.learner.num_updates)
            runs.append(run)
            r = [x["eval_return"] for x in runs]
            rows[str(n)].update(return_mean=statistics.mean(r), return_std=statistics.pstdev(r))
            write()
            print(f"{n} device(s), seed {seed}: return {run['eval_return']:.1f} after {run['env_steps']:,} env "
                  f"steps ({wall:.1f} s)", flush=True)


def main(argv=None):
    args = parse(argv)
    if args.force_cpu_devices:
        os.environ["XLA_FLAGS"] = (os.environ.get("XLA_FLAGS", "") +
                                   f" --xla_force_host_platform_device_count={args.force_cpu_devices}")
        os.environ["JAX_PLATFORMS"] = "cpu"
    here = os.path.dirname(os.path.abspath(__file__))
    sys.path[:0] = [os.path.dirname(here), here]
    setups = _setups(args)  # (jax starts here, after the device count is set)
    result, out = _header(args, setups, here)
    rows = result["devices"]

    def write():  # after every device count and every seed: a run cut short keeps what it finished
        with open(out, "w") as f:
            json.dump(result, f, indent=1)

    _compile(args, setups, rows)
    _time_rounds(args, setups, rows, write)
    if args.seeds:
        _returns_at_equal_steps(args, setups, rows, write)
    write()
    print("wrote", out)
    return out


def _sample(params, n: int = 64) -> list:
    """``n`` parameters spread over the whole pytree (every k-th of its flattened leaves)."""
    import jax  # (imported where used: the device count is set before jax starts)
    import numpy as np

    flat = np.concatenate([np.ravel(np.asarray(x, np.float64)) for x in jax.tree_util.tree_leaves(params)])
    return flat[:: max(1, flat.size // n)][:n].tolist()


if __name__ == "__main__":
    main()
