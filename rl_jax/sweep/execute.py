"""``run_sweep``: the runs of a spec grouped by program, trained chunk by chunk, each finished run
written as it ends, so that a sweep started again in the same folder resumes where it stopped."""

from __future__ import annotations

import dataclasses
import json
import math
import os
import shutil
import time
from typing import Any, Callable, Dict, List, Optional, Tuple

import numpy as np

from rl_jax.config import make_env
from rl_jax.sweep.expand import Configuration, classify_fields, expand, fuse
from rl_jax.sweep.partial import _check_partials, _load_partial, _partial_dir, _physics_record, _save_partial
from rl_jax.sweep.plan import _segment_length, default_memory_budget, estimate_run_bytes, plan_chunk_size
from rl_jax.sweep.program import Program, _batched_hp, _get_program, _keys, make_trainer
from rl_jax.sweep.results import (ChunkInfo, _write_config_result, atomic_write_json, run_dir, write_config_file,
                                  write_run, write_tables)
from rl_jax.sweep.spec import SweepError, SweepSpec

Run = Tuple[Configuration, int]  # a configuration and a seed


@dataclasses.dataclass
class SweepResult:
    out: str
    rows: List[Dict[str, Any]]  # one per configuration, in spec order
    best: Optional[Dict[str, Any]]
    ran: List[Tuple[str, int]]  # (config_id, seed) trained by this call
    skipped: List[Tuple[str, int]]  # already finished before this call
    programs: List[Dict[str, Any]]
    configurations: List[Configuration]
    # why it stopped early: "inside_chunk" (max_seconds; the chunk's state saved), "not_started"
    # (max_seconds passed before the next chunk), "max_chunks"; None: it ran to the end
    stopped: Optional[str] = None
    # the physics this call steps its pending runs with (envs.describe_backend), e.g. "native
    # (MuJoCo 4.1.0 C engine, 2 threads)": `auto` picks MuJoCo's C engine on a CPU and MJX
    # elsewhere; "" when every run had finished before (runs trained elsewhere are not described)
    physics: str = ""
    # training seconds that the chunks this call finished, resumed part way, had done in the
    # earlier calls that saved them (this call's own time leaves them out)
    resumed_seconds: float = 0.0
    # training seconds this call spent in a chunk it stopped part way (the call that finishes the
    # chunk counts them in its resumed_seconds)
    unfinished_seconds: float = 0.0


@dataclasses.dataclass(frozen=True)
class _Context:
    """What every group and chunk of one ``run_sweep`` call shares."""

    spec: SweepSpec
    out: str
    log: Callable[[str], None]
    num_devices: int
    budget: int  # bytes per device
    static: List[str]  # the varied fields that make separate programs


@dataclasses.dataclass
class _Call:
    """What one ``run_sweep`` call has done so far, and when it stops (see its arguments)."""

    deadline: Optional[float]  # perf_counter() time of max_seconds
    max_seconds: Optional[float]
    max_chunks: Optional[int]
    start_late: bool
    pending: int  # runs left to train when the call began
    ran: List[Tuple[str, int]] = dataclasses.field(default_factory=list)
    chunks_done: int = 0
    started: bool = False  # a chunk of this call has started
    stopped: Optional[str] = None  # see SweepResult
    resumed_seconds: float = 0.0
    unfinished_seconds: float = 0.0

    def past_deadline(self) -> bool:
        return self.deadline is not None and time.perf_counter() >= self.deadline

    def too_late(self, log) -> bool:
        """Whether the next chunk may not start: past the deadline (a first chunk of this call
        still starts when ``start_late``, so every call makes progress)."""
        if not self.past_deadline() or (self.start_late and not self.started):
            return False
        log(f"stopping: this call's time budget ({self.max_seconds:g} s of this sweep) was spent before "
            f"{self.pending - len(self.ran)} more runs started; run again to resume")
        self.stopped = "not_started"
        return True


def run_sweep(spec: SweepSpec, out: str, log: Callable[[str], None] = print,
              max_chunks: Optional[int] = None, max_seconds: Optional[float] = None,
              start_late: bool = True) -> SweepResult:
    """Runs (or resumes) ``spec`` into the folder ``out``; see :mod:`rl_jax.sweep`.

    ``max_chunks`` stops after that many compiled chunks, ``max_seconds`` after the first
    compiled call that ends past that many seconds of this call (a budgeted job, e.g. one
    time-limited GPU session, resumes later). A chunk stopped by ``max_seconds`` saves its
    state first (``<out>/partial/``, as ``checkpoint_every`` does), and the next call goes on
    inside it from that point: the same results as an uninterrupted sweep. Once past
    ``max_seconds`` no further chunk is compiled or started, except a first one when
    ``start_late`` (so every call makes progress; a caller running several sweeps passes False
    once an earlier one trained)."""
    t_start = time.perf_counter()
    spec.validate()
    num_devices = spec.num_devices()
    configs = fuse(spec, expand(spec))
    runs = [(c, s) for c in configs for s in spec.seeds]
    pending = [(c, s) for c, s in runs if not os.path.exists(os.path.join(run_dir(out, c.config_id, s), "result.json"))]
    skipped = [(c.config_id, s) for c, s in runs if (c, s) not in pending]
    backend = _check_backend(spec, out, len(skipped))
    os.makedirs(out, exist_ok=True)
    atomic_write_json(os.path.join(out, "sweep.json"),
                      dict(spec.to_json(), devices=num_devices, physics_backend=backend))
    physics = _check_physics(spec, out, pending, log)
    static = _announce(spec, configs, len(runs), physics, num_devices, log)
    if skipped:
        log(f"resuming in {out}: {len(skipped)} runs already finished, {len(pending)} to run")
    for c in configs:
        write_config_file(spec, out, c)
    ctx = _Context(spec, out, log, num_devices, spec.memory_budget or default_memory_budget(num_devices), static)
    call = _Call(None if max_seconds is None else t_start + max_seconds, max_seconds, max_chunks, start_late,
                 len(pending))
    groups: Dict[str, List[Run]] = {}
    for c, s in pending:
        groups.setdefault(c.static_key, []).append((c, s))
    programs: List[Dict[str, Any]] = []
    for gi, members in enumerate(groups.values()):
        if call.stopped or call.too_late(log):
            break
        programs.append(_run_group(ctx, call, members, f"group {gi + 1}/{len(groups)}"))
    rows, best = write_tables(spec, out, configs)
    return SweepResult(out, rows, best, call.ran, skipped, programs, configs, call.stopped, physics,
                       call.resumed_seconds, call.unfinished_seconds)


def _entry_note(spec: SweepSpec) -> str:
    """", the task entry's native" where ``auto`` stands for the backend the task's entry names."""
    from rl_jax import presets

    chosen = presets.physics_backend(spec.algo, spec.preset, spec.env, spec.backend, spec.tuned)
    return "" if chosen == spec.backend else f", the task entry's {chosen}"


def _check_backend(spec: SweepSpec, out: str, finished: int) -> str:
    """The physics backend this call steps (``native`` or ``mjx``; brax's and Playground's envs
    their own name), after refusing a folder whose finished runs another one trained: their
    table would mix two experiments. A folder from before sweeps recorded it is not checked."""
    backend = spec.physics_backend()
    try:
        with open(os.path.join(out, "sweep.json")) as f:
            before = json.load(f).get("physics_backend")
    except (OSError, ValueError, AttributeError):
        before = None
    if finished and before and before != backend:
        raise SweepError(f"{out} holds {finished} runs finished on the {before} physics backend; this call "
                         f"steps {backend} (sweep backend {spec.backend!r}{_entry_note(spec)}). Give backend {before}, or another "
                         f"folder for the {backend} runs")
    return backend


def _check_physics(spec: SweepSpec, out: str, pending: List[Run], log) -> str:
    """The physics the pending runs step with ("" when none is pending), after refusing a chunk
    that a call under another physics backend saved part way (before anything compiles)."""
    if not pending:
        return ""
    record = _physics_record(make_env(spec.env, pending[0][0].env_updates, spec.physics_backend()))
    _check_partials(out, record, log)
    return record["physics"]


def _announce(spec: SweepSpec, configs: List[Configuration], num_runs: int, physics: str, num_devices: int,
              log) -> List[str]:
    """Logs what the sweep trains and how; returns the varied fields that make separate programs."""
    import jax

    kinds = classify_fields(spec)
    fused = sorted({f for c in configs for f in c.fused})
    # a field stays static where some of its values cannot fuse (num_epochs under a schedule)
    static = [k for k in kinds["static"] if not all(k in c.fused for c in configs)]
    on = f"; physics {physics}" if physics else ""
    log(f"sweep: {spec.algo} on {spec.env} (preset {spec.preset}{on}), {len(configs)} configurations × "
        f"{len(spec.seeds)} seeds = {num_runs} runs; static (separate programs): {static or 'none'}, "
        f"traced (vmapped): {kinds['traced'] + fused or 'none'} and the seed"
        + (f" ({', '.join(fused)} fused into shared programs)" if fused else "")
        + f"; runs split over {num_devices} {jax.default_backend()} device{'s' if num_devices > 1 else ''}")
    return static


def _run_group(ctx: _Context, call: _Call, members: List[Run], name: str) -> Dict[str, Any]:
    """Compiles (or takes from the cache) the program of one group of runs that share their
    static values and trains them chunk by chunk; returns what ``SweepResult.programs`` shows."""
    spec, n = ctx.spec, ctx.num_devices
    conf0 = members[0][0]
    num_it = conf0.num_iterations
    seg = _segment_length(num_it, spec.segments)
    chunk = _chunk_size(ctx, conf0, len(members), seg, name)
    program = _get_program(spec, conf0, chunk, seg, ctx.budget, ctx.log, n)
    chunk = program.chunk
    summary = {"static": {k: conf0.params[k] for k in ctx.static if k in conf0.params and k not in conf0.fused},
               "fused": {f: sorted({c.params[f] for c, _ in members if f in c.params}, key=str) for f in conf0.fused},
               "runs": len(members), "chunk": chunk, "devices": n,
               "compile_seconds": program.compile_seconds, "measured_bytes": program.measured_bytes}
    label = " ".join(str(x) for x in (summary["static"], summary["fused"] and f"fused {summary['fused']}") if x)
    ctx.log(f"{name} {label}: {len(members)} runs in {math.ceil(len(members) / chunk)} chunks of {chunk} "
            f"({chunk // n} per device on {n} devices); {num_it} iterations in {num_it // seg} calls of {seg}; "
            f"program ready in {program.compile_seconds:.1f} s")
    for start in range(0, len(members), chunk):
        if call.max_chunks is not None and call.chunks_done >= call.max_chunks:
            call.stopped = "max_chunks"
            ctx.log(f"stopping after {call.chunks_done} chunks (max_chunks); run again to resume")
            break
        part = members[start:start + chunk]
        if call.too_late(ctx.log):
            break
        call.started = True
        if not _run_chunk(ctx, call, program, part, num_it):
            call.stopped = "inside_chunk"
            ctx.log(f"stopping: max_seconds ({call.max_seconds:g} s) reached inside a chunk, whose state is saved; "
                    "run again to resume")
            break
        call.ran.extend((c.config_id, s) for c, s in part)
        call.chunks_done += 1
        for c in {c.config_id: c for c, _ in part}.values():
            _write_config_result(spec, ctx.out, c)
    return summary


def _chunk_size(ctx: _Context, conf: Configuration, num_runs: int, seg: int, name: str) -> int:
    """Runs per chunk of a group: ``chunk_size`` rounded up to a multiple of the device count, or
    as many as the memory budget holds (the compiled program may still lower it)."""
    spec, n = ctx.spec, ctx.num_devices
    if spec.chunk_size:
        # fixed: the same program serves sweeps of any size (padded), rounded up to a multiple of
        # the device count so that every device runs as many runs
        chunk = math.ceil(spec.chunk_size / n) * n
        if chunk != spec.chunk_size:
            ctx.log(f"{name}: chunk_size {spec.chunk_size} rounded up to {chunk}, a multiple of {n} devices")
        return chunk
    import jax

    env, trainer = make_trainer(spec, conf)
    hp = jax.tree_util.tree_map(lambda x: x[0], _batched_hp(spec.algo, [conf.program_hp], env.action_size))
    run_bytes = estimate_run_bytes(spec.algo, trainer, conf.program_config, hp, seg)
    chunk = plan_chunk_size(num_runs, run_bytes, ctx.budget, n)
    ctx.log(f"{name}: one run needs about {run_bytes / 2**20:.2f} MiB; budget {ctx.budget / 2**20:.0f} MiB per "
            f"device × {n} -> chunks of {chunk} runs")
    return chunk


@dataclasses.dataclass
class _Calls:
    """A chunk's compiled calls so far (earlier invocations' included)."""

    state: Any  # the chunk's train state after them
    pieces: List[Dict[str, Any]]  # their metrics, iterations on axis 1 (a resumed chunk's saved calls as one)
    times: List[float]  # training seconds at the end of each call
    first: int = 0  # calls done before this invocation


def _run_chunk(ctx: _Context, call: _Call, program: Program, part: List[Run], num_iterations: int) -> bool:
    """Trains one chunk and writes its runs' results; False if it stopped at the deadline (its
    state saved for the next call) instead. A chunk resumed part way and finished here adds the
    training seconds of its earlier calls to ``call.resumed_seconds``; one stopped part way adds
    this call's training in it to ``call.unfinished_seconds``."""
    import jax

    spec = ctx.spec
    padded = list(part) + [part[-1]] * (program.chunk - len(part))
    hp = _batched_hp(spec.algo, [c.program_hp for c, _ in padded], program.env.action_size)
    seeds = [s for _, s in padded]
    t0 = time.perf_counter()
    state, hp = _init_chunk(program, hp, seeds)
    init_s = time.perf_counter() - t0
    partial = _partial_dir(ctx.out, padded, program, num_iterations)
    calls = _resume(partial, state, program, len(part), num_iterations, ctx.log)
    if not _train(ctx, call, program, hp, calls, len(part), num_iterations, partial):
        return False
    times, seg = calls.times, program.segment_iterations
    if calls.first:
        call.resumed_seconds += float(times[calls.first - 1])
    metrics = {k: np.concatenate([np.asarray(p[k]) for p in calls.pieces], axis=1) for k in calls.pieces[0]}
    # wall-clock seconds at the end of each iteration, interpolated within each compiled call
    wall = np.concatenate([np.linspace(t_prev, t, seg + 1)[1:] for t_prev, t in zip([0.0] + times[:-1], times)])
    ev = None
    if spec.eval_episodes:
        ev = jax.device_get(program.evaluate[spec.eval_episodes](calls.state, program.place(_keys(seeds, 1))))
    info = ChunkInfo(times[-1], init_s, len(part), program.chunk, program.num_devices)
    for i, (c, s) in enumerate(part):
        write_run(ctx.out, c, s, {k: v[i] for k, v in metrics.items()}, wall,
                  None if ev is None else {k: v[i] for k, v in ev.items()}, info, spec.tensorboard)
    if os.path.exists(partial):
        shutil.rmtree(partial)  # the chunk's runs are finished
    return True


def _init_chunk(program: Program, hp, seeds: List[int]):
    """The chunk's initial train state and ``hp``, stacked along the run axis and split over the
    devices (``chunk / N`` runs on each); the runs are initialised one by one (``Program.init``)."""
    import jax

    keys = _keys(seeds, 0)
    states = [program.init(keys[i], jax.tree_util.tree_map(lambda x: x[i], hp)) for i in range(program.chunk)]
    state = program.place(jax.tree_util.tree_map(lambda *xs: jax.numpy.stack(xs), *states))
    hp = program.place(hp)
    jax.block_until_ready(state)
    return state, hp


def _resume(partial: str, state, program: Program, num_runs: int, num_iterations: int, log) -> _Calls:
    """The calls a chunk saved part way (``partial``) had done, or none."""
    seg = program.segment_iterations
    saved = _load_partial(partial, state, seg)
    if saved is None:
        return _Calls(state, [], [])
    restored, pieces, times, first = saved
    log(f"  [{num_runs} runs] resuming inside the chunk at call {first}/{num_iterations // seg} "
        f"(checkpoint in {partial})")
    return _Calls(program.place(restored), pieces, times, first)


def _train(ctx: _Context, call: _Call, program: Program, hp, calls: _Calls, num_runs: int, num_iterations: int,
           partial: str) -> bool:
    """Runs the chunk's remaining compiled calls, saving it every ``checkpoint_every`` calls and
    when the deadline passes; False if it stopped there."""
    import jax

    seg = program.segment_iterations
    t_train = time.perf_counter() - (calls.times[-1] if calls.times else 0.0)
    num_calls = num_iterations // seg
    latest = np.full(num_runs, np.nan)
    for p in calls.pieces:  # a resumed chunk's progress line starts from its saved calls' episodes
        latest = _latest_returns(latest, p, num_runs)
    every = ctx.spec.checkpoint_every
    for j in range(calls.first, num_calls):
        calls.state, metrics = program.run(calls.state, hp)
        metrics = jax.device_get(metrics)
        calls.times.append(time.perf_counter() - t_train)
        calls.pieces.append(metrics)
        late = call.past_deadline() and j + 1 < num_calls
        if late or (every and (j + 1) % every == 0 and j + 1 < num_calls):
            _save_partial(partial, calls.state, calls.pieces, calls.times, _physics_record(program.env))
        if late:
            call.unfinished_seconds += calls.times[-1] - (calls.times[calls.first - 1] if calls.first else 0.0)
            return False
        latest = _latest_returns(latest, metrics, num_runs)
        shown = (f"mean return {np.nanmean(latest):.1f} (latest finished episodes of "
                 f"{int(np.isfinite(latest).sum())}/{num_runs} runs)" if np.isfinite(latest).any()
                 else "no episode finished yet")
        ctx.log(f"  [{num_runs} runs] iteration {(j + 1) * seg}/{num_iterations}, env steps "
                f"{int(np.asarray(metrics['env_steps'])[0, -1]):,}: {shown} ({calls.times[-1]:.1f} s)")
    return True


def _latest_returns(latest: np.ndarray, metrics: Dict[str, Any], n: int) -> np.ndarray:
    """Each run's return over the episodes of its last iteration that finished any, in this call's
    metrics (iterations on axis 1), else ``latest``: the progress line's figure. Long episodes
    (1000 steps in halfcheetah) finish in few iterations, so the last iteration alone is mostly empty."""
    done = np.asarray(metrics["episodes"])[:n] > 0
    rets = np.asarray(metrics["episode_return"])[:n]
    any_done = done.any(axis=1)
    last = done.shape[1] - 1 - np.argmax(done[:, ::-1], axis=1)
    return np.where(any_done, rets[np.arange(n), last], latest)
