"""Command line: ``rl-jax train|eval|render|list`` (also ``python -m rl_jax ...``).

    rl-jax train --algo ppo --env cartpole --preset quick --seed 0 --num-timesteps 200000 \
        --set learning_rate=1e-3 --set num_envs=64 --out runs/cartpole
    rl-jax train --resume runs/cartpole                 # continue from its last checkpoint
    rl-jax eval --run runs/cartpole --episodes 32       # deterministic returns of the saved policy
    rl-jax render --run runs/cartpole --out cartpole.mp4
    rl-jax list

Exit codes: 0 done, 2 bad input (a message, no traceback), 3 training stopped on a non-finite
loss, gradient or parameter, 130 interrupted (Ctrl-C or SIGTERM, after writing a checkpoint).

Every check of the input runs in :func:`plan_run`, before anything is compiled: the CLI and
:func:`train` (the Python API) share it.
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import json
import math
import os
import shutil
import signal
import sys
import time
from typing import Any, Dict, List, Optional

import numpy as np

from rl_jax.config import (UserError, apply_overrides, check_int as _check_int, env_backend as _env_backend,
                           fit_length, make_env as _make_env, parse_set)

DEFAULTS = {"algo": "ppo", "env": "cartpole", "preset": "quick", "seed": 0, "num_timesteps": 200_000}
EXIT_USER_ERROR, EXIT_NONFINITE, EXIT_INTERRUPTED = 2, 3, 130


class TrainingStopped(RuntimeError):
    """Training ended before its last iteration (non-finite values, or an interrupt).

    ``exit_code`` is what the CLI exits with; ``checkpoint_step`` the iteration of the last
    checkpoint on disk (None if none was written).
    """

    def __init__(self, message: str, exit_code: int, checkpoint_step: Optional[int]):
        super().__init__(message)
        self.exit_code = exit_code
        self.checkpoint_step = checkpoint_step


# static fields that change how the program computes, not what: a resumed run may set them anew
RESUME_MAY_CHANGE = ("physics_state", "update_gate")


def _hp_dict(hp) -> Dict[str, Any]:
    return {k: (None if v is None else float(v)) for k, v in dataclasses.asdict(hp).items()}


@dataclasses.dataclass
class RunPlan:
    """Everything a training run needs, checked; built by :func:`plan_run` without compiling."""

    algo: str
    env_name: str
    env_updates: Dict[str, Any]
    backend: str  # resolved: native or mjx
    preset: str
    seed: int
    config: Any
    hp: Any
    num_timesteps: int  # asked for (total, counting iterations done before a resume)
    num_iterations: int  # total
    start_iteration: int  # 0, or the checkpoint's iteration when resuming
    checkpoint_every: int
    keep_checkpoints: int
    eval_episodes: int
    out: Optional[str]
    resume_dir: Optional[str]  # the checkpoint directory resumed from
    env: Any
    trainer: Any
    notes: List[str]
    mesh: Any = None  # jax.sharding.Mesh of the devices the env batch is split over

    @property
    def per_iteration(self) -> int:
        return self.config.env_steps_per_iteration

    @property
    def checkpoint_dir(self) -> Optional[str]:
        from rl_jax.checkpoint import CHECKPOINT_DIR

        return os.path.join(self.out, CHECKPOINT_DIR) if self.out else None

    def run_info(self) -> Dict[str, Any]:
        """What ``config.json`` and every checkpoint's metadata say about the run."""
        return {
            "algo": self.algo,
            "env": self.env_name,
            "env_overrides": self.env_updates,
            "backend": self.backend,
            "preset": self.preset,
            "seed": self.seed,
            "num_timesteps": self.num_timesteps,
            "checkpoint_every": self.checkpoint_every,
            "eval_episodes": self.eval_episodes,
            "observation_size": int(self.env.observation_size),
            "action_size": int(self.env.action_size),
            "config": dataclasses.asdict(self.config),
            "hyperparams": _hp_dict(self.hp),
        }


def _read_resume(resume: str):
    from rl_jax import checkpoint

    ckpt_dir = checkpoint.find_checkpoint_dir(resume)
    if ckpt_dir is None:
        raise UserError(
            f"--resume {resume}: no checkpoint there (expected {os.path.join(resume, checkpoint.CHECKPOINT_DIR)}"
            "/<iteration>/, as rl-jax train --out writes)"
        )
    with checkpoint.RunCheckpoints(ckpt_dir, read_only=True) as ckpts:
        step = ckpts.latest_step()
        meta = ckpts.meta(step)
    if meta.get("format_version") != checkpoint.FORMAT_VERSION:
        raise UserError(f"--resume {resume}: checkpoint format {meta.get('format_version')!r} is not "
                        f"{checkpoint.FORMAT_VERSION}, the one this version of rl_jax reads")
    return ckpt_dir, step, meta


def plan_run(
    algo: Optional[str] = None,
    env_name: Optional[str] = None,
    preset: Optional[str] = None,
    seed: Optional[int] = None,
    num_timesteps: Optional[int] = None,
    overrides: Dict[str, Any] | None = None,
    out: Optional[str] = None,
    eval_episodes: Optional[int] = None,
    resume: Optional[str] = None,
    checkpoint_every: Optional[int] = None,
    keep_checkpoints: int = 3,
    overwrite: bool = False,
    backend: Optional[str] = None,
    devices: Optional[int] = None,
) -> RunPlan:
    """Checks every input and builds the env and the trainer; raises :class:`UserError`.

    Nothing is compiled or allocated here (the replay buffer's size is checked against free
    memory before it exists). With ``resume`` (a run directory or its ``checkpoints/``) the
    algorithm, task, preset, seed and static config come from the checkpoint; any of them given
    as well must match it. Hyperparameters (traced floats) may be changed with ``overrides``; the
    change is reported in ``notes``.
    """
    import envs as envs_mod

    from rl_jax import distributed, export, ppo, presets, sac

    algos = {"ppo": ppo, "sac": sac}
    overrides = dict(overrides or {})
    notes: List[str] = []
    _check_int("--keep-checkpoints", keep_checkpoints, 1)
    if checkpoint_every is not None:
        _check_int("--checkpoint-every", checkpoint_every, 1)
    if eval_episodes is not None:
        _check_int("--eval-episodes", eval_episodes, 1)
    if seed is not None:
        _check_int("--seed", seed, 0, 2**32)
    if num_timesteps is not None:
        _check_int("--num-timesteps", num_timesteps, 1)

    resume_dir, start, meta = None, 0, None
    if resume is not None:
        resume_dir, start, meta = _read_resume(resume)
        saved = {"--algo": (algo, meta["algo"]), "--env": (env_name, meta["env"]),
                 "--preset": (preset, meta["preset"]), "--seed": (seed, meta["seed"])}
        for flag, (given, value) in saved.items():
            if given is not None and given != value:
                raise UserError(
                    f"--resume {resume}: the checkpoint is of a {meta['algo']} run on {meta['env']!r} "
                    f"(preset {meta['preset']}, seed {meta['seed']}); {flag} {given} does not match it"
                )
        algo, env_name, preset, seed = meta["algo"], meta["env"], meta["preset"], meta["seed"]
        num_timesteps = meta["num_timesteps"] if num_timesteps is None else num_timesteps
        checkpoint_every = meta["checkpoint_every"] if checkpoint_every is None else checkpoint_every
        eval_episodes = meta["eval_episodes"] if eval_episodes is None else eval_episodes
        if out is None:
            out = os.path.dirname(resume_dir)
    algo = DEFAULTS["algo"] if algo is None else algo
    env_name = DEFAULTS["env"] if env_name is None else env_name
    preset = DEFAULTS["preset"] if preset is None else preset
    seed = DEFAULTS["seed"] if seed is None else seed
    num_timesteps = DEFAULTS["num_timesteps"] if num_timesteps is None else num_timesteps
    eval_episodes = 16 if eval_episodes is None else eval_episodes
    if algo not in algos:
        raise UserError(f"unknown --algo {algo!r}; allowed: {sorted(algos)}")
    module = algos[algo]

    if meta is None:
        try:
            config, hp = presets.get(algo, preset)
        except ValueError as e:
            raise UserError(str(e)) from None
        config, hp, env_updates = apply_overrides(config, hp, overrides)
    else:
        saved_config = export.config_from_dict(algo, meta["config"])
        hp_cls = ppo.PPOHyperparams if algo == "ppo" else sac.SACHyperparams
        saved_hp = hp_cls(**meta["hyperparams"])
        config, hp, env_updates = apply_overrides(saved_config, saved_hp, overrides)
        for f in dataclasses.fields(config):
            old, new = getattr(saved_config, f.name), getattr(config, f.name)
            if old != new and f.name not in RESUME_MAY_CHANGE:
                raise UserError(
                    f"--resume {resume}: --set {f.name}={new!r} would change the checkpoint's {f.name}={old!r}; "
                    "a resumed run keeps its static config (shapes, networks, schedule); only "
                    f"{', '.join(RESUME_MAY_CHANGE)} and "
                    f"hyperparameters may change ({', '.join(sorted(_hp_dict(saved_hp)))})"
                )
        merged = dict(meta["env_overrides"], **env_updates)
        if merged != meta["env_overrides"]:
            raise UserError(
                f"--resume {resume}: env options {env_updates} differ from the checkpoint's "
                f"{meta['env_overrides']}; a resumed run keeps its task"
            )
        env_updates = merged
        defaults = _hp_dict(hp_cls())  # for a field newer than the checkpoint
        for k, v in _hp_dict(hp).items():
            was = meta["hyperparams"].get(k, defaults[k])
            if v != was:
                notes.append(f"note: {k} changes from {was} to {v} at iteration {start}; "
                             "the run no longer replays an uninterrupted one")

    config, num_iterations = fit_length(algo, config, hp, num_timesteps)
    per_iteration = config.env_steps_per_iteration
    if meta is not None and num_iterations <= start:
        raise UserError(
            f"--resume {resume}: the checkpoint is at iteration {start} ({start * per_iteration:,} env steps) "
            f"and --num-timesteps {num_timesteps:,} asks for {num_iterations} iterations in all: "
            "nothing left to run; give a larger --num-timesteps"
        )
    if checkpoint_every is None:
        checkpoint_every = max(1, math.ceil(num_iterations / 10))

    if out is not None and meta is None:
        from rl_jax import checkpoint

        existing = checkpoint.find_checkpoint_dir(out)
        if existing is not None and not overwrite:
            raise UserError(
                f"--out {out} already holds the checkpoints of a run ({existing}); continue it with "
                f"--resume {out}, or pass --overwrite to start over"
            )
    try:
        if meta is not None:
            saved_backend = meta.get("backend", "mjx")
            if backend is not None and envs_mod.resolve_backend(backend) != saved_backend:
                raise UserError(
                    f"--resume {resume}: the checkpoint was trained on the {saved_backend} physics backend; "
                    f"--backend {backend} would be {envs_mod.resolve_backend(backend)} (its env state differs); "
                    f"give --backend {saved_backend} or leave it out"
                )
            backend = saved_backend
        env = _make_env(env_name, env_updates, backend or "auto")
        trainer = module.make_trainer(env, config)
        mesh = distributed.make_mesh(devices)  # the env batch is split over these devices
        distributed.check_config(config, mesh, trainer)
    except ValueError as e:
        raise UserError(str(e)) from None
    if meta is not None and (meta["observation_size"], meta["action_size"]) != (env.observation_size, env.action_size):
        raise UserError(
            f"--resume {resume}: the checkpoint's task had observation/action sizes "
            f"{meta['observation_size']}/{meta['action_size']}; {env_name!r} now has "
            f"{env.observation_size}/{env.action_size}"
        )
    return RunPlan(algo=algo, env_name=env_name, env_updates=env_updates, backend=_env_backend(env), preset=preset,
                   seed=seed, config=config,
                   hp=hp, num_timesteps=num_timesteps, num_iterations=num_iterations, start_iteration=start,
                   checkpoint_every=checkpoint_every, keep_checkpoints=keep_checkpoints,
                   eval_episodes=eval_episodes, out=out, resume_dir=resume_dir, env=env, trainer=trainer,
                   notes=notes, mesh=mesh)


class _StopSignals:
    """SIGINT (Ctrl-C) and SIGTERM ask the loop to stop after the running compiled chunk and to
    write a checkpoint; a second Ctrl-C quits at once (``KeyboardInterrupt``)."""

    def __init__(self):
        self.received: Optional[str] = None
        self._old: Dict[int, Any] = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: the caller keeps its own handlers
                pass
        return self

    def _handle(self, signum, frame):
        if self.received is not None and signum == signal.SIGINT:
            raise KeyboardInterrupt
        self.received = signal.Signals(signum).name
        print(f"\n{self.received}: stopping after the running chunk to write a checkpoint "
              "(Ctrl-C again to quit without it)", file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


def first_nonfinite(metrics: Dict[str, np.ndarray]):
    """``(index, [quantities])`` of the first iteration of a chunk whose NaN-guard flags are set
    (see :data:`rl_jax.utils.NONFINITE_FLAGS`), or None if every iteration was finite."""
    from rl_jax.utils import NONFINITE_FLAGS

    flags = np.stack([np.asarray(metrics[k]) > 0 for k in NONFINITE_FLAGS])  # [3, n]
    bad = flags.any(axis=0)
    if not bad.any():
        return None
    i = int(np.argmax(bad))
    return i, [word for row, word in zip(flags[:, i], NONFINITE_FLAGS.values()) if row]


def _evaluate(env, policy, params, key, episodes: int) -> Dict[str, np.ndarray]:
    """Deterministic returns of ``policy(params, obs)``; the one evaluation that train and eval share."""
    import jax

    from rl_jax import evaluation

    max_steps = evaluation.step_cap(env)
    ev = jax.jit(lambda p, k: evaluation.evaluate(env, lambda o: policy(p, o), k, episodes, max_steps))(params, key)
    return {k: np.asarray(v) for k, v in ev.items()}


def _describe_returns(returns: np.ndarray, lengths: np.ndarray) -> Dict[str, float]:
    return {
        "eval_return_mean": float(returns.mean()),
        "eval_return_std": float(returns.std()),
        "eval_return_min": float(returns.min()),
        "eval_return_max": float(returns.max()),
        "eval_length_mean": float(lengths.mean()),
    }


def _returns_line(episodes: int, d: Dict[str, float]) -> str:
    return (f"evaluation ({episodes} episodes, deterministic policy): return "
            f"{d['eval_return_mean']:.1f} ± {d['eval_return_std']:.1f} "
            f"(min {d['eval_return_min']:.1f}, max {d['eval_return_max']:.1f})")


def train(
    algo: Optional[str] = None,
    env_name: Optional[str] = None,
    preset: Optional[str] = None,
    seed: Optional[int] = None,
    num_timesteps: Optional[int] = None,
    overrides: Dict[str, Any] | None = None,
    out: str | None = None,
    eval_episodes: Optional[int] = None,
    progress: bool = True,
    resume: Optional[str] = None,
    checkpoint_every: Optional[int] = None,
    keep_checkpoints: int = 3,
    overwrite: bool = False,
    backend: Optional[str] = None,
    devices: Optional[int] = None,
) -> Dict[str, Any]:
    """Runs (or, with ``resume``, continues) one training; returns a summary (also written to ``out``).

    ``backend`` is the physics backend of our own tasks (``envs.make``): ``auto`` (the default
    for a new run: native MuJoCo on CPU, MJX on an accelerator), ``native`` or ``mjx``; a resumed
    run keeps its checkpoint's.

    With ``out``, the whole train state is checkpointed under ``out/checkpoints/`` every
    ``checkpoint_every`` iterations (default: about 10 per run), after each such chunk has passed
    the NaN guard, and at the end; the last ``keep_checkpoints`` are kept. Raises
    :class:`UserError` for bad input (before compiling) and :class:`TrainingStopped` when a
    non-finite value or a SIGINT/SIGTERM stops the run. ``devices``: local devices (per process)
    to split the env batch over (default: all; see :mod:`rl_jax.distributed`).
    """
    plan = plan_run(algo, env_name, preset, seed, num_timesteps, overrides, out, eval_episodes, resume,
                    checkpoint_every, keep_checkpoints, overwrite, backend, devices=devices)
    from rl_jax import distributed

    if plan.out and overwrite and plan.resume_dir is None and distributed.is_writer():
        for name in ("checkpoints", "policy"):
            shutil.rmtree(os.path.join(plan.out, name), ignore_errors=True)
    return run_plan(plan, progress)


def run_plan(plan: RunPlan, progress: bool = True) -> Dict[str, Any]:
    """Compiles and runs a checked :class:`RunPlan`; see :func:`train`."""
    import jax

    import envs
    from rl_jax import checkpoint, distributed, export, sac
    from rl_jax.logging import RunLogger
    from rl_jax.utils import as_float_arrays, divisor_at_most

    # Several processes: every one runs the same program; only process 0 prints and writes, but
    # all take part in gathering the state for a checkpoint (a collective).
    checkpointing = plan.out is not None
    writer = distributed.is_writer()
    if not writer:
        plan = dataclasses.replace(plan, out=None)
    mesh = plan.mesh if plan.mesh is not None else distributed.make_mesh()

    trainer, config, env, per_iteration = plan.trainer, plan.config, plan.env, plan.per_iteration
    start, total = plan.start_iteration, plan.num_iterations
    total_steps = total * per_iteration
    hp_arr = as_float_arrays(plan.hp)
    root = jax.random.key(plan.seed)
    train_key, eval_key = jax.random.fold_in(root, 0), jax.random.fold_in(root, 1)
    remaining = total - start
    # Any chunking gives the same result (a chunk is a lax.scan of the same iteration), so a
    # resumed run may cut its remaining iterations differently from the uninterrupted one.
    chunk = divisor_at_most(remaining, min(plan.checkpoint_every, max(1, remaining // 25)))
    log = print if writer else (lambda *a, **k: None)  # the bar is optional; the summary is not
    for note in plan.notes:
        log(note)
    log(
        f"rl_jax: {plan.algo} on {plan.env_name} (preset {plan.preset}, seed {plan.seed}), physics "
        f"{envs.describe_backend(env)}, jax on {jax.default_backend()}"
        + (f" ({mesh.size} devices, {jax.process_count()} processes)" if mesh.size > 1 else "")
        + f"; {total_steps:,} env steps = {total} iterations × {per_iteration:,}"
        + (f" (asked for {plan.num_timesteps:,})" if total_steps != plan.num_timesteps else "")
    )
    if plan.resume_dir:
        log(f"resuming from {os.path.join(plan.resume_dir, str(start))}: iteration {start} "
            f"({start * per_iteration:,} env steps done), {remaining} to go")
    if plan.algo == "sac":  # known before anything is allocated
        log(sac.describe_buffer(trainer.buffer))
    t0 = time.perf_counter()
    sharded = distributed.Sharded(trainer, mesh, hp_arr, chunk, key=train_key)  # env batch split over mesh
    if plan.resume_dir:  # a checkpoint holds whole arrays: it resumes on any device count
        with checkpoint.RunCheckpoints(plan.resume_dir, read_only=True) as saved:
            state = sharded.place(saved.restore_state(start, sharded.abstract))
    else:
        state = sharded.init(train_key, hp_arr)
    run = sharded.run
    compile_s = time.perf_counter() - t0
    log(f"compiled in {compile_s:.1f} s; {remaining // chunk} chunks of {chunk} iterations"
        + (f"; checkpoints every {plan.checkpoint_every} iterations in {plan.checkpoint_dir}" if plan.out else ""))

    info = plan.run_info()
    policy_fn = export.make_policy(plan.algo, config, env.action_size)
    ckpts = logger = bar = None
    if plan.out:
        os.makedirs(plan.out, exist_ok=True)
        with open(os.path.join(plan.out, "config.json"), "w") as f:
            json.dump(info, f, indent=2)
        ckpts = checkpoint.RunCheckpoints(plan.checkpoint_dir, max_to_keep=plan.keep_checkpoints)
        logger = RunLogger(plan.out, keep_rows=start if plan.resume_dir else None,
                           purge_step=start * per_iteration + 1 if plan.resume_dir else None)
    if progress and writer:
        from tqdm import tqdm

        bar = tqdm(total=total_steps, initial=start * per_iteration, unit="step", unit_scale=True,
                   dynamic_ncols=True, file=sys.stdout)

    def save_checkpoint(iteration: int) -> None:
        whole = state if jax.process_count() == 1 else distributed.gather(state)  # collective
        if ckpts:
            ckpts.save(iteration, whole, export.policy_tree(trainer.policy_params(whole)),
                       dict(info, iteration=iteration, env_steps=iteration * per_iteration))

    last_return = float("nan")
    iteration, last_saved = start, (start if plan.resume_dir else None)
    t_train = time.perf_counter()
    finished = False
    try:
        with _StopSignals() as stop:
            stopping = False  # agreed by all processes after each chunk
            while iteration < total and not stopping:
                state, metrics = run(state, hp_arr)
                metrics = jax.device_get(metrics)
                bad = first_nonfinite(metrics)
                if bad is not None:
                    i, what = bad
                    if logger:  # the rows up to the bad iteration, to look at what led there
                        logger.log_chunk({k: v[: i + 1] for k, v in metrics.items()})
                    where = (f"the last good checkpoint, iteration {last_saved}, is intact in {plan.checkpoint_dir}"
                             if last_saved is not None else "no checkpoint had been written yet")
                    raise TrainingStopped(
                        f"non-finite {' and '.join(what)} at iteration {iteration + i + 1} "
                        f"(env steps {(iteration + i) * per_iteration + 1:,}-{(iteration + i + 1) * per_iteration:,}); "
                        f"training stopped; {where}",
                        EXIT_NONFINITE, last_saved,
                    )
                iteration += chunk
                done_mask = np.asarray(metrics["episodes"]) > 0
                if done_mask.any():
                    last_return = float(np.asarray(metrics["episode_return"])[done_mask][-1])
                if logger:
                    logger.log_chunk(metrics)
                if bar is not None:
                    bar.update(chunk * per_iteration)
                    bar.set_postfix_str(f"return {last_return:.1f}")
                due = last_saved is None and iteration >= plan.checkpoint_every
                due = due or (last_saved is not None and iteration - last_saved >= plan.checkpoint_every)
                stopping = distributed.any_process(stop.received is not None)
                if checkpointing and (due or iteration == total or stopping):
                    save_checkpoint(iteration)
                    last_saved = iteration
            if iteration < total:
                if bar is not None:
                    bar.close()
                    bar = None
                where = (f"checkpoint of iteration {last_saved} in {plan.checkpoint_dir}; continue with: "
                         f"rl-jax train --resume {plan.out}") if last_saved is not None else "no checkpoint written"
                reason = stop.received or "a stop signal on another process"
                raise TrainingStopped(f"{reason}: stopped at iteration {iteration} of {total}; {where}",
                                      EXIT_INTERRUPTED, last_saved)
        finished = True
    finally:
        if bar is not None:
            bar.close()
        if ckpts:
            ckpts.close()
        if logger and not finished:
            logger.close()
    jax.block_until_ready(state)
    train_s = time.perf_counter() - t_train
    state = distributed.gather(state)  # whole, on this process's first device: eval and export

    env_steps = int(state.env_steps)
    assert env_steps == total_steps, (env_steps, total_steps)
    params = jax.device_get(export.policy_tree(trainer.policy_params(state)))  # host arrays: orbax writes them from one process
    ev = _evaluate(env, policy_fn, params, eval_key, plan.eval_episodes)
    summary = {
        "algo": plan.algo,
        "env": plan.env_name,
        "preset": plan.preset,
        "seed": plan.seed,
        "env_steps": env_steps,
        "num_timesteps_requested": plan.num_timesteps,
        "iterations": total,
        "resumed_from_iteration": start if plan.resume_dir else None,
        "compile_seconds": compile_s,
        "train_seconds": train_s,
        "steps_per_second": (total - start) * per_iteration / train_s,
        "eval_episodes": plan.eval_episodes,
        **_describe_returns(ev["return"], ev["length"]),
    }
    log(
        f"done: {env_steps:,} env steps ({(total - start) * per_iteration:,} in this session) in {train_s:.1f} s "
        f"({summary['steps_per_second']:,.0f} steps/s, compile {compile_s:.1f} s)\n"
        + _returns_line(plan.eval_episodes, summary)
    )
    if plan.out:
        out = plan.out
        logger.log_scalars("eval", {"return_mean": summary["eval_return_mean"]}, env_steps)
        logger.close()
        logger.plot_curve(f"{plan.algo} on {plan.env_name} (seed {plan.seed})")  # resumed runs: every row
        checkpoint.save(os.path.join(out, "policy"), params)
        with open(os.path.join(out, "summary.json"), "w") as f:
            json.dump(summary, f, indent=2)
        log(f"wrote {out}/: metrics.jsonl, metrics.csv, tb/, curve.png, checkpoints/, policy/, config.json, summary.json")
    summary["state"] = state
    return summary


def _load_run(run_dir: str, step: Optional[int]):
    from rl_jax import export

    try:
        run = export.read_run_config(run_dir)
        policy, params = export.load_policy(run_dir, step)
        env = _make_env(run["env"], run["env_overrides"], run.get("backend", "mjx"))
    except ValueError as e:
        raise UserError(str(e)) from None
    return run, policy, params, env


def evaluate_run(run_dir: str, episodes: Optional[int] = None, seed: Optional[int] = None,
                 step: Optional[int] = None) -> Dict[str, Any]:
    """Deterministic returns of the policy saved in ``run_dir`` (``rl-jax eval``).

    By default the run's own evaluation seed and episode count are used, so the result is the
    training-time evaluation of the same policy, reproduced.
    """
    import jax

    if episodes is not None:
        _check_int("--episodes", episodes, 1)
    if seed is not None:
        _check_int("--seed", seed, 0, 2**32)
    run, policy, params, env = _load_run(run_dir, step)
    episodes = run.get("eval_episodes", 16) if episodes is None else episodes
    seed = run["seed"] if seed is None else seed
    ev = _evaluate(env, policy, params, jax.random.fold_in(jax.random.key(seed), 1), episodes)
    result = {"run": run_dir, "algo": run["algo"], "env": run["env"], "episodes": episodes, "seed": seed,
              "step": step, **_describe_returns(ev["return"], ev["length"]), "returns": ev["return"].tolist()}
    print(_returns_line(episodes, result))
    return result


def render_run(run_dir: str, out: str, width: int = 480, height: int = 360, max_steps: Optional[int] = None,
               seed: Optional[int] = None, step: Optional[int] = None, fps: Optional[float] = None,
               camera: Optional[str] = None) -> Dict[str, Any]:
    """Writes a video (``.mp4``, ``.gif``) or a still (``.png``) of one deterministic episode.

    Returns what was written, the episode (steps, return, fps) and its frames (``images``).
    """
    import jax

    from rl_jax import render

    ext = os.path.splitext(out)[1].lower()
    if ext not in render.FORMATS:
        raise UserError(f"--out {out!r}: unknown format {ext or '(none)'!r}; allowed: {list(render.FORMATS)}")
    _check_int("--width", width, 16, render.MAX_SIZE + 1)
    _check_int("--height", height, 16, render.MAX_SIZE + 1)
    if ext == ".mp4" and (width % 2 or height % 2):
        raise UserError(f"--width and --height must be even for .mp4 (H.264, yuv420p), got {width}×{height}")
    if max_steps is not None:
        _check_int("--max-steps", max_steps, 1)
    if seed is not None:
        _check_int("--seed", seed, 0, 2**32)
    if fps is not None and not (isinstance(fps, (int, float)) and 0 < fps <= 240):
        raise UserError(f"--fps must be a number in (0, 240], got {fps!r}")
    run, policy, params, env = _load_run(run_dir, step)
    seed = run["seed"] if seed is None else seed
    try:
        frames, episode = render.render_episode(env, policy, params, jax.random.fold_in(jax.random.key(seed), 2),
                                                width, height, max_steps, camera)
        written = render.write(out, frames, fps or episode["fps"])
    except render.RenderError as e:
        raise UserError(str(e)) from None
    print(f"wrote {out}: {written['frames']} frames of {width}×{height} at {written['fps']:g} fps "
          f"(an episode of {episode['steps']} steps, return {episode['return']:.1f})")
    return dict(written, **episode, out=out, images=frames)


def _list() -> None:
    import envs
    from rl_jax import presets

    print("tasks:", ", ".join(envs.names()), "(also brax:<name>, playground:<name>)")
    for algo, table in presets.PRESETS.items():
        print(f"{algo} presets:", ", ".join(sorted(table)))


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="rl-jax", description=__doc__.split("\n")[0])
    sub = p.add_subparsers(dest="command", required=True)
    t = sub.add_parser("train", help="train an agent, or continue one with --resume")
    t.add_argument("--algo", default=None, help=f"ppo or sac (default {DEFAULTS['algo']})")
    t.add_argument("--env", default=None, help=f"task (default {DEFAULTS['env']}; see rl-jax list)")
    t.add_argument("--preset", default=None, help=f"named config (default {DEFAULTS['preset']})")
    t.add_argument("--seed", type=int, default=None, help=f"default {DEFAULTS['seed']}")
    t.add_argument("--num-timesteps", type=int, default=None,
                   help=f"env steps in all, resumed iterations included (default {DEFAULTS['num_timesteps']:,})")
    t.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                   help="override a config field, hyperparameter, or env.<task field>")
    t.add_argument("--out", default=None,
                   help="output folder (default runs/<algo>-<env>-s<seed>, or the --resume folder)")
    t.add_argument("--eval-episodes", type=int, default=None, help="episodes of the final evaluation (default 16)")
    t.add_argument("--resume", default=None, metavar="DIR",
                   help="continue the run in DIR from its last checkpoint (its config is kept)")
    t.add_argument("--checkpoint-every", type=int, default=None, metavar="N",
                   help="checkpoint the whole train state every N iterations (default: about 10 per run)")
    t.add_argument("--keep-checkpoints", type=int, default=3, metavar="K", help="keep the last K (default 3)")
    t.add_argument("--overwrite", action="store_true", help="start over in an --out that holds a run")
    t.add_argument("--no-progress", action="store_true")
    t.add_argument("--backend", default=None,
                   help="physics of our own tasks: auto (native on CPU, mjx on GPU/TPU; the default), native, "
                        "mjx; a resumed run keeps its own")
    t.add_argument("--devices", type=int, default=None,
                   help="local devices per process to split the env batch over (default: all)")
    t.add_argument("--coordinator-address", default=None, metavar="HOST:PORT",
                   help="several hosts: process 0's address (default $JAX_COORDINATOR_ADDRESS)")
    t.add_argument("--num-processes", type=int, default=None, help="several hosts (default $JAX_NUM_PROCESSES)")
    t.add_argument("--process-id", type=int, default=None, help="several hosts (default $JAX_PROCESS_ID)")
    t.add_argument("--distributed", action="store_true",
                   help="start jax.distributed from the cluster's own variables (SLURM, Open MPI, ...)")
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


def main(argv: List[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    try:
        if args.command == "list":
            _list()
        elif args.command == "eval":
            result = evaluate_run(args.run, args.episodes, args.seed, args.step)
            if args.json:
                with open(args.json, "w") as f:
                    json.dump(result, f, indent=2)
        elif args.command == "render":
            render_run(args.run, args.out, args.width, args.height, args.max_steps, args.seed, args.step,
                       args.fps, args.camera)
        else:
            from rl_jax import distributed

            try:  # first: before anything touches a device
                distributed.initialize(args.coordinator_address, args.num_processes, args.process_id,
                                       args.distributed)
            except ValueError as e:
                raise UserError(str(e)) from None
            out = args.out
            if out is None and args.resume is None:
                algo = args.algo or DEFAULTS["algo"]
                env = (args.env or DEFAULTS["env"]).replace(":", "_")
                out = os.path.join("runs", f"{algo}-{env}-s{DEFAULTS['seed'] if args.seed is None else args.seed}")
            train(args.algo, args.env, args.preset, args.seed, args.num_timesteps, parse_set(args.set), out,
                  args.eval_episodes, progress=not args.no_progress, resume=args.resume,
                  checkpoint_every=args.checkpoint_every, keep_checkpoints=args.keep_checkpoints,
                  overwrite=args.overwrite, backend=args.backend, devices=args.devices)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return EXIT_USER_ERROR
    except TrainingStopped as e:
        print(f"stopped: {e}", file=sys.stderr)
        return e.exit_code
    except KeyboardInterrupt:
        print("interrupted: quit without writing a checkpoint", file=sys.stderr)
        return EXIT_INTERRUPTED
    return 0


if __name__ == "__main__":
    sys.exit(main())
