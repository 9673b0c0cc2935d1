"""Writing a script's report: numbers and tables as Markdown, and ``report.md`` with its header
(size, command, where the runs trained, how long the script took) and ``numbers.json``."""

from __future__ import annotations

import datetime
import json
import os
import time
from typing import Any, Dict, Sequence

import numpy as np

from experiments.common.launch import Log
from experiments.common.machines import machine
from experiments.common.sweeps import trained_seconds


def fmt(x: float, digits: int = 1) -> str:
    if x is None or not np.isfinite(x):
        return "n/a"
    if abs(x) >= 1e4 or (0 < abs(x) < 1e-2):
        return f"{x:.2e}"
    return f"{x:.{digits}f}"


def table(header: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join("---" for _ in header) + "|"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def duration(seconds: float) -> str:
    """A training time for a report: seconds under a minute (a tiny run's 0.3 s stays visible),
    minutes above."""
    return f"{seconds:.1f} s" if seconds < 60 else f"{seconds / 60:.1f} min"


def write_report(out: str, title: str, args, started: float, body: str, numbers: Dict[str, Any],
                 log: Log) -> str:
    size = args.size
    elapsed = time.time() - started
    now = [ln.strip() for ln in log.lines if ln.startswith(("sweep:", "group ", "resuming"))]
    layout = (["# the invocation(s) that trained:"] + log.earlier + ["# this invocation:"] + now) if log.earlier else now
    # the training time of the invocations that trained the resumed runs (their layout.log lines)
    earlier = trained_seconds(log.earlier)
    resumed = (f" {log.resumed} of its runs had been trained by an earlier invocation of the same command "
               f"(resumed from its data folder; their layout is quoted at the end"
               + (f"; that training took {duration(sum(earlier))}" if earlier else "") + ")."
               if log.resumed else "")
    inside = (f", after {duration(log.resumed_inside_s)} of training by earlier invocations of the same command "
              "in the chunks it resumed part way (saved where they stopped)"
              if log.resumed_inside_s else "")
    # where the runs trained (recorded with the data), and the physics `auto` picked there:
    # MuJoCo's C engine (float64) on a CPU, MJX (float32) on a GPU
    here = machine()
    entries = [e for es in log.trained_on.values() for e in es]
    trained = list(dict.fromkeys(e["machine"] or "(not recorded)" for e in entries)) or [here]
    where = (f"- machine: {here}\n" if trained == [here] else
             f"- trained on: {'; '.join(trained)}\n- this report written on: {here}\n")
    physics = "".join(f"- physics of `{k}`: {'; '.join(dict.fromkeys(e['physics'] or '(not recorded)' for e in es))}\n"
                      for k, es in log.trained_on.items())
    header = (
        f"# {title}\n\n"
        f"- size: `{size}`; command: `{args.command}`\n"
        f"{where}{physics}"
        f"- date: {datetime.datetime.now().strftime('%Y-%m-%d %H:%M')}; the whole script took {elapsed / 60:.1f} min "
        f"(compilation included){inside}.{resumed}\n\n"
    )
    footer = ("\n\n## How it ran\n\nCompiled programs (static values differ between programs; traced "
              "hyperparameters and seeds are vmapped inside one):\n\n```\n" + "\n".join(layout) + "\n```\n")
    path = os.path.join(out, "report.md")
    with open(path, "w") as f:
        f.write(header + body + footer)
    numbers = dict(numbers, size=size, seconds=elapsed)
    with open(os.path.join(out, "numbers.json"), "w") as f:
        json.dump(numbers, f, indent=2, default=float)
    return path
