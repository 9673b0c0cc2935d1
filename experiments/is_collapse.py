"""Why unconstrained importance sampling collapses (lecture 4.2).

The plain importance-sampled surrogate -E[ρ A] (``objective=is``) and PPO's clipped surrogate
(``objective=clip``, ε = 0.2), each with 1, 5 and 50 gradient steps on every batch (full-batch
steps: one minibatch, ``num_epochs`` = steps). Recorded: training return and the KL between
consecutive policies (``policy_kl``: KL(π_old || π_new) over the batch, after each update).

The lecture expects, for the unconstrained objective, slow but stable learning at 1 step, faster
learning with some instability at 5, and a rise then a collapse at 50; clipped PPO stays stable.

    python -m experiments.is_collapse --quick     # CPU, minutes
    python -m experiments.is_collapse --full      # GPU
"""

from __future__ import annotations

import numpy as np

from experiments import common

NAME = "is_collapse"
OBJECTIVES = ("is", "clip")

SIZES = {
    "tiny": dict(env="cartpole", preset="quick", steps=(8,), minibatches=4, num_timesteps=common.TINY_TIMESTEPS,
                 set={k: v for k, v in common.TINY_PPO.items() if k != "num_epochs"}, **common.TINY_COMMON),
    "quick": dict(env="cartpole", preset="quick", steps=(1, 5, 50), minibatches=1, num_timesteps=204_800,
                  seeds=3, segments=10,
                  set=dict(num_envs=16, rollout_length=128, learning_rate=1e-3)),
    # A batch of 2048 env steps, as in the lecture's classic loop, from 128 envs × 16 steps: on a
    # GPU an MJX halfcheetah step costs about the same from 128 to 640 envs (~21 ms, latency-bound:
    # benchmarks/results/gpu/physics_full_sizes_h100.json), so the run's length is its number of
    # sequential steps: 1M env steps (the PPO paper's MuJoCo budget) / 128 = 7,812. The six
    # (objective, steps) variants fuse into one program there (rl_jax.sweep.fuse).
    "full": dict(env="halfcheetah", preset="classic", steps=(1, 5, 50), minibatches=1, num_timesteps=1_000_000,
                 seeds=10, segments=20,
                 set=dict(num_envs=128, rollout_length=16, learning_rate=3e-4)),
}


def spec(size: str, seeds: int | None = None) -> dict:
    s = dict(SIZES[size])
    steps, mb = s.pop("steps"), s.pop("minibatches")
    s["set"] = dict(s["set"], num_minibatches=mb)
    s["grid"] = {"objective": list(OBJECTIVES), "num_epochs": [n // mb for n in steps]}
    if seeds:
        s["seeds"] = seeds
    return s


def _summarise(ms) -> dict:
    """The return summaries, and the KL between consecutive policies: median, largest, and over
    the last 10 % of training."""
    kl = common.stacked(ms, "policy_kl")
    return dict(common.returns_summary(ms), kl_median=float(np.median(kl)),
                kl_max=float(np.max(kl)), kl_final=float(np.mean(kl[:, -max(1, kl.shape[1] // 10):])))


def _figure(out: str, runs: dict, steps: list) -> str:
    """Return (top) and KL per update (bottom), a column per objective, a curve per number of steps."""
    fig, axes = common.figure(2, 2)
    for col, obj in enumerate(OBJECTIVES):
        for n in steps:
            ms = runs[(obj, n)]
            x = ms[0]["env_steps"]
            label = f"{n} step{'s' if n > 1 else ''}/batch"
            common.band(axes[0, col], x, common.stacked(ms, "episode_return", fill=True), label)
            common.band(axes[1, col], x, common.stacked(ms, "policy_kl"), label, logy=True)
        name = "importance sampling, no constraint" if obj == "is" else "clipped surrogate, ε = 0.2"
        axes[0, col].set_title(f"{name}: return (mean ± std over seeds)", fontsize=9)
        axes[1, col].set_title(f"{name}: KL(π_old ‖ π_new) per update", fontsize=9)
        for row in range(2):
            axes[row, col].set_xlabel("env steps")
            axes[row, col].legend(fontsize=7)
        axes[0, col].set_ylabel("training episode return")
        axes[1, col].set_ylabel("KL between consecutive policies")
    # one return scale for both objectives, so their collapses compare by eye
    ylo = min(a.get_ylim()[0] for a in axes[0]); yhi = max(a.get_ylim()[1] for a in axes[0])
    for a in axes[0]:
        a.set_ylim(ylo, yhi)
    return common.save(fig, out, "is_collapse.png")


def _table(summary: dict) -> str:
    rows = []
    for (obj, n), s in summary.items():
        rows.append([obj, n, common.fmt(s["initial"]), common.fmt(s["peak"]),
                     f"{common.fmt(s['final_mean'])} ± {common.fmt(s['final_std'])}", common.fmt(s["drop_mean"], 2),
                     common.fmt(s["auc"]), common.fmt(s["kl_median"], 4), common.fmt(s["kl_max"], 4)])
    return common.table(["objective", "grad steps/batch", "initial return", "peak (smoothed)", "final ± std",
                         "drop from peak", "mean over training", "median KL", "max KL"], rows)


def _return_checks(s_is: dict, s_clip: dict, steps: list) -> list:
    """How the return went: the unconstrained objective at each number of steps, then clipping."""
    checks = []
    lo, hi = steps[0], steps[-1]
    stable = 0.25  # a run "collapses" when it ends more than 25 % of its gain below its peak
    checks.append(common.check(
        f"unconstrained, {lo} step per batch: slow but stable", s_is[lo]["drop_mean"] < stable,
        f"return went {common.fmt(s_is[lo]['initial'])} → peak {common.fmt(s_is[lo]['peak'])} → final "
        f"{common.fmt(s_is[lo]['final_mean'])} (drop {common.fmt(s_is[lo]['drop_mean'], 2)} of the gain)."))
    if len(steps) >= 3:
        mid = steps[1]
        sep, diff = common.difference(s_is[mid], s_is[lo], "auc")
        checks.append(common.check(
            f"unconstrained, {mid} steps: faster than {lo} step", s_is[mid]["auc"] > s_is[lo]["auc"],
            f"mean return over training {common.fmt(s_is[mid]['auc'])} against {common.fmt(s_is[lo]['auc'])} "
            f"({diff}).", sep))
        checks.append(common.check(
            f"unconstrained, {mid} steps: some instability (a larger drop from the peak than at {lo} step)",
            s_is[mid]["drop_max"] > s_is[lo]["drop_max"],
            f"largest per-seed drop {common.fmt(s_is[mid]['drop_max'], 2)} against {common.fmt(s_is[lo]['drop_max'], 2)}."))
    checks.append(common.check(
        f"unconstrained, {hi} steps: rises, then collapses",
        s_is[hi]["peak"] > s_is[hi]["initial"] and s_is[hi]["drop_mean"] >= 0.5,
        f"return {common.fmt(s_is[hi]['initial'])} → peak {common.fmt(s_is[hi]['peak'])} → final "
        f"{common.fmt(s_is[hi]['final_mean'])}: mean drop {common.fmt(s_is[hi]['drop_mean'], 2)} of the gain "
        f"(1 = back to the start; a collapse here means ≥ 0.5)."))
    checks.append(common.check(
        "clipped PPO stays stable at every number of steps", all(s["drop_mean"] < stable for s in s_clip.values()),
        "drops from the peak: " + ", ".join(f"{n} steps {common.fmt(s['drop_mean'], 2)}" for n, s in s_clip.items()) + "."))
    return checks


def _kl_checks(s_is: dict, s_clip: dict, steps: list) -> list:
    """How far the policy moved per update, with and without the constraint."""
    hi = steps[-1]
    return [
        common.check(
            f"without the constraint the policy moves further per update at {hi} steps (KL between consecutive policies)",
            s_is[hi]["kl_median"] > s_clip[hi]["kl_median"],
            f"median KL {common.fmt(s_is[hi]['kl_median'], 4)} (unconstrained) against "
            f"{common.fmt(s_clip[hi]['kl_median'], 4)} (clipped)."),
        common.check(
            "the unconstrained KL per update grows with the number of steps",
            all(s_is[a]["kl_median"] < s_is[b]["kl_median"] for a, b in zip(steps, steps[1:])),
            "median KL " + ", ".join(f"{n}: {common.fmt(s_is[n]['kl_median'], 4)}" for n in steps) + "."),
    ]


def _body(sp: dict, result, fig_name: str, tbl: str, checks: list) -> str:
    cfg = result.configurations[0].config
    mb = sp["set"]["num_minibatches"]
    return (
        f"Task `{sp['env']}`, preset `{sp['preset']}` with {cfg.num_envs} envs × {cfg.rollout_length} steps = "
        f"{cfg.batch_size} env steps per batch, {mb} minibatch(es) per epoch (so gradient steps per batch = "
        f"epochs × {mb}), learning rate {sp['set'].get('learning_rate', 'of the preset')}, "
        f"{result.rows[0]['env_steps']:,} env steps per run, {len(result.rows[0]['per_seed_score'])} seeds."
        + (" All the variants trained as one vmapped program: the objective `clip_kl` with ε = ∞ for the "
           "unconstrained runs, and each run skipping the epochs after its own (`rl_jax.sweep.fuse`)."
           if all(common.trained_fused(result, c) for c in result.configurations) else "") + "\n\n"
        f"![return and KL]({fig_name})\n\n{tbl}\n\n"
        "*drop from peak*: (peak − final) / (peak − initial) per seed, averaged; 0 means the run ended at its "
        "best, 1 that it fell back to where it started. *KL*: KL(π_old ‖ π_new) over the batch after each update.\n\n"
        "## What the run showed, against the lecture\n\n" + common.checks_markdown(checks)
    )


def main(argv=None) -> str:
    args, started, out, data, log = common.start(NAME, __doc__, argv)
    sp = spec(args.size, args.seeds)
    result = common.run(sp, data, log)
    mb = sp["set"]["num_minibatches"]
    steps = [e * mb for e in sp["grid"]["num_epochs"]]
    runs = {(obj, n): common.metrics(result, common.find(result, objective=obj, num_epochs=n // mb))
            for obj in OBJECTIVES for n in steps}
    fig_name = _figure(out, runs, steps)
    summary = {key: _summarise(ms) for key, ms in runs.items()}
    s_is = {n: summary[("is", n)] for n in steps}
    s_clip = {n: summary[("clip", n)] for n in steps}
    checks = _return_checks(s_is, s_clip, steps) + _kl_checks(s_is, s_clip, steps)
    body = _body(sp, result, fig_name, _table(summary), checks)
    numbers = {"summary": {f"{o}/{n}": v for (o, n), v in summary.items()}, "checks": checks}
    path = common.write_report(out, "Why unconstrained importance sampling collapses", args, started, body,
                               numbers, log)
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    common.cli(main)
