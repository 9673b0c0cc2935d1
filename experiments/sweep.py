"""Sweep launcher: grid or random search × seeds, traced hyperparameters vmapped in one program.

    python -m experiments.sweep --algo ppo --env cartpole --preset quick \
        --grid learning_rate=1e-3,3e-4 --seeds 4 --num-timesteps 100000 --out runs/sweeps/lr
    python -m experiments.sweep --spec experiments/specs/cartpole_lr.yaml
    python -m experiments.sweep --algo ppo --env cartpole --random learning_rate='loguniform(1e-4,3e-3)' \
        --num-samples 8 --seeds 2 --out runs/sweeps/random

Flags override the spec file's fields. Each chunk's runs are split over ``--devices N`` local
devices (default: all). Running the same command again resumes (on any device count): finished
runs are skipped. See :mod:`rl_jax.sweep` for what runs where and what the folder holds.
"""

from __future__ import annotations

import argparse
import sys
from typing import List

from rl_jax.sweep import SweepError, SweepSpec, load_spec, parse_bytes, parse_seeds, run_sweep


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="python -m experiments.sweep", description=__doc__.split("\n")[0])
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
    p.add_argument("--memory-budget",
                   help="memory per device for one chunk, e.g. 2GB (default: a share of free memory)")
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
    p.add_argument("--no-tensorboard", action="store_true")
    p.add_argument("--out", help="results folder (default runs/sweeps/<algo>-<env>)")
    return p


def _pairs(items: List[str], flag: str):
    out = {}
    for item in items:
        if "=" not in item:
            raise SweepError(f"{flag} expects KEY=VALUE, got {item!r}")
        k, v = item.split("=", 1)
        out[k.strip()] = v.strip()
    return out


def spec_from_args(args) -> SweepSpec:
    d = load_spec(args.spec) if args.spec else {}
    for name in ("algo", "env", "preset", "num_timesteps", "num_samples", "search_seed", "eval_episodes",
                 "segments", "chunk_size", "devices", "checkpoint_every", "fuse"):
        v = getattr(args, name)
        if v is not None:
            d[name] = v
    if args.seeds is not None:
        d["seeds"] = parse_seeds(args.seeds)
    if args.memory_budget is not None:
        d["memory_budget"] = parse_bytes(args.memory_budget)
    if args.no_tensorboard:
        d["tensorboard"] = False
    d["set"] = dict(d.get("set") or {}, **_pairs(args.set, "--set"))
    if isinstance(d.get("grid"), list):  # a union of grids from the spec file
        if args.grid:
            raise SweepError("--grid cannot extend a spec file whose grid is a list of grids; edit the file")
    else:
        d["grid"] = dict(d.get("grid") or {}, **_pairs(args.grid, "--grid"))
    d["random"] = dict(d.get("random") or {}, **_pairs(args.random, "--random"))
    if d["random"] and "num_samples" not in d:
        raise SweepError("--random needs --num-samples N")
    return SweepSpec.from_dict(d)


def main(argv: List[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        spec = spec_from_args(args)
        out = args.out or f"runs/sweeps/{spec.algo}-{spec.env.replace(':', '_')}"
        result = run_sweep(spec, out, max_chunks=args.max_chunks, max_seconds=args.max_seconds)
    except SweepError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    if result.best is not None:
        b = result.best
        params = ", ".join(f"{k}={b[k]}" for k in (result.configurations[0].params if result.configurations else {}))
        print(f"best configuration {b['config_id']} ({params or 'the only one'}): score IQM {b['score_iqm']:.2f}, "
              f"mean {b['score_mean']:.2f} ± {b['score_std']:.2f} over {b['seeds']} seeds")
    done = len(result.rows)
    print(f"wrote {out}/: results.csv, results.json, best.json, curves.png, runs/<config>/seed<k>/ "
          f"({done} of {len(result.configurations)} configurations finished)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
