"""``run_sweep``: the runs of a spec grouped by program, trained chunk by chunk, each finished run
written as it ends, so that a sweep started again in the same folder resumes where it stopped."""

from __future__ import annotations

import dataclasses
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
from rl_jax.sweep.program import Program, _batched_hp, _get_program, _keys, _module
from rl_jax.sweep.results import (_finite_or_str, _write_config_result, atomic_write_json, config_dir, final_return,
                                  run_dir, write_tables)
from rl_jax.sweep.spec import SweepSpec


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


def run_sweep(spec: SweepSpec, out: str, log: Callable[[str], None] = print,
              max_chunks: Optional[int] = None, max_seconds: Optional[float] = None,
              start_late: bool = True) -> SweepResult:
    """Runs (or resumes) ``spec`` into the folder ``out``; see the module docstring.

    ``max_chunks`` stops after that many compiled chunks, ``max_seconds`` after the first
    compiled call that ends past that many seconds of this call (a budgeted job, e.g. one
    time-limited GPU session, resumes later). A chunk stopped by ``max_seconds`` saves its
    state first (``<out>/partial/``, as ``checkpoint_every`` does), and the next call goes on
    inside it from that point: the same results as an uninterrupted sweep. Once past
    ``max_seconds`` no further chunk is compiled or started, except a first one when
    ``start_late`` (so every call makes progress; a caller running several sweeps passes False
    once an earlier one trained)."""
    t_start = time.perf_counter()
    deadline = None if max_seconds is None else t_start + max_seconds
    import jax

    from rl_jax.logging import RunLogger

    spec.validate()
    num_devices = spec.num_devices()
    configs = fuse(spec, expand(spec))
    os.makedirs(out, exist_ok=True)
    atomic_write_json(os.path.join(out, "sweep.json"), dict(spec.to_json(), devices=num_devices))
    kinds = classify_fields(spec)
    runs = [(c, s) for c in configs for s in spec.seeds]
    pending = [(c, s) for c, s in runs if not os.path.exists(os.path.join(run_dir(out, c.config_id, s), "result.json"))]
    skipped = [(c.config_id, s) for c, s in runs if (c, s) not in pending]
    groups: Dict[str, List[Tuple[Configuration, int]]] = {}
    for c, s in pending:
        groups.setdefault(c.static_key, []).append((c, s))
    fused = sorted({f for c in configs for f in c.fused})
    # a field stays static where some of its values cannot fuse (num_epochs under a schedule)
    static = [k for k in kinds["static"] if not all(k in c.fused for c in configs)]
    import envs

    physics = ""
    if pending:
        record = _physics_record(make_env(spec.env, pending[0][0].env_updates))
        physics = record["physics"]
        # before anything compiles: a chunk saved part way by a call under other physics
        _check_partials(out, record, log)
    on = f"; physics {physics}" if physics else ""
    log(f"sweep: {spec.algo} on {spec.env} (preset {spec.preset}{on}), {len(configs)} configurations × "
        f"{len(spec.seeds)} seeds = {len(runs)} runs; static (separate programs): {static or 'none'}, "
        f"traced (vmapped): {kinds['traced'] + fused or 'none'} and the seed"
        + (f" ({', '.join(fused)} fused into shared programs)" if fused else "")
        + f"; runs split over {num_devices} {jax.default_backend()} device{'s' if num_devices > 1 else ''}")
    if skipped:
        log(f"resuming in {out}: {len(skipped)} runs already finished, {len(pending)} to run")
    for c in configs:
        os.makedirs(config_dir(out, c.config_id), exist_ok=True)
        if not os.path.exists(os.path.join(config_dir(out, c.config_id), "config.json")):
            atomic_write_json(os.path.join(config_dir(out, c.config_id), "config.json"), {
                "config_id": c.config_id, "params": c.params, "algo": spec.algo, "env": spec.env,
                "preset": spec.preset, "num_timesteps": spec.num_timesteps,
                "env_steps": c.num_iterations * c.config.env_steps_per_iteration,
                "config": dataclasses.asdict(c.config), "hyperparams": dataclasses.asdict(c.hp),
                "env_overrides": c.env_updates,
                **({"fused": list(c.fused), "program_config": dataclasses.asdict(c.program_config),
                    "program_hyperparams": _finite_or_str(dataclasses.asdict(c.program_hp))} if c.fused else {}),
            })
    budget = spec.memory_budget or default_memory_budget(num_devices)  # per device
    ran: List[Tuple[str, int]] = []
    programs: List[Dict[str, Any]] = []
    chunks_done = 0
    seconds = {"resumed": 0.0, "unfinished": 0.0}  # see SweepResult
    stop = False
    started = False  # a chunk of this call has started
    stopped = None

    def too_late() -> bool:
        nonlocal stopped
        if deadline is None or time.perf_counter() < deadline or (start_late and not started):
            return False
        left = len(pending) - len(ran)
        log(f"stopping: this call's time budget ({max_seconds:g} s of this sweep) was spent before {left} more "
            "runs started; run again to resume")
        stopped = "not_started"
        return True

    for gi, members in enumerate(groups.values()):
        if stop or too_late():
            break
        conf0 = members[0][0]
        num_it = conf0.num_iterations
        seg = _segment_length(num_it, spec.segments)
        if spec.chunk_size:
            # fixed: the same program serves sweeps of any size (padded), rounded up to a
            # multiple of the device count so that every device runs as many runs
            chunk = math.ceil(spec.chunk_size / num_devices) * num_devices
            if chunk != spec.chunk_size:
                log(f"group {gi + 1}/{len(groups)}: chunk_size {spec.chunk_size} rounded up to {chunk}, "
                    f"a multiple of {num_devices} devices")
        else:
            env = make_env(spec.env, conf0.env_updates)
            trainer = _module(spec.algo).make_trainer(env, conf0.program_config)
            hp1 = _batched_hp(spec.algo, [conf0.program_hp], env.action_size)
            hp1 = jax.tree_util.tree_map(lambda x: x[0], hp1)
            run_bytes = estimate_run_bytes(spec.algo, trainer, conf0.program_config, hp1, seg)
            chunk = plan_chunk_size(len(members), run_bytes, budget, num_devices)
            log(f"group {gi + 1}/{len(groups)}: one run needs about {run_bytes / 2**20:.2f} MiB; budget "
                f"{budget / 2**20:.0f} MiB per device × {num_devices} -> chunks of {chunk} runs")
        program = _get_program(spec, conf0, chunk, seg, budget, log, num_devices)
        chunk = program.chunk
        programs.append({"static": {k: conf0.params[k] for k in static if k in conf0.params and k not in conf0.fused},
                         "fused": {f: sorted({c.params[f] for c, _ in members if f in c.params}, key=str)
                                   for f in conf0.fused},
                         "runs": len(members), "chunk": chunk, "devices": num_devices,
                         "compile_seconds": program.compile_seconds, "measured_bytes": program.measured_bytes})
        label = " ".join(str(x) for x in (programs[-1]["static"], programs[-1]["fused"] and
                                           f"fused {programs[-1]['fused']}") if x)
        log(f"group {gi + 1}/{len(groups)} {label}: {len(members)} runs in "
            f"{math.ceil(len(members) / chunk)} chunks of {chunk} ({chunk // num_devices} per device on "
            f"{num_devices} devices); {num_it} iterations in {num_it // seg} calls of {seg}; program ready in "
            f"{program.compile_seconds:.1f} s")
        for start in range(0, len(members), chunk):
            if max_chunks is not None and chunks_done >= max_chunks:
                stop, stopped = True, "max_chunks"
                log(f"stopping after {chunks_done} chunks (max_chunks); run again to resume")
                break
            part = members[start:start + chunk]
            if too_late():
                stop = True
                break
            started = True
            if not _run_chunk(spec, out, program, part, num_it, log, RunLogger, deadline, seconds):
                stop, stopped = True, "inside_chunk"
                log(f"stopping: max_seconds ({max_seconds:g} s) reached inside a chunk, whose state is saved; "
                    "run again to resume")
                break
            ran.extend((c.config_id, s) for c, s in part)
            chunks_done += 1
            for c in {c.config_id: c for c, _ in part}.values():
                _write_config_result(spec, out, c)
    rows, best = write_tables(spec, out, configs)
    return SweepResult(out, rows, best, ran, skipped, programs, configs, stopped, physics, seconds["resumed"],
                       seconds["unfinished"])


def _run_chunk(spec, out, program: Program, part, num_iterations, log, RunLogger, deadline,
               seconds: Dict[str, float]) -> bool:
    """Trains one chunk and writes its runs' results; False if it stopped at ``deadline``
    (its state saved for the next call) instead. A chunk resumed part way and finished here
    adds the training seconds of its earlier calls to ``seconds["resumed"]``; one stopped part
    way adds this call's training in it to ``seconds["unfinished"]``."""
    import jax

    chunk = program.chunk
    padded = list(part) + [part[-1]] * (chunk - len(part))
    hp = _batched_hp(spec.algo, [c.program_hp for c, _ in padded], program.env.action_size)
    seeds = [s for _, s in padded]
    t0 = time.perf_counter()
    keys = _keys(seeds, 0)
    states = [program.init(keys[i], jax.tree_util.tree_map(lambda x: x[i], hp)) for i in range(chunk)]
    # stacked along the run axis, then split over the devices: chunk / N runs on each
    state = program.place(jax.tree_util.tree_map(lambda *xs: jax.numpy.stack(xs), *states))
    hp = program.place(hp)
    jax.block_until_ready(state)
    init_s = time.perf_counter() - t0
    seg = program.segment_iterations
    pieces, times, first = [], [], 0
    partial = _partial_dir(out, padded, program, num_iterations)
    saved = _load_partial(partial, state, seg)
    if saved is not None:
        restored, pieces, times, first = saved
        state = program.place(restored)
        log(f"  [{len(part)} runs] resuming inside the chunk at call {first}/{num_iterations // seg} "
            f"(checkpoint in {partial})")
    t_train = time.perf_counter() - (times[-1] if times else 0.0)
    calls = num_iterations // seg
    latest = np.full(len(part), np.nan)
    for p in pieces:  # a resumed chunk's progress line starts from its saved calls' episodes
        latest = _latest_returns(latest, p, len(part))
    for j in range(first, calls):
        state, metrics = program.run(state, hp)
        metrics = jax.device_get(metrics)
        times.append(time.perf_counter() - t_train)
        pieces.append(metrics)
        late = deadline is not None and time.perf_counter() >= deadline and j + 1 < calls
        if late or (spec.checkpoint_every and (j + 1) % spec.checkpoint_every == 0 and j + 1 < calls):
            _save_partial(partial, state, pieces, times, _physics_record(program.env))
        if late:
            seconds["unfinished"] += times[-1] - (times[first - 1] if first else 0.0)
            return False
        latest = _latest_returns(latest, metrics, len(part))
        shown = (f"mean return {np.nanmean(latest):.1f} (latest finished episodes of "
                 f"{int(np.isfinite(latest).sum())}/{len(part)} runs)" if np.isfinite(latest).any()
                 else "no episode finished yet")
        log(f"  [{len(part)} runs] iteration {(j + 1) * seg}/{num_iterations}, env steps "
            f"{int(np.asarray(metrics['env_steps'])[0, -1]):,}: {shown} ({times[-1]:.1f} s)")
    train_s = times[-1]
    if first:
        seconds["resumed"] += float(times[first - 1])
    metrics = {k: np.concatenate([np.asarray(p[k]) for p in pieces], axis=1) for k in pieces[0]}
    # wall-clock seconds at the end of each iteration, interpolated within each compiled call
    wall = np.concatenate([np.linspace(t_prev, t, seg + 1)[1:] for t_prev, t in zip([0.0] + times[:-1], times)])
    ev = None
    if spec.eval_episodes:
        ev = jax.device_get(program.evaluate[spec.eval_episodes](state, program.place(_keys(seeds, 1))))
    for i, (c, s) in enumerate(part):
        d = run_dir(out, c.config_id, s)
        if os.path.exists(d):
            shutil.rmtree(d)  # a partial run from an interrupted sweep
        logger = RunLogger(d, tensorboard=spec.tensorboard)
        logger.log_chunk({k: v[i] for k, v in metrics.items()}, extra={"wall_seconds": wall})
        rows = logger.rows
        if ev is not None:
            logger.log_scalars("eval", {"return_mean": float(np.mean(ev["return"][i]))}, int(rows[-1]["env_steps"]))
        logger.close()
        returns = np.array([r["episode_return"] for r in rows])
        result = {
            "config_id": c.config_id, "seed": s, "params": c.params,
            "env_steps": int(rows[-1]["env_steps"]), "iterations": len(rows),
            "final_return": final_return(returns),
            "max_return": float(np.nanmax(returns)) if np.isfinite(returns).any() else float("nan"),
            "train_seconds_chunk": train_s, "init_seconds_chunk": init_s, "runs_in_chunk": len(part),
            "chunk_size": chunk, "devices": program.num_devices,
            # how it trained: in a program fused with other configurations' (see fuse), or its own
            "fused": list(c.fused),
        }
        if ev is not None:
            result["eval_return"] = float(np.mean(ev["return"][i]))
            result["eval_return_std"] = float(np.std(ev["return"][i]))
            result["eval_length_mean"] = float(np.mean(ev["length"][i]))
        result["score"] = result.get("eval_return", result["final_return"])
        atomic_write_json(os.path.join(d, "result.json"), result)
    if os.path.exists(partial):
        shutil.rmtree(partial)  # the chunk's runs are finished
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
