"""Evaluation returns over seeds, task by task, beside the reference figures they are held to.

Each (algorithm, task, preset) trains ``--seeds`` seeds side by side in one vmapped program
(:mod:`rl_jax.sweep`), evaluates each final policy deterministically (``--episodes`` episodes
per seed) and records IQM, mean ± std and min–max of the per-seed returns, with the SB3 rl-zoo's
published figure for the task (one seed each, Gym v3 tasks; ours are Gymnasium's v5 definitions
on brax's MJCF: see ``envs/locomotion.py``), and a PNG of the learning curves (training episode
return against env steps, mean ± std across seeds). ``train_seconds``: the training time of each
chunk of seeds that trained together (compilation excluded). Runs are resumable: the same
command again skips every finished seed.

    python benchmarks/returns.py --algo ppo --preset classic --env hopper --env walker2d --env halfcheetah \\
        --env ant --seeds 5 --out benchmarks/results/cpu/returns_ppo_classic.json     # about 4 hours on 2 cores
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

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path[:0] = [os.path.dirname(HERE), HERE]

# SB3 rl-zoo benchmark (benchmark.md), evaluation return at 1M env steps (Humanoid: 2M), one seed
# each, on Gym's v3 MuJoCo tasks
ZOO = {
    "ppo": {"halfcheetah": 5819, "hopper": 2410, "walker2d": 3479, "ant": 1327},
    "sac": {"halfcheetah": 9535, "hopper": 2326, "walker2d": 3863, "ant": 4616, "humanoid": 6232},
}


def train_task(algo: str, env: str, preset: str, timesteps: int, seeds: int, episodes: int, overrides: dict,
               data: str, log) -> dict:
    """One task's seeds through the sweep: per-seed evaluation returns and the learning curves."""
    import numpy as np

    from rl_jax import sweep

    spec = sweep.SweepSpec.from_dict(dict(algo=algo, env=env, preset=preset, num_timesteps=timesteps,
                                          seeds=list(range(seeds)), eval_episodes=episodes, set=overrides))
    folder = os.path.join(data, f"{algo}-{preset}-{env.replace(':', '_')}")
    t0 = time.perf_counter()
    result = sweep.run_sweep(spec, folder, log=log)
    wall = time.perf_counter() - t0
    (conf,) = result.configurations
    per_seed, curves, env_steps, seconds = [], [], set(), set()
    for s in spec.seeds:
        with open(os.path.join(sweep.run_dir(folder, conf.config_id, s), "result.json")) as f:
            done = json.load(f)
        per_seed.append(done["eval_return"])
        env_steps.add(done["env_steps"])
        seconds.add(round(done["train_seconds_chunk"], 1))
        m = sweep.load_run_metrics(sweep.run_dir(folder, conf.config_id, s))
        curves.append((np.asarray(m["env_steps"]), sweep.forward_fill(np.asarray(m["episode_return"], np.float64))))
    (steps,) = env_steps  # every seed trains the same whole iterations
    return {"env": env, "algo": algo, "preset": preset, "timesteps": timesteps, "env_steps": steps, "seeds": seeds,
            "episodes_per_seed": episodes, "overrides": overrides, "per_seed_eval_return": per_seed,
            **sweep.aggregate(per_seed), "zoo": ZOO.get(algo, {}).get(env),
            "physics": result.physics, "train_seconds": sorted(seconds), "wall_s_this_call": wall,
            "folder": folder}, curves


def plot(curves_by_task: dict, path: str, title: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    n = len(curves_by_task)
    fig, axes = plt.subplots(1, n, figsize=(4.5 * n, 3.6), squeeze=False)
    for ax, (task, (curves, zoo)) in zip(axes[0], curves_by_task.items()):
        steps = curves[0][0]
        ys = np.stack([np.interp(steps, x, y) for x, y in curves])
        mean, std = ys.mean(0), ys.std(0)
        ax.plot(steps, mean, label="rl_jax (mean of seeds)")
        ax.fill_between(steps, mean - std, mean + std, alpha=0.25)
        if zoo is not None:
            ax.axhline(zoo, color="k", ls="--", lw=1, label="SB3 zoo, 1M steps")
        ax.set_title(task)
        ax.set_xlabel("env steps")
        ax.set_ylabel("training episode return")
        ax.legend(fontsize=8)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def table(rows: list) -> str:
    lines = ["| task | seeds | IQM | mean ± std | min–max | SB3 zoo | IQM ≥ zoo |", "|---|---|---|---|---|---|---|"]
    for r in rows:
        zoo = r["zoo"]
        lines.append(f"| {r['env']} | {r['seeds']} | {r['iqm']:.0f} | {r['mean']:.0f} ± {r['std']:.0f} | "
                     f"{r['min']:.0f}–{r['max']:.0f} | {zoo if zoo is not None else '–'} | "
                     f"{'–' if zoo is None else ('yes' if r['iqm'] >= zoo else 'no')} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--algo", default="ppo", choices=["ppo", "sac"])
    p.add_argument("--env", action="append", default=None, help="a task (repeatable; default hopper)")
    p.add_argument("--preset", default="classic")
    p.add_argument("--timesteps", type=int, default=None,
                   help="env steps per run (default: each task's budget for the preset, rl_jax.presets.budget)")
    p.add_argument("--seeds", type=int, default=5)
    p.add_argument("--episodes", type=int, default=10, help="deterministic evaluation episodes per seed")
    p.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="an override for every run")
    p.add_argument("--data", default=os.path.join("runs", "returns"), help="the sweeps' folders (resumable)")
    p.add_argument("--out", default=None, help="JSON path (the table and the PNG are written beside it)")
    args = p.parse_args(argv)
    if args.seeds < 5:
        print(f"note: {args.seeds} seeds; a claim about returns rests on 5 or more", flush=True)
    from brax_compat import meta
    from rl_jax.config import UserError, parse_set

    try:
        overrides = parse_set(args.set)
    except UserError as e:
        p.error(str(e))
    tasks = args.env or ["hopper"]
    out = args.out or os.path.join(HERE, "results", f"returns_{args.algo}_{args.preset}.json")
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    rows, curves = [], {}
    from rl_jax import presets

    for env in tasks:
        timesteps = args.timesteps or presets.budget(args.algo, args.preset, env)
        row, c = train_task(args.algo, env, args.preset, timesteps, args.seeds, args.episodes,
                            {k: str(v) for k, v in overrides.items()}, args.data, print)
        rows.append(row)
        curves[env] = (c, row["zoo"])
        with open(out, "w") as f:  # after every task: a run cut short keeps what it finished
            json.dump({**meta(), "evaluation": "deterministic policy (mean action), rl_jax.evaluation",
                       "statistic": "per seed: mean return over its evaluation episodes; across seeds: IQM, "
                                    "mean ± std, min-max", "rows": rows}, f, indent=2)
        print(f"{args.algo} {args.preset} {env}: IQM {row['iqm']:.1f}, mean {row['mean']:.1f} ± {row['std']:.1f} "
              f"over {args.seeds} seeds (zoo {row['zoo']})", flush=True)
    base = os.path.splitext(out)[0]
    with open(base + ".md", "w") as f:
        f.write(table(rows))
    steps = sorted({r["env_steps"] for r in rows})
    plot(curves, base + ".png", f"{args.algo} {args.preset}, {' / '.join(f'{n:,}' for n in steps)} env steps, "
                                f"{args.seeds} seeds")
    print(table(rows) + f"wrote {out}, {base}.md, {base}.png")
    return 0


if __name__ == "__main__":
    sys.exit(main())
