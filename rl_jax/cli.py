"""Command line: ``rl-jax train|sweep|eval|render|list`` (also ``python -m rl_jax ...``).

    rl-jax train --algo ppo --env cartpole --preset quick --seed 0 --num-timesteps 200000 \
        --set learning_rate=1e-3 --set num_envs=64 --out runs/cartpole
    rl-jax train --resume runs/cartpole                 # continue from its newest intact checkpoint
    rl-jax sweep --env cartpole --grid learning_rate=1e-3,3e-4 --seeds 4 --num-timesteps 100000
    rl-jax eval --run runs/cartpole --episodes 32       # deterministic returns of the saved policy
    rl-jax render --run runs/cartpole --out cartpole.mp4
    rl-jax list

Exit codes: 0 done, 1 a file could not be read or written, 2 bad input, 3 training stopped on a
non-finite loss, gradient or parameter, 130 stopped by a signal. Every failure is one line on
stderr, never a traceback. This module only parses and prints: the work is done by
:mod:`rl_jax.run`, :mod:`rl_jax.sweep` and :mod:`rl_jax.saved`.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from typing import List

from rl_jax.config import UserError, parse_set
from rl_jax.plan import DEFAULTS, TrainRequest
from rl_jax.run import EXIT_INTERRUPTED, EXIT_USER_ERROR, Interrupted, TrainingStopped

EXIT_FILE_ERROR = 1


def _train_parser(sub) -> None:
    t = sub.add_parser("train", help="train an agent, or continue one with --resume")
    t.add_argument("--algo", default=None, help=f"ppo or sac (default {DEFAULTS['algo']})")
    t.add_argument("--env", default=None, help=f"task (default {DEFAULTS['env']}; see rl-jax list)")
    t.add_argument("--preset", default=None, help="named config, as tuned for the task where it is (default: the task's for this "
                   "machine; see rl-jax list)")
    t.add_argument("--seed", type=int, default=None, help=f"default {DEFAULTS['seed']}")
    t.add_argument("--num-timesteps", type=int, default=None,
                   help="env steps in all, resumed iterations included (default: the preset's for the task)")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, hyperparameter, or env.<task field>")
    t.add_argument("--out", default=None,
                   help="output folder (default runs/<algo>-<env>-s<seed>, or the --resume folder)")
    t.add_argument("--eval-episodes", type=int, default=None, help="episodes of the final evaluation (default 16)")
    t.add_argument("--resume", default=None, metavar="DIR",
                   help="continue the run in DIR from its newest intact checkpoint (its config is kept)")
    t.add_argument("--checkpoint-every", type=int, default=None, metavar="N",
                   help="checkpoint the whole train state every N iterations (default: about 10 per run)")
    t.add_argument("--keep-checkpoints", type=int, default=3, metavar="K", help="keep the last K (default 3)")
    t.add_argument("--overwrite", action="store_true", help="start over in an --out that holds a run")
    t.add_argument("--no-progress", action="store_true")
    t.add_argument("--backend", default=None,
                   help="physics of our own tasks: auto (the default: the one the task's preset entry names, "
                        "else native on CPU, mjx on GPU/TPU), native, mjx; a resumed run keeps its own")
    t.add_argument("--devices", type=int, default=None,
                   help="local devices per process to split the env batch over (default: all)")
    t.add_argument("--coordinator-address", default=None, metavar="HOST:PORT",
                   help="several hosts: process 0's address (default $JAX_COORDINATOR_ADDRESS)")
    t.add_argument("--num-processes", type=int, default=None, help="several hosts (default $JAX_NUM_PROCESSES)")
    t.add_argument("--process-id", type=int, default=None, help="several hosts (default $JAX_PROCESS_ID)")
    t.add_argument("--distributed", action="store_true",
                   help="start jax.distributed from the cluster's own variables (SLURM, Open MPI, ...)")


def _sweep_parser(sub) -> None:
    p = sub.add_parser("sweep", help="grid or random search × seeds, vmapped in one program (resumable)")
    p.add_argument("--spec", help="YAML (.yaml/.yml) or Python (.py, defining SPEC) sweep specification")
    p.add_argument("--algo")
    p.add_argument("--env")
    p.add_argument("--preset")
    p.add_argument("--num-timesteps", type=int)
    p.add_argument("--seeds", help="a count (4: seeds 0-3) or a list (0,5,7)")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="a fixed override for every run (config field, hyperparameter, env.<field>)")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2,...",
                   help="values to sweep over; several --grid flags form a product")
    p.add_argument("--random", action="append", default=[], metavar="KEY=DIST",
                   help="random search: uniform(a,b), loguniform(a,b), randint(a,b) or choice(v1,v2,...)")
    p.add_argument("--num-samples", type=int, help="random-search samples")
    p.add_argument("--search-seed", type=int)
    p.add_argument("--eval-episodes", type=int, help="deterministic evaluation episodes per run (0: none)")
    p.add_argument("--segments", type=int, help="compiled calls per run (progress lines)")
    p.add_argument("--chunk-size", type=int, help="runs per compiled program (default: from the memory budget)")
    p.add_argument("--memory-budget", help="memory per device for one chunk, e.g. 2GB (default: a share of free memory)")
    p.add_argument("--devices", type=int,
                   help="local devices to split each chunk's runs over (default: all; resuming may use another count)")
    p.add_argument("--max-chunks", type=int, help="stop after this many chunks (resume later)")
    p.add_argument("--max-seconds", type=float,
                   help="stop after the first compiled call that ends past this many seconds, saving the running "
                        "chunk's state (resume later, inside the chunk); e.g. a time-limited GPU session")
    p.add_argument("--checkpoint-every", type=int,
                   help="save a running chunk's state every N compiled calls (0: only when --max-seconds stops it)")
    p.add_argument("--fuse", choices=["auto", "all", "none"],
                   help="PPO: train runs that differ only in objective or num_epochs in one program "
                        "(auto: off the CPU, where it saves time; see rl_jax.sweep.fuse)")
    p.add_argument("--backend", help="physics of our own tasks: auto (the default: the one the task's preset entry "
                                      "names, else native on CPU, mjx on GPU/TPU), native, mjx")
    p.add_argument("--no-tensorboard", action="store_true")
    p.add_argument("--out", help="results folder (default runs/sweeps/<algo>-<env>)")


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rl-jax", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    _train_parser(sub)
    _sweep_parser(sub)
    e = sub.add_parser("eval", help="deterministic returns of a saved policy")
    e.add_argument("--run", required=True, metavar="DIR", help="a run folder written by train")
    e.add_argument("--episodes", type=int, default=None, help="default: the run's own --eval-episodes")
    e.add_argument("--seed", type=int, default=None, help="default: the run's seed (its training-time evaluation)")
    e.add_argument("--step", type=int, default=None, help="a checkpoint's iteration (default: the final policy)")
    e.add_argument("--json", default=None, metavar="FILE", help="also write the result as JSON")
    r = sub.add_parser("render", help="a video of a saved policy (MuJoCo's renderer, headless)")
    r.add_argument("--run", required=True, metavar="DIR", help="a run folder written by train")
    r.add_argument("--out", required=True, metavar="FILE", help="video.mp4, video.gif, or frame.png (one still)")
    r.add_argument("--width", type=int, default=480)
    r.add_argument("--height", type=int, default=360)
    r.add_argument("--max-steps", type=int, default=None, help="default: the task's episode length")
    r.add_argument("--seed", type=int, default=None, help="default: the run's seed")
    r.add_argument("--step", type=int, default=None, help="a checkpoint's iteration (default: the final policy)")
    r.add_argument("--fps", type=float, default=None, help="default: real time (capped at 60)")
    r.add_argument("--camera", default=None, help="a camera of the model (default: a free camera; tracks the torso)")
    sub.add_parser("list", help="list tasks and presets")
    return p


def train_request(args) -> TrainRequest:
    """The ``train`` flags as a :class:`TrainRequest` (``--out`` defaults to runs/<algo>-<env>-s<seed>)."""
    out = args.out
    if out is None and args.resume is None:
        env = (args.env or DEFAULTS["env"]).replace(":", "_")
        seed = DEFAULTS["seed"] if args.seed is None else args.seed
        out = os.path.join("runs", f"{args.algo or DEFAULTS['algo']}-{env}-s{seed}")
    return TrainRequest(algo=args.algo, env=args.env, preset=args.preset, seed=args.seed,
                        num_timesteps=args.num_timesteps, overrides=parse_set(args.set), out=out,
                        eval_episodes=args.eval_episodes, resume=args.resume, checkpoint_every=args.checkpoint_every,
                        keep_checkpoints=args.keep_checkpoints, overwrite=args.overwrite, backend=args.backend,
                        devices=args.devices, progress=not args.no_progress)


def _pairs(items: List[str], flag: str):
    out = {}
    for item in items:
        if "=" not in item:
            raise UserError(f"{flag} expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def sweep_spec(args):
    """The ``sweep`` flags over the ``--spec`` file's fields, as a :class:`rl_jax.sweep.SweepSpec`."""
    from rl_jax.sweep import SweepSpec, load_spec, parse_bytes, parse_seeds

    d = load_spec(args.spec) if args.spec else {}
    for name in ("algo", "env", "preset", "num_timesteps", "num_samples", "search_seed", "eval_episodes",
                 "segments", "chunk_size", "devices", "checkpoint_every", "fuse", "backend"):
        if getattr(args, name) is not None:
            d[name] = getattr(args, name)
    if args.seeds is not None:
        d["seeds"] = parse_seeds(args.seeds)
    if args.memory_budget is not None:
        d["memory_budget"] = parse_bytes(args.memory_budget)
    if args.no_tensorboard:
        d["tensorboard"] = False
    d["set"] = dict(d.get("set") or {}, **_pairs(args.set, "--set"))
    if isinstance(d.get("grid"), list):  # a union of grids from the spec file
        if args.grid:
            raise UserError("--grid cannot extend a spec file whose grid is a list of grids; edit the file")
    else:
        d["grid"] = dict(d.get("grid") or {}, **_pairs(args.grid, "--grid"))
    d["random"] = dict(d.get("random") or {}, **_pairs(args.random, "--random"))
    if d["random"] and "num_samples" not in d:
        raise UserError("--random needs --num-samples N")
    return SweepSpec.from_dict(d)


def _train(args) -> None:
    from rl_jax import distributed, run

    try:  # first: before anything touches a device
        distributed.initialize(args.coordinator_address, args.num_processes, args.process_id, args.distributed)
    except ValueError as e:
        raise UserError(str(e)) from None
    run.train(train_request(args))


def _sweep(args) -> None:
    from rl_jax.sweep import run_sweep

    spec = sweep_spec(args)
    out = args.out or os.path.join("runs", "sweeps", f"{spec.algo}-{spec.env.replace(':', '_')}")
    result = run_sweep(spec, out, max_chunks=args.max_chunks, max_seconds=args.max_seconds)
    if result.best is not None:
        b = result.best
        params = ", ".join(f"{k}={b[k]}" for k in (result.configurations[0].params if result.configurations else {}))
        print(f"best configuration {b['config_id']} ({params or 'the only one'}): score IQM {b['score_iqm']:.2f}, "
              f"mean {b['score_mean']:.2f} ± {b['score_std']:.2f} over {b['seeds']} seeds")
    print(f"wrote {out}/: results.csv, results.json, best.json, curves.png, runs/<config>/seed<k>/ "
          f"({len(result.rows)} of {len(result.configurations)} configurations finished)")


def _eval(args) -> None:
    from rl_jax import evaluation, saved

    result = saved.evaluate_run(args.run, args.episodes, args.seed, args.step)
    print(evaluation.returns_line(result["episodes"], result))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(result, f, indent=2)


def _render(args) -> None:
    from rl_jax import saved

    r = saved.render_run(args.run, args.out, args.width, args.height, args.max_steps, args.seed, args.step,
                         args.fps, args.camera)
    print(f"wrote {r['out']}: {r['frames']} frames of {args.width}×{args.height} at {r['fps']:g} fps "
          f"(an episode of {r['steps']} steps, return {r['return']:.1f})")


def _list(args) -> None:
    import jax

    import envs
    from rl_jax import presets

    print("tasks:", ", ".join(envs.names()), "(also brax:<name>, playground:<name>)")
    for algo, table in presets.PRESETS.items():
        print(f"{algo} presets:", ", ".join(sorted(table)))
    print(f"without --preset: a task's classic where it has one below, else quick, on a CPU; parallel on an "
          f"accelerator (this machine: {presets.machine_kind(jax.default_backend())})")
    print("per task (what the preset reached, and the figure it is held to):")
    width = max(map(len, presets.TASKS))
    for env, algos in presets.TASKS.items():
        for algo, table in algos.items():
            for name, entry in sorted(table.items()):
                steps = presets.budget(algo, name, env)
                print(f"  {env:<{width}} {algo:<4} {name:<9} {steps:>11,} env steps  {presets.standing(entry)}")


COMMANDS = {"train": _train, "sweep": _sweep, "eval": _eval, "render": _render, "list": _list}


def main(argv: List[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        COMMANDS[args.command](args)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    except TrainingStopped as e:
        print(f"stopped: {e}", file=sys.stderr)
        return e.exit_code
    except (Interrupted, KeyboardInterrupt) as e:
        print(f"stopped: {e or 'interrupted'}", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as e:  # a file the command reads or writes (disk full, permissions, a folder gone)
        where = f" {e.filename}" if e.filename else ""
        print(f"error: cannot read or write{where}: {e.strerror or e}", file=sys.stderr)
        return EXIT_FILE_ERROR
    return 0


def run_main() -> None:
    """The console script: :func:`main`, then an exit that skips the interpreter's teardown
    after a signal, which could crash (exit 139) while XLA's threads still compile."""
    code = main()
    if code == EXIT_INTERRUPTED:
        sys.stdout.flush()
        sys.stderr.flush()
        os._exit(code)
    sys.exit(code)


if __name__ == "__main__":
    run_main()
