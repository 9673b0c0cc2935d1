"""Command line: ``rl-jax train ...`` (also ``python -m rl_jax train ...``).

    rl-jax train --algo ppo --env cartpole --preset quick --seed 0 --num-timesteps 200000 \
        --set learning_rate=1e-3 --set num_envs=64 --out runs/cartpole
    rl-jax list
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import os
import sys
import time
from typing import Any, Dict, List

import numpy as np


class UserError(ValueError):
    """A problem with what the user asked for: reported without a traceback."""


def parse_set(items: List[str]) -> Dict[str, Any]:
    """``["a=1", "b=(64,64)", "c=linear"]`` -> ``{"a": 1, "b": (64, 64), "c": "linear"}``."""
    out = {}
    for item in items:
        if "=" not in item:
            raise UserError(f"--set expects key=value, got {item!r}")
        key, raw = item.split("=", 1)
        try:
            value = ast.literal_eval(raw)
        except (ValueError, SyntaxError):
            try:
                value = float(raw)  # inf, -inf, nan
            except ValueError:
                value = raw
        out[key.strip()] = value
    return out


def _coerce(field: str, value: Any, default: Any) -> Any:
    if isinstance(default, bool):
        if not isinstance(value, bool):
            raise UserError(f"--set {field}: expected True or False, got {value!r}")
        return value
    if isinstance(default, int):
        if isinstance(value, bool) or not isinstance(value, int):
            raise UserError(f"--set {field}: expected an integer, got {value!r}")
        return value
    if isinstance(default, float):
        if isinstance(value, bool) or not isinstance(value, (int, float)):
            raise UserError(f"--set {field}: expected a number, got {value!r}")
        return float(value)
    if isinstance(default, tuple):
        if isinstance(value, int) and not isinstance(value, bool):
            value = (value,)
        if not isinstance(value, (tuple, list)):
            raise UserError(f"--set {field}: expected a tuple such as (64,64), got {value!r}")
        return tuple(value)
    if isinstance(default, str):
        return str(value)
    return value


def apply_overrides(config, hp, overrides: Dict[str, Any]):
    """Splits ``--set`` values between the static config, the hyperparameters and the env."""
    cfg_fields = {f.name: f for f in dataclasses.fields(config)}
    hp_fields = {f.name: f for f in dataclasses.fields(hp)}
    cfg_updates, hp_updates, env_updates = {}, {}, {}
    for key, value in overrides.items():
        if key.startswith("env."):
            env_updates[key[4:]] = value
        elif key in cfg_fields:
            cfg_updates[key] = _coerce(key, value, getattr(config, key))
        elif key in hp_fields:
            default = getattr(hp, key)
            if default is None and value is None:  # back to the algorithm's own default
                hp_updates[key] = None
            else:
                hp_updates[key] = _coerce(key, value, 0.0 if default is None else float(default))
        else:
            allowed = sorted(cfg_fields) + sorted(hp_fields) + ["env.<task field>"]
            raise UserError(f"unknown --set key {key!r}; allowed: {', '.join(allowed)}")
    return dataclasses.replace(config, **cfg_updates), hp.replace(**hp_updates), env_updates


def _iteration_words(config) -> str:
    if hasattr(config, "rollout_length"):
        return f"num_envs × rollout_length = {config.num_envs} × {config.rollout_length}"
    return f"num_envs × steps_per_iteration = {config.num_envs} × {config.steps_per_iteration}"


def _make_env(name: str, env_updates: Dict[str, Any], backend: str = "auto"):
    import envs

    updates = dict(env_updates)
    length = updates.pop("episode_length", None)
    return envs.make(name, backend=backend, episode_length=length, **updates)


def train(
    algo: str,
    env_name: str,
    preset: str,
    seed: int,
    num_timesteps: int,
    overrides: Dict[str, Any] | None = None,
    out: str | None = None,
    eval_episodes: int = 16,
    progress: bool = True,
    backend: str = "auto",
) -> Dict[str, Any]:
    """Runs one training from start to end; returns a summary (also written to ``out``).

    ``backend`` is the physics backend of our own tasks (``envs.make``): ``auto`` (native
    MuJoCo on CPU, MJX on an accelerator), ``native`` or ``mjx``.
    """
    import jax

    from rl_jax import checkpoint, evaluation, ppo, presets, sac
    from rl_jax.logging import RunLogger
    from rl_jax.utils import as_float_arrays, divisor_at_most

    algos = {"ppo": ppo, "sac": sac}
    if algo not in algos:
        raise UserError(f"unknown --algo {algo!r}; allowed: {sorted(algos)}")
    module = algos[algo]
    try:
        config, hp = presets.get(algo, preset)
    except ValueError as e:
        raise UserError(str(e)) from None
    if not isinstance(num_timesteps, int) or num_timesteps <= 0:
        raise UserError(f"--num-timesteps must be a positive integer, got {num_timesteps!r}")
    if not isinstance(eval_episodes, int) or eval_episodes <= 0:
        raise UserError(f"--eval-episodes must be a positive integer, got {eval_episodes!r}")
    config, hp, env_updates = apply_overrides(config, hp, overrides or {})
    try:
        hp.validate()
        scheduled = getattr(config, "lr_schedule", "constant") != "constant"
        (dataclasses.replace(config, schedule_iterations=max(1, config.schedule_iterations))
         if scheduled else config).validate()
        per_iteration = config.env_steps_per_iteration
        num_iterations = num_timesteps // per_iteration
        if num_iterations == 0:
            raise UserError(
                f"--num-timesteps {num_timesteps} is less than one iteration of {algo} "
                f"({per_iteration} env steps: {_iteration_words(config)})"
            )
        if scheduled and config.schedule_iterations == 0:  # anneal over this run unless told otherwise
            config = dataclasses.replace(config, schedule_iterations=num_iterations)
        if num_iterations * per_iteration >= 2**31:
            raise UserError(
                f"--num-timesteps {num_timesteps:,} is too large: env step counters are int32 "
                f"(at most {2**31 - 1:,}); split the run and resume it"
            )
        config.validate()
        env = _make_env(env_name, env_updates, backend)
        trainer = module.make_trainer(env, config)
    except UserError:
        raise
    except ValueError as e:
        raise UserError(str(e)) from None
    total_steps = num_iterations * per_iteration
    hp_arr = as_float_arrays(hp)
    root = jax.random.key(seed)
    train_key, eval_key = jax.random.fold_in(root, 0), jax.random.fold_in(root, 1)
    chunk = divisor_at_most(num_iterations, max(1, num_iterations // 25))
    log = print  # the bar is optional (--no-progress); what was run and how it ended is not
    import envs

    log(
        f"rl_jax: {algo} on {env_name} (preset {preset}, seed {seed}), physics {envs.describe_backend(env)}, "
        f"jax on {jax.default_backend()}; "
        f"{total_steps:,} env steps = {num_iterations} iterations × {per_iteration:,}"
        + (f" (asked for {num_timesteps:,})" if total_steps != num_timesteps else "")
    )
    if algo == "sac":  # known before anything is allocated
        log(sac.describe_buffer(trainer.buffer))
    t0 = time.perf_counter()
    state = jax.jit(trainer.init)(train_key, hp_arr)
    run = jax.jit(trainer.run, static_argnums=2, donate_argnums=0).lower(state, hp_arr, chunk).compile()
    compile_s = time.perf_counter() - t0
    log(f"compiled in {compile_s:.1f} s; {num_iterations // chunk} chunks of {chunk} iterations")

    logger = RunLogger(out) if out else None
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total_steps, unit="step", unit_scale=True, dynamic_ncols=True, file=sys.stdout)
    last_return = float("nan")
    t_train = time.perf_counter()
    for _ in range(num_iterations // chunk):
        state, metrics = run(state, hp_arr)
        metrics = jax.device_get(metrics)
        done_mask = np.asarray(metrics["episodes"]) > 0
        if done_mask.any():
            last_return = float(np.asarray(metrics["episode_return"])[done_mask][-1])
        if logger:
            logger.log_chunk(metrics)
        if bar is not None:
            bar.update(chunk * per_iteration)
            bar.set_postfix_str(f"return {last_return:.1f}")
    jax.block_until_ready(state)
    train_s = time.perf_counter() - t_train
    if bar is not None:
        bar.close()

    env_steps = int(state.env_steps)
    assert env_steps == total_steps, (env_steps, total_steps)
    max_steps = env.episode_length or 1000
    ev = jax.jit(
        lambda s, k: evaluation.evaluate(env, lambda o: trainer.mode(s, o), k, eval_episodes, max_steps)
    )(state, eval_key)
    returns = np.asarray(ev["return"])
    summary = {
        "algo": algo,
        "env": env_name,
        "preset": preset,
        "seed": seed,
        "env_steps": env_steps,
        "num_timesteps_requested": num_timesteps,
        "iterations": num_iterations,
        "compile_seconds": compile_s,
        "train_seconds": train_s,
        "steps_per_second": env_steps / train_s,
        "eval_episodes": eval_episodes,
        "eval_return_mean": float(returns.mean()),
        "eval_return_std": float(returns.std()),
        "eval_return_min": float(returns.min()),
        "eval_return_max": float(returns.max()),
        "eval_length_mean": float(np.asarray(ev["length"]).mean()),
    }
    log(
        f"done: {env_steps:,} env steps in {train_s:.1f} s ({env_steps / train_s:,.0f} steps/s, "
        f"compile {compile_s:.1f} s)\n"
        f"evaluation ({eval_episodes} episodes, deterministic policy): return "
        f"{summary['eval_return_mean']:.1f} ± {summary['eval_return_std']:.1f} "
        f"(min {summary['eval_return_min']:.1f}, max {summary['eval_return_max']:.1f})"
    )
    if out:
        logger.log_scalars("eval", {"return_mean": summary["eval_return_mean"]}, env_steps)
        logger.close()
        logger.plot_curve(f"{algo} on {env_name} (seed {seed})")
        checkpoint.save(os.path.join(out, "policy"), trainer.policy_params(state))
        run_config = {
            "algo": algo,
            "env": env_name,
            "env_overrides": env_updates,
            "preset": preset,
            "seed": seed,
            "config": dataclasses.asdict(config),
            "hyperparams": {k: (None if v is None else float(v)) for k, v in dataclasses.asdict(hp).items()},
        }
        with open(os.path.join(out, "config.json"), "w") as f:
            json.dump(run_config, f, indent=2)
        with open(os.path.join(out, "summary.json"), "w") as f:
            json.dump(summary, f, indent=2)
        log(f"wrote {out}/: metrics.jsonl, metrics.csv, tb/, curve.png, policy/, config.json, summary.json")
    summary["state"] = state
    return summary


def _list() -> None:
    import envs
    from rl_jax import presets

    print("tasks:", ", ".join(envs.names()), "(also brax:<name>, playground:<name>)")
    for algo, table in presets.PRESETS.items():
        print(f"{algo} presets:", ", ".join(sorted(table)))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rl-jax", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train an agent")
    t.add_argument("--algo", default="ppo")
    t.add_argument("--env", default="cartpole")
    t.add_argument("--preset", default="quick")
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--num-timesteps", type=int, default=200_000)
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, hyperparameter, or env.<task field>")
    t.add_argument("--out", default=None, help="output folder (default runs/<algo>-<env>-s<seed>)")
    t.add_argument("--eval-episodes", type=int, default=16)
    t.add_argument("--no-progress", action="store_true")
    t.add_argument("--backend", default="auto",
                   help="physics of our own tasks: auto (native on CPU, mjx on GPU/TPU), native, mjx")
    sub.add_parser("list", help="list tasks and presets")
    return p


def main(argv: List[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "list":
            _list()
            return 0
        out = args.out or os.path.join("runs", f"{args.algo}-{args.env.replace(':', '_')}-s{args.seed}")
        train(args.algo, args.env, args.preset, args.seed, args.num_timesteps, parse_set(args.set), out,
              args.eval_episodes, progress=not args.no_progress, backend=args.backend)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
