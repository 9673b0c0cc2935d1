"""A lecture script's opening: its sizes, command line, folders and log.

Every script has three sizes: ``--tiny`` (seconds of training, for the tests), ``--quick`` (CPU,
minutes; the default) and ``--full`` (a GPU). Raw sweep data goes to ``runs/experiments/<name>-<size>/``
(resumable: run the command again after an interruption), the report (``report.md``, figures,
``numbers.json``) to ``experiments/reports/<name>/`` for ``--quick`` and
``experiments/reports/<name>-full/`` for ``--full``.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from typing import Any, Dict, List

from rl_jax import sweep as sweeplib

# The tiny size of every script uses this PPO shape, so the tests compile each program once and
# the scripts share it (the sweep program cache is keyed by static config, chunk and call length).
TINY_PPO = dict(num_envs=8, rollout_length=16, num_epochs=2, num_minibatches=4,
                policy_hidden=(16, 16), value_hidden=(16, 16))
TINY_TIMESTEPS = 512  # 4 iterations of TINY_PPO
TINY_COMMON = dict(seeds=2, segments=2, chunk_size=4)


def parser(description: str) -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(description=description)
    size = p.add_mutually_exclusive_group()
    size.add_argument("--quick", dest="size", action="store_const", const="quick", help="CPU, minutes (default)")
    size.add_argument("--full", dest="size", action="store_const", const="full", help="full size, for a GPU")
    size.add_argument("--tiny", dest="size", action="store_const", const="tiny", help="seconds; for the tests")
    p.set_defaults(size="quick")
    p.add_argument("--out", help="report folder (default experiments/reports/<name>[-full])")
    p.add_argument("--data", help="sweep data folder (default runs/experiments/<name>-<size>)")
    p.add_argument("--seeds", type=int, help="override the size's number of seeds")
    p.add_argument("--max-seconds", type=float,
                   help="stop training after the first compiled call that ends past this many seconds, saving the "
                        "running chunk's state, and exit without a report; the same command resumes (for "
                        "time-limited machines: leave room for one compiled call and the report)")
    p.add_argument("--tensorboard", action="store_true",
                   help="also write TensorBoard event files for each run (off: the report and each run's "
                        "metrics.jsonl/metrics.csv hold the same numbers, and writing events for 60 runs of 500 "
                        "iterations takes minutes)")
    return p


def parse(p: argparse.ArgumentParser, argv):
    argv = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(argv)
    args.argv = argv
    return args


def folders(name: str, args) -> tuple[str, str]:
    if args.out:
        out = args.out
    elif args.size == "tiny":
        out = os.path.join("runs", "experiments", f"{name}-tiny", "report")
    else:
        out = os.path.join("experiments", "reports", name if args.size == "quick" else f"{name}-full")
    data = args.data or os.path.join("runs", "experiments", f"{name}-{args.size}")
    os.makedirs(out, exist_ok=True)
    args.command = f"python -m experiments.{name} " + " ".join(args.argv)
    return out, data


class Log:
    """Prints and keeps the lines (the report quotes the program layout from them). With
    ``max_seconds``, :func:`experiments.common.sweeps.run` stops the sweeps once that much time
    has passed since the Log was made."""

    def __init__(self, quiet: bool = False, max_seconds: float | None = None, tensorboard: bool = False):
        self.lines: List[str] = []
        self.tensorboard = tensorboard  # the sweeps' default for SweepSpec.tensorboard
        self.quiet = quiet
        self.deadline = None if max_seconds is None else time.perf_counter() + max_seconds
        self.resumed = 0  # runs found finished in the data folder
        self.trained = False  # whether a sweep of this invocation trained a chunk
        self.earlier: List[str] = []  # layout lines of the invocations that trained them
        # training seconds done by earlier invocations in chunks this one resumed part way
        self.resumed_inside_s = 0.0
        # task -> [{"machine", "physics"}, ...]: what trained its runs (the report's header), as
        # recorded in each sweep's data folder when it trained (machine.json)
        self.trained_on: Dict[str, List[Dict[str, Any]]] = {}

    def __call__(self, line: str) -> None:
        self.lines.append(line)
        if not self.quiet:
            print(line, flush=True)


def start(name: str, doc: str, argv) -> tuple:
    """What every script's ``main`` begins with: ``(args, start time, report folder, data folder,
    log)`` from its name, its module docstring (the first line describes the command) and argv."""
    args = parse(parser(doc.split("\n")[0]), argv)
    started = time.time()
    out, data = folders(name, args)
    return args, started, out, data, Log(max_seconds=args.max_seconds, tensorboard=args.tensorboard)


def cli(main) -> None:
    """A lecture script's command line: a bad spec or a refused resume (``SweepError``, raised
    before anything compiles) prints its message and exits with status 2, without a traceback."""
    try:
        main()
    except sweeplib.SweepError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
