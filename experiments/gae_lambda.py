"""GAE λ (lecture 4.3.3): returns and the variance of the advantage estimates.

PPO (clipped surrogate) with λ ∈ {0, 0.9, 0.95, 0.99, 1}; λ is a traced hyperparameter, so all
λ values and seeds run in one vmapped program. Recorded per update: the variance of the GAE
advantages over the batch, before the per-minibatch normalisation (``advantage_std``²).

The lecture: GAE is an exponentially weighted average of n-step advantages; λ trades bias
(λ = 0: one-step TD error, leaning on the learned V) against variance (λ = 1: Monte Carlo
returns minus V), with λ = 0.95 a common default.

    python -m experiments.gae_lambda --quick     # CPU, minutes
    python -m experiments.gae_lambda --full      # GPU
"""

from __future__ import annotations

import numpy as np

from experiments import common

NAME = "gae_lambda"
LAMBDAS = (0.0, 0.9, 0.95, 0.99, 1.0)

SIZES = {
    "tiny": dict(env="cartpole", preset="quick", num_timesteps=common.TINY_TIMESTEPS, set=dict(common.TINY_PPO),
                 **common.TINY_COMMON),
    "quick": dict(env="cartpole", preset="quick", num_timesteps=204_800, seeds=4, segments=10,
                  set=dict(num_envs=32, rollout_length=64, num_epochs=4, num_minibatches=4, learning_rate=1e-3)),
    # 2048-step batches from 64 envs × 32 steps: GAE then looks 32 steps ahead before it
    # bootstraps (λ = 1 is a 32-step return, not a whole-episode one). More envs would shorten the
    # run further (a GPU steps 64 or 640 hopper envs in about the same time) but also that horizon.
    # 1M env steps per run, the PPO paper's MuJoCo budget: 1M / 64 = 15,625 sequential steps.
    "full": dict(env="hopper", preset="classic", num_timesteps=1_000_000, seeds=10, segments=20,
                 set=dict(num_envs=64, rollout_length=32, learning_rate=3e-4)),
}


def spec(size: str, seeds: int | None = None) -> dict:
    s = dict(SIZES[size], grid={"gae_lambda": list(LAMBDAS)})
    if seeds:
        s["seeds"] = seeds
    return s


def _summarise(ms) -> dict:
    """The return summaries, and the advantage variance over the batch (``advantage_std``²) over
    the whole run and its first 10 %, with the value function's explained variance at the end."""
    var = common.stacked(ms, "advantage_std") ** 2
    ev = common.stacked(ms, "explained_variance")
    return dict(common.returns_summary(ms), adv_var_mean=float(np.mean(var)),
                adv_var_median=float(np.median(var)), adv_var_first=float(np.mean(var[:, : max(1, var.shape[1] // 10)])),
                explained_variance=float(np.mean(ev[:, -max(1, ev.shape[1] // 10):])))


def _figure(out: str, runs: dict, summary: dict) -> str:
    fig, axes = common.figure(3)
    for lam, ms in runs.items():
        x = ms[0]["env_steps"]
        common.band(axes[0, 0], x, common.stacked(ms, "episode_return", fill=True), f"λ = {lam:g}")
        common.band(axes[0, 1], x, common.stacked(ms, "advantage_std") ** 2, f"λ = {lam:g}", logy=True)
    lams = list(summary)
    axes[0, 2].bar([f"{lam:g}" for lam in lams], [summary[lam]["adv_var_median"] for lam in lams], color="C0")
    axes[0, 2].set_yscale("log")
    axes[0, 2].set_xlabel("λ")
    axes[0, 2].set_ylabel("median advantage variance over training")
    axes[0, 0].set_title("training return (mean ± std over seeds)", fontsize=9)
    axes[0, 1].set_title("variance of the GAE advantages in each batch", fontsize=9)
    axes[0, 2].set_title("advantage variance by λ", fontsize=9)
    for a in axes[0, :2]:
        a.set_xlabel("env steps")
        a.legend(fontsize=7)
    return common.save(fig, out, "gae_lambda.png")


def _table(summary: dict) -> str:
    rows = [[f"{lam:g}", f"{common.fmt(s['final_mean'])} ± {common.fmt(s['final_std'])}", common.fmt(s["final_iqm"]),
             common.fmt(s["auc"]), common.fmt(s["adv_var_first"], 3), common.fmt(s["adv_var_median"], 3),
             common.fmt(s["explained_variance"], 2)] for lam, s in summary.items()]
    return common.table(["λ", "final return ± std", "final IQM", "mean over training",
                         "adv. variance (first 10 %)", "adv. variance (median)", "explained variance (end)"], rows)


def _variance_checks(summary: dict) -> list:
    """The lecture's variance side of the trade-off: the advantages' variance grows with λ."""
    lams = list(summary)
    early = [summary[lam]["adv_var_first"] for lam in lams]
    med = [summary[lam]["adv_var_median"] for lam in lams]
    return [
        common.check("the variance of the advantage estimates grows with λ (first 10 % of training, same early policies)",
                     all(a < b for a, b in zip(early, early[1:])),
                     "variance " + ", ".join(f"λ {lam:g}: {common.fmt(v, 3)}" for lam, v in zip(lams, early)) + "."),
        common.check("... and over the whole run (median over updates)", all(a < b for a, b in zip(med, med[1:])),
                     "variance " + ", ".join(f"λ {lam:g}: {common.fmt(v, 3)}" for lam, v in zip(lams, med)) + "."),
    ]


def _return_checks(summary: dict) -> list:
    """What the trade-off costs in return: the intermediate λs against the extremes and the default."""
    mids = [lam for lam in summary if 0 < lam < 1]
    best_mid = max(mids, key=lambda lam: summary[lam]["final_mean"])
    best_end = max((0.0, 1.0), key=lambda lam: summary[lam]["final_mean"])
    sep_final, diff_final = common.difference(summary[best_mid], summary[best_end])
    fastest_mid = max(mids, key=lambda lam: summary[lam]["auc"])
    sep_auc, diff_auc = common.difference(summary[fastest_mid], summary[1.0], "auc")
    return [
        common.check("an intermediate λ does at least as well as both extremes (λ = 0: biased, λ = 1: high variance)",
                     summary[best_mid]["final_mean"] >= max(summary[0.0]["final_mean"], summary[1.0]["final_mean"]),
                     f"best intermediate λ {best_mid:g}: {common.fmt(summary[best_mid]['final_mean'])}; λ 0: "
                     f"{common.fmt(summary[0.0]['final_mean'])}; λ 1: {common.fmt(summary[1.0]['final_mean'])}; "
                     f"against λ {best_end:g}: {diff_final}.", sep_final),
        common.check("λ = 1 (Monte Carlo advantages) pays for its variance: it learns more slowly than the best "
                     "intermediate λ (mean return over training)",
                     summary[1.0]["auc"] < max(summary[lam]["auc"] for lam in mids),
                     f"λ 1: {common.fmt(summary[1.0]['auc'])}; intermediate: "
                     + ", ".join(f"λ {lam:g}: {common.fmt(summary[lam]['auc'])}" for lam in mids)
                     + f"; λ {fastest_mid:g} against λ 1: {diff_auc}.", sep_auc),
        common.check("λ = 0.95 (the common default) is within one std of the best λ",
                     summary[0.95]["final_mean"] >= max(s["final_mean"] for s in summary.values()) - max(
                         summary[0.95]["final_std"], max(summary.values(), key=lambda s: s["final_mean"])["final_std"]),
                     f"λ 0.95: {common.fmt(summary[0.95]['final_mean'])} ± {common.fmt(summary[0.95]['final_std'])}; "
                     f"best: λ {max(summary, key=lambda k: summary[k]['final_mean']):g} "
                     f"{common.fmt(max(s['final_mean'] for s in summary.values()))}."),
    ]


def _body(sp: dict, result, fig_name: str, tbl: str, checks: list) -> str:
    c0 = result.configurations[0].config
    return (
        f"Task `{sp['env']}`, preset `{sp['preset']}` with {c0.num_envs} envs × {c0.rollout_length} steps = "
        f"{c0.batch_size} env steps per batch, {c0.num_epochs} epochs × {c0.num_minibatches} minibatches, "
        f"{result.rows[0]['env_steps']:,} env steps per run, {len(result.rows[0]['per_seed_score'])} seeds; "
        "all λ values and seeds in one vmapped program.\n\n"
        f"![return and advantage variance]({fig_name})\n\n{tbl}\n\n"
        "The variance is of the raw GAE advantages over one batch (before normalisation), so it mixes the "
        "estimator's noise with the real spread of advantages between states, and each λ trains its own value "
        "function and policy; the first 10 % of training, where the policies are still alike, is the cleaner "
        "comparison.\n\n"
        "## What the run showed, against the lecture\n\n" + common.checks_markdown(checks)
    )


def main(argv=None) -> str:
    args, started, out, data, log = common.start(NAME, __doc__, argv)
    sp = spec(args.size, args.seeds)
    result = common.run(sp, data, log)
    runs = {lam: common.metrics(result, common.find(result, gae_lambda=lam)) for lam in LAMBDAS}
    summary = {lam: _summarise(ms) for lam, ms in runs.items()}
    fig_name = _figure(out, runs, summary)
    checks = _variance_checks(summary) + _return_checks(summary)
    body = _body(sp, result, fig_name, _table(summary), checks)
    path = common.write_report(out, "GAE λ: returns and advantage variance", args, started, body,
                               {"summary": {str(k): v for k, v in summary.items()}, "checks": checks}, log)
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    common.cli(main)
