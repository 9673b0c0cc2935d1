"""PPO against SAC (lecture 4.5): data efficiency and wall-clock time on the same machine.

Both algorithms on each task, several seeds each, return against env steps (data efficiency)
and against wall-clock seconds of training (compilation excluded and reported apart). The seeds
of one algorithm on one task train side by side in one vmapped program, so a wall-clock second
is a second of training all of them together, for both algorithms alike.

The lecture: SAC, with its replay buffer, is far more data-efficient than PPO; PPO is the more
stable of the two and the choice where simulated data is cheap.

    python -m experiments.ppo_vs_sac --quick     # CPU, minutes
    python -m experiments.ppo_vs_sac --full      # GPU
"""

from __future__ import annotations

import numpy as np

from experiments import common

NAME = "ppo_vs_sac"
ALGOS = ("ppo", "sac")

TINY_SAC = dict(num_envs=2, updates_per_iteration=1, batch_size=32, buffer_capacity=2048, warmup_steps=64,
                actor_hidden=(16, 16), critic_hidden=(16, 16))
# PPO on pendulum as docs/cli.md's command runs it (the quick preset's lr 1e-3, γ 0.95, λ 0.9, ...)
PPO_PENDULUM = dict(num_envs=64, num_epochs=10, num_minibatches=8, gamma=0.95, gae_lambda=0.9)

SIZES = {
    "tiny": {"cartpole": dict(ppo=dict(preset="quick", num_timesteps=common.TINY_TIMESTEPS, set=dict(common.TINY_PPO)),
                              sac=dict(preset="quick", num_timesteps=common.TINY_TIMESTEPS, set=dict(TINY_SAC))),
             "_common": dict(common.TINY_COMMON)},
    "quick": {"pendulum": dict(ppo=dict(preset="quick", num_timesteps=589_824, set=PPO_PENDULUM),
                               sac=dict(preset="quick", num_timesteps=16_000, set={})),
              "cartpole": dict(ppo=dict(preset="quick", num_timesteps=204_800, set={}),
                               sac=dict(preset="quick", num_timesteps=16_000, set={})),
              "_common": dict(seeds=5, segments=20)},
    # Sized so that each (task, algorithm) sweep, 5 seeds in one program, ends inside one 10-minute
    # GPU call (its state, a replay buffer of 5 × 1M transitions for SAC, is too large to carry to
    # the next): PPO 10M env steps = 4,883 sequential steps of 2048 envs per seed, SAC 500k =
    # 3,906 steps of 128 envs with 8 updates each. Run with --max-seconds, the script stops
    # between sweeps and the same command goes on with the next.
    "full": {"halfcheetah": dict(ppo=dict(preset="parallel", num_timesteps=10_000_000, set={}),
                                 sac=dict(preset="parallel", num_timesteps=500_000, set={})),
             "hopper": dict(ppo=dict(preset="parallel", num_timesteps=10_000_000, set={}),
                            sac=dict(preset="parallel", num_timesteps=500_000, set={})),
             "_common": dict(seeds=5, segments=40)},
}


def specs(size: str, seeds: int | None = None) -> dict:
    table = dict(SIZES[size])
    shared = dict(table.pop("_common"))
    if seeds:
        shared["seeds"] = seeds
    return {(task, algo): dict(shared, algo=algo, env=task, **s)
            for task, algos in table.items() for algo, s in algos.items()}


def reach(x: np.ndarray, y: np.ndarray, level: float) -> float:
    """First x at which the (smoothed) mean curve ``y`` reaches ``level``; inf if never."""
    hit = np.nonzero(y >= level)[0]
    return float(x[hit[0]]) if len(hit) else float("inf")


def return_at(x: float, xs: np.ndarray, ym: np.ndarray) -> tuple[float, int | None]:
    """The mean curve ``ym`` (over ``xs`` env steps) at ``x``, interpolated where it is finite,
    and None; or, when ``x`` comes before its first finite point, that first value and where it
    is. Before any episode has finished there is no return yet (PPO's 2048 envs on a task that
    never terminates finish their first episodes only after 1000 steps each), so the comparison
    at equal env steps takes the first return the curve has: a later one, which can only favour
    the algorithm that had none. NaN if the curve has no finite point."""
    ok = np.isfinite(ym)
    if not ok.any():
        return float("nan"), None
    if x < xs[ok][0]:
        return float(ym[ok][0]), int(xs[ok][0])
    return float(np.interp(x, xs[ok], ym[ok])), None


def _folder(data: str, key: tuple) -> str:
    """The data folder of the (task, algorithm) sweep ``key``."""
    return f"{data}/{key[0]}-{key[1]}"


def _curves(result) -> tuple:
    """A sweep's metrics per seed, its env steps, its seconds of training (averaged over seeds)
    and its returns ``[seeds, iterations]``."""
    ms = common.metrics(result, result.configurations[0])
    return (ms, ms[0]["env_steps"], np.mean(common.stacked(ms, "wall_seconds"), axis=0),
            common.stacked(ms, "episode_return", fill=True))


def _smoothed(curves: tuple) -> tuple:
    """``(env steps, seconds, the smoothed mean return over seeds)``: what the levels are read from."""
    _, x_steps, x_wall, y = curves
    return x_steps, x_wall, np.nanmean(common.smooth(y), axis=0)


def _figure(out: str, tasks: list, curves: dict) -> str:
    """A row per task: return against env steps (left) and against seconds of training (right)."""
    fig, axes = common.figure(2, len(tasks))
    for row, task in enumerate(tasks):
        for algo in ALGOS:
            _, x_steps, x_wall, y = curves[(task, algo)]
            common.band(axes[row, 0], x_steps, y, algo.upper())
            common.band(axes[row, 1], x_wall, y, algo.upper())
        axes[row, 0].set_xscale("log")
        axes[row, 0].set_xlabel("env steps (log scale)")
        axes[row, 1].set_xlabel("wall-clock seconds of training (all seeds together)")
        for a in axes[row]:
            a.set_ylabel(f"{task}: training episode return")
            a.legend(fontsize=8)
        axes[row, 0].set_title(f"{task}: data efficiency", fontsize=9)
        axes[row, 1].set_title(f"{task}: wall-clock", fontsize=9)
    return common.save(fig, out, "ppo_vs_sac.png")


def _at_equal_steps(budget: int, means: dict) -> tuple[dict, dict]:
    """Each algorithm's smoothed mean return at ``budget`` env steps, and, for those that had no
    finished episode by then, the env steps of their first return (see :func:`return_at`)."""
    at, later = {}, {}
    for algo, (xs, _, ym) in means.items():
        at[algo], first = return_at(budget, xs, ym)
        if first is not None:
            later[algo] = first
    return at, later


def _compare(p: dict, s: dict, means: dict) -> None:
    """Adds to a task's PPO and SAC summaries the level both are measured against, where each
    one's smoothed mean curve reaches it, and its return at the smaller budget of env steps."""
    start = min(p["initial"], s["initial"])
    best = max(p["final_mean"], s["final_mean"])
    level = start + 0.8 * (best - start)  # 80 % of the way from the start to the better final return
    for algo, v in (("ppo", p), ("sac", s)):
        xs, xw, ym = means[algo]
        v["level"] = level
        v["steps_to_level"] = reach(xs, ym, level)
        v["seconds_to_level"] = reach(xw, ym, level)
    at_budget, _ = _at_equal_steps(min(p["env_steps"], s["env_steps"]), means)
    p["return_at_equal_steps"], s["return_at_equal_steps"] = at_budget["ppo"], at_budget["sac"]


def _summarise(tasks: list, results: dict, curves: dict, means: dict, data: str) -> dict:
    """Per task and algorithm (``"task/algo"``): the return summaries, the budget, the training
    and compile seconds, the speed, and the comparison of :func:`_compare`."""
    summary = {}
    for task in tasks:
        for algo in ALGOS:
            key = (task, algo)
            ms, x_steps, x_wall, _ = curves[key]
            s = common.returns_summary(ms)
            s.update(env_steps=int(x_steps[-1]), train_seconds=float(x_wall[-1]),
                     compile_seconds=common.compile_seconds(results[key], _folder(data, key)),
                     steps_per_second=float(x_steps[-1] / x_wall[-1]))
            summary[f"{task}/{algo}"] = s
        _compare(summary[f"{task}/ppo"], summary[f"{task}/sac"], means[task])
    return summary


def _table(tasks: list, summary: dict) -> str:
    rows = []
    for task in tasks:
        for algo in ALGOS:
            v = summary[f"{task}/{algo}"]
            rows.append([task, algo.upper(), f"{v['env_steps']:,}",
                         f"{common.fmt(v['final_mean'])} ± {common.fmt(v['final_std'])}", common.fmt(v["level"]),
                         common.fmt(v["steps_to_level"], 0), common.fmt(v["seconds_to_level"], 1),
                         common.fmt(v["train_seconds"], 1), common.fmt(v["compile_seconds"], 1),
                         f"{v['steps_per_second']:,.0f}", common.fmt(v["drop_mean"], 2)])
    return common.table(["task", "algo", "env steps", "final return ± std", "level", "env steps to level",
                         "seconds to level", "training s", "compile s", "env steps/s", "drop from peak"], rows)


def _checks(task: str, p: dict, s: dict, means: dict) -> list:
    """The lecture's expectations on one task, from its PPO and SAC summaries ``p`` and ``s``."""
    level = p["level"]
    budget = min(p["env_steps"], s["env_steps"])
    at_budget, later = _at_equal_steps(budget, means)
    note = "".join(f" ({algo.upper()} had no finished episode by then: its first return, at {x:,} env steps)"
                   for algo, x in later.items())
    return [
        common.check(
            f"{task}: SAC is the more data-efficient (reaches the level in fewer env steps)",
            s["steps_to_level"] < p["steps_to_level"],
            f"level {common.fmt(level)}: SAC at {common.fmt(s['steps_to_level'], 0)} env steps, PPO at "
            f"{common.fmt(p['steps_to_level'], 0)}" + (f" ({p['steps_to_level'] / s['steps_to_level']:.0f}× as many)"
                                                       if np.isfinite(p["steps_to_level"]) and np.isfinite(s["steps_to_level"]) else "") + "."),
        common.check(
            f"{task}: at the same number of env steps ({budget:,}, the smaller budget) SAC's return is higher",
            at_budget["sac"] > at_budget["ppo"],
            f"smoothed mean return at {budget:,} env steps: SAC {common.fmt(at_budget['sac'])}, "
            f"PPO {common.fmt(at_budget['ppo'])}{note}."),
        common.check(
            f"{task}: with cheap simulated data PPO is competitive in wall-clock time (reaches the level no later than SAC)",
            p["seconds_to_level"] <= s["seconds_to_level"],
            f"PPO {common.fmt(p['seconds_to_level'], 1)} s, SAC {common.fmt(s['seconds_to_level'], 1)} s of training; "
            f"PPO ran {p['steps_per_second']:,.0f} env steps/s, SAC {s['steps_per_second']:,.0f}."),
        common.check(
            f"{task}: PPO is the more stable (smaller drop from its peak, averaged over seeds)",
            p["drop_mean"] <= s["drop_mean"],
            f"drop from peak: PPO {common.fmt(p['drop_mean'], 2)}, SAC {common.fmt(s['drop_mean'], 2)}."),
    ]


def _body(args, sp: dict, results: dict, fig_name: str, tbl: str, checks: list) -> str:
    cfgs = []
    for (task, algo), r in results.items():
        c = r.configurations[0]
        cfgs.append(f"- `{task}` {algo.upper()}: preset `{sp[(task, algo)]['preset']}`"
                    + (f" with {sp[(task, algo)]['set']}" if sp[(task, algo)]["set"] else "")
                    + f"; {c.config.env_steps_per_iteration} env steps per iteration")
    nseeds = len(next(iter(results.values())).rows[0]["per_seed_score"])
    return (
        f"{nseeds} seeds per algorithm and task.\n\n" + "\n".join(cfgs) + "\n\n"
        f"![return against env steps and seconds]({fig_name})\n\n{tbl}\n\n"
        "*level*: 80 % of the way from the initial return to the better of the two final returns; *to level*: "
        "where the seed-averaged (smoothed) curve first reaches it (n/a: never). Wall-clock seconds are of "
        "training alone, with all seeds of one algorithm running together in one program, measured on the "
        "machine that trained them (above)" + (" while other jobs shared its 2 CPU cores" if args.size != "full" else "")
        + ".\n\n"
        "## What the run showed, against the lecture\n\n" + common.checks_markdown(checks)
    )


def main(argv=None) -> str:
    args, started, out, data, log = common.start(NAME, __doc__, argv)
    sp = specs(args.size, args.seeds)
    # a SAC sweep's state holds its replay buffers: too large to carry between time-limited calls
    results = {key: common.run(s, _folder(data, key), log, resumable=key[1] != "sac") for key, s in sp.items()}
    tasks = list(dict.fromkeys(t for t, _ in sp))
    curves = {key: _curves(r) for key, r in results.items()}
    fig_name = _figure(out, tasks, curves)
    means = {t: {a: _smoothed(curves[(t, a)]) for a in ALGOS} for t in tasks}
    summary = _summarise(tasks, results, curves, means, data)
    checks = [c for t in tasks for c in _checks(t, summary[f"{t}/ppo"], summary[f"{t}/sac"], means[t])]
    body = _body(args, sp, results, fig_name, _table(tasks, summary), checks)
    path = common.write_report(out, "PPO against SAC: data efficiency and wall-clock", args, started, body,
                               {"summary": summary, "checks": checks}, log)
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    common.cli(main)
