"""One training, on the host: compile, run in chunks, guard, checkpoint, stop cleanly, evaluate.

    import rl_jax
    summary = rl_jax.train(rl_jax.TrainRequest(algo="ppo", env="cartpole", num_timesteps=200_000,
                                               out="runs/cartpole"))
    summary["eval_return_mean"], summary["state"]   # the final return and train state

The compiled program runs a chunk of iterations (a ``lax.scan``) per call; between chunks the
host checks the NaN guard's flags, logs the chunk's rows, advances the progress bar, writes a
checkpoint when one is due and looks for a stop signal. Any chunking gives the same result, so
a resumed run may cut its remaining iterations differently from the uninterrupted one.

Signals: SIGINT (Ctrl-C) and SIGTERM are handled from the moment :func:`train` is called.
Before the first chunk runs there is nothing to save, and the run ends at once; during
training the run stops after the running chunk and writes a checkpoint; a second Ctrl-C
quits at once, and so does a signal after the last chunk (the final evaluation and writing),
whose checkpoint already holds the finished train state. Either way :class:`TrainingStopped` says what happened and where the last
checkpoint is.
"""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import signal
import sys
import time
from typing import Any, Dict, Optional

import numpy as np

from rl_jax.config import UserError
from rl_jax.plan import RunPlan, TrainRequest, plan_run

EXIT_USER_ERROR, EXIT_NONFINITE, EXIT_INTERRUPTED = 2, 3, 130


class TrainingStopped(RuntimeError):
    """Training ended before its last iteration (non-finite values, or a signal).

    ``exit_code`` is what the CLI exits with; ``checkpoint_step`` the iteration of the last
    checkpoint on disk (None if none was written).
    """

    def __init__(self, message: str, exit_code: int, checkpoint_step: Optional[int]):
        super().__init__(message)
        self.exit_code = exit_code
        self.checkpoint_step = checkpoint_step


class Interrupted(BaseException):
    """A signal that ends the run at once (before training began, or a second Ctrl-C).

    A ``BaseException``, as ``KeyboardInterrupt`` is, so that no ``except Exception`` on the
    way (reading a damaged checkpoint, say) swallows it.
    """


class StopSignals:
    """SIGINT and SIGTERM for the length of a training; see the module docstring."""

    def __init__(self):
        self.received: Optional[str] = None
        # "starting" (checking, compiling: nothing to save), "training" (a signal waits for the
        # running chunk's end), "finishing" (evaluating and writing after the last checkpoint)
        self.phase = "starting"
        self.last_checkpoint: Optional[str] = None  # where the newest checkpoint this run wrote is
        self._old: Dict[int, Any] = {}

    def __enter__(self):
        for sig in (signal.SIGINT, signal.SIGTERM):
            try:
                self._old[sig] = signal.signal(sig, self._handle)
            except ValueError:  # not the main thread: the caller keeps its own handlers
                pass
        return self

    def _handle(self, signum, frame):
        name = signal.Signals(signum).name
        if self.phase == "starting":
            raise Interrupted(f"{name} before training began: nothing was trained and no checkpoint written")
        if self.phase == "finishing":
            raise Interrupted(f"{name} after training, while evaluating and writing the final outputs")
        if self.received is not None and signum == signal.SIGINT:
            raise Interrupted(f"{name} again: quit without writing a checkpoint")
        self.received = name
        print(f"\n{name}: stopping after the running chunk to write a checkpoint (Ctrl-C again to quit without it)",
              file=sys.stderr, flush=True)

    def __exit__(self, *exc):
        for sig, old in self._old.items():
            signal.signal(sig, old)


def train(request: Optional[TrainRequest] = None, **fields) -> Dict[str, Any]:
    """Runs (or, with ``resume``, continues) one training; returns its summary.

    ``request`` is a :class:`TrainRequest`; keyword ``fields`` build one (or replace fields of
    the one given). Raises :class:`UserError` for bad input, before compiling, and
    :class:`TrainingStopped` when a non-finite value or a signal stops the run. The summary
    (also written to ``out/summary.json``) holds the env steps run, speed, compile time and the
    deterministic evaluation's returns; ``summary["state"]`` is the final train state.
    """
    names = [f.name for f in dataclasses.fields(TrainRequest)]
    unknown = sorted(set(fields) - set(names))
    if unknown:
        raise UserError(f"unknown training field(s) {unknown}; allowed: {names}")
    request = TrainRequest(**fields) if request is None else dataclasses.replace(request, **fields)
    with StopSignals() as stop:
        try:
            return run_plan(plan_run(request), stop)
        except Interrupted as e:
            saved = stop.last_checkpoint
            where = f"; the last checkpoint is {saved}" if saved else ""
            step = int(os.path.basename(saved)) if saved else None
            raise TrainingStopped(f"{e}{where}", EXIT_INTERRUPTED, step) from None


def run_plan(plan: RunPlan, stop: Optional[StopSignals] = None) -> Dict[str, Any]:
    """Compiles and runs a checked :class:`RunPlan`; see :func:`train`."""
    if stop is None:
        with StopSignals() as own:
            return run_plan(plan, own)
    from rl_jax import distributed

    if plan.resume:
        stop.last_checkpoint = plan.resume.step_dir
    session = _Session.start(plan)
    for note in plan.notes:
        session.log(note)
    session.announce()
    t0 = time.perf_counter()
    sharded, state = session.compile_and_init()
    compile_s = time.perf_counter() - t0
    session.log(f"compiled in {compile_s:.1f} s; {session.remaining // session.chunk} chunks of {session.chunk} "
                "iterations" + (f"; checkpoints every {plan.checkpoint_every} iterations in {plan.checkpoint_dir}"
                                if plan.out else ""))
    outputs = _Outputs(plan, session)
    finished = False
    t_train = time.perf_counter()
    try:
        stop.phase = "training"
        state = _train_loop(plan, session, sharded, state, outputs, stop)
        finished = True
    finally:
        stop.phase = "finishing"
        outputs.close(finished)
    import jax

    jax.block_until_ready(state)
    train_s = time.perf_counter() - t_train
    state = distributed.gather(state)  # whole, on this process's first device: eval and export
    return _finish(plan, session, outputs, state, compile_s, train_s)


@dataclasses.dataclass
class _Session:
    """What the loop needs besides the plan: this process's role, the chunking and the keys."""

    plan: RunPlan
    writer: bool  # process 0 prints and writes; every process computes
    mesh: Any
    chunk: int
    train_key: Any
    eval_key: Any
    hp: Any  # float arrays

    @classmethod
    def start(cls, plan: RunPlan) -> "_Session":
        import jax

        from rl_jax import distributed
        from rl_jax.utils import as_float_arrays, divisor_at_most

        remaining = plan.num_iterations - plan.start_iteration
        root = jax.random.key(plan.request.seed)
        return cls(plan, distributed.is_writer(), plan.mesh if plan.mesh is not None else distributed.make_mesh(),
                   divisor_at_most(remaining, min(plan.checkpoint_every, max(1, remaining // 25))),
                   jax.random.fold_in(root, 0), jax.random.fold_in(root, 1), as_float_arrays(plan.hp))

    @property
    def remaining(self) -> int:
        return self.plan.num_iterations - self.plan.start_iteration

    def log(self, *args) -> None:
        if self.writer:
            print(*args, flush=True)

    def announce(self) -> None:
        import jax

        import envs
        from rl_jax import sac

        p, r = self.plan, self.plan.request
        total_steps = p.num_iterations * p.per_iteration
        self.log(f"rl_jax: {r.algo} on {r.env} (preset {r.preset}, seed {r.seed}), physics "
                 f"{envs.describe_backend(p.env)}, jax on {jax.default_backend()}"
                 + (f" ({self.mesh.size} devices, {jax.process_count()} processes)" if self.mesh.size > 1 else "")
                 + f"; {total_steps:,} env steps = {p.num_iterations} iterations × {p.per_iteration:,}"
                 + (f" (asked for {r.num_timesteps:,})" if total_steps != r.num_timesteps else ""))
        if p.resume:
            self.log(f"resuming from {p.resume.step_dir}: iteration {p.start_iteration} "
                     f"({p.start_iteration * p.per_iteration:,} env steps done), {self.remaining} to go")
        if r.algo == "sac":  # known before anything is allocated
            self.log(sac.describe_buffer(p.trainer.buffer))

    def compile_and_init(self):
        """``(sharded, state)``: the compiled chunk, and the initial state or the checkpoint's."""
        from rl_jax import checkpoint, distributed

        p = self.plan
        sharded = distributed.Sharded(p.trainer, self.mesh, self.hp, self.chunk, key=self.train_key)
        if p.resume is None:
            return sharded, sharded.init(self.train_key, self.hp)
        try:  # a checkpoint holds whole arrays: it resumes on any device count
            state = checkpoint.state_from_flat(p.resume.flat_state, p.resume.meta, sharded.abstract, p.resume.step_dir)
        except ValueError as e:
            raise UserError(f"--resume {p.request.resume}: {e}") from None
        return sharded, sharded.place(state)


class _Outputs:
    """The run folder as the loop fills it: config.json, checkpoints, metrics and the bar."""

    def __init__(self, plan: RunPlan, session: _Session):
        from rl_jax import checkpoint, export
        from rl_jax.logging import RunLogger

        self.plan, self.session = plan, session
        self.info = plan.run_info()
        self.ckpts = self.logger = self.bar = None
        self.checkpointing = plan.out is not None  # every process gathers; process 0 writes
        out = plan.out if session.writer else None
        start = plan.start_iteration
        if out:
            if plan.request.overwrite and plan.resume is None:  # only once the new run has compiled
                for name in (checkpoint.CHECKPOINT_DIR, "policy"):
                    shutil.rmtree(os.path.join(out, name), ignore_errors=True)
            os.makedirs(out, exist_ok=True)
            if plan.resume and plan.resume.damaged:
                self._move_damaged(plan.resume, out)
            with open(os.path.join(out, "config.json"), "w") as f:
                json.dump(self.info, f, indent=2)
            self.ckpts = checkpoint.RunCheckpoints(plan.checkpoint_dir, max_to_keep=plan.request.keep_checkpoints)
            self.logger = RunLogger(out, keep_rows=start if plan.resume else None,
                                    purge_step=start * plan.per_iteration + 1 if plan.resume else None)
        if plan.request.progress and session.writer:
            from tqdm import tqdm

            self.bar = tqdm(total=plan.num_iterations * plan.per_iteration, initial=start * plan.per_iteration,
                            unit="step", unit_scale=True, dynamic_ncols=True, file=sys.stdout)
        self.policy_fn = export.make_policy(plan.request.algo, plan.config, plan.env.action_size)

    def _move_damaged(self, resume, out: str) -> None:
        """Damaged checkpoints newer than the resumed one go to ``out/damaged_checkpoints/``:
        the run writes those iterations anew, and the files are kept for a look."""
        aside = os.path.join(out, "damaged_checkpoints")
        os.makedirs(aside, exist_ok=True)
        for step in resume.damaged:
            target = os.path.join(aside, str(step))
            n = 1
            while os.path.exists(target):
                target, n = os.path.join(aside, f"{step}.{n}"), n + 1
            shutil.move(os.path.join(resume.checkpoint_dir, str(step)), target)
        self.session.log(f"moved the damaged checkpoint(s) {resume.damaged} to {aside}")

    def save_checkpoint(self, iteration: int, state) -> None:
        import jax

        from rl_jax import distributed, export

        whole = state if jax.process_count() == 1 else distributed.gather(state)  # a collective
        if self.ckpts:
            policy = export.policy_tree(self.plan.trainer.policy_params(whole))
            self.ckpts.save(iteration, whole, policy,
                            dict(self.info, iteration=iteration, env_steps=iteration * self.plan.per_iteration))

    def log_chunk(self, metrics, last_return: float) -> None:
        if self.logger:
            self.logger.log_chunk(metrics)
        if self.bar is not None:
            self.bar.update(self.session.chunk * self.plan.per_iteration)
            self.bar.set_postfix_str(f"return {last_return:.1f}")

    def close_bar(self) -> None:
        if self.bar is not None:
            self.bar.close()
            self.bar = None

    def close(self, finished: bool) -> None:
        self.close_bar()
        if self.ckpts:
            self.ckpts.close()
        if self.logger and not finished:
            self.logger.close()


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


def _train_loop(plan: RunPlan, session: _Session, sharded, state, outputs: _Outputs, stop: StopSignals):
    """Runs the remaining chunks; returns the final state or raises :class:`TrainingStopped`."""
    import jax

    from rl_jax import distributed

    total, chunk = plan.num_iterations, session.chunk
    iteration = plan.start_iteration
    last_saved = iteration if plan.resume else None
    last_return, stopping = float("nan"), False
    while iteration < total and not stopping:
        state, metrics = sharded.run(state, session.hp)
        metrics = jax.device_get(metrics)
        bad = first_nonfinite(metrics)
        if bad is not None:
            raise _nonfinite_stop(plan, outputs, metrics, iteration, bad, last_saved)
        iteration += chunk
        done = np.asarray(metrics["episodes"]) > 0
        if done.any():
            last_return = float(np.asarray(metrics["episode_return"])[done][-1])
        outputs.log_chunk(metrics, last_return)
        due = iteration - (last_saved or 0) >= plan.checkpoint_every
        stopping = distributed.any_process(stop.received is not None)  # agreed by all processes
        if outputs.checkpointing and (due or iteration == total or stopping):
            outputs.save_checkpoint(iteration, state)
            last_saved = iteration
            stop.last_checkpoint = os.path.join(plan.checkpoint_dir, str(iteration))
    if iteration < total:
        outputs.close_bar()
        where = (f"checkpoint of iteration {last_saved} in {plan.checkpoint_dir}; continue with: "
                 f"rl-jax train --resume {plan.out}") if last_saved is not None else "no checkpoint written"
        reason = stop.received or "a stop signal on another process"
        raise TrainingStopped(f"{reason}: stopped at iteration {iteration} of {total}; {where}",
                              EXIT_INTERRUPTED, last_saved)
    return state


def _nonfinite_stop(plan: RunPlan, outputs: _Outputs, metrics, iteration: int, bad, last_saved) -> TrainingStopped:
    i, what = bad
    if outputs.logger:  # the rows up to the bad iteration, to look at what led there
        outputs.logger.log_chunk({k: v[: i + 1] for k, v in metrics.items()})
    per = plan.per_iteration
    where = (f"the last good checkpoint, iteration {last_saved}, is intact in {plan.checkpoint_dir}"
             if last_saved is not None else "no checkpoint had been written yet")
    return TrainingStopped(
        f"non-finite {' and '.join(what)} at iteration {iteration + i + 1} "
        f"(env steps {(iteration + i) * per + 1:,}-{(iteration + i + 1) * per:,}); training stopped; {where}",
        EXIT_NONFINITE, last_saved)


def _finish(plan: RunPlan, session: _Session, outputs: _Outputs, state, compile_s: float, train_s: float):
    """Evaluates the final policy and writes the summary, the final policy and the curve."""
    import jax

    from rl_jax import checkpoint, evaluation, export

    r, total = plan.request, plan.num_iterations
    env_steps = int(state.env_steps)
    assert env_steps == total * plan.per_iteration, (env_steps, total * plan.per_iteration)
    # host arrays: orbax writes them from one process
    params = jax.device_get(export.policy_tree(plan.trainer.policy_params(state)))
    ev = evaluation.evaluate_policy(plan.env, outputs.policy_fn, params, session.eval_key, r.eval_episodes)
    ran = (total - plan.start_iteration) * plan.per_iteration
    summary = {
        "algo": r.algo, "env": r.env, "preset": r.preset, "seed": r.seed, "env_steps": env_steps,
        "num_timesteps_requested": r.num_timesteps, "iterations": total,
        "resumed_from_iteration": plan.start_iteration if plan.resume else None,
        "compile_seconds": compile_s, "train_seconds": train_s, "steps_per_second": ran / train_s,
        "eval_episodes": r.eval_episodes, **evaluation.describe_returns(ev["return"], ev["length"]),
    }
    session.log(f"done: {env_steps:,} env steps ({ran:,} in this session) in {train_s:.1f} s "
                f"({summary['steps_per_second']:,.0f} steps/s, compile {compile_s:.1f} s)\n"
                + evaluation.returns_line(r.eval_episodes, summary))
    if outputs.logger:
        out = plan.out
        outputs.logger.log_scalars("eval", {"return_mean": summary["eval_return_mean"]}, env_steps)
        outputs.logger.close()
        outputs.logger.plot_curve(f"{r.algo} on {r.env} (seed {r.seed})")  # resumed runs: every row
        checkpoint.save(os.path.join(out, "policy"), params)
        with open(os.path.join(out, "summary.json"), "w") as f:
            json.dump(summary, f, indent=2)
        session.log(f"wrote {out}/: metrics.jsonl, metrics.csv, tb/, curve.png, checkpoints/, policy/, config.json, "
                    "summary.json")
    summary["state"] = state
    return summary
