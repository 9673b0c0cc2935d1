"""Evaluation returns over seeds, task by task, beside the reference figures they are held to.

Each (algorithm, task, preset) trains ``--seeds`` seeds side by side in one vmapped program
(:mod:`rl_jax.sweep`), evaluates each final policy deterministically (``--episodes`` episodes
per seed) and records IQM, mean ± std and min–max of the per-seed returns, with the SB3 rl-zoo's
published figure for the task (one seed each, Gym v3 tasks; ours are Gymnasium's v5 definitions
on brax's MJCF: see ``envs/locomotion.py``), and a PNG of the learning curves (training episode
return against env steps, mean ± std across seeds). ``train_seconds``: the training time of each
chunk of seeds that trained together (compilation excluded).

Runs are resumable at two levels. The sweep's ``--data`` folders keep the state of a chunk cut
short (``--max-seconds``), on the machine that ran it. And the ``--out`` JSON keeps every
finished seed (its return, env steps, training time, the commit it trained at and its learning
curve, thinned): the same command with the same ``--out`` trains only the seeds the JSON lacks,
so a run longer than one session (SAC on a CPU: about an hour per seed and 1M env steps) is
spread over several, one seed per chunk (``--chunk-size 1``), with the JSON committed between
them. A row that trained other values (of the preset on the task with the overrides applied, the
budget, the episodes or the physics backend) starts over.

    python benchmarks/returns.py --algo ppo --preset classic --env hopper \\
        --seeds 5 --out benchmarks/results/cpu/returns_ppo_classic_tianshou.json     # about 4 min on 2 cores
    python benchmarks/returns.py --algo ppo --preset classic --env walker2d --env ant \\
        --seeds 5 --out benchmarks/results/cpu/returns_ppo_classic_tianshou_logstd1.json  # about 10 min
    python benchmarks/returns.py --algo ppo --preset classic --env halfcheetah \\
        --out benchmarks/results/cpu/returns_ppo_classic_halfcheetah.json            # about 17 min
    python benchmarks/returns.py --algo ppo --preset quick --env cartpole --env cartpole_swingup --env pendulum \\
        --seeds 5 --out benchmarks/results/cpu/returns_ppo_quick.json                 # minutes

Each task trains for its preset's budget (``rl_jax.presets.budget``: what ``rl-jax train --env
<task> --preset <preset>`` runs) unless ``--timesteps`` gives another.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Dict, NamedTuple, Optional, Tuple

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [os.path.dirname(HERE), HERE]

# SB3 rl-zoo benchmark (benchmark.md), evaluation return at 1M env steps (Humanoid: 2M), one seed
# each, on Gym's v3 MuJoCo tasks
ZOO = {
    "ppo": {"halfcheetah": 5819, "hopper": 2410, "walker2d": 3479, "ant": 1327},
    "sac": {"halfcheetah": 9535, "hopper": 2326, "walker2d": 3863, "ant": 4616, "humanoid": 6232},
}
ZOO_ENV_STEPS = {"humanoid": 2_000_000}  # the env steps of a zoo figure, where not 1M


CURVE_POINTS = 200  # a seed's learning curve as kept in the JSON


class Task(NamedTuple):
    """What one row of the results trains: its seeds are ``range(seeds)``."""

    algo: str
    env: str
    preset: str
    timesteps: int
    seeds: int
    episodes: int
    overrides: Dict[str, str]
    preset_fields: Dict[str, str]  # what the preset resolves to on this task, before the overrides
    backend: str = "auto"  # the physics of our own tasks, as rl-jax train --backend

    def physics_backend(self) -> str:
        """What ``backend`` means on this machine for this task's entry (``native`` or ``mjx``;
        brax's and Playground's envs their own name)."""
        from rl_jax import presets

        return presets.physics(self.algo, self.preset, self.env, self.backend)

    def matches(self, row: dict) -> bool:
        """Whether an earlier row trained this configuration (its seeds may count differently):
        the same values in every field, however they were named (a task's entry can change, or
        come to hold what an earlier run gave as overrides), for the same whole iterations (a
        run asked for 19,988,480 env steps trains what 20M does), on the same physics."""
        mine, theirs = resolved(self.preset_fields, self.overrides), resolved(row.get("preset_fields"), row.get("overrides"))
        same = (row.get("algo"), row.get("env"), row.get("episodes_per_seed"), theirs) == (
            self.algo, self.env, self.episodes, mine)
        return (same and row_backend(row) in ("", self.physics_backend())
                and iterations(row.get("timesteps"), theirs) == iterations(self.timesteps, mine))


def data_folder(data: str, task: Task) -> str:
    """The sweep folder of ``task`` under ``data``. A backend other than the machine's default
    (whether asked for or named by the task's entry) trains in a folder of its own, so that
    neither's finished seeds count as the other's (the sweep refuses such a mix in one folder as
    well), and a folder's name does not change when an entry comes to name its backend."""
    import envs

    backend = task.physics_backend()
    suffix = "" if backend == envs.backend_for(task.env, "auto") else f"-{backend}"
    return os.path.join(data, f"{task.algo}-{task.preset}-{task.env.replace(':', '_')}{suffix}")


def row_backend(row: dict) -> str:
    """The physics backend a row's seeds trained on: as recorded, or for a row from before rows
    recorded it, the first word of its physics ("native (MuJoCo ... C engine)", "mjx"); "" where
    neither says."""
    return row.get("backend") or (row.get("physics") or "").split(" ")[0]


def iterations(timesteps: Optional[int], fields: Optional[Dict[str, str]]) -> Optional[int]:
    """The whole iterations ``timesteps`` env steps make with these resolved fields (PPO's env
    steps an iteration are num_envs × rollout_length, SAC's num_envs × steps_per_iteration)."""
    if timesteps is None or fields is None:
        return None
    per = int(fields["num_envs"]) * int(fields.get("rollout_length") or fields["steps_per_iteration"])
    return int(timesteps) // per


def _spelled(value: str) -> str:
    """A value as the field prints it: ``--set`` spellings of the same value (3e-4 and 0.0003,
    [256, 256] and (256, 256)) must not read as another configuration."""
    from rl_jax.config import parse_set

    v = parse_set([f"v={value}"])["v"]
    return str(tuple(v) if isinstance(v, list) else v)


def resolved(fields, overrides):
    """The values a run trained with: the preset's fields on the task, then the overrides,
    without fields added since at their defaults (a row written before them trained those
    defaults). None for a row written before rows recorded the preset's fields: it matches nothing."""
    from rl_jax.sweep.expand import _LATER_DEFAULTS

    if fields is None:
        return None
    later = {k: _spelled(str(v)) for k, v in _LATER_DEFAULTS.items()}
    values = {k: _spelled(v) for k, v in {**fields, **(overrides or {})}.items()}
    return {k: v for k, v in values.items() if later.get(k, object()) != v}


def preset_fields(algo: str, preset: str, env: str) -> Dict[str, str]:
    """Every field of the preset as tuned for ``env``, its config's and its hyperparameters'."""
    import dataclasses

    from rl_jax import presets

    return {f.name: str(getattr(obj, f.name)) for obj in presets.get(algo, preset, env)
            for f in dataclasses.fields(obj)}


def thin(steps, returns, points: int = CURVE_POINTS):
    """A learning curve in at most ``points`` bins of iterations: each bin's last env step and the
    mean return of the episodes that ended in it (the previous bin's where none did; None before
    the first episode)."""
    import numpy as np

    steps, returns = np.asarray(steps), np.asarray(returns, np.float64)
    xs, ys, last = [], [], None
    for idx in np.array_split(np.arange(len(steps)), min(points, len(steps))):
        ended = returns[idx][np.isfinite(returns[idx])]
        last = round(float(ended.mean()), 2) if len(ended) else last
        xs.append(int(steps[idx[-1]]))
        ys.append(last)
    return xs, ys


TRAINING_CODE = ("rl_jax", "envs", "benchmarks/returns.py", "pyproject.toml")


def _git(*a, stdin=None):
    import subprocess
    return subprocess.run(["git", "-C", os.path.dirname(HERE), *a], capture_output=True, text=True, timeout=30,
                          input=stdin)


def commit(extra: Tuple[str, ...] = ()) -> str:
    """The checkout's commit; where the code that trains (``TRAINING_CODE`` and ``extra``, a
    script's own modules) differs from it, "+dirty:" and the digest of that code
    (:func:`code_digest`), which names the commit it matches even where the checkout's history
    is stale (the device's copy keeps an older HEAD under a newer tree). "" outside git; the
    results files, which a long run rewrites, do not count."""
    import subprocess
    try:
        head = _git("rev-parse", "--short", "HEAD")
        if head.returncode:
            return ""
        here = code_digest(extra=extra)
        return head.stdout.strip() + ("" if here == code_digest("HEAD", extra) else f"+dirty:{here}")
    except (OSError, subprocess.SubprocessError):
        return ""


def code_digest(rev: Optional[str] = None, extra: Tuple[str, ...] = ()) -> str:
    """A short hash of the training code: of the files on disk (tracked or not yet added), or of
    commit ``rev``'s; equal where the contents are. ``find_commit`` looks one up in the history."""
    import hashlib
    paths = (*TRAINING_CODE, *extra)
    if rev is None:
        listed = _git("ls-files", "-z", "--cached", "--others", "--exclude-standard", "--", *paths).stdout
        names = sorted(set(p for p in listed.split("\0") if p and os.path.isfile(os.path.join(os.path.dirname(HERE), p))))
        blobs = _git("hash-object", "--stdin-paths", stdin="\n".join(names) + "\n").stdout.split() if names else []
        if len(blobs) != len(names):
            raise OSError(f"git hash-object hashed {len(blobs)} of {len(names)} files")
        rows = zip(names, blobs)
    else:
        listed = [e for e in _git("ls-tree", "-r", "-z", rev, "--", *paths).stdout.split("\0") if e]
        rows = sorted((e.split("\t", 1)[1], e.split()[2]) for e in listed)
    return hashlib.sha1("".join(f"{p} {b}\n" for p, b in rows).encode()).hexdigest()[:12]


def find_commit(digest: str, extra: Tuple[str, ...] = (), last: int = 200) -> Optional[str]:
    """The first commit (the oldest of the newest run of the last ``last`` commits) whose
    training code has ``digest``, the part of a run's recorded ``commit`` after "+dirty:"; None
    where none has. The commits after it up to the next change of that code hold the same code."""
    found = None
    for rev in _git("rev-list", f"--max-count={last}", "HEAD").stdout.split():
        if code_digest(rev, extra) == digest:
            found = rev
        elif found:
            break
    return _git("rev-parse", "--short", found).stdout.strip() if found else None


def train_task(task: Task, done: dict, data: str, log, save, chunk_size=None, max_seconds=None) -> dict:
    """Trains the seeds that ``done`` (seed: its record) lacks through the sweep, a chunk per
    call, and hands ``save`` the row of every finished seed after each chunk (so a session that
    ends mid-run keeps every seed it finished); returns the last row."""
    from rl_jax import sweep

    done = {s: r for s, r in done.items() if s < task.seeds}
    folder = data_folder(data, task)
    t0 = time.perf_counter()
    row = task_row(task, done, folder, 0.0)
    loaded = commit()  # the code this process imported: a commit made while it trains does not change it
    while pending := [s for s in range(task.seeds) if s not in done]:
        left = None if max_seconds is None else max_seconds - (time.perf_counter() - t0)
        if left is not None and left <= 0:
            break
        chunk = pending[:chunk_size or len(pending)]  # (the sweep itself would go on to the next)
        spec = sweep.SweepSpec.from_dict(dict(algo=task.algo, env=task.env, preset=task.preset,
                                              num_timesteps=task.timesteps, seeds=chunk,
                                              eval_episodes=task.episodes, set=task.overrides, chunk_size=chunk_size,
                                              backend=task.backend))
        result = sweep.run_sweep(spec, folder, log=log, max_seconds=left)
        (conf,) = result.configurations
        finished = {s: seed_record(sweep.run_dir(folder, conf.config_id, s), s) for s in chunk}
        finished = {s: dict(r, commit=loaded, physics=result.physics) for s, r in finished.items() if r}
        if not finished:
            break  # cut short inside its chunk by max_seconds: the chunk's state is saved in --data
        done.update(finished)
        row = task_row(task, done, folder, time.perf_counter() - t0)
        save(row)
    return row


def task_row(task: Task, done: dict, folder: str, wall: float) -> dict:
    """A task's row: its configuration, and the figures over the finished seeds in ``done``."""
    from rl_jax import sweep

    records = [done[s] for s in sorted(done)]
    row = {"env": task.env, "algo": task.algo, "preset": task.preset, "timesteps": task.timesteps,
           "seeds": len(records), "seeds_requested": task.seeds, "episodes_per_seed": task.episodes,
           "overrides": task.overrides, "preset_fields": task.preset_fields,
           "backend": task.physics_backend(),
           "zoo": ZOO.get(task.algo, {}).get(task.env), "wall_s_this_call": wall, "folder": folder,
           "per_seed": records}
    if records:
        per_seed = [r["eval_return"] for r in records]
        (steps,) = {r["env_steps"] for r in records}  # every seed trains the same whole iterations
        row.update(env_steps=steps, per_seed_eval_return=per_seed, **sweep.aggregate(per_seed),
                   physics=records[-1]["physics"], train_seconds=sorted({r["train_seconds_chunk"] for r in records}))
    return row


def seed_record(run: str, seed: int):
    """A finished run's figures and thinned learning curve (None if it has not finished)."""
    from rl_jax import sweep

    if not os.path.exists(os.path.join(run, "result.json")):
        return None
    with open(os.path.join(run, "result.json")) as f:
        finished = json.load(f)
    m = sweep.load_run_metrics(run)
    steps, returns = thin(m["env_steps"], m["episode_return"])
    return {"seed": seed, "eval_return": finished["eval_return"], "env_steps": finished["env_steps"],
            "train_seconds_chunk": round(finished["train_seconds_chunk"], 1),
            "curve": {"env_steps": steps, "episode_return": returns}}


class ResultsFile:
    """The --out JSON: a row per task, rewritten whole (atomically: it is the record of hours of
    training) each time a row changes; the other tasks' rows stay as they were."""

    def __init__(self, path: str, info: dict):
        self.path, self.info, self.rows = path, info, load_rows(path)

    def put(self, row: dict) -> None:
        from rl_jax.sweep import atomic_write_json

        for r in row["per_seed"]:
            r.setdefault("machine", self.info["machine"])
        envs = [r.get("env") for r in self.rows]
        if row["env"] in envs:  # in its place, so the tables keep their order
            self.rows[envs.index(row["env"])] = row
        else:
            self.rows.append(row)
        atomic_write_json(self.path, {**self.info, "evaluation": "deterministic policy (mean action), rl_jax.evaluation",
                                      "statistic": "per seed: mean return over its evaluation episodes; across "
                                                   "seeds: IQM, mean ± std, min-max", "rows": self.rows})


def earlier_records(rows: list, task: Task, path: str, log) -> dict:
    """The finished seeds that ``rows`` (an earlier call's, from ``path``) hold for ``task``'s
    configuration."""
    for row in rows:
        if row.get("env") != task.env:
            continue
        if not task.matches(row):
            log(f"{task.env}: {path} holds another configuration's row; it is replaced")
            return {}
        return {r["seed"]: r for r in row.get("per_seed", [])}
    return {}


def load_rows(path: str) -> list:
    if not os.path.exists(path):
        return []
    try:
        with open(path) as f:
            return json.load(f)["rows"]
    except (OSError, ValueError, KeyError, TypeError) as e:
        raise SystemExit(f"returns.py: --out {path} is not a results file this script wrote ({e}); "
                         f"name another file, or remove it to start over") from None


def plot(rows: list, path: str, title: str) -> None:
    """Each task's training episode return against env steps, mean ± std across its seeds."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    rows = [r for r in rows if r.get("per_seed")]
    fig, axes = plt.subplots(1, max(len(rows), 1), figsize=(4.5 * max(len(rows), 1), 3.6), squeeze=False)
    for ax, row in zip(axes[0], rows):
        curves = [(np.asarray(r["curve"]["env_steps"]),
                   np.asarray([np.nan if y is None else y for y in r["curve"]["episode_return"]], np.float64))
                  for r in row["per_seed"]]
        steps = curves[0][0]
        ys = np.stack([np.interp(steps, x, y) for x, y in curves])
        mean, std = ys.mean(0), ys.std(0)
        ax.plot(steps, mean, label=f"rl_jax (mean of {len(curves)} seeds)")
        ax.fill_between(steps, mean - std, mean + std, alpha=0.25)
        if row["zoo"] is not None:
            millions = ZOO_ENV_STEPS.get(row["env"], 1_000_000) // 1_000_000
            ax.axhline(row["zoo"], color="k", ls="--", lw=1, label=f"SB3 zoo, {millions}M steps")
        ax.set_title(row["env"])
        ax.set_xlabel("env steps")
        ax.set_ylabel("training episode return")
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def table(rows: list) -> str:
    from suite import seeds_done, short_of_seeds

    lines = ["| task | seeds | IQM | mean ± std | min–max | SB3 zoo | IQM ≥ zoo |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        zoo = r["zoo"]
        seeds = seeds_done(r)
        if not r["seeds"]:
            lines.append(f"| {r['env']} | {seeds} | – | – | – | {zoo if zoo is not None else '–'} | – |")
            continue
        lines.append(f"| {r['env']} | {seeds} | {r['iqm']:.0f} | {r['mean']:.0f} ± {r['std']:.0f} | "
                     f"{r['min']:.0f}–{r['max']:.0f} | {zoo if zoo is not None else '–'} | "
                     f"{'–' if zoo is None or short_of_seeds(r) else ('yes' if r['iqm'] >= zoo else 'no')} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algo", default="ppo", choices=["ppo", "sac"])
    p.add_argument("--env", action="append", default=None, help="a task (repeatable; default hopper)")
    p.add_argument("--preset", default="classic")
    p.add_argument("--timesteps", type=int, default=None,
                   help="env steps per run (default: each task's budget for the preset, rl_jax.presets.budget)")
    p.add_argument("--seeds", type=int, default=5, help="seeds 0 to SEEDS-1 (those --out holds are not trained again)")
    p.add_argument("--episodes", type=int, default=10, help="deterministic evaluation episodes per seed")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="an override for every run")
    p.add_argument("--chunk-size", type=int, default=None,
                   help="seeds trained together in one program (default: as many as memory allows); 1 keeps "
                        "each seed as it finishes")
    p.add_argument("--max-seconds", type=float, default=None,
                   help="stop after the first compiled call past this many seconds (its chunk saved in --data)")
    p.add_argument("--backend", default="auto", choices=["auto", "native", "mjx"],
                   help="physics of our own tasks (auto: the task entry's, else native on a CPU, mjx elsewhere; native on a GPU steps "
                        "MuJoCo's C engine on the host's cores, the learner on the GPU)")
    p.add_argument("--data", default=os.path.join("runs", "returns"), help="the sweeps' folders (resumable)")
    p.add_argument("--out", default=None, help="JSON path (the table and the PNG are written beside it); "
                                               "its finished seeds are kept")
    args = p.parse_args(argv)
    for name in ("seeds", "episodes", "chunk_size"):
        value = getattr(args, name)
        if value is not None and value < 1:
            p.error(f"--{name.replace('_', '-')} must be a positive integer, got {value}")
    if args.max_seconds is not None and not args.max_seconds > 0:
        p.error(f"--max-seconds must be positive, got {args.max_seconds}")
    if args.seeds < 5:
        print(f"note: {args.seeds} seeds; a claim about returns rests on 5 or more", flush=True)
    from brax_compat import meta
    from rl_jax import presets
    from rl_jax.config import UserError, parse_set

    try:
        overrides = {k: str(v) for k, v in parse_set(args.set).items()}
    except UserError as e:
        p.error(str(e))
    tasks = args.env or ["hopper"]
    out = args.out or os.path.join(HERE, "results", f"returns_{args.algo}_{args.preset}.json")
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    results = ResultsFile(out, meta())
    for env in tasks:
        task = Task(args.algo, env, args.preset, args.timesteps or presets.budget(args.algo, args.preset, env),
                    args.seeds, args.episodes, overrides, preset_fields(args.algo, args.preset, env), args.backend)
        done = earlier_records(results.rows, task, out, print)
        if done:
            print(f"{env}: {len(done)} seeds finished earlier, kept from {out}", flush=True)
        row = train_task(task, done, args.data, print, results.put, args.chunk_size, args.max_seconds)
        results.put(row)  # (also a task whose seeds had all finished earlier, or none yet)
        if row["seeds"]:
            print(f"{args.algo} {args.preset} {env}: IQM {row['iqm']:.1f}, mean {row['mean']:.1f} ± {row['std']:.1f} "
                  f"over {row['seeds']} of {args.seeds} seeds (zoo {row['zoo']})", flush=True)
    base = os.path.splitext(out)[0]
    with open(base + ".md", "w") as f:
        f.write(table(results.rows))
    steps = sorted({r["env_steps"] for r in results.rows if r["seeds"]})
    plot(results.rows, base + ".png", f"{args.algo} {args.preset}, {' / '.join(f'{n:,}' for n in steps)} env steps")
    print(table(results.rows) + f"wrote {out}, {base}.md, {base}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
