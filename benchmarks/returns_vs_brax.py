"""Evaluation return of rl_jax against brax's own trainer at equal env steps, over seeds.

For each seed, both trainers train brax's env on MJX with brax's configuration for the task
(``ppo_vs_brax.py``'s ``CONFIGS``; ``sac_vs_brax.py``'s ``CONFIGS``, brax's published SAC
configurations for hopper and walker2d and Playground's elsewhere) for the same number of env
steps. Both final policies are then evaluated by the same code: our
:func:`rl_jax.evaluation.evaluate` on ``brax:<env>``, with deterministic actions (brax's
``deterministic=True`` policy, our ``mode``), the same episodes from the same start states, and
at most ``episode_length`` steps. Reported per trainer: each seed's mean return, and the mean,
standard deviation, minimum and maximum across seeds; with each run of ours, a curve of every
per-iteration metric, and with each PPO run of brax's, the losses it reports at its logging
default.

    python benchmarks/returns_vs_brax.py --algo ppo --env inverted_pendulum --seeds 3
    python benchmarks/returns_vs_brax.py --algo sac --env inverted_pendulum --seeds 3 --timesteps 59392
    python benchmarks/returns_vs_brax.py --algo ppo --env ant --seeds 3 --timesteps 10000000   # a GPU

Results are written to ``--out`` after every run, so a run cut short keeps what it finished; a
later call with the same ``--out`` and comparison trains only the seeds it lacks (an ``--out`` that
holds another comparison is refused, not overwritten). With
``--vmap-seeds K`` our trainer trains K seeds at a time in one vmapped program (brax's trainer
has no such mode and runs its seeds one by one).

With ``--ours-preset parallel``, ours trains with its own preset as tuned for the task instead of
brax's configuration: each trainer at its own tuned settings, at equal env steps on brax's env
(for SAC, ours then steps brax's env on MJX, not the native physics its entries name).
``--brax-from FILE`` takes brax's runs from a file of the same brax comparison, so such a
comparison trains only ours:

    python benchmarks/returns_vs_brax.py --env halfcheetah --seeds 5 --timesteps 19988480 --trainers rl_jax \
        --ours-preset parallel --vmap-seeds 5 --brax-from benchmarks/results/gpu/returns_ppo_vs_brax_halfcheetah_h200.json

brax's SAC at its hopper configuration against ours at our hopper preset, at the env steps our
entry trains (brax's own runs are 6,553,600; on an H100 one brax seed takes 240-320 s at this
budget, five of ours vmapped 230 s). Each trainer can have calls of its own (``--trainers``),
the flags naming ours still given, since they name the comparison the file holds:

    python benchmarks/returns_vs_brax.py --algo sac --env hopper --seeds 5 --timesteps 999936 --ours-preset parallel \
        --trainers rl_jax --vmap-seeds 5 --out hopper.json
    python benchmarks/returns_vs_brax.py --algo sac --env hopper --seeds 5 --timesteps 999936 --ours-preset parallel \
        --trainers brax --out hopper.json

``--ours-set KEY=VALUE`` (repeatable, PPO) changes one field of our configuration, brax's mapped
onto ours or the preset, for an ablation of the mapping; the change is part of the comparison,
and of the default ``--out`` name:

    python benchmarks/returns_vs_brax.py --env humanoid --seeds 5 --timesteps 11796480 --trainers rl_jax \
        --ours-set kernel_init=orthogonal --vmap-seeds 3 --brax-from benchmarks/results/gpu/returns_ppo_vs_brax_humanoid_h100.json
"""

from __future__ import annotations

import argparse
import dataclasses
import functools
import json
import math
import os
import re
import statistics
import sys
import time
from typing import Any, Dict, NamedTuple, Optional, Tuple

import jax
import jax.numpy as jnp
import numpy as np

import brax_compat  # noqa: F401  (must precede brax.training)
from brax import envs as brax_envs
from brax.training.agents.ppo import networks as brax_ppo_networks
from brax.training.agents.ppo import train as brax_ppo
from brax.training.agents.sac import networks as brax_sac_networks
from brax.training.agents.sac import train as brax_sac

import envs
import ppo_vs_brax
import returns
import sac_vs_brax
from rl_jax import evaluation, ppo, presets, sac
from rl_jax.config import UserError, apply_overrides, fit_length, parse_set
from rl_jax.utils import as_float_arrays


def train_brax(algo, env_name, c, timesteps, seed):
    """brax's trainer; returns ``(apply(params, obs) -> action, params, wall seconds, curve)``.

    PPO trains in ``_brax_epochs`` epochs, and the curve holds what brax reports after each at
    its logging default: its losses (the entropy term among them), KL, policy scale and speed.
    Episode returns are not among them: brax logs those only with ``log_training_metrics``, a
    host callback inside its loop."""
    env = brax_envs.get_environment(env_name, backend="mjx")
    t = time.perf_counter()
    curve = {}
    if algo == "ppo":
        factory = functools.partial(brax_ppo_networks.make_ppo_networks,
                                    policy_hidden_layer_sizes=ppo_vs_brax.POLICY_HIDDEN,
                                    value_hidden_layer_sizes=ppo_vs_brax.VALUE_HIDDEN)
        reports = []
        make_policy, params, _ = brax_ppo.train(environment=env, num_timesteps=timesteps,
                                                num_evals=_brax_epochs(c, timesteps) + 1, run_evals=False,
                                                network_factory=factory, seed=seed,
                                                progress_fn=lambda step, m: reports.append((step, m)), **c)
        curve = _brax_curve(reports)
    else:
        factory = functools.partial(brax_sac_networks.make_sac_networks, hidden_layer_sizes=sac_vs_brax.HIDDEN)
        make_policy, params, _ = brax_sac.train(environment=env, num_timesteps=timesteps, num_evals=1,
                                                network_factory=factory, max_replay_size=timesteps, seed=seed,
                                                num_eval_envs=1, **c)
    def apply(params, obs):
        return make_policy(params, deterministic=True)(obs, jax.random.key(0))[0]
    return apply, params, time.perf_counter() - t, curve


def _brax_ppo_step(c):
    """Env steps of one brax PPO training step (and of one iteration of ours) under ``c``."""
    return c["batch_size"] * c["num_minibatches"] * c["unroll_length"]


def _brax_epochs(c, timesteps):
    """brax's PPO epochs for a run: as many as ``_chunks`` splits our run into. Their number
    divides the training steps, as it must: brax rounds each epoch's steps up. brax draws its
    random keys per epoch, so a seed's run depends on it (each run records it)."""
    return len(_chunks(timesteps // _brax_ppo_step(c)))


def _brax_curve(reports):
    """brax's progress reports ``[(env steps, {"training/<name>": scalar})]`` as a curve:
    ``env_steps`` and each name's values, in order."""
    names = sorted({k for _, m in reports for k, v in m.items() if np.ndim(v) == 0})
    curve = {"env_steps": [int(step) for step, _ in reports]}
    for k in names:
        # a diverged run's NaN as None: the file is strict JSON
        curve[k.split("/")[-1]] = [float(m[k]) if k in m and np.isfinite(m[k]) else None for _, m in reports]
    return curve


class Ours(NamedTuple):
    """Where our side departs from brax's configuration mapped onto ours; all of it is part of
    the comparison (:func:`_ours`)."""

    target_entropy: Optional[float] = None  # SAC: per action dimension (ours -1, brax's -0.5)
    warmup_actions: Optional[str] = None  # SAC: what acts in the warm-up (ours uniform)
    preset: Optional[Tuple[str, str]] = None  # (name, task): our preset as tuned for the task instead
    changes: Optional[Dict[str, Any]] = None  # PPO: --ours-set, on top


# this comparison's own training code, beside returns.TRAINING_CODE, for the commit a run records
OWN_CODE = tuple(f"benchmarks/{m}.py" for m in ("returns_vs_brax", "brax_compat", "ppo_vs_brax", "sac_vs_brax"))


def train_ours(algo, env, c, timesteps, seeds, ours: Ours = Ours()):
    """rl_jax's trainer on ``env``, the ``seeds`` vmapped in one program; returns ``(apply(state,
    obs) -> action, [each seed's state], wall seconds, env steps, [each seed's training curve])``:
    a curve holds each per-iteration scalar metric (the training episodes' return, the losses,
    KL, ...) at up to 100 points, to tell a run that never learned from one that learned and fell.
    With a preset: that preset as tuned for the task, for the whole iterations ``timesteps``
    holds."""
    t = time.perf_counter()
    if algo == "ppo" or ours.preset:
        config, hp = _ppo_config(c, ours.preset, ours.changes) if algo == "ppo" else presets.get("sac", *ours.preset)
        config, iterations = fit_length(algo, config, hp, timesteps)  # as a training: a schedule gets the run's length
        trainer = (ppo if algo == "ppo" else sac).make_trainer(env, config)
        steps = iterations * config.env_steps_per_iteration
        runs = [iterations]
    else:
        config, hp = sac_vs_brax.ours_config(c, timesteps)
        if ours.target_entropy is not None:
            hp = hp.replace(target_entropy=ours.target_entropy * env.action_size)
        if ours.warmup_actions is not None:
            config = dataclasses.replace(config, warmup_actions=ours.warmup_actions)
        trainer = sac.make_trainer(env, config)
        prefill, iterations = sac_vs_brax.iterations_for(c, timesteps)
        steps = (prefill + iterations) * config.num_envs
        runs = [prefill, iterations]
    hp = as_float_arrays(hp)
    # each seed initialised on its own and stacked (jit(vmap(init)) of the PPO trainer did not
    # finish compiling on the CPU runtime, rl_jax/sweep/program.py)
    init = jax.jit(trainer.init)
    state = jax.tree.map(lambda *x: jnp.stack(x), *[init(jax.random.key(s), hp) for s in seeds])
    run = jax.jit(lambda state, hp, n: jax.vmap(lambda s: trainer.run(s, hp, n))(state), static_argnums=2,
                  donate_argnums=0)
    curves = [{} for _ in seeds]
    for n in runs:
        for chunk in _chunks(n):
            state, metrics = run(state, hp, chunk)
            for k, v in metrics.items():
                v = np.asarray(v)
                if v.ndim == 2 and np.issubdtype(v.dtype, np.number):
                    for curve, row in zip(curves, v):
                        curve.setdefault(k, []).extend(row.tolist())
            _progress(seeds, curves, time.perf_counter() - t)
    jax.block_until_ready(state)
    states = [jax.tree.map(lambda x: x[i], state) for i in range(len(seeds))]
    return trainer.mode, states, time.perf_counter() - t, steps, [_thinned(c) for c in curves]


def _ppo_config(c, preset, changes):
    """Our PPO configuration: the preset for the task, or brax's configuration mapped onto ours,
    then ``changes`` (a :class:`~rl_jax.config.UserError` naming a field that is none), before
    ``fit_length`` checks it and fits it to a run's length as a training does."""
    config, hp = presets.get("ppo", *preset) if preset else ppo_vs_brax.ours_config(c)
    config, hp, env_updates = apply_overrides(config, hp, changes or {})
    if env_updates:  # brax's env is brax's: only the trainers' settings may change
        raise UserError(f"env fields cannot change here, got {sorted(env_updates)}")
    return config, hp


def _changed(config, hp, changes):
    """The ``--ours-set`` fields as the run trains them (coerced, then spelled), so that 10 and
    10.0, or 1e-8 and 0.00000001, are one comparison; None without any."""
    if not changes:
        return None
    return {k: returns._spelled(str(getattr(config if hasattr(config, k) else hp, k))) for k in sorted(changes)}


def _groups(seeds, k):
    """The seeds still lacking, ``k`` to a program: grouped among themselves, so that a call
    going on from a file that holds some seeds trains the rest together."""
    return [seeds[i:i + k] for i in range(0, len(seeds), k)]


def _chunks(n, parts=10):
    """``n`` iterations as calls of one length (one compiled program), about ``parts`` of them, so a
    long run shows its progress and a run cut short has printed where it got to: the largest
    divisor of ``n`` up to ``n / parts``, or one call where that would take over ``10 * parts``."""
    d = max(k for k in range(1, n // parts + 1) if n % k == 0) if n >= parts else n
    return [d] * (n // d) if n // d <= 10 * parts else [n]


def _progress(seeds, curves, seconds):
    """One line of the runs' training so far: their env steps and, per seed, the mean return of
    the episodes that ended in its latest iteration with any (a mean over more iterations would,
    on halfcheetah's 1000-step episodes, reach back many iterations)."""
    rets = []
    for curve in curves:
        ended = np.asarray(curve.get("episodes", []), np.float64) > 0
        r = np.asarray(curve.get("episode_return", []), np.float64)
        r = r[ended] if len(r) == len(ended) else r
        rets.append(f"{r[-1]:.1f}" if len(r) else "no episode ended yet")
    steps = curves[0].get("env_steps", [0])[-1]
    names = f"seed {seeds[0]}" if len(seeds) == 1 else f"seeds {', '.join(map(str, seeds))}"
    print(f"  rl_jax {names}: {steps:,.0f} env steps, training return {', '.join(rets)} ({seconds:.0f} s)",
          flush=True)


def _thinned(curve, points=100):
    """Each series in up to ``points`` bins of iterations: the bin's mean (``env_steps``: its
    last). The training episodes' return and length count only iterations where an episode
    ended (one where none did reports 0, which is no return), binned as ``returns.thin`` bins a
    learning curve."""
    ended = np.asarray(curve.get("episodes", []), np.float64) > 0
    out = {}
    for k, v in curve.items():
        v = np.asarray(v, np.float64)
        if k in ("episode_return", "episode_length") and len(ended) == len(v):
            out[k] = returns.thin(np.arange(len(v)), np.where(ended, v, np.nan), points)[1]
            continue
        bins = np.array_split(np.arange(len(v)), min(points, len(v)))
        ys = [float(v[i[-1]] if k == "env_steps" else v[i].mean()) for i in bins]
        out[k] = [round(y, 6) if np.isfinite(y) else None for y in ys]  # None: a NaN is no JSON
    return out


def _identity(algo, env, c, timesteps, episodes):
    """What makes brax's runs of two files the same comparison."""
    return dict(algo=algo, env=env, config=c, timesteps_per_run=timesteps, episodes_per_evaluation=episodes)


def _ours(algo, ours: Ours, changed=None):
    """What, beside :func:`_identity`, makes our runs of two files the same: with a preset, each
    of its fields too, so that a preset tuned again is another comparison; and the ``--ours-set``
    changes as the run trains them (:func:`_changed`; None without any, as in a file from before them)."""
    fields = returns.preset_fields(algo, *ours.preset) if ours.preset else None
    return dict(ours_target_entropy_per_dim=ours.target_entropy, ours_warmup_actions=ours.warmup_actions,
                ours_preset=ours.preset[0] if ours.preset else None, ours_config=fields, ours_changes=changed)


def _load(path):
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, ValueError):
        return None


def _kept(out, identity, ours):
    """The runs an earlier call wrote to ``out`` for the same comparison, and the fields in
    which the file's comparison differs where it is another (then no runs: the caller must not
    overwrite it). Each run names its machine, since seeds of one file may come from different calls."""
    old = _load(out)
    if old is None:
        return {"brax": [], "rl_jax": []}, []
    # (a file from before ours_preset and ours_config existed trained ours at brax's configuration)
    def same(k, v):  # a preset's fields as a run resolves them: one added since at its default is none
        return returns.resolved(old.get(k), {}) == returns.resolved(v, {}) if k == "ours_config" else old.get(k) == v

    differ = [k for k, v in {**identity, **ours}.items() if not same(k, v)]
    if differ:
        return None, differ
    runs = old.get("runs", {})
    return {t: list(runs.get(t, [])) for t in ("brax", "rl_jax")}, []


def _brax_runs_from(path, identity):
    """brax's runs from another file of the same brax comparison (its runs of ours may differ:
    another preset, an ablation); an error message instead where the file is not one."""
    old = _load(path)
    if old is None:
        return None, f"--brax-from: {path!r} is not a readable returns_vs_brax JSON file"
    differ = [k for k, v in identity.items() if old.get(k) != v]
    if differ:
        return None, (f"--brax-from: {path} compares another run of brax's trainer: its {', '.join(differ)} "
                      f"differ ({'; '.join(f'{k}={old.get(k)!r}' for k in differ)})")
    # each run names the file it came from, and (a run from before runs named it) the file's machine
    return [dict(r, machine=r.get("machine") or old.get("machine"), from_file=r.get("from_file") or path)
            for r in old.get("runs", {}).get("brax", [])], None


def _shown(ret):
    return "diverged (a non-finite return)" if ret is None else f"{ret:8.1f}"


def _across(st):
    text = "no finite return" if st["mean"] is None else f"{st['mean']:.1f} ± {st['std']:.1f}"
    return text + (f", {st['diverged']} diverged" if st.get("diverged") else "")


def _write(out, summary):
    """Through a temporary file, so that a kill in mid-write leaves the seeds kept before."""
    tmp = f"{out}.tmp"
    with open(tmp, "w") as f:
        json.dump(summary, f, indent=2, allow_nan=False)
    os.replace(tmp, out)


def _parser():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algo", choices=("ppo", "sac"), default="ppo")
    p.add_argument("--env", default="inverted_pendulum")
    p.add_argument("--config", default=None,
                   help="brax's configuration: PPO one of ppo_vs_brax.CONFIGS, SAC one of sac_vs_brax.CONFIGS "
                        "(default: --env's; SAC on a task brax publishes none for: Playground's, 'playground')")
    p.add_argument("--seeds", type=int, default=3)
    p.add_argument("--timesteps", type=int, default=None,
                   help="env steps per run (default: PPO 1,966,080 = 12 brax training steps; SAC 59,392)")
    p.add_argument("--episodes", type=int, default=16)
    p.add_argument("--vmap-seeds", type=int, default=1,
                   help="our trainer's seeds trained together, vmapped in one program (a run's wall_s is "
                        "then its group's); brax's run one by one")
    p.add_argument("--compile-cache", default=None,
                   help="a folder for JAX's persistent compilation cache: later seeds (of both trainers) load "
                        "their programs instead of compiling them again")
    p.add_argument("--ours-target-entropy", type=float, default=None,
                   help="SAC: our target entropy per action dimension (default: ours, -1; brax's is -0.5)")
    p.add_argument("--ours-warmup-actions", choices=sac.WARMUP_ACTIONS, default=None,
                   help="SAC: what acts in our warm-up (default: ours, uniform; brax's prefill samples its "
                        "initial policy, as 'policy' does)")
    p.add_argument("--ours-preset", choices=sorted(presets.PPO_PRESETS), default=None,
                   help="train ours with this preset as tuned for --env (its own configuration at the same "
                        "env steps) instead of brax's configuration mapped onto ours")
    p.add_argument("--ours-set", action="append", default=[], metavar="KEY=VALUE",
                   help="PPO: a field of our configuration or hyperparameters changed from brax's mapped configuration "
                        "(or --ours-preset's), e.g. adam_eps=1e-8: an ablation (repeatable)")
    p.add_argument("--brax-from", default=None,
                   help="a returns_vs_brax JSON file of the same brax comparison (task, configuration, env "
                        "steps, episodes) whose brax runs this one takes instead of training them again")
    p.add_argument("--trainers", default="brax,rl_jax",
                   help="which to train, comma-separated: brax, rl_jax (one alone: an ablation of the other's "
                        "runs kept elsewhere)")
    p.add_argument("--max-seconds", type=float, default=None,
                   help="start no run that the longest of its kind timed so far says would end past this many "
                        "seconds from the start (a GPU call's end); a kind never timed is started")
    p.add_argument("--out", default=None)
    return p


class Comparison(NamedTuple):
    """One comparison as asked for, checked: what makes its runs of two files the same, where
    it is written, and brax's runs it takes from another file."""

    algo: str
    env: str
    c: Dict[str, Any]  # brax's configuration
    timesteps: int
    trainers: Tuple[str, ...]
    ours: Ours
    identity: Dict[str, Any]  # :func:`_identity`
    ours_identity: Dict[str, Any]  # :func:`_ours`
    out: str
    borrowed: Tuple[dict, ...]


def _brax_side(p, args):
    """brax's configuration and the run's env steps, refused (``p.error``) where brax's trainer
    would train other steps than ours or refuse them itself."""
    if args.algo == "sac":
        if args.config is not None and args.config not in sac_vs_brax.CONFIGS:
            p.error(f"--config: no brax SAC configuration {args.config!r}; allowed: {sorted(sac_vs_brax.CONFIGS)}")
        c = dict(sac_vs_brax.CONFIGS.get(args.config or args.env, sac_vs_brax.CONFIG))
        timesteps = args.timesteps or 8192 + 128 * 400
        if timesteps <= c["min_replay_size"]:  # brax's trainer would refuse it after building its env
            p.error(f"--timesteps: SAC needs more than its {c['min_replay_size']:,} prefill env steps; got {timesteps:,}")
        return c, timesteps
    name = args.config or args.env
    if name not in ppo_vs_brax.CONFIGS:
        p.error(f"--config: no brax PPO configuration {name!r}; allowed: {sorted(ppo_vs_brax.CONFIGS)}")
    c = dict(ppo_vs_brax.CONFIGS[name])
    timesteps = args.timesteps or 1_966_080
    per = _brax_ppo_step(c)
    if timesteps % per:  # ours would train the steps rounded down and brax rounded up
        lo, hi = timesteps // per * per, -(-timesteps // per) * per
        p.error(f"--timesteps: PPO trains in whole training steps of {per:,} env steps with this configuration; "
                f"{timesteps:,} is not a multiple of it (the nearest: {', '.join(f'{x:,}' for x in (lo, hi) if x)})")
    return c, timesteps


def _ours_side(p, args, c, timesteps, trainers):
    """Our side's departures and, for PPO, its changes as it trains them (:func:`_changed`),
    refused where one does not apply or would break the equal env steps."""
    sac_only = {"--ours-target-entropy": args.ours_target_entropy, "--ours-warmup-actions": args.ours_warmup_actions}
    ppo_only = {"--ours-set": args.ours_set}
    for flag, only in [*((f, "sac") for f, v in sac_only.items() if v is not None),
                       *((f, "ppo") for f, v in ppo_only.items() if v)]:
        if args.algo != only:
            p.error(f"{flag}: only for --algo {only}")
    preset = (args.ours_preset, args.env) if args.ours_preset else None
    if args.algo != "ppo":
        return _sac_ours(p, args, preset, timesteps), None
    try:
        changes = parse_set(args.ours_set)
        config, hp = _ppo_config(c, preset, changes)
        config, _ = fit_length("ppo", config, hp, timesteps)
    except (UserError, ValueError) as e:  # (parse_set's and apply_overrides' words name --set)
        p.error(f"--ours-set: {str(e).replace('--set ', '')}")
    if preset or changes:
        what = " and ".join(([f"--ours-preset {args.ours_preset} on {args.env}"] if preset else [])
                            + ([f"--ours-set {' '.join(args.ours_set)}"] if changes else []))
        _check_divides(p, what, config, timesteps)
    return Ours(preset=preset, changes=changes), _changed(config, hp, changes)


def _check_divides(p, what, config, timesteps):
    """Refuses a configuration of ours whose iterations would train fewer env steps than brax's."""
    if timesteps % config.env_steps_per_iteration:
        p.error(f"{what}: ours trains {config.env_steps_per_iteration:,} env steps an iteration, "
                f"which does not divide --timesteps {timesteps:,}")


def _sac_ours(p, args, preset, timesteps) -> Ours:
    """SAC's side: a preset as tuned for the task, or brax's configuration mapped with our
    target entropy and warm-up unless the flags take brax's."""
    if not preset:
        return Ours(args.ours_target_entropy, args.ours_warmup_actions)
    if args.ours_target_entropy is not None or args.ours_warmup_actions is not None:
        p.error("--ours-target-entropy and --ours-warmup-actions change brax's configuration mapped onto ours; "
                "--ours-preset trains ours at its own")
    _check_divides(p, f"--ours-preset {args.ours_preset} on {args.env}", presets.get("sac", *preset)[0], timesteps)
    return Ours(preset=preset)


def _checked(p, args) -> Comparison:
    """The command line as a :class:`Comparison`, or ``p.error`` before anything trains."""
    trainers = tuple(t.strip() for t in args.trainers.split(",") if t.strip())
    if not trainers or any(t not in ("brax", "rl_jax") for t in trainers):
        p.error(f"--trainers: a comma-separated choice of brax, rl_jax; got {args.trainers!r}")
    if args.timesteps is not None and args.timesteps < 1:
        p.error(f"--timesteps must be positive; got {args.timesteps}")
    c, timesteps = _brax_side(p, args)
    if args.seeds < 1 or args.episodes < 1 or args.vmap_seeds < 1:
        p.error("--seeds, --episodes and --vmap-seeds must be positive")
    ours, changed = _ours_side(p, args, c, timesteps, trainers)
    identity = _identity(args.algo, args.env, c, timesteps, args.episodes)
    borrowed = []
    if args.brax_from:
        borrowed, problem = _brax_runs_from(args.brax_from, identity)
        if problem:
            p.error(problem)
    named = f"_{args.ours_preset}" if args.ours_preset else ""
    named += "".join(f"_{k}-{re.sub(r'[^A-Za-z0-9.+-]+', '', v)}" for k, v in (changed or {}).items())
    out = args.out or brax_compat.default_out(f"returns_{args.algo}{named}_vs_brax", args.env, "brax")
    return Comparison(args.algo, args.env, c, timesteps, trainers, ours, identity, _ours(args.algo, ours, changed), out,
                      tuple(borrowed))


def _scorer(env, c, episodes):
    """``score(apply, params)``: the policy's mean return (None where it is not finite) and the
    seconds its evaluation took, compiling included."""
    def score(apply, params):
        t = time.perf_counter()
        # the parameters are an argument, not constants of the program, so that with
        # --compile-cache a later seed's evaluation loads the program the first one compiled
        fn = jax.jit(lambda params, k: evaluation.evaluate(env, functools.partial(apply, params), k, episodes,
                                                           c["episode_length"]))
        res = fn(params, jax.random.key(12345))  # the same start states for every policy
        ret = float(np.mean(np.asarray(res["return"])))
        return (ret if math.isfinite(ret) else None), time.perf_counter() - t
    return score


def _summary(cmp: Comparison, results):
    """The file's contents: the comparison, every run and the statistics across seeds."""
    stats = {}
    for k, rows in results.items():
        # a seed whose parameters went non-finite is kept as diverged (its return None), counted
        # beside the statistics of the others rather than hidden or let to make them NaN
        r = [x["eval_return"] for x in rows if x["eval_return"] is not None]
        stats[k] = {"mean": statistics.mean(r) if r else None, "std": statistics.pstdev(r) if r else None,
                    "min": min(r) if r else None, "max": max(r) if r else None,
                    "diverged": sum(x["eval_return"] is None for x in rows)}
    # the file's machine: every machine its kept and new runs trained on
    here = brax_compat.meta()
    machines = sorted({x["machine"] for rows in results.values() for x in rows if x.get("machine")})
    here["machine"] = "; ".join(machines) or here["machine"]
    borrowed_from = sorted({x["from_file"] for x in results["brax"] if x.get("from_file")})
    return {**here, **cmp.identity, **cmp.ours_identity, "brax_runs_from": "; ".join(borrowed_from) or None,
            "evaluation": "rl_jax.evaluation.evaluate on brax:<env>, deterministic actions, same start states",
            "runs": results, "across_seeds": stats}


def main():
    p = _parser()
    args = p.parse_args()
    clock = _Clock(args.max_seconds)
    cmp = _checked(p, args)
    if args.compile_cache:
        jax.config.update("jax_compilation_cache_dir", args.compile_cache)
        jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.5)
    results, differ = _kept(cmp.out, cmp.identity, cmp.ours_identity)
    if differ:  # its runs are no seeds of this comparison, and would be overwritten
        p.error(f"--out: {cmp.out} holds another comparison (its {', '.join(differ)} differ): name another --out")
    results["brax"] += [r for r in cmp.borrowed if r["seed"] not in {x["seed"] for x in results["brax"]}]
    env = envs.make(f"brax:{cmp.env}", episode_length=cmp.c["episode_length"])
    os.makedirs(os.path.dirname(os.path.abspath(cmp.out)), exist_ok=True)
    _train_lacking(cmp, args, results, env, _scorer(env, cmp.c, args.episodes), clock)
    s = _summary(cmp, results)["across_seeds"]
    done = {t: sum(r["seed"] < args.seeds for r in results[t]) for t in cmp.trainers}
    print(f"\n{cmp.algo.upper()} on {cmp.env}, {cmp.timesteps:,} env steps each: "
          + ", ".join(f"{t} {_across(s[t])} ({done[t]} of {args.seeds} seeds)" for t in cmp.trainers)
          + f" (wrote {cmp.out})")


class _Clock:
    """``--max-seconds``: a run is started only where the longest run of its kind timed on this
    machine so far (in this call or the file; of ours, at the fewest seeds to a program of at
    least this run's) would end in time, so that a call does not spend its last minutes on a run
    it cannot finish. A kind never timed is started."""

    def __init__(self, limit: Optional[float]):
        self.limit, self.start = limit, time.perf_counter()

    def fits(self, rows, trainer: str, seeds_in_program: int = 1) -> bool:
        if self.limit is None:
            return True
        here = brax_compat.machine()
        timed = [r for r in rows if r.get("wall_s") is not None and not r.get("from_file")
                 and r.get("machine") == here and r.get("seeds_in_program", 1) >= seeds_in_program]
        size = min((r.get("seeds_in_program", 1) for r in timed), default=None)
        taken = [r["wall_s"] + (r.get("eval_s") or 0.0) * size for r in timed if r.get("seeds_in_program", 1) == size]
        left = self.limit - (time.perf_counter() - self.start)
        if not taken or max(taken) <= left:
            return True
        print(f"--max-seconds: {trainer}'s next run not started ({size} seed(s) to a program took up to "
              f"{max(taken):.0f} s, {left:.0f} s are left)", flush=True)
        return False


def _train_lacking(cmp: Comparison, args, results, env, score, clock: _Clock):
    """Trains the seeds ``results`` lacks, the trainers alternating, and writes the file after
    each seed, so that a call cut short keeps those it finished."""
    code = returns.commit(OWN_CODE)  # per run: a file's seeds may come from calls at different commits

    def kept(trainer, seed):
        return any(r["seed"] == seed for r in results[trainer])

    def brax_up_to(last) -> bool:  # False where a seed was not started for want of time
        if "brax" not in cmp.trainers:
            return True
        for seed in [s for s in range(last + 1) if not kept("brax", s)]:
            if not clock.fits(results["brax"], "brax"):
                return False
            apply, params, wall, curve = train_brax(cmp.algo, cmp.env, cmp.c, cmp.timesteps, seed)
            trained = {"epochs": _brax_epochs(cmp.c, cmp.timesteps), "curve": curve} if cmp.algo == "ppo" else {}
            ret, eval_s = score(apply, params)
            results["brax"].append({"seed": seed, "eval_return": ret, "wall_s": wall, "eval_s": eval_s,
                                    "machine": brax_compat.machine(), "code": code, **trained})
            print(f"seed {seed}: brax {_shown(ret)} (evaluated in {eval_s:.0f} s)", flush=True)
            _write(cmp.out, _summary(cmp, results))
        return True

    lacking = [s for s in range(args.seeds) if "rl_jax" in cmp.trainers and not kept("rl_jax", s)]
    for group in _groups(lacking, args.vmap_seeds):
        # the trainers alternate, so that a machine's drift touches both
        if not brax_up_to(group[-1]) or not clock.fits(results["rl_jax"], "rl_jax", len(group)):
            return
        apply, states, wall, steps, curves = train_ours(cmp.algo, env, cmp.c, cmp.timesteps, group, cmp.ours)
        for seed, state, curve in zip(group, states, curves):
            ret, eval_s = score(apply, state)
            results["rl_jax"].append({"seed": seed, "eval_return": ret, "wall_s": wall, "eval_s": eval_s,
                                      "seeds_in_program": len(group), "env_steps": steps,
                                      "machine": brax_compat.machine(), "code": code, "curve": curve})
            print(f"seed {seed}: rl_jax {_shown(ret)} ({steps:,} env steps; evaluated in {eval_s:.0f} s)", flush=True)
            _write(cmp.out, _summary(cmp, results))
    brax_up_to(args.seeds - 1)


if __name__ == "__main__":
    sys.exit(main())
