"""Where a compiled program's time goes, from a ``jax.profiler`` trace: total time per op name.

    with trace_summary.traced("/tmp/trace"):
        fn(*args).block_until_ready()
    rows = trace_summary.summarize("/tmp/trace", top=25)   # [{"where", "name", "ms", "count", "share"}]

``jax.profiler.trace(..., create_perfetto_trace=True)`` writes a Chrome-trace JSON beside its
XPlane; this reads that JSON and adds up the complete events per (process, name). Where the
trace has device processes (``/device:GPU:0``: the kernels and copies on the GPU) only those
are read; on a CPU, the XLA thunks and fusions of the host threads. Only *leaf* events count:
an event that encloses another on the same thread (a ``while`` thunk around its body, a
runtime wrapper around the program) is dropped, so no time is counted twice, and runtime
events (``$file.py ...``, PjRt wrappers) are dropped by name as well. The share is of the
summed leaf time in that process ("fraction of the device's busy time"); the top ``top`` rows
of each process are returned.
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
    complete = [e for e in events if e.get("ph") == "X" and not e["name"].startswith(_RUNTIME)]
    if any(names.get(e["pid"], "").startswith("/device:") for e in complete):
        complete = [e for e in complete if names.get(e["pid"], "").startswith("/device:")]
    time, count, busy = collections.Counter(), collections.Counter(), collections.Counter()
    for e in _leaves(complete):
        where = names.get(e["pid"], str(e["pid"]))
        time[(where, e["name"])] += e.get("dur", 0.0)
        count[(where, e["name"])] += 1
        busy[where] += e.get("dur", 0.0)
    rows = []
    for where in busy:
        mine = sorted(((n, t) for (w, n), t in time.items() if w == where), key=lambda x: -x[1])[:top]
        rows += [{"where": where, "name": n, "ms": t / 1e3, "count": count[(where, n)], "share": t / busy[where]}
                 for n, t in mine]
    return sorted(rows, key=lambda r: -r["ms"])


def _leaves(events: list[dict]) -> list[dict]:
    """The events that enclose no other event on their thread."""
    by_thread = collections.defaultdict(list)
    for e in events:
        by_thread[(e["pid"], e.get("tid"))].append(e)
    out = []
    for evs in by_thread.values():
        evs.sort(key=lambda e: (e["ts"], -e.get("dur", 0.0)))
        for i, e in enumerate(evs):
            end = e["ts"] + e.get("dur", 0.0)
            if i + 1 < len(evs) and evs[i + 1]["ts"] < end:
                continue  # the next event starts inside this one
            out.append(e)
    return out


def print_rows(rows: list[dict]) -> None:
    for r in rows:
        print(f"{r['ms']:10.2f} ms  {100 * r['share']:5.1f} %  x{r['count']:<6d} {r['where'][:22]:22s} {r['name'][:90]}")
