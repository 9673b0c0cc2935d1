"""What the lecture scripts share: sizes, running their sweeps, reading curves, writing reports.

Every script has three sizes: ``--tiny`` (seconds of training, for the tests), ``--quick`` (CPU,
minutes; the default) and ``--full`` (a GPU). Raw sweep data goes to ``runs/experiments/<name>-<size>/``
(resumable: run the command again after an interruption), the report (``report.md``, figures,
``numbers.json``) to ``experiments/reports/<name>/`` for ``--quick`` and
``experiments/reports/<name>-full/`` for ``--full``.
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import re
import sys
import time
from typing import Any, Callable, Dict, List, Sequence, Tuple

import numpy as np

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
    ``max_seconds``, :func:`run` stops the sweeps once that much time has passed since the Log
    was made."""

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


def cli(main) -> None:
    """A lecture script's command line: a bad spec or a refused resume (``SweepError``, raised
    before anything compiles) prints its message and exits with status 2, without a traceback."""
    try:
        main()
    except sweeplib.SweepError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)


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
    sweep_spec = sweeplib.SweepSpec.from_dict({"tensorboard": log.tensorboard, **spec})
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


def find(result: sweeplib.SweepResult, **params) -> sweeplib.Configuration:
    for c in result.configurations:
        if all(_same(c.params.get(k), v) for k, v in params.items()):
            return c
    raise KeyError(f"no configuration with {params} in {[c.params for c in result.configurations]}")


def _same(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return a is not None and b is not None and abs(float(a) - float(b)) <= 1e-9 * max(1.0, abs(float(b)))
    return a == b


def metrics(result: sweeplib.SweepResult, conf: sweeplib.Configuration) -> List[Dict[str, np.ndarray]]:
    """Per seed, the run's metrics ``{name: [iterations]}``."""
    seeds = json.load(open(os.path.join(result.out, "sweep.json")))["seeds"]
    return [sweeplib.load_run_metrics(sweeplib.run_dir(result.out, conf.config_id, s)) for s in seeds]


def trained_fused(result: sweeplib.SweepResult, conf: sweeplib.Configuration) -> bool:
    """Whether any seed of ``conf`` trained in a fused program (its ``result.json`` says so: a
    resumed sweep may have trained it in an earlier call, fused or not)."""
    seeds = json.load(open(os.path.join(result.out, "sweep.json")))["seeds"]
    return any(json.load(open(os.path.join(sweeplib.run_dir(result.out, conf.config_id, s), "result.json"))).get("fused")
               for s in seeds)


def stacked(ms: List[Dict[str, np.ndarray]], key: str, fill: bool = False) -> np.ndarray:
    y = np.stack([m[key] for m in ms])
    return np.stack([sweeplib.forward_fill(r) for r in y]) if fill else y


def smooth(y: np.ndarray, frac: float = 0.05) -> np.ndarray:
    """Moving average over ``frac`` of the iterations along the last axis (edges: shorter windows)."""
    y = np.asarray(y, np.float64)
    w = max(1, int(round(y.shape[-1] * frac)))
    if w == 1:
        return y
    kernel = np.ones(w)
    pad = np.isfinite(y)
    num = np.apply_along_axis(lambda r: np.convolve(np.nan_to_num(r), kernel, "same"), -1, y)
    den = np.apply_along_axis(lambda r: np.convolve(r.astype(float), kernel, "same"), -1, pad)
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / den


def returns_summary(ms: List[Dict[str, np.ndarray]]) -> Dict[str, float]:
    """Per-seed initial (first 10 %), peak (smoothed) and final (last 10 %) returns, aggregated."""
    r = stacked(ms, "episode_return", fill=True)
    k = max(1, r.shape[1] // 10)
    # the first 10 % of the episodes that ended (an iteration may end none: NaN until one does)
    initial = np.array([np.mean(row[np.isfinite(row)][: max(1, int(np.isfinite(row).sum()) // 10)])
                        if np.isfinite(row).any() else np.nan for row in r])
    final = np.array([sweeplib.final_return(m["episode_return"]) for m in ms])
    peak = np.nanmax(smooth(r), axis=1)
    gain = np.maximum(peak - initial, 1e-9)
    drop = (peak - final) / gain  # 0: ended at its peak; 1: fell back to where it started
    return {
        "initial": float(np.mean(initial)), "peak": float(np.mean(peak)),
        "final_mean": float(np.mean(final)), "final_std": float(np.std(final)), "final_iqm": sweeplib.iqm(final),
        "drop_mean": float(np.mean(drop)), "drop_max": float(np.max(drop)),
        "auc": float(np.nanmean(r)),  # mean return over training: higher = learned sooner
        "auc_std": float(np.std(np.nanmean(r, axis=1))),
        "seeds": int(len(ms)),
        "ceiling": bool(np.all(final == np.nanmax(r))),  # every seed ended at the best return seen
    }


def machine() -> str:
    import jax

    d = jax.devices()[0]
    cpu = platform.processor() or platform.machine()
    return (f"jax {jax.__version__} on {jax.default_backend()} ({d.device_kind}), {os.cpu_count()} CPU cores "
            f"({cpu}), Python {platform.python_version()}")


def record_machine(data: str, physics: str | None) -> List[Dict[str, Any]]:
    """The machines and physics that trained the sweep in ``data`` (``data/machine.json``), with
    this machine added when ``physics`` is given (it trained runs here). A sweep resumed on
    another machine, or only reported on one, keeps the record of where it trained; data from
    before the record existed reads ``[{"machine": None, "physics": None}]`` (not recorded)."""
    path = os.path.join(data, "machine.json")
    entries = json.load(open(path)) if os.path.exists(path) else []
    if physics is not None:
        entry = {"machine": machine(), "physics": physics}
        if entry not in entries:
            entries.append(entry)
            sweeplib.atomic_write_json(path, entries)
    return entries or [{"machine": None, "physics": None}]


def compile_seconds(result: sweeplib.SweepResult, data: str) -> float | None:
    """Seconds the sweep's programs took to compile: this invocation's, or, for a sweep whose
    runs were all trained by an earlier one, those its layout.log quotes (None if none does)."""
    if result.programs:
        return float(sum(p["compile_seconds"] for p in result.programs))
    path = os.path.join(data, "layout.log")
    found = re.findall(r"program ready in ([0-9.]+) s", open(path).read()) if os.path.exists(path) else []
    return float(sum(map(float, found))) if found else None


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


def check(claim: str, ok: bool, evidence: str, separated: bool | None = None) -> Dict[str, Any]:
    """One of the lecture's expectations against the run. ``separated`` (from :func:`difference`),
    for a check that compares two configurations' means over seeds: False where the difference
    is within twice its standard error, so that these seeds do not tell the two apart whichever
    way the verdict went."""
    c = {"claim": claim, "matches": bool(ok), "evidence": evidence}
    if separated is not None:
        c["separated"] = bool(separated)
    return c


def difference(a: Dict[str, float], b: Dict[str, float], key: str = "final") -> Tuple[bool, str]:
    """``(separated, text)`` for the difference of two :func:`returns_summary` means over seeds,
    ``key`` ``"final"`` (final return) or ``"auc"`` (mean return over training): separated when
    it exceeds twice its standard error (the seeds' sample variances, each over its seeds)."""
    mean_a, mean_b = (a["final_mean"], b["final_mean"]) if key == "final" else (a["auc"], b["auc"])
    std_a, std_b = (a["final_std"], b["final_std"]) if key == "final" else (a["auc_std"], b["auc_std"])
    n_a, n_b = a.get("seeds", 1), b.get("seeds", 1)
    if min(n_a, n_b) < 2:
        return False, "one seed: no standard error"
    # population std (np.std) -> the sample variance of the mean: std² / (n - 1)
    se = float(np.sqrt(std_a ** 2 / (n_a - 1) + std_b ** 2 / (n_b - 1)))
    d = mean_a - mean_b
    ok = abs(d) > 2 * se
    return ok, (f"difference {fmt(d)}, standard error {fmt(se)} over {n_a} and {n_b} seeds"
                + ("" if ok else ": within the noise"))


def checks_markdown(checks: List[Dict[str, Any]]) -> str:
    lines = []
    for c in checks:
        verdict = "**matches**" if c["matches"] else "**does not match**"
        if c.get("separated") is False:
            verdict += " (not separated by these seeds)"
        lines.append(f"- {c['claim']}: {verdict}. {c['evidence']}")
    n_ok = sum(c["matches"] for c in checks)
    weak = sum(c["matches"] and c.get("separated") is False for c in checks)
    lines.append(f"\n{n_ok} of {len(checks)} of the lecture's expectations held in this run"
                 + (f"; {weak} of them by less than twice the standard error of the difference across seeds, "
                    "which these seeds cannot tell from chance." if weak else "."))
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
    # (a folder whose log has no such line, written before the line existed, gives no figure)
    earlier = [float(a) + float(b or 0) for a, b in re.findall(
        r"^\(trained \d+ runs in ([\d.]+) s(?:; their chunks resumed part way had trained ([\d.]+) s in earlier invocations)?\)$",
        "\n".join(log.earlier), re.M)]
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


def figure(ncols: int, nrows: int = 1, width: float = 5.5, height: float = 4.0):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows), squeeze=False)
    return fig, axes


def save(fig, out: str, name: str) -> str:
    import matplotlib.pyplot as plt

    for ax in fig.axes:
        try:
            ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        except AttributeError:  # a log or categorical axis
            pass
    fig.tight_layout()
    fig.savefig(os.path.join(out, name), dpi=90)
    plt.close(fig)
    return name


def start(name: str, doc: str, argv) -> tuple:
    """What every script's ``main`` begins with: ``(args, start time, report folder, data folder,
    log)`` from its name, its module docstring (the first line describes the command) and argv."""
    args = parse(parser(doc.split("\n")[0]), argv)
    started = time.time()
    out, data = folders(name, args)
    return args, started, out, data, Log(max_seconds=args.max_seconds, tensorboard=args.tensorboard)


def parse(p: argparse.ArgumentParser, argv):
    argv = list(sys.argv[1:] if argv is None else argv)
    args = p.parse_args(argv)
    args.argv = argv
    return args


def band(ax, x, y, label: str, logy: bool = False) -> None:
    """Mean across seeds with a ± std band (for a log axis: the geometric mean and its ± 1 std)."""
    import warnings

    warnings.filterwarnings("ignore", message="Mean of empty slice")
    warnings.filterwarnings("ignore", message="Degrees of freedom")
    y = np.asarray(y, np.float64)
    if logy:
        ly = np.log10(np.maximum(y, 1e-12))
        mean, std = np.nanmean(ly, 0), np.nanstd(ly, 0)
        (line,) = ax.plot(x, 10 ** mean, lw=1.4, label=label)
        ax.fill_between(x, 10 ** (mean - std), 10 ** (mean + std), color=line.get_color(), alpha=0.2, lw=0)
        ax.set_yscale("log")
    else:
        mean, std = np.nanmean(y, 0), np.nanstd(y, 0)
        (line,) = ax.plot(x, mean, lw=1.4, label=label)
        ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2, lw=0)
    ax.grid(alpha=0.3)
