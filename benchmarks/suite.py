"""The benchmark suite: one command per machine, JSON per step, one Markdown table and a PNG.

    python benchmarks/suite.py --machine cpu            # this 2-core CPU (about 40 min, plus ~45 for the MJX halfcheetah rows)
    python benchmarks/suite.py --machine gpu --part 1   # a GPU, in parts that each fit a 10-minute call
    python benchmarks/suite.py --machine cpu --report   # only rebuild SUMMARY.md and scaling.png (and report.py's tables)

Each step runs as its own process with a time limit (so one that fails or runs long costs only
itself) and writes ``benchmarks/results/<machine>/<step>.json``; the report then reads every JSON
there and writes ``SUMMARY.md`` and ``scaling.png``, and ``report.py`` rebuilds ``benchmarks/README.md``
and the top-level README's results table from the same tables. Steps:

- ``physics_*``: the physics ceiling, random actions in a compiled scan, raw and with auto-reset;
- ``ppo_vs_brax_*``, ``sac_vs_brax_*``: rl_jax against brax's own trainer, same task and
  configuration, alternated in one run (the ratio is the figure to read);
- ``returns_*``: the evaluation return of both trainers' final policies at equal env steps,
  over seeds, evaluated by the same code;
- ``scaling_*``: rl_jax training throughput against num_envs and against vmapped seeds, with
  compile time, the compiled program's memory, and the share of the physics speed kept.
"""

from __future__ import annotations

import argparse
import functools
import glob
import json
import math
import os
import re
import statistics
import subprocess
import sys
import time
from typing import Callable

HERE = os.path.dirname(os.path.abspath(__file__))
PY = sys.executable


CACHE = os.path.join(os.environ.get("TMPDIR", "/tmp"), "rl_jax_suite_compile_cache")


def steps_for(machine: str, part: int | None, quick: bool) -> list[tuple[str, list[str], int]]:
    """(name, argv, time limit in seconds) for each step."""
    b = lambda script: os.path.join(HERE, script)  # noqa: E731
    if machine == "cpu":
        n = [16, 64, 256] if quick else [16, 64, 256, 1024]
        steps = [
            ("physics_classic", [b("physics_ceiling.py"), "--env", "cartpole", "--env", "pendulum",
                                 "--env", "brax:inverted_pendulum", *sum((["--num-envs", str(k)] for k in (64, 256, 1024)), [])], 900),
            ("physics_locomotion", [b("physics_ceiling.py"), "--env", "hopper", "--env", "halfcheetah", "--env", "ant",
                                    "--env", "humanoid", "--num-envs", "64", "--steps", "20"], 1500),
            # native only: MJX figures for the same tasks come from the physics_* steps (MJX at 4096
            # halfcheetah envs does not finish on this CPU)
            ("native_ceiling", [b("native_ceiling.py"), "--repeats", "5"], 1800),
            ("ppo_vs_brax_inverted_pendulum", [b("ppo_vs_brax.py"), "--env", "inverted_pendulum"], 1800),
            ("ppo_vs_brax_inverted_pendulum_native", [b("ppo_vs_brax.py"), "--env", "inverted_pendulum",
                                                      "--backend", "native"], 1800),
            ("sac_vs_brax_inverted_pendulum", [b("sac_vs_brax.py"), "--env", "inverted_pendulum"], 1800),
            ("scaling_ppo_cartpole", [b("scaling.py"), "--algo", "ppo", "--env", "cartpole",
                                      *sum((["--num-envs", str(k)] for k in n), []),
                                      "--seeds", "1", "--seeds", "4", "--seeds", "16"], 1800),
            ("scaling_sac_pendulum", [b("scaling.py"), "--algo", "sac", "--env", "pendulum",
                                      "--num-envs", "16", "--num-envs", "128", "--seeds", "1", "--seeds", "4"], 1200),
            ("sac_vs_brax_inverted_pendulum_native", [b("sac_vs_brax.py"), "--env", "inverted_pendulum",
                                                      "--backend", "native"], 1800),
            # the MJX figures beside the native ones (physics_* above run our tasks on native)
            ("physics_classic_mjx", [b("physics_ceiling.py"), "--backend", "mjx", "--env", "cartpole", "--env", "pendulum",
                                     *sum((["--num-envs", str(k)] for k in (64, 256, 1024)), [])], 900),
            ("physics_locomotion_mjx", [b("physics_ceiling.py"), "--backend", "mjx", "--env", "hopper", "--env",
                                        "halfcheetah", "--env", "ant", "--env", "humanoid", "--num-envs", "64",
                                        "--steps", "20"], 1500),
            # physics-bound: brax's halfcheetah PPO configuration scaled to a 2-core CPU
            ("ppo_vs_brax_halfcheetah_native", [b("ppo_vs_brax.py"), "--env", "halfcheetah", "--config", "halfcheetah_cpu",
                                                "--backend", "native", "--timesteps", "163840", "--rounds", "1"], 900),
            # the same two trainers on the same MJX halfcheetah (slow on a 2-core CPU: about 20 min each)
            ("ppo_vs_brax_halfcheetah", [b("ppo_vs_brax.py"), "--env", "halfcheetah", "--config", "halfcheetah_cpu",
                                         "--timesteps", "163840", "--rounds", "1"], 2400),
            ("sac_vs_brax_halfcheetah", [b("sac_vs_brax.py"), "--env", "halfcheetah", "--timesteps", "74752",
                                         "--rounds", "1"], 2400),
            # evaluation return at equal env steps, 3 seeds each, same configurations as the speed rows
            ("returns_ppo_vs_brax_inverted_pendulum", [b("returns_vs_brax.py"), "--algo", "ppo", "--seeds", "3"], 1800),
            ("returns_sac_vs_brax_inverted_pendulum", [b("returns_vs_brax.py"), "--algo", "sac", "--seeds", "3"], 1500),
        ]
        return steps if part is None else [steps[part - 1]]
    parts = {
        # one round: on an H200 brax's SAC halfcheetah run alone (compile and 8,192-step prefill
        # included) took more than 170 s of 74,752 env steps, so two rounds do not fit one call
        1: [("sac_vs_brax_halfcheetah", [b("sac_vs_brax.py"), "--env", "halfcheetah", "--timesteps", "74752",
                                         "--rounds", "1"], 540)],
        2: [("ppo_vs_brax_ant", [b("ppo_vs_brax.py"), "--env", "ant", "--timesteps", "5242880"], 400),
            ("physics_locomotion", [b("physics_ceiling.py"), "--env", "brax:ant", "--env", "brax:halfcheetah",
                                    "--env", "humanoid", *sum((["--num-envs", str(k)] for k in (1024, 4096, 16384)), [])], 150)],
        # (a persistent compilation cache: the later seeds of both trainers load their programs)
        4: [("returns_ppo_vs_brax_ant", [b("returns_vs_brax.py"), "--algo", "ppo", "--env", "ant", "--seeds", "3",
                                         "--timesteps", "5242880", "--compile-cache", CACHE], 560)],
        5: [("returns_sac_vs_brax_halfcheetah", [b("returns_vs_brax.py"), "--algo", "sac", "--env", "halfcheetah",
                                                 "--seeds", "3", "--timesteps", "74752", "--compile-cache", CACHE], 560)],
        # ours alone with brax's target entropy -|A|/2, against part 5's runs (brax's are the same runs
        # again, so they are not repeated): how much of part 5's gap that default explains
        6: [("returns_sac_vs_brax_halfcheetah_brax_entropy", [b("returns_vs_brax.py"), "--algo", "sac", "--env",
                                                              "halfcheetah", "--seeds", "3", "--timesteps", "74752",
                                                              "--trainers", "rl_jax", "--ours-target-entropy", "-0.5",
                                                              "--compile-cache", CACHE], 300)],
        # ours alone with brax's warm-up (samples of the initial policy instead of uniform actions),
        # then with that and brax's target entropy together, against part 5's runs
        7: [("returns_sac_vs_brax_halfcheetah_policy_warmup", [b("returns_vs_brax.py"), "--algo", "sac", "--env",
                                                               "halfcheetah", "--seeds", "3", "--timesteps", "74752",
                                                               "--trainers", "rl_jax", "--ours-warmup-actions", "policy",
                                                               "--compile-cache", CACHE], 250),
            ("returns_sac_vs_brax_halfcheetah_brax_warmup_entropy",
             [b("returns_vs_brax.py"), "--algo", "sac", "--env", "halfcheetah", "--seeds", "3", "--timesteps", "74752",
              "--trainers", "rl_jax", "--ours-warmup-actions", "policy", "--ours-target-entropy", "-0.5",
              "--compile-cache", CACHE], 200)],
        # PPO halfcheetah at brax's published configuration (2048 envs, 327,680 env steps per
        # training step), 10 training steps: results are written after every seed, so a seed that
        # does not fit the call is lost alone
        8: [("returns_ppo_vs_brax_halfcheetah", [b("returns_vs_brax.py"), "--algo", "ppo", "--env", "halfcheetah",
                                                 "--seeds", "3", "--timesteps", "3276800", "--compile-cache", CACHE], 540)],
        # (PPO first: SAC's points at 128 envs are physics-latency-bound, so they say less if the call runs short)
        3: [("scaling_ppo_ant", [b("scaling.py"), "--algo", "ppo", "--env", "brax:ant", "--rollout-length", "80",
                                 *sum((["--num-envs", str(k)] for k in (256, 1024, 4096, 16384)), []),
                                 "--seeds", "1", "--seeds", "4"], 200),
            ("scaling_sac_halfcheetah", [b("scaling.py"), "--algo", "sac", "--env", "brax:halfcheetah",
                                         "--num-envs", "128", "--num-envs", "1024", "--seeds", "1", "--seeds", "8"], 300)],
    }
    return [s for k in sorted(parts) if part in (None, k) for s in parts[k]]


def run_steps(machine: str, out_dir: str, steps) -> None:
    os.makedirs(out_dir, exist_ok=True)
    env = dict(os.environ, PYTHONUNBUFFERED="1",
               PYTHONPATH=os.pathsep.join(filter(None, [os.path.dirname(HERE), HERE, os.environ.get("PYTHONPATH")])))
    for name, argv, limit in steps:
        out = os.path.join(out_dir, f"{name}.json")
        print(f"\n=== {name} (limit {limit} s) ===", flush=True)
        t = time.perf_counter()
        try:
            proc = subprocess.run([PY, *argv, "--out", out], env=env, timeout=limit)
            status = f"exit {proc.returncode}"
        except subprocess.TimeoutExpired:
            status = "timed out (partial results kept where the step writes as it goes)"
        print(f"=== {name}: {status} after {time.perf_counter() - t:.0f} s ===", flush=True)


def _fmt(x, unit=""):
    if not isinstance(x, (int, float)) or isinstance(x, bool):
        return "–"
    if isinstance(x, float) and x < 100:
        return f"{x:.2f}{unit}"
    return f"{x:,.0f}{unit}"


def _n(x):
    """A count as it is (num_envs, threads, seeds), "–" where absent."""
    return str(x) if isinstance(x, int) and not isinstance(x, bool) else "–"


def _get(d, *path):
    """``d[path[0]][path[1]]...``, or None where a step of the path is missing (an older JSON)."""
    for p in path:
        if isinstance(d, dict) and p in d:
            d = d[p]
        elif isinstance(d, list) and isinstance(p, int) and -len(d) <= p < len(d):
            d = d[p]
        else:
            return None
    return d


def _ratio(x):
    return f"**{x:.2f}**" if isinstance(x, (int, float)) else "–"


def _pct(x):
    return f"{100 * x:.0f} %" if isinstance(x, (int, float)) and x else "–"


def seed_stats(v: dict, trainer: str) -> dict | None:
    """A returns comparison's ``across_seeds`` entry for ``trainer``, with the IQM of its seeds'
    returns added where its runs hold four or more (the files keep mean, std, min and max only;
    with fewer seeds the IQM drops none and is the mean). No IQM where a seed diverged: over the
    finite seeds it would trim the wrong ones, and a ratio of IQMs would flatter the trainer."""
    st = _get(v, "across_seeds", trainer)
    runs = _get(v, "runs", trainer)
    rets = [r["eval_return"] for r in runs if isinstance(r, dict) and isinstance(r.get("eval_return"), (int, float))
            and math.isfinite(r["eval_return"])] if isinstance(runs, list) else []
    if not isinstance(st, dict) or len(rets) < 4 or st.get("diverged"):
        return st
    from rl_jax.sweep.results import iqm  # imported here: rl_jax imports jax, which the other tables need not
    return dict(st, iqm=iqm(rets))


def _mean_std(st, digits=1):
    """"IQM x, mean ± std (min–max)" of an ``across_seeds`` entry (each part where present), "–"
    where it has no mean."""
    if not isinstance(st, dict) or not isinstance(st.get("mean"), (int, float)):
        return "–" + _diverged(st)
    text = f"IQM {st['iqm']:.{digits}f}, " if isinstance(st.get("iqm"), (int, float)) else ""
    text += f"{st['mean']:.{digits}f}"
    if isinstance(st.get("std"), (int, float)):
        text += f" ± {st['std']:.{digits}f}"
    if isinstance(st.get("min"), (int, float)) and isinstance(st.get("max"), (int, float)):
        text += f" ({st['min']:.{digits}f}–{st['max']:.{digits}f})"
    return text + _diverged(st)


def _diverged(st) -> str:
    """", n diverged" where an ``across_seeds`` entry counts seeds whose return was non-finite."""
    return f", {st['diverged']} diverged" if isinstance(st, dict) and st.get("diverged") else ""


def machine_of(v: dict) -> str:
    """Where a JSON's figures were measured: its ``machine``, or for a multi-device run on an
    accelerator the accelerator (its ``machine`` is the host's), or its ``device``; "–" if none."""
    kind = v.get("device_kind")
    if kind and kind != "cpu":  # written as brax_compat.machine() writes an accelerator's
        cores = re.search(r"(\d+) cores", v.get("machine") or "")
        return f"{kind} ({v.get('backend', 'gpu')})" + (f", host {cores.group(1)} cores" if cores else "")
    return v.get("machine") or v.get("device") or "–"


def short(m: str) -> str:
    """"NVIDIA H100 80GB HBM3 (gpu), host 16 cores" -> "NVIDIA H100 80GB HBM3"."""
    return re.sub(r" \((gpu|cuda|rocm)\)|, host \d+ cores|, \d+ cores, \w+$", "", m)


# What the files that no table reads measure, by the start of their name (the index of the rest).
OTHER = {
    "compile_": "compile time of each part of PPO's program (`compile_time.py`)",
    "first_run_": "one `rl-jax train --env <task>` as typed (its `command` in the file), timed end to end",
    "first_update_kl_": "the first PPO iterations' KL under brax's initialisation and ours: at a learning rate "
                        "of 1e-12, or (with the entropy, where recorded) with the behaviour policy under the "
                        "updated statistics (`first_update_kl.py`)",
    "learner_variants_": "the PPO update alone under one-change variants (`learner_variants.py`)",
    "rollout_ablation_": "the PPO rollout keeping less of each step (`ppo_stages.py --ablate`)",
    "sac_humanoid_shapes_": "SAC on humanoid at several updates per env step, one seed each (`rl-jax train`)",
    "sac_update_gate_": "SAC's warm-up gate as a conditional against a select (`sac_stages.py`)",
    "sac_warmup_actions_": "our SAC with uniform against policy warm-up actions, over seeds (`rl-jax train`)",
    "stages_ppo_": "time of each stage of one PPO iteration (`ppo_stages.py`)",
    "stages_sac_": "env step against update time inside SAC's compiled loop (`sac_stages.py`)",
    "trainer_physics_state_": "a trainer with `physics_state` full against live (`physics_state.py`)",
    "xla_loops_": "the MJX step under XLA options that change how loops are launched (`xla_loops.py`)",
}


def _comparison_rows(label: str, v: dict) -> list[str]:
    """A comparison's rows: ours against brax, then each further side of ours timed in the same
    rounds (``ratios_over_brax``, e.g. ``rl_jax_native``)."""
    settings = v.get("settings") if isinstance(v.get("settings"), dict) else {}
    log = settings.get("brax_log_training_metrics")
    log = "–" if log is None else ("on" if log else "off")
    envs = _get(v, "config", "num_envs") or _get(v, "brax_config", "num_envs")
    start = f"| {_n(envs)} | {_fmt(v.get('timesteps_per_run'))} | {_n(v.get('rounds'))} |"
    runs = v.get("runs") if isinstance(v.get("runs"), dict) else {}
    rows = []
    for side in ["rl_jax", *[s for s in (v.get("ratios_over_brax") or {}) if s != "rl_jax"]]:
        done = [r for r in runs.get(side) or [] if isinstance(r, dict)]
        compile_s = [r["compile_s"] for r in done if isinstance(r.get("compile_s"), (int, float))]
        sps = v.get("rl_jax_steady_sps") if side == "rl_jax" else (
            statistics.median(r["steady_sps"] for r in done) if done else None)
        ratio = v.get("ratio_rl_jax_over_brax") if side == "rl_jax" else _get(v, "ratios_over_brax", side)
        rows.append(f"| {label}{'' if side == 'rl_jax' else f' ({side})'} {start} {_fmt(sps)} | "
                    f"{_fmt(v.get('brax_steady_sps'))} | {_ratio(ratio)} | {_fmt(min(compile_s) if compile_s else None)} | "
                    f"{log} |")
    return rows


class _Style:
    """How the tables name their files and machines: ``name(key)`` is the text of a file's
    cell; with ``per_row`` every row names its machine and date, otherwise a table names each
    row's machine only where its rows come from several. (A plain class: this script is also
    loaded as a module that is not in ``sys.modules``, where a dataclass cannot be made.)"""

    def __init__(self, name: Callable[[str], str], per_row: bool):
        self.name, self.per_row = name, per_row

    def several(self, files) -> bool:
        return self.per_row or len({machine_of(v) for v in files}) > 1

    def head(self, several: bool) -> str:
        return (" machine | date |" if self.per_row else " machine |") if several else ""

    def rule(self, several: bool) -> str:
        return ("---|---|" if self.per_row else "---|") if several else ""

    def card(self, v: dict, several: bool) -> str:  # the machine (and date) cells of a row
        if not several:
            return ""
        return f" {short(machine_of(v))} |" + (f" {v.get('date') or '–'} |" if self.per_row else "")

    def table(self, intro: list[str], columns: str, rows: list, several: bool | None = None) -> list[str]:
        """``intro`` lines, then a table of ``columns`` (its header row) and ``rows``: (a row's
        text, the JSON it comes from)."""
        several = self.several(v for _, v in rows) if several is None else several
        return [*intro, columns + self.head(several), "|" + "---|" * (columns.count("|") - 1) + self.rule(several),
                *(text + self.card(v, several) for text, v in rows), ""]


def _comparisons(files: dict, st: _Style) -> list[str]:
    rows = [(row, v) for k, v in files.items() for row in _comparison_rows(st.name(k), v)]
    return st.table(
        ["## rl_jax against brax's own trainers (same task and configuration, alternated in one run)", "",
         "`brax logging`: brax PPO's `log_training_metrics` (on: a host callback of every training step's "
         "episode metrics inside brax's compiled loop, which slows it; off is brax's default; – where the "
         "JSON does not record it). A row `(rl_jax_native)` is our trainer on the native physics in the "
         "same run.", ""],
        "| comparison | num_envs | env steps per run | rounds | rl_jax env steps/s | brax env steps/s | ratio | "
        "rl_jax compile s | brax logging |", rows, st.several(files.values()))


def _brax_settings(files: dict, st: _Style) -> list[str]:
    def log(r):
        return "–" if r.get("log_training_metrics") is None else ("on" if r["log_training_metrics"] else "off")

    rows = [(f"| {st.name(k)} | {r.get('trainer', '–')} | {_fmt(r.get('timesteps'))} | {_n(v.get('epochs'))} | "
             f"{log(r)} | {_fmt(r.get('steady_sps'))} |", v) for k, v in files.items() for r in v.get("runs", [])]
    return st.table(["## brax's PPO under its own settings, and ours, in one run (`brax_settings.py`)", ""],
                    "| file | trainer | env steps per run | epochs | brax log_training_metrics | steady env steps/s |",
                    rows, st.several(files.values()))


def _returns(files: dict, st: _Style) -> list[str]:
    def seeds(v):
        # each trainer's count where they differ (a run of brax's trainer alone: rl_jax 0)
        counts = {t: len(r) for t in ("rl_jax", "brax") if isinstance(r := _get(v, "runs", t), list)}
        if not counts:
            return "–"
        if len(set(counts.values())) == 1:
            return next(iter(counts.values()))
        return ", ".join(f"{t} {n}" for t, n in counts.items())

    def ours(v):
        text = f"its `{v['ours_preset']}` preset" if v.get("ours_preset") else "brax's"
        if v.get("ours_target_entropy_per_dim") is not None:
            text += f", target entropy {v['ours_target_entropy_per_dim']:g} a dimension"
        text += f", warm-up actions {v['ours_warmup_actions']}" if v.get("ours_warmup_actions") else ""
        return text + "".join(f", `{k}={x}`" for k, x in (v.get("ours_changes") or {}).items())

    rows = [(f"| {st.name(k)} | {_fmt(v.get('timesteps_per_run'))} | {seeds(v)} | "
             f"{_mean_std(seed_stats(v, 'rl_jax'))} | {_mean_std(seed_stats(v, 'brax'))} | {ours(v)} |", v)
            for k, v in files.items()]
    return st.table(["## Evaluation return against brax's own trainers at equal env steps (seeds)", "",
                     "Both trainers' final policies scored by the same deterministic evaluation on brax's env "
                     "(`returns_vs_brax.py`), brax's at the published configuration for the task (brax's for PPO; "
                     "for SAC brax's on hopper and walker2d, MuJoCo Playground's elsewhere), ours at that configuration mapped onto ours or at one of its "
                     "own presets as tuned for the task, with any field changed as the last column names.", ""],
                    "| comparison | env steps per run | seeds | rl_jax IQM, mean ± std (min–max) | brax IQM, mean ± std (min–max) "
                    "| rl_jax's configuration |", rows)


def short_of_seeds(row: dict) -> bool:
    """Whether a returns.py row holds fewer seeds than asked (a run spread over sessions): its
    figures are shown, but not held to the reference."""
    return row["seeds"] < row.get("seeds_requested", row["seeds"])


def seeds_done(row: dict) -> str:
    """A returns.py row's seeds: "3 of 5" while it is short of them."""
    return f"{row['seeds']} of {row['seeds_requested']}" if short_of_seeds(row) else f"{row['seeds']}"


def _returns_zoo(files: dict, st: _Style) -> list[str]:
    rows = []
    for k, v in files.items():
        for r in v.get("rows", []):
            if not r["seeds"]:
                continue  # a run spread over sessions that has finished no seed yet
            zoo = r.get("zoo")
            verdict = "–" if zoo is None or short_of_seeds(r) else ("yes" if r["iqm"] >= zoo else "no")
            rows.append((f"| {st.name(k)} | {r['algo']} | {r['preset']} | {r['env']} | {_fmt(r.get('env_steps'))} | "
                         f"{seeds_done(r)} | {r['iqm']:.0f} | {r['mean']:.0f} ± {r['std']:.0f} | {r['min']:.0f}–{r['max']:.0f} | "
                         f"{zoo if zoo is not None else '–'} | {verdict} |", v))
    return st.table(["## Returns over seeds beside the SB3 zoo (`returns.py`)", "",
                     "Deterministic evaluation of each seed's final policy (10 episodes), across seeds. The zoo's "
                     "figures are one seed each at 1M env steps on Gym's v3 tasks with Gym's XML models; ours are "
                     "Gymnasium's v5 definitions (the same reward terms and weights for hopper, halfcheetah and "
                     "walker2d; ant without the contact forces in its observation and without the contact cost) on brax's MJCF models: Euler "
                     "integration, 4 solver iterations and fewer colliding geoms (`envs/locomotion.py`).", ""],
                    "| file | algo | preset | task | env steps | seeds | IQM | mean ± std | min–max | SB3 zoo | IQM ≥ zoo |",
                    rows)


def _sac_updates(files: dict, st: _Style) -> list[str]:
    rows = [(f"| {st.name(k)} | {_n(_get(v, 'args', 'batch_size') or _get(v, 'config', 'batch_size'))} | "
             f"{_fmt(_get(v, 'median_ms_per_update', 'rl_jax'))} | {_fmt(_get(v, 'median_ms_per_update', 'brax'))} | "
             f"{_ratio(v.get('ratio_brax_time_over_rl_jax'))} |", v) for k, v in files.items()]
    return st.table(["## One SAC update alone, ours against brax's own `sgd_step` on the same batches", ""],
                    "| comparison | batch | rl_jax ms per update | brax ms per update | brax time / rl_jax time |", rows)


def _multi_device(files: dict, st: _Style) -> list[str]:
    rows = []
    for k, v in files.items():
        devices = v.get("devices") if isinstance(v.get("devices"), dict) else {}
        forced = " (forced)" if v.get("forced_cpu_devices") else ""
        for n, r in sorted(devices.items(), key=lambda kv: int(kv[0]) if str(kv[0]).isdigit() else 0):
            ret = _mean_std({"mean": r.get("return_mean"), "std": r.get("return_std")})
            rows.append((f"| {st.name(k)} | {v.get('algo', 'ppo')} | {v.get('env', '–')} | {v.get('scaling', '–')} | "
                         f"{n}{forced} | {_n(r.get('num_envs'))} | {_fmt(r.get('steps_per_second'))} | "
                         f"{_fmt(r.get('scaling_efficiency'))} | {ret} | {_fmt(r.get('compile_s'))} |", v))
    forced = any(v.get("forced_cpu_devices") for v in files.values())
    intro = ["## Several devices (`multi_device.py`: one run per device count)", "",
             ("`(forced)` devices are XLA host devices that split one CPU and share its cores: they test "
              "the code path, not a speed-up. " if forced else "") + "Efficiency: throughput per device against one device's.",
             ""]
    return st.table(intro, "| run | algo | task | scaling | devices | num_envs | env steps/s | efficiency | "
                           "return mean ± std | compile s |", rows, st.several(files.values()))


def _physics(files: dict, st: _Style) -> list[str]:
    rows = [(f"| {st.name(k)} | {r.get('env', '–')} | {r.get('physics', 'mjx')} | {_n(r.get('num_envs'))} | "
             f"{_fmt(r.get('raw_sps'))} | {_fmt(r.get('batched_sps'))} |", v) for k, v in files.items() for r in v.get("rows", [])]
    if not rows:
        return []
    return st.table(["## Physics ceiling (random actions in a compiled scan)", "",
                     "`raw` steps every env on past the end of its episode (a fallen pole keeps falling, a cart stays "
                     "at its rail), states a trainer never visits; where random actions end episodes early it can run "
                     "slower than with auto-reset, which is then the ceiling to read (benchmarks/NOTES.md).", ""],
                    "| file | task | physics | num_envs | raw env steps/s | with auto-reset |", rows)


def _native(files: dict, st: _Style) -> list[str]:
    rows = [(f"| {st.name(k)} | {r.get('env', '–')} | {_n(r.get('num_envs'))} | {_n(r.get('threads'))} | "
             f"{_fmt(r.get('rollout_sps'))} | {_fmt(r.get('native_sps'))} | {_pct(r.get('native_over_rollout'))} | "
             f"{_fmt(r.get('mjx_sps'))} |", v) for k, v in files.items() for r in v.get("rows", [])]
    if not rows:
        return []
    return st.table(["## Native MuJoCo backend against raw `mujoco.rollout` (same states, controls, threads)", ""],
                    "| file | task | num_envs | threads | raw rollout env steps/s | native in compiled scan | kept | MJX in scan |",
                    rows, st.per_row)


def _scaling(files: dict, st: _Style, image: str | None) -> list[str]:
    rows = []
    for k, v in files.items():
        for r in v.get("rows", []):
            mib = r["program_bytes"] / 2**20 if isinstance(r.get("program_bytes"), (int, float)) else None
            rows.append((f"| {st.name(k)} | {r.get('algo', '–')} | {r.get('env', '–')} | {_n(r.get('num_envs'))} | "
                         f"{_n(r.get('seeds'))} | {_fmt(r.get('sps'))} | {_fmt(r.get('physics_sps'))} | "
                         f"{_pct(r.get('overhead'))} | {_fmt(r.get('compile_s'))} | {_fmt(mib)} |", v))
    lines = st.table(["## Training throughput against num_envs and vmapped seeds", ""],
                     "| run | algo | task | num_envs | seeds | training env steps/s | physics env steps/s | kept | "
                     "compile s | program MiB |", rows, st.several(files.values()))
    return lines + ([f"![scaling]({image})", ""] if image else [])


def _matmul_control(files: dict, st: _Style) -> list[str]:
    rows = [(f"| {st.name(k)} | {_fmt(v.get('gflops_best'))} |", v) for k, v in files.items()]
    return st.table(["## Bare-matmul control (`matmul_control.py`: tells machines under one name apart)", ""],
                    "| file | GFLOP/s (best of 5) |", rows)


def _others(files: dict, st: _Style) -> list[str]:
    lines = ["## Other measurements (read in benchmarks/NOTES.md)", "",
             "| file | what it measures | machine | date |", "|---|---|---|---|"]
    for k, v in files.items():
        what = next((w for p, w in OTHER.items() if k.startswith(p)), "–")
        lines.append(f"| {st.name(k)} | {what} | {short(machine_of(v))} | {v.get('date') or '–'} |")
    return lines + [""]


def tables(data: dict, link=None, per_row: bool = False, image: str | None = "scaling.png") -> list[str]:
    """Markdown lines of the tables built from ``data`` (file name without ``.json`` -> its JSON).

    ``link(name)`` (optional) gives the text that names a file in its row (a Markdown link, say).
    With ``per_row`` every row names its machine and date; otherwise a table names each row's
    machine only where its rows come from several. ``image``: where the scaling runs' plot is,
    shown under their table (None: not shown). A field that a JSON lacks shows as "–". Each
    file goes to the first table whose test it passes.
    """
    st = _Style(link or (lambda k: k), per_row)
    sections = [
        # (whole-trainer comparisons only: sac_update_vs_brax_* times one update alone, a table of its own)
        (lambda k, v: "_vs_brax_" in k and not k.startswith("returns_") and "runs" in v, _comparisons),
        (lambda k, v: k.startswith("brax_settings"), _brax_settings),
        (lambda k, v: k.startswith("returns_") and "rows" in v, _returns_zoo),
        (lambda k, v: k.startswith("returns_"), _returns),
        (lambda k, v: k.startswith("sac_update_vs_brax"), _sac_updates),
        (lambda k, v: k.startswith("multi_device"), _multi_device),
        (lambda k, v: k.startswith("physics"), _physics),
        (lambda k, v: k.startswith("native_ceiling"), _native),
        (lambda k, v: k.startswith("scaling"), functools.partial(_scaling, image=image)),
        (lambda k, v: k.startswith("matmul_control"), _matmul_control),
        (lambda k, v: True, _others),
    ]
    used, lines = set(), []
    for test, render in sections:
        picked = {k: v for k, v in data.items() if k not in used and test(k, v)}
        used.update(picked)
        if picked:
            lines += render(picked, st)
    return lines


def load_file(path: str) -> dict | None:
    """One result's JSON, or None where the file is missing."""
    try:
        with open(path) as f:
            return json.load(f)
    except FileNotFoundError:
        return None


def load(out_dir: str) -> dict:
    """Every ``*.json`` directly in ``out_dir``: file name without ``.json`` -> its contents."""
    data = {}
    for f in sorted(glob.glob(os.path.join(out_dir, "*.json"))):
        with open(f) as fh:
            data[os.path.basename(f)[:-5]] = json.load(fh)
    return data


def summary(machine: str, out_dir: str) -> str:
    """The text of ``out_dir/SUMMARY.md``, built from every JSON there (writes nothing)."""
    data = load(out_dir)
    lines = [f"# Benchmark results: {machine}", ""]
    described = sorted({machine_of(d) for d in data.values() if "machine" in d or "device_kind" in d})
    dates = sorted({d.get("date") for d in data.values() if d.get("date")})
    mixed = " (a table whose rows come from several of them names each row's)" if len(described) > 1 else ""
    lines += [f"Machine{'s' if len(described) > 1 else ''}: {'; '.join(described) or 'not recorded'}{mixed}. "
              f"Dates: {', '.join(dates) or 'not recorded'}.", ""]
    lines += tables(data)
    return "\n".join(lines)


def report(machine: str, out_dir: str) -> str:
    """Writes ``out_dir/SUMMARY.md`` (:func:`summary`) and, where there are scaling runs, ``scaling.png``."""
    text = summary(machine, out_dir)
    scal = {k: v for k, v in load(out_dir).items() if k.startswith("scaling")}
    if scal:
        _plot(scal, os.path.join(out_dir, "scaling.png"))
    with open(os.path.join(out_dir, "SUMMARY.md"), "w") as f:
        f.write(text)
    return text


def _plot(scal: dict, path: str) -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (a, b) = plt.subplots(1, 2, figsize=(10, 4))
    for k, v in scal.items():
        rows = [r for r in v["rows"] if r["seeds"] == 1]
        rows.sort(key=lambda r: r["num_envs"])
        label = f"{rows[0]['algo']} {rows[0]['env']}" if rows else k
        if rows:
            a.plot([r["num_envs"] for r in rows], [r["sps"] for r in rows], "o-", label=f"{label} training")
            if all(r.get("physics_sps") for r in rows):
                a.plot([r["num_envs"] for r in rows], [r["physics_sps"] for r in rows], "x--", label=f"{label} physics")
        srows = sorted((r for r in v["rows"] if r["num_envs"] == (rows[0]["num_envs"] if rows else 0)),
                       key=lambda r: r["seeds"])
        if len(srows) > 1:
            b.plot([r["seeds"] for r in srows], [r["sps"] for r in srows], "o-", label=label)
    for ax, xl in ((a, "num_envs"), (b, "vmapped seeds (at the smallest num_envs)")):
        ax.set_xscale("log", base=2)
        ax.set_yscale("log")
        ax.set_xlabel(xl)
        ax.set_ylabel("env steps / s")
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--machine", choices=("cpu", "gpu"), required=True)
    p.add_argument("--part", type=int, default=None, help="run one part only (GPU: 1-8, CPU: step 1-14)")
    p.add_argument("--quick", action="store_true", help="smaller CPU scaling sweep")
    p.add_argument("--report", action="store_true",
                   help="only rebuild SUMMARY.md and scaling.png (and, for the default folder, the tables of report.py)")
    p.add_argument("--out-dir", default=None, help="default benchmarks/results/<machine>")
    args = p.parse_args()
    out_dir = args.out_dir or os.path.join(HERE, "results", args.machine)
    if not args.report:
        run_steps(args.machine, out_dir, steps_for(args.machine, args.part, args.quick))
    print(report(args.machine, out_dir))
    if args.out_dir is None:  # the committed folder: keep benchmarks/README.md and the README's table in step
        import report as tables_report
        for rel in tables_report.write():
            print(f"wrote {rel}")


if __name__ == "__main__":
    main()
