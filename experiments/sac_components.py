"""SAC's components (lecture 4.4): the next action in the critic target, twin critics, target
networks and a learned temperature.

SAC as rl_jax trains it, against one change at a time:
- **the next action from the buffer** (``next_action="buffer"``): the target critics value s'
  at the action the same env took next, as stored, instead of a fresh sample of the current
  policy (the lecture's 4.4.2: a Q-function learned that way is the value of the behaviour that
  filled the buffer, a mixture of old policies; the entropy term keeps the policy's sample);
- **one critic** instead of two (``num_critics=1``): the critic target is that critic's value
  at (s', a'), not the smaller of two;
- **no target network** (``tau=1``): the target critics are the online critics, copied after
  every update;
- **a fixed temperature** α = 0.2 (``learn_alpha=False``) instead of one learned toward the
  target entropy −|A|.

The others keep the lecture's off-policy critic target: r + γ (min Q(s', a') − α log π(a'|s'))
with a' drawn from the *current* policy at s'. ``tau`` is traced, so the full SAC and the
variant without a target network run in one vmapped program; the next action's source, the
critic count and whether α learns change the program, so those are programs of their own.
Recorded per iteration: the training return, the critics' mean Q(s, a) on the sampled batch
(``q_mean``), α and the policy's entropy.

    python -m experiments.sac_components --quick     # CPU: 9-13 minutes on 2 cores
    python -m experiments.sac_components --full      # GPU
"""

from __future__ import annotations

import numpy as np

import envs
from experiments import common, ppo_vs_sac
from rl_jax import sac

NAME = "sac_components"
FIXED_ALPHA = 0.2

SIZES = {
    "tiny": dict(env="cartpole", preset="quick", num_timesteps=common.TINY_TIMESTEPS, set=dict(ppo_vs_sac.TINY_SAC),
                 **common.TINY_COMMON),
    # the quick preset on pendulum, as `rl-jax train --algo sac --env pendulum --preset quick` runs it
    "quick": dict(env="pendulum", preset="quick", num_timesteps=12_000, seeds=3, segments=10, set={}),
    # Playground's parallel configuration on halfcheetah, as ppo_vs_sac --full trains SAC: each of
    # the four programs (5 or 10 runs vmapped) is sized to end inside one 10-minute GPU call, since
    # ppo_vs_sac --full trains 5 such runs in about 2 minutes on an H200
    # (experiments/reports/ppo_vs_sac-full/report.md)
    "full": dict(env="halfcheetah", preset="parallel", num_timesteps=500_000, seeds=5, segments=40, set={}),
}

# (label, the configuration's grid, how common.find picks it out of the sweep's configurations)
VARIANTS = (
    ("SAC (twin critics, target networks, learned α)", {"num_critics": [2]}, {"num_critics": 2}),
    ("next action from the buffer", {"next_action": ["buffer"]}, {"next_action": "buffer"}),
    ("one critic", {"num_critics": [1]}, {"num_critics": 1}),
    ("no target network (τ = 1)", {"tau": [1.0]}, {"tau": 1.0}),
    (f"fixed α = {FIXED_ALPHA:g}", {"learn_alpha": [False], "init_alpha": [FIXED_ALPHA]}, {"learn_alpha": False}),
)


def spec(size: str, seeds: int | None = None) -> dict:
    s = dict(SIZES[size], algo="sac", grid=[dict(g) for _, g, _ in VARIANTS])
    if seeds:
        s["seeds"] = seeds
    return s


def late(ms, key: str) -> np.ndarray:
    """Per seed, the mean of ``key`` over the second half of the iterations (past the warm-up,
    whose iterations run no update and record zeros)."""
    y = common.stacked(ms, key)
    return np.mean(y[:, y.shape[1] // 2:], axis=1)


def as_summary(per_seed: np.ndarray) -> dict:
    """Per-seed values in the form :func:`common.difference` compares."""
    return {"final_mean": float(np.mean(per_seed)), "final_std": float(np.std(per_seed)), "seeds": int(len(per_seed))}


def _summarise(ms) -> dict:
    """The return summaries, the critics' mean Q over the second half, α at the first update and
    at the end, and the policy's entropy at the end."""
    alpha = common.stacked(ms, "alpha")
    alive = alpha[0] > 0  # iterations that ran updates (the warm-up's iterations record α 0)
    first = int(np.argmax(alive)) if alive.any() else 0
    return dict(common.returns_summary(ms), q_late=float(np.mean(late(ms, "q_mean"))),
                alpha_first=float(np.mean(alpha[:, first])), alpha_last=float(np.mean(alpha[:, -1])),
                entropy_last=float(np.mean(common.stacked(ms, "entropy")[:, -1])))


def _figure(out: str, runs: dict) -> str:
    fig, axes = common.figure(3)
    for label, ms in runs.items():
        x = ms[0]["env_steps"]
        common.band(axes[0, 0], x, common.stacked(ms, "episode_return", fill=True), label)
        alpha = common.stacked(ms, "alpha")  # 0 in the warm-up's iterations, which run no update
        common.band(axes[0, 1], x, np.where(alpha > 0, common.stacked(ms, "q_mean"), np.nan), label)
        common.band(axes[0, 2], x, np.where(alpha > 0, alpha, np.nan), label, logy=True)
    axes[0, 0].set_title("training return (mean ± std over seeds)", fontsize=9)
    axes[0, 1].set_title("critics' mean Q(s, a) on the sampled batch", fontsize=9)
    axes[0, 2].set_title("temperature α", fontsize=9)
    for a in axes[0]:
        a.set_xlabel("env steps")
        a.legend(fontsize=7)
    return common.save(fig, out, "sac_components.png")


def _table(summary: dict) -> str:
    rows = [[label, f"{common.fmt(s['final_mean'])} ± {common.fmt(s['final_std'])}", common.fmt(s["final_iqm"]),
             common.fmt(s["auc"]), common.fmt(s["q_late"]), common.fmt(s["alpha_last"], 3),
             common.fmt(s["entropy_last"], 2)] for label, s in summary.items()]
    return common.table(["variant", "final return ± std", "final IQM", "mean over training",
                         "mean Q (second half)", "α (end)", "entropy (end)"], rows)


def _critic_checks(summary: dict, runs: dict, tau: float) -> list:
    """The critic target's components against full SAC: the next action, twin critics and target
    networks (``tau``: full SAC's)."""
    base, stored, one, no_target, _ = (label for label, _, _ in VARIANTS)
    q_base, q_one = as_summary(late(runs[base], "q_mean")), as_summary(late(runs[one], "q_mean"))
    sep_q, diff_q = common.difference(q_one, q_base)
    sep_one, diff_one = common.difference(summary[base], summary[one])
    sep_next, diff_next = common.difference(summary[base], summary[stored])
    sep_tgt, diff_tgt = common.difference(summary[base], summary[no_target])
    return [
        common.check("the next action from the current policy: a critic target at the buffer's next action learns "
                     "the value of the old policies that filled the buffer, and SAC learns less well with it "
                     "(final return)",
                     summary[base]["final_mean"] >= summary[stored]["final_mean"],
                     f"current policy's a' {common.fmt(summary[base]['final_mean'])}, buffer's a' "
                     f"{common.fmt(summary[stored]['final_mean'])}; {diff_next}.", sep_next),
        common.check("twin critics: one critic's value estimates run higher than the twin critics' (a target that "
                     "takes one noisy estimate at face value overestimates; the smaller of two counters it)",
                     q_one["final_mean"] > q_base["final_mean"],
                     f"mean Q(s, a) over the second half of training: one critic {common.fmt(q_one['final_mean'])}, "
                     f"twin {common.fmt(q_base['final_mean'])}; {diff_q}. Each variant trains its own policy, so "
                     "read this beside their returns.", sep_q),
        common.check("twin critics learn at least as well as one critic (final return)",
                     summary[base]["final_mean"] >= summary[one]["final_mean"],
                     f"twin {common.fmt(summary[base]['final_mean'])}, one {common.fmt(summary[one]['final_mean'])}; "
                     f"{diff_one}.", sep_one),
        common.check("target networks: without them (τ = 1, the critic chases its own moving estimate) SAC learns "
                     "less well (final return)",
                     summary[base]["final_mean"] >= summary[no_target]["final_mean"],
                     f"τ = {common.fmt(tau, 3)}: "
                     f"{common.fmt(summary[base]['final_mean'])}, τ = 1: "
                     f"{common.fmt(summary[no_target]['final_mean'])}; {diff_tgt}.", sep_tgt),
    ]


def _temperature_checks(summary: dict, runs: dict, target_entropy: float) -> list:
    """The learned temperature against full SAC's own start and a fixed α."""
    base, fixed = VARIANTS[0][0], VARIANTS[-1][0]
    learned = common.stacked(runs[base], "alpha")
    sep_fix, diff_fix = common.difference(summary[base], summary[fixed])
    return [
        common.check("a learned temperature adapts: α falls from its start on every seed as the policy's entropy "
                     "nears its target",
                     bool(np.all(learned[:, -1] < summary[base]["alpha_first"])),
                     f"α {common.fmt(summary[base]['alpha_first'], 3)} at the first update, "
                     + ", ".join(common.fmt(a, 3) for a in learned[:, -1]) + " at the end (per seed); entropy at the "
                     f"end {common.fmt(summary[base]['entropy_last'], 2)}"
                     f" (target {common.fmt(target_entropy, 2)})."),
        common.check(f"a learned temperature does at least as well as a fixed α = {FIXED_ALPHA:g} that was not tuned "
                     "for this task (final return)",
                     summary[base]["final_mean"] >= summary[fixed]["final_mean"],
                     f"learned {common.fmt(summary[base]['final_mean'])}, fixed "
                     f"{common.fmt(summary[fixed]['final_mean'])}; {diff_fix}.", sep_fix),
    ]


def _tied_note(summary: dict) -> str:
    """The variants whose final return these seeds do not tell from the best one's, if any."""
    best = max(summary, key=lambda k: summary[k]["final_mean"])
    level = [k for k in summary if k == best or not common.difference(summary[best], summary[k])[0]]
    return (f"{len(level)} of the {len(summary)} variants ({', '.join(level)}) end within twice the standard error "
            f"of the best final return ({common.fmt(summary[best]['final_mean'])}): the final return does not tell "
            "them apart on this task and budget; the mean over training says how soon each learned.\n\n"
            if len(level) > 1 else "")


def _body(sp: dict, result, c0, fig_name: str, tbl: str, tied: str, checks: list) -> str:
    return (
        f"Task `{sp['env']}`, preset `{sp['preset']}`: {c0.updates_per_iteration} gradient update(s) of batch "
        f"{c0.batch_size} per iteration of {c0.num_envs} envs × {c0.steps_per_iteration} step(s), "
        f"{c0.warmup_steps:,} warm-up steps, {result.rows[0]['env_steps']:,} "
        f"env steps per run, {len(result.rows[0]['per_seed_score'])} seeds per variant.\n\n"
        f"![return, Q and α]({fig_name})\n\n{tbl}\n\n{tied}"
        "With the buffer's next action, a transition that ended its episode keeps the policy's sample (the stored "
        "next action belongs to the next episode). The mean Q is of the critics on the batch's own (s, a), averaged "
        "over both critics where there are two. It is a soft value: it counts the entropy bonus, about "
        "α · entropy · γ / (1 − γ), so variants that end at different α are not comparable through it.\n\n"
        "## What the run showed, against the lecture\n\n" + common.checks_markdown(checks)
    )


def main(argv=None) -> str:
    args, started, out, data, log = common.start(NAME, __doc__, argv)
    sp = spec(args.size, args.seeds)
    # a SAC sweep's state holds its replay buffers: too large to carry between time-limited calls
    result = common.run(sp, data, log, resumable=False)
    runs = {label: common.metrics(result, common.find(result, **params)) for label, _, params in VARIANTS}
    fig_name = _figure(out, runs)
    summary = {label: _summarise(ms) for label, ms in runs.items()}
    base_conf = common.find(result, **VARIANTS[0][2])
    # the target SAC's update used: the run's own, or SAC's default for the task's action size
    target_entropy = float(sac._resolve(base_conf.hp, envs.make(sp["env"]).action_size).target_entropy)
    checks = (_critic_checks(summary, runs, float(base_conf.hp.tau))
              + _temperature_checks(summary, runs, target_entropy))
    body = _body(sp, result, base_conf.config, fig_name, _table(summary), _tied_note(summary), checks)
    path = common.write_report(out, "SAC's components: next action, twin critics, target networks, temperature", args,
                               started, body, {"summary": summary, "checks": checks}, log)
    print(f"wrote {path}")
    return path


if __name__ == "__main__":
    common.cli(main)
