"""Running a script's sweeps through :func:`rl_jax.sweep.run_sweep`, resumably, and the record of
each invocation that trained (``<data>/layout.log``), which a report written from resumed data
quotes for the program layout, the training time and the compile time."""

from __future__ import annotations

import os
import re
import time
from typing import Any, Dict, List

from experiments.common.launch import Log
from experiments.common.machines import record_machine
from rl_jax import sweep as sweeplib


def lecture_spec(spec: Dict[str, Any], tensorboard: bool = True) -> sweeplib.SweepSpec:
    """A script's sweep as it runs: the lecture's regimes as they are, since a task's tuned entry
    (presets.TASKS) would change what a study compares, such as the clipping ε it names."""
    return sweeplib.SweepSpec.from_dict({"tensorboard": tensorboard, "tuned": False, **spec})


def run(spec: Dict[str, Any], data: str, log: Log, resumable: bool = True) -> sweeplib.SweepResult:
    """Runs (or resumes) one sweep. The program layout lines of the invocation that trained are
    kept in ``<data>/layout.log``, so a report written from resumed data still shows them.

    With a deadline (``--max-seconds``), a sweep past it starts nothing once an earlier sweep of
    the script trained. ``resumable=False`` (a state too large to carry from one time-limited
    call to the next, such as SAC's replay buffers) runs such a sweep only as the first to train
    in this invocation, and then to its end, never stopped inside a chunk."""
    start = len(log.lines)
    t0 = time.time()
    left = None if log.deadline is None else max(0.0, log.deadline - time.perf_counter())
    if left is not None and not resumable:
        left = 0.0 if log.trained else None
    sweep_spec = lecture_spec(spec, log.tensorboard)
    result = sweeplib.run_sweep(sweep_spec, data, log=log, max_seconds=left, start_late=not log.trained)
    entries = log.trained_on.setdefault(sweep_spec.env, [])
    for e in record_machine(data, result.physics if result.ran else None):
        if e not in entries:
            entries.append(e)
    log.trained = log.trained or bool(result.ran)
    log.resumed_inside_s += result.resumed_seconds
    layout = [ln for ln in log.lines[start:] if ln.startswith(("sweep:", "group "))]
    path = os.path.join(data, "layout.log")
    # the lines of the invocations that trained the runs found finished, read before this one adds its own
    earlier = open(path).read().splitlines() if result.skipped and os.path.exists(path) else []
    if result.ran:
        mode = "a" if result.skipped and os.path.exists(path) else "w"
        with open(path, mode) as f:
            # this invocation's time leaves out its training in a chunk it stopped part way: the
            # invocation that finishes the chunk counts that (its "resumed part way" seconds)
            spent = time.time() - t0 - result.unfinished_seconds
            before = (f"; their chunks resumed part way had trained {result.resumed_seconds:.3f} s in earlier invocations"
                      if result.resumed_seconds else "")
            f.write("\n".join(layout + [f"(trained {len(result.ran)} runs in {max(spent, 0.0):.3f} s{before})"]) + "\n")
    total = len(result.configurations) * len(sweep_spec.seeds)
    if len(result.ran) + len(result.skipped) < total:
        how = {"inside_chunk": "the chunk stopped while running saved its state",
               "not_started": "the rest had not started"}.get(result.stopped, result.stopped or "")
        raise SystemExit(f"stopped at --max-seconds with {total - len(result.ran) - len(result.skipped)} of {total} "
                         f"runs of {data} unfinished ({how}): run the same command again to resume; no report was "
                         "written")
    if result.skipped:
        log.resumed += len(result.skipped)
        log.earlier.extend(earlier)
    return result


def trained_seconds(layout: List[str]) -> List[float]:
    """The training seconds of each invocation whose ``layout.log`` lines are ``layout``, chunks
    it finished after earlier invocations had trained them part way included (a folder whose log
    has no "(trained ...)" line, written before :func:`run` wrote one, gives none)."""
    return [float(a) + float(b or 0) for a, b in re.findall(
        r"^\(trained \d+ runs in ([\d.]+) s(?:; their chunks resumed part way had trained ([\d.]+) s in earlier invocations)?\)$",
        "\n".join(layout), re.M)]


def compile_seconds(result: sweeplib.SweepResult, data: str) -> float | None:
    """Seconds the sweep's programs took to compile: this invocation's, or, for a sweep whose
    runs were all trained by an earlier one, those its layout.log quotes (None if none does)."""
    if result.programs:
        return float(sum(p["compile_seconds"] for p in result.programs))
    path = os.path.join(data, "layout.log")
    found = re.findall(r"program ready in ([0-9.]+) s", open(path).read()) if os.path.exists(path) else []
    return float(sum(map(float, found))) if found else None
