"""Where a compiled program's time goes, from a ``jax.profiler`` trace: total time per op name.

    with trace_summary.traced("/tmp/trace"):
        fn(*args).block_until_ready()
    rows = trace_summary.summarize("/tmp/trace", top=25)   # [{"where", "name", "ms", "count", "share"}]

``jax.profiler.trace(..., create_perfetto_trace=True)`` writes a Chrome-trace JSON beside its
XPlane; this reads that JSON and adds up the complete events per (process, name): on a GPU the
kernels of each stream (``/device:GPU:0 ...``), on a CPU the XLA thunks and fusions of the
host threads. Python-level and runtime events (``$file.py ...``, PjRt execution wrappers) are
dropped, so the rows are the program's own ops. The share is of the summed time in that
process, so it reads as "fraction of the device's busy time".
"""

from __future__ import annotations

import collections
import contextlib
import glob
import gzip
import json
import os

import jax

_RUNTIME = ("$", "PjitFunction", "CommonPjRt", "PjRt", "AllocateOutputBuffers", "Handle inputs", "ParseArguments",
            "SlinkyThreadPool", "end: ", "ThunkExecutor", "TfrtCpu", "Execute", "ProfileTimer", "PythonRefManager",
            "Handle input", "Wait for", "ThreadpoolListener")


@contextlib.contextmanager
def traced(logdir: str):
    with jax.profiler.trace(logdir, create_perfetto_trace=True):
        yield


def summarize(logdir: str, top: int = 25) -> list[dict]:
    paths = sorted(glob.glob(os.path.join(logdir, "**", "perfetto_trace.json.gz"), recursive=True), key=os.path.getmtime)
    if not paths:
        raise FileNotFoundError(f"no perfetto_trace.json.gz under {logdir}")
    with gzip.open(paths[-1]) as f:
        data = json.load(f)
    events = data["traceEvents"] if isinstance(data, dict) else data
    names = {e["pid"]: e.get("args", {}).get("name", str(e["pid"])) for e in events
             if e.get("ph") == "M" and e.get("name") == "process_name"}
    time, count, busy = collections.Counter(), collections.Counter(), collections.Counter()
    for e in events:
        if e.get("ph") != "X" or e["name"].startswith(_RUNTIME):
            continue
        where = names.get(e["pid"], str(e["pid"]))
        time[(where, e["name"])] += e.get("dur", 0.0)
        count[(where, e["name"])] += 1
        busy[where] += e.get("dur", 0.0)
    return [{"where": w, "name": n, "ms": t / 1e3, "count": count[(w, n)], "share": t / busy[w] if busy[w] else 0.0}
            for (w, n), t in time.most_common(top)]


def print_rows(rows: list[dict]) -> None:
    for r in rows:
        print(f"{r['ms']:10.2f} ms  {100 * r['share']:5.1f} %  x{r['count']:<6d} {r['where'][:22]:22s} {r['name'][:90]}")
