"""A training request, checked and resolved into a :class:`RunPlan`, before anything compiles.

:class:`TrainRequest` is what a user asks for (the CLI's ``train`` flags, or Python);
:func:`plan_run` fills what it leaves out (from the defaults, or from the checkpoint it
resumes), checks every value, reads the checkpoint it resumes (falling back past damaged
ones), and builds the env and the trainer. Every mistake raises :class:`UserError` here, so
a bad request costs no compilation.
"""

from __future__ import annotations

import dataclasses
import math
import os
import tempfile
from typing import Any, Dict, List, Mapping, Optional

from rl_jax.config import UserError, apply_overrides, check_int, env_backend, fit_length, make_env

# (the preset and the run's length default to the task's, for the machine: rl_jax.presets)
DEFAULTS = {"algo": "ppo", "env": "cartpole", "seed": 0, "eval_episodes": 16}
# static fields that change how the program computes, not what: a resumed run may set them anew
RESUME_MAY_CHANGE = ("physics_state", "update_gate")


@dataclasses.dataclass(frozen=True)
class TrainRequest:
    """One training, as asked for; ``None`` means the default (or, when resuming, the checkpoint's).

    Attributes:
      algo: ``"ppo"`` or ``"sac"``.
      env: a task name (``rl-jax list``), ``brax:<name>`` or ``playground:<name>``.
      preset: a named configuration of ``algo``, as tuned for ``env`` where its table has it
        (:mod:`rl_jax.presets`); default: the task's preset for the machine (``jax.default_backend()``).
      seed: the run's seed, an integer in [0, 2**32).
      num_timesteps: env steps in all, resumed iterations included; rounded down to whole iterations;
        default: the preset's budget for the task.
      overrides: ``--set`` values: config fields, hyperparameters, ``env.<task field>``.
      out: the run folder (metrics, checkpoints, policy); ``None`` writes nothing.
      eval_episodes: episodes of the final deterministic evaluation.
      resume: a run folder (or its ``checkpoints/``) to continue from its newest intact checkpoint.
      checkpoint_every: iterations between checkpoints (default: about 10 per run).
      keep_checkpoints: how many of the newest checkpoints to keep.
      overwrite: start over in an ``out`` that holds a run.
      backend: physics of our own tasks: ``auto``, ``native`` or ``mjx``; default (and ``auto``):
        the backend the task's preset entry names, else native on a CPU and MJX elsewhere.
      devices: local devices to split the env batch over (default: all).
      progress: show a progress bar.
    """

    algo: Optional[str] = None
    env: Optional[str] = None
    preset: Optional[str] = None
    seed: Optional[int] = None
    num_timesteps: Optional[int] = None
    overrides: Mapping[str, Any] = dataclasses.field(default_factory=dict)
    out: Optional[str] = None
    eval_episodes: Optional[int] = None
    resume: Optional[str] = None
    checkpoint_every: Optional[int] = None
    keep_checkpoints: int = 3
    overwrite: bool = False
    backend: Optional[str] = None
    devices: Optional[int] = None
    progress: bool = True


@dataclasses.dataclass(frozen=True)
class ResumePoint:
    """The checkpoint a run continues from: its folder, iteration, metadata and train state
    (host arrays, already read, so a damaged file is found before compiling)."""

    checkpoint_dir: str
    iteration: int
    meta: Dict[str, Any]
    flat_state: Dict[str, Any]
    skipped: List[str]  # one line per newer checkpoint that could not be read
    damaged: List[int]  # their iterations: moved aside before the run writes its own

    @property
    def step_dir(self) -> str:
        return os.path.join(self.checkpoint_dir, str(self.iteration))


@dataclasses.dataclass(frozen=True)
class RunPlan:
    """Everything a training needs, checked: the request with every default filled, the
    resolved config and hyperparameters, the env, the trainer and the device mesh."""

    request: TrainRequest  # algo, env, preset, seed, num_timesteps, out, ... all set
    env_updates: Dict[str, Any]
    backend: str  # resolved: native or mjx
    config: Any
    hp: Any
    num_iterations: int  # total, counting those done before a resume
    checkpoint_every: int
    env: Any
    trainer: Any
    mesh: Any
    resume: Optional[ResumePoint] = None
    notes: List[str] = dataclasses.field(default_factory=list)

    @property
    def start_iteration(self) -> int:
        return self.resume.iteration if self.resume else 0

    @property
    def per_iteration(self) -> int:
        return self.config.env_steps_per_iteration

    @property
    def out(self) -> Optional[str]:
        return self.request.out

    @property
    def checkpoint_dir(self) -> Optional[str]:
        from rl_jax.checkpoint import CHECKPOINT_DIR

        return os.path.join(self.out, CHECKPOINT_DIR) if self.out else None

    def run_info(self) -> Dict[str, Any]:
        """What ``config.json`` and every checkpoint's metadata say about the run."""
        r = self.request
        return {
            "algo": r.algo, "env": r.env, "env_overrides": self.env_updates, "backend": self.backend,
            "preset": r.preset, "seed": r.seed, "num_timesteps": r.num_timesteps,
            "checkpoint_every": self.checkpoint_every, "eval_episodes": r.eval_episodes,
            "observation_size": int(self.env.observation_size), "action_size": int(self.env.action_size),
            "config": dataclasses.asdict(self.config), "hyperparams": hp_dict(self.hp),
        }


def hp_dict(hp) -> Dict[str, Any]:
    return {k: (None if v is None else float(v)) for k, v in dataclasses.asdict(hp).items()}


def plan_run(request: TrainRequest) -> RunPlan:
    """Checks ``request`` and resolves it into a :class:`RunPlan`; raises :class:`UserError`.

    Nothing is compiled or allocated on a device here (the replay buffer's size is checked
    against free memory before it exists). When resuming, the algorithm, task, preset, seed and
    static config come from the checkpoint; any of them given as well must match it.
    Hyperparameters (traced floats) may change; the change is reported in ``notes``.
    """
    _check_request_numbers(request)
    resume = read_resume_point(request.resume) if request.resume is not None else None
    if resume is not None:
        request = _fill_from_checkpoint(request, resume)
    request, chosen = _fill_defaults(request)
    config, hp, env_updates, notes = _resolve_config(request, resume)
    notes = chosen + notes
    config, num_iterations = fit_length(request.algo, config, hp, request.num_timesteps)
    if resume is not None and num_iterations <= resume.iteration:
        per = config.env_steps_per_iteration
        raise UserError(
            f"--resume {request.resume}: the checkpoint is at iteration {resume.iteration} "
            f"({resume.iteration * per:,} env steps) and --num-timesteps {request.num_timesteps:,} asks for "
            f"{num_iterations} iterations in all: nothing left to run; give a larger --num-timesteps")
    checkpoint_every = request.checkpoint_every or max(1, math.ceil(num_iterations / 10))
    check_output_folder(request, resume)
    env, trainer, mesh = _build(request, config, env_updates, resume)
    notes += [f"note: {line}" for line in (resume.skipped if resume else [])]
    return RunPlan(request=request, env_updates=env_updates, backend=env_backend(env), config=config, hp=hp,
                   num_iterations=num_iterations, checkpoint_every=checkpoint_every, env=env, trainer=trainer,
                   mesh=mesh, resume=resume, notes=notes)


def _check_request_numbers(r: TrainRequest) -> None:
    check_int("--keep-checkpoints", r.keep_checkpoints, 1)
    for flag, value, low, high in (("--checkpoint-every", r.checkpoint_every, 1, None),
                                   ("--eval-episodes", r.eval_episodes, 1, None),
                                   ("--seed", r.seed, 0, 2**32), ("--num-timesteps", r.num_timesteps, 1, None)):
        if value is not None:
            check_int(flag, value, low, high)
    if not isinstance(r.overrides, Mapping):
        raise UserError(f"overrides must be a mapping of --set keys to values, got {type(r.overrides).__name__}")


def read_resume_point(path: str) -> ResumePoint:
    """The newest checkpoint under ``path`` that reads whole (metadata and train state).

    A damaged checkpoint (a file cut short or overwritten) is skipped with one line saying
    which and why, so a run resumes from the newest intact one instead of failing.
    """
    from rl_jax import checkpoint

    ckpt_dir = checkpoint.find_checkpoint_dir(path)
    if ckpt_dir is None:
        raise UserError(f"--resume {path}: no checkpoint there (expected {os.path.join(path, checkpoint.CHECKPOINT_DIR)}"
                        "/<iteration>/, as rl-jax train --out writes)")
    skipped, damaged = [], []
    checkpoint.quiet_aborted_reads()  # before reading: a failed read's late results can come at once
    with checkpoint.RunCheckpoints(ckpt_dir, read_only=True) as ckpts:
        for step in reversed(ckpts.steps()):
            try:
                meta = ckpts.meta(step)
                flat = ckpts.read_state(step)
            except Exception as e:  # orbax and tensorstore raise many types for a damaged file
                skipped.append(f"checkpoint {os.path.join(ckpt_dir, str(step))} is damaged and was skipped "
                               f"({checkpoint.short_error(e)})")
                damaged.append(step)
                continue
            if meta.get("format_version") != checkpoint.FORMAT_VERSION:
                raise UserError(f"--resume {path}: checkpoint format {meta.get('format_version')!r} is not "
                                f"{checkpoint.FORMAT_VERSION}, the one this version of rl_jax reads")
            return ResumePoint(ckpt_dir, step, meta, flat, skipped, damaged)
    detail = "; ".join(skipped) if skipped else "none holds a finished write"
    raise UserError(f"--resume {path}: no intact checkpoint in {ckpt_dir}: {detail}")


def _fill_from_checkpoint(r: TrainRequest, resume: ResumePoint) -> TrainRequest:
    meta = resume.meta
    for flag, given, saved in (("--algo", r.algo, meta["algo"]), ("--env", r.env, meta["env"]),
                               ("--preset", r.preset, meta["preset"]), ("--seed", r.seed, meta["seed"])):
        if given is not None and given != saved:
            raise UserError(
                f"--resume {r.resume}: the checkpoint is of a {meta['algo']} run on {meta['env']!r} "
                f"(preset {meta['preset']}, seed {meta['seed']}); {flag} {given} does not match it")
    keep = lambda given, saved: saved if given is None else given  # noqa: E731
    return dataclasses.replace(
        r, algo=meta["algo"], env=meta["env"], preset=meta["preset"], seed=meta["seed"],
        num_timesteps=keep(r.num_timesteps, meta["num_timesteps"]),
        checkpoint_every=keep(r.checkpoint_every, meta["checkpoint_every"]),
        eval_episodes=keep(r.eval_episodes, meta["eval_episodes"]),
        out=keep(r.out, os.path.dirname(resume.checkpoint_dir)))


def _fill_defaults(r: TrainRequest):
    """``(request, notes)``: the defaults filled in, and a line on the preset a new run takes."""
    import jax

    from rl_jax import presets

    filled = {k: v for k, v in DEFAULTS.items() if getattr(r, k) is None}
    r = dataclasses.replace(r, **filled)
    if r.algo not in ("ppo", "sac"):
        raise UserError(f"unknown --algo {r.algo!r}; allowed: ['ppo', 'sac']")
    if r.resume is not None:  # the checkpoint's preset and length
        return r, []
    chose = r.preset is None
    if chose:
        platform = jax.default_backend()
        r = dataclasses.replace(r, preset=presets.default_name(r.algo, r.env, platform))
    if r.num_timesteps is None:
        r = dataclasses.replace(r, num_timesteps=presets.budget(r.algo, r.preset, r.env))
    if r.preset not in presets.PRESETS[r.algo]:
        return r, []  # refused, with the allowed names, where the config is resolved
    how = (f"{r.env}'s default on {'a CPU' if presets.machine_kind(platform) == 'cpu' else 'an accelerator'}"
           if chose else "as asked")
    return r, [f"preset {r.preset} ({how}): {presets.describe(r.algo, r.preset, r.env)}"]


def _resolve_config(r: TrainRequest, resume: Optional[ResumePoint]):
    """``(config, hp, env_updates, notes)`` from the preset, or from the checkpoint, with the overrides."""
    from rl_jax import export, ppo, presets, sac

    overrides = dict(r.overrides)
    if resume is None:
        try:
            config, hp = presets.get(r.algo, r.preset, r.env)
        except ValueError as e:
            raise UserError(str(e)) from None
        return (*apply_overrides(config, hp, overrides), [])
    meta = resume.meta
    saved_config = export.config_from_dict(r.algo, meta["config"])
    hp_cls = ppo.PPOHyperparams if r.algo == "ppo" else sac.SACHyperparams
    saved_hp = hp_cls(**meta["hyperparams"])
    config, hp, env_updates = apply_overrides(saved_config, saved_hp, overrides)
    for f in dataclasses.fields(config):
        old, new = getattr(saved_config, f.name), getattr(config, f.name)
        if old != new and f.name not in RESUME_MAY_CHANGE:
            raise UserError(
                f"--resume {r.resume}: --set {f.name}={new!r} would change the checkpoint's {f.name}={old!r}; "
                f"a resumed run keeps its static config (shapes, networks, schedule); only "
                f"{', '.join(RESUME_MAY_CHANGE)} and hyperparameters may change ({', '.join(sorted(hp_dict(saved_hp)))})")
    merged = dict(meta["env_overrides"], **env_updates)
    if merged != meta["env_overrides"]:
        raise UserError(f"--resume {r.resume}: env options {env_updates} differ from the checkpoint's "
                        f"{meta['env_overrides']}; a resumed run keeps its task")
    defaults = hp_dict(hp_cls())  # for a field newer than the checkpoint
    notes = [f"note: {k} changes from {meta['hyperparams'].get(k, defaults[k])} to {v} at iteration "
             f"{resume.iteration}; the run no longer replays an uninterrupted one"
             for k, v in hp_dict(hp).items() if v != meta["hyperparams"].get(k, defaults[k])]
    return config, hp, merged, notes


def check_output_folder(r: TrainRequest, resume: Optional[ResumePoint]) -> None:
    """``out`` must be a folder this process can write (or create), and a new run must not
    land on another run's checkpoints unless ``overwrite`` says so."""
    from rl_jax import checkpoint

    if r.out is None:
        return
    if os.path.exists(r.out) and not os.path.isdir(r.out):
        raise UserError(f"--out {r.out} is a file, not a folder; give a folder for the run's outputs")
    if resume is None:
        existing = checkpoint.find_checkpoint_dir(r.out)
        if existing is not None and not r.overwrite:
            raise UserError(f"--out {r.out} already holds the checkpoints of a run ({existing}); continue it with "
                            f"--resume {r.out}, or pass --overwrite to start over")
    for folder in (r.out, resume.checkpoint_dir if resume else None):
        if folder is not None and not _writable(folder):
            raise UserError(f"--out {r.out}: cannot write in {_existing_parent(folder)} (read-only or no permission); "
                            "give a folder you can write to")


def _existing_parent(path: str) -> str:
    path = os.path.abspath(path)
    while not os.path.exists(path):
        path = os.path.dirname(path)
    return path


def _writable(folder: str) -> bool:
    """Whether a file can be created in ``folder`` (or in its nearest existing parent, which
    the run would create it in). Tried for real: permission bits say nothing to root or on a
    read-only mount."""
    parent = _existing_parent(folder)
    if not os.path.isdir(parent):
        return False
    try:
        with tempfile.TemporaryFile(dir=parent):
            return True
    except OSError:
        return False


def _build(r: TrainRequest, config, env_updates: Dict[str, Any], resume: Optional[ResumePoint]):
    """``(env, trainer, mesh)``; the backend of a resumed run is its checkpoint's."""
    from rl_jax import distributed, ppo, presets, sac

    backend = r.backend
    try:
        if resume is None:
            backend = presets.physics(r.algo, r.preset, r.env, backend)
        else:
            saved = resume.meta.get("backend", "mjx")
            # what the backend asked for would step, by the rule a new run follows (brax's and
            # Playground's envs record their own name)
            asked = None if backend is None else presets.physics(r.algo, r.preset, r.env, backend)
            if asked is not None and asked != saved:
                raise UserError(
                    f"--resume {r.resume}: the checkpoint was trained on the {saved} physics backend; "
                    f"--backend {backend} would be {asked} (its env state differs); "
                    f"give --backend {saved} or leave it out")
            backend = saved
        env = make_env(r.env, env_updates, backend)
        trainer = {"ppo": ppo, "sac": sac}[r.algo].make_trainer(env, config)
        mesh = distributed.make_mesh(r.devices)  # the env batch is split over these devices
        distributed.check_config(config, mesh, trainer)
    except UserError:
        raise
    except ValueError as e:
        raise UserError(str(e)) from None
    if resume is not None:
        meta = resume.meta
        if (meta["observation_size"], meta["action_size"]) != (env.observation_size, env.action_size):
            raise UserError(
                f"--resume {r.resume}: the checkpoint's task had observation/action sizes "
                f"{meta['observation_size']}/{meta['action_size']}; {r.env!r} now has "
                f"{env.observation_size}/{env.action_size}")
    return env, trainer, mesh
