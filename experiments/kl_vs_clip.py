"""KL penalty against clipping (lecture 4.3.1-4.3.2).

PPO with the KL-penalty surrogate -E[ρ A] + β KL(π_old || π) at fixed β values
(``objective=kl_fixed``; β is traced, so all β values and seeds run in one vmapped program),
with adaptive β (``objective=kl_adaptive``: β doubled when the KL of an update exceeds 1.5 ×
target, halved below target / 1.5), and the clipped surrogate with ε = 0.2. Same batches,
epochs and learning rate for all.

The lecture: the penalty works but needs β tuned; clipping (ε = 0.2) is simpler and the usual
choice, and keeps the policy close to the old one without an explicit KL term.

    python -m experiments.kl_vs_clip --quick     # CPU, minutes
    python -m experiments.kl_vs_clip --full      # GPU
"""

from __future__ import annotations

import numpy as np

from experiments import common

NAME = "kl_vs_clip"
CLIPPED = "clipped, ε = 0.2"  # the clipped variant's label

SIZES = {
    "tiny": dict(env="cartpole", preset="quick", betas=(0.1, 10.0), kl_target=0.01,
                 num_timesteps=common.TINY_TIMESTEPS, set=dict(common.TINY_PPO), **common.TINY_COMMON),
    "quick": dict(env="cartpole", preset="quick", betas=(0.1, 1.0, 10.0), kl_target=0.01, num_timesteps=204_800,
                  seeds=3, segments=10,
                  set=dict(num_envs=16, rollout_length=128, num_epochs=10, num_minibatches=4, learning_rate=1e-3)),
    # A batch of 2048 env steps, as in the lecture's classic loop, from 128 envs × 16 steps: on a
    # GPU an MJX halfcheetah step costs about the same from 128 to 640 envs (~21 ms, latency-bound:
    # benchmarks/results/gpu/physics_full_sizes_h100.json), so the run's length is its number of
    # sequential steps: 1M env steps (the PPO paper's MuJoCo budget) / 128 = 7,812.
    "full": dict(env="halfcheetah", preset="classic", betas=(0.1, 0.3, 1.0, 3.0, 10.0), kl_target=0.01,
                 num_timesteps=1_000_000, seeds=10, segments=20,
                 set=dict(num_envs=128, rollout_length=16, learning_rate=3e-4)),
}


def spec(size: str, seeds: int | None = None) -> dict:
    """One sweep, its grid a union of three: the fixed βs, adaptive β and clipping. Where the
    sweep fuses programs (``--fuse``, by default off the CPU) all of them are one program (each
    is ``clip_kl``: ε = ∞ for the penalties, β = 0 for clipping, ``adapt_kl_beta`` 1 for the
    adaptive runs and 0 for the others)."""
    s = dict(SIZES[size])
    betas, target = s.pop("betas"), s.pop("kl_target")
    if seeds:
        s["seeds"] = seeds
    s["set"] = dict(s["set"], kl_target=target)
    s["grid"] = [{"objective": ["kl_fixed"], "kl_beta": list(betas)},
                 {"objective": ["kl_adaptive"], "kl_beta": [1.0]},
                 {"objective": ["clip"], "clip_eps": [0.2]}]
    return s


def ceiling_note(summary: dict) -> str:
    at_ceiling = [label for label, s in summary.items() if s["ceiling"]]
    if not at_ceiling:
        return ""
    return (f"Every seed of {', '.join(at_ceiling)} ended at the best return any iteration reached: the task's "
            "ceiling, where the final return cannot separate variants; the mean over training (learning speed) "
            "still can.\n\n")


def _fixed_label(beta: float) -> str:
    return f"KL penalty, β = {beta:g}"


def _adaptive_label(target: float) -> str:
    return f"adaptive β (target KL {target:g})"


def _variants(result, target: float) -> dict:
    """Each variant's metrics per seed, by its label: the fixed βs, adaptive β, clipping."""
    variants = {_fixed_label(c.params["kl_beta"]): common.metrics(result, c)
                for c in result.configurations if c.params["objective"] == "kl_fixed"}
    variants[_adaptive_label(target)] = common.metrics(result, common.find(result, objective="kl_adaptive"))
    variants[CLIPPED] = common.metrics(result, common.find(result, objective="clip"))
    return variants


def _summarise(label: str, ms) -> dict:
    kl = common.stacked(ms, "policy_kl")
    s = dict(common.returns_summary(ms), kl_median=float(np.median(kl)), kl_p90=float(np.percentile(kl, 90)))
    if label == CLIPPED:  # (a fused penalty run trains with ε = ∞: its clip_fraction is 0)
        s["clip_fraction"] = float(np.mean(common.stacked(ms, "clip_fraction")))
    return s


def _figure(out: str, variants: dict, target: float) -> str:
    fig, axes = common.figure(3)
    for label, ms in variants.items():
        x = ms[0]["env_steps"]
        common.band(axes[0, 0], x, common.stacked(ms, "episode_return", fill=True), label)
        common.band(axes[0, 1], x, common.stacked(ms, "policy_kl"), label, logy=True)
    ad = variants[_adaptive_label(target)]
    common.band(axes[0, 2], ad[0]["env_steps"], common.stacked(ad, "kl_beta"), "β after each update", logy=True)
    axes[0, 1].axhline(target, color="k", ls=":", lw=1, label="adaptive target")
    axes[0, 0].set_title("training return (mean ± std over seeds)", fontsize=9)
    axes[0, 1].set_title("KL(π_old ‖ π_new) per update", fontsize=9)
    axes[0, 2].set_title("adaptive β", fontsize=9)
    for a in axes[0]:
        a.set_xlabel("env steps")
        a.legend(fontsize=7)
    return common.save(fig, out, "kl_vs_clip.png")


def _table(summary: dict) -> str:
    rows = [[label, f"{common.fmt(s['final_mean'])} ± {common.fmt(s['final_std'])}", common.fmt(s["final_iqm"]),
             common.fmt(s["auc"]), common.fmt(s["drop_mean"], 2), common.fmt(s["kl_median"], 4),
             common.fmt(s["kl_p90"], 4)] for label, s in summary.items()]
    return common.table(["variant", "final return ± std", "final IQM", "mean over training", "drop from peak",
                         "median KL", "90th pct KL"], rows)


def _fixed_checks(fixed: list) -> list:
    """The fixed penalty, its βs ``[(β, summary)]`` in increasing order: β moves the KL, the
    final return and the learning speed."""
    best_beta, best = max(fixed, key=lambda t: t[1]["final_mean"])
    worst_beta, worst = min(fixed, key=lambda t: t[1]["final_mean"])
    sep_final, diff_final = common.difference(best, worst)
    fastest_beta, fastest = max(fixed, key=lambda t: t[1]["auc"])
    slowest_beta, slowest = min(fixed, key=lambda t: t[1]["auc"])
    sep_auc, diff_auc = common.difference(fastest, slowest, "auc")
    return [
        common.check("a larger fixed β keeps consecutive policies closer (smaller KL per update)",
                     all(a[1]["kl_median"] > b[1]["kl_median"] for a, b in zip(fixed, fixed[1:])),
                     "median KL " + ", ".join(f"β {b:g}: {common.fmt(s['kl_median'], 4)}" for b, s in fixed) + "."),
        common.check("the fixed penalty needs β tuned (the final return depends on β: the best and the worst fixed β "
                     "differ by more than twice the standard error of their difference across seeds)",
                     sep_final,
                     f"best β {best_beta:g}: {common.fmt(best['final_mean'])}, worst β {worst_beta:g}: "
                     f"{common.fmt(worst['final_mean'])}; "
                     f"best against worst: {diff_final}.", sep_final),
        common.check("... and β changes how fast it learns (the fastest and the slowest fixed β's mean return over "
                     "training differ by more than twice that standard error)",
                     sep_auc,
                     "mean return over training " + ", ".join(f"β {b:g}: {common.fmt(s['auc'])} ± {common.fmt(s['auc_std'])}"
                                                              for b, s in fixed)
                     + f"; β {fastest_beta:g} against β {slowest_beta:g}: {diff_auc}.", sep_auc),
    ]


def _adaptive_and_clip_checks(s_ad: dict, s_clip: dict, best: dict, target: float) -> list:
    """Adaptive β against its target, and clipping, untuned, against the best fixed β ``best``."""
    return [
        common.check("adaptive β holds the KL per update near its target (median within a factor 3)",
                     target / 3 <= s_ad["kl_median"] <= 3 * target,
                     f"median KL {common.fmt(s_ad['kl_median'], 4)} for target {target:g}."),
        common.check("clipping with ε = 0.2, untuned, does about as well as the best fixed β "
                     "(final return within one std of it, or better)",
                     s_clip["final_mean"] >= best["final_mean"] - max(best["final_std"], s_clip["final_std"]),
                     f"clip {common.fmt(s_clip['final_mean'])} ± {common.fmt(s_clip['final_std'])}, best β "
                     f"{common.fmt(best['final_mean'])} ± {common.fmt(best['final_std'])}."),
        common.check("clipping keeps the policy close without a KL term (median KL per update below 0.05)",
                     s_clip["kl_median"] < 0.05, f"median KL {common.fmt(s_clip['kl_median'], 4)}; "
                     f"fraction of clipped ratios {common.fmt(s_clip['clip_fraction'], 3)}."),
    ]


def _checks(result, summary: dict, target: float) -> list:
    """The lecture's expectations: the fixed βs', then adaptive β's and clipping's."""
    betas = sorted(c.params["kl_beta"] for c in result.configurations if c.params["objective"] == "kl_fixed")
    fixed = [(b, summary[_fixed_label(b)]) for b in betas]
    best = max(fixed, key=lambda t: t[1]["final_mean"])[1]
    return _fixed_checks(fixed) + _adaptive_and_clip_checks(summary[_adaptive_label(target)], summary[CLIPPED],
                                                            best, target)


def _body(sp: dict, result, fig_name: str, tbl: str, summary: dict, checks: list) -> str:
    clip_conf = common.find(result, objective="clip")
    c0 = clip_conf.config
    row0 = next(r for r in result.rows if r["config_id"] == clip_conf.config_id)
    fused = common.trained_fused(result, clip_conf)
    return (
        f"Task `{sp['env']}`, preset `{sp['preset']}` with {c0.num_envs} envs × {c0.rollout_length} "
        f"steps = {c0.batch_size} env steps per batch, {c0.num_epochs} epochs × {c0.num_minibatches} minibatches, "
        f"learning rate {sp['set'].get('learning_rate', 'of the preset')}, "
        f"{row0['env_steps']:,} env steps per run, {len(row0['per_seed_score'])} seeds. "
        + ("All runs are one vmapped program: the objective `clip_kl` with ε = ∞ for the penalties, β = 0 for "
           "clipping and β adapting after each update in the adaptive runs, all traced.\n\n" if fused else
           "The fixed-β runs are one vmapped program (β is a traced hyperparameter); the adaptive and the clipped "
           "objectives are programs of their own.\n\n")
        + f"![return, KL and beta]({fig_name})\n\n{tbl}\n\n"
        + ceiling_note(summary) +
        "## What the run showed, against the lecture\n\n" + common.checks_markdown(checks)
    )


def main(argv=None) -> str:
    args, started, out, data, log = common.start(NAME, __doc__, argv)
    sp = spec(args.size, args.seeds)
    target = sp["set"]["kl_target"]
    result = common.run(sp, data, log)
    variants = _variants(result, target)
    fig_name = _figure(out, variants, target)
    summary = {label: _summarise(label, ms) for label, ms in variants.items()}
    checks = _checks(result, summary, target)
    body = _body(sp, result, fig_name, _table(summary), summary, checks)
    path = common.write_report(out, "KL penalty against clipping", args, started, body,
                               {"summary": summary, "checks": checks}, log)
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    common.cli(main)
