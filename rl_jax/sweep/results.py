"""A sweep folder's files and what is read from them: each run's metrics, the statistics across
seeds (final return, IQM), the per-configuration results, the table, ``best.json`` and the curves."""

from __future__ import annotations

import csv
import dataclasses
import json
import math
import os
import warnings
from typing import Any, Dict, List, Optional, Sequence

import numpy as np

from rl_jax.sweep.expand import Configuration
from rl_jax.sweep.spec import SweepSpec, _jsonable

FINAL_FRACTION = 0.1  # final_return averages the last 10 % of iterations


def atomic_write_json(path: str, obj: Any) -> None:
    """Writes ``obj`` to ``path`` so that a reader sees the old file or the whole new one."""
    tmp = f"{path}.tmp.{os.getpid()}"
    with open(tmp, "w") as f:
        json.dump(obj, f, indent=2, default=_jsonable)
        f.flush()
        os.fsync(f.fileno())
    os.replace(tmp, path)


def _read_json(path: str) -> Optional[Any]:
    try:
        with open(path) as f:
            return json.load(f)
    except (OSError, json.JSONDecodeError):
        return None


def config_dir(out: str, config_id: str) -> str:
    return os.path.join(out, "runs", config_id)


def run_dir(out: str, config_id: str, seed: int) -> str:
    return os.path.join(config_dir(out, config_id), f"seed{seed}")


def load_run_metrics(path: str) -> Dict[str, np.ndarray]:
    """A finished run's ``metrics.csv`` as ``{column: [iterations]}``."""
    with open(os.path.join(path, "metrics.csv")) as f:
        rows = list(csv.DictReader(f))
    return {k: np.array([float(r[k]) for r in rows]) for k in rows[0]}


def forward_fill(x: np.ndarray) -> np.ndarray:
    """NaNs (iterations where no episode ended) take the last finite value before them."""
    x = np.array(x, dtype=np.float64)
    last = np.nan
    for i in range(len(x)):
        if np.isfinite(x[i]):
            last = x[i]
        else:
            x[i] = last
    return x


def final_return(episode_return: np.ndarray, fraction: float = FINAL_FRACTION) -> float:
    """Mean training episode return over the last ``fraction`` of iterations (NaN-aware)."""
    r = np.asarray(episode_return, np.float64)
    k = max(1, int(math.ceil(len(r) * fraction)))
    tail = r[-k:]
    if np.isfinite(tail).any():
        return float(np.nanmean(tail))
    filled = forward_fill(r)
    return float(filled[-1])


def iqm(x: Sequence[float]) -> float:
    """Interquartile mean: the mean of the middle 50 % (``floor(n/4)`` dropped at each end)."""
    x = np.sort(np.asarray(x, np.float64))
    k = int(len(x) * 0.25)
    return float(np.mean(x[k: len(x) - k]))


def aggregate(values: Sequence[float]) -> Dict[str, float]:
    v = np.asarray(values, np.float64)
    return {"mean": float(np.mean(v)), "std": float(np.std(v)), "iqm": iqm(v),
            "min": float(np.min(v)), "max": float(np.max(v))}


def _finite_or_str(d: Dict[str, Any]) -> Dict[str, Any]:
    """inf as the string "inf" (strict JSON has no Infinity)."""
    return {k: (str(v) if isinstance(v, float) and not math.isfinite(v) else v) for k, v in d.items()}


def write_config_file(spec: SweepSpec, out: str, c: Configuration) -> None:
    """``runs/<config_id>/config.json``: what the configuration is and, fused, what its program
    trains; written once (a resumed sweep keeps the file)."""
    os.makedirs(config_dir(out, c.config_id), exist_ok=True)
    path = os.path.join(config_dir(out, c.config_id), "config.json")
    if os.path.exists(path):
        return
    atomic_write_json(path, {
        "config_id": c.config_id, "params": c.params, "algo": spec.algo, "env": spec.env,
        "preset": spec.preset, "num_timesteps": spec.num_timesteps,
        "env_steps": c.num_iterations * c.config.env_steps_per_iteration,
        "config": dataclasses.asdict(c.config), "hyperparams": dataclasses.asdict(c.hp),
        "env_overrides": c.env_updates,
        **({"fused": list(c.fused), "program_config": dataclasses.asdict(c.program_config),
            "program_hyperparams": _finite_or_str(dataclasses.asdict(c.program_hp))} if c.fused else {}),
    })


@dataclasses.dataclass(frozen=True)
class ChunkInfo:
    """What a run's ``result.json`` records of the chunk it trained in."""

    train_seconds: float
    init_seconds: float
    runs: int  # the runs it trained (without the padding)
    chunk_size: int
    devices: int


def write_run(out: str, c: Configuration, seed: int, metrics: Dict[str, np.ndarray], wall: np.ndarray,
              ev: Optional[Dict[str, np.ndarray]], chunk: ChunkInfo, tensorboard: bool) -> None:
    """A finished run's folder: its metrics (``[iterations]`` each; ``wall`` the seconds at the
    end of each) as ``metrics.jsonl``/``metrics.csv``/TensorBoard, then its ``result.json``, last
    and atomically: the run is finished exactly when that file exists. ``ev``: its evaluation
    episodes' ``return`` and ``length``, or None."""
    import shutil

    from rl_jax.logging import RunLogger

    d = run_dir(out, c.config_id, seed)
    if os.path.exists(d):
        shutil.rmtree(d)  # a partial run from an interrupted sweep
    logger = RunLogger(d, tensorboard=tensorboard)
    logger.log_chunk(metrics, extra={"wall_seconds": wall})
    rows = logger.rows
    if ev is not None:
        logger.log_scalars("eval", {"return_mean": float(np.mean(ev["return"]))}, int(rows[-1]["env_steps"]))
    logger.close()
    returns = np.array([r["episode_return"] for r in rows])
    result = {
        "config_id": c.config_id, "seed": seed, "params": c.params,
        "env_steps": int(rows[-1]["env_steps"]), "iterations": len(rows),
        "final_return": final_return(returns),
        "max_return": float(np.nanmax(returns)) if np.isfinite(returns).any() else float("nan"),
        "train_seconds_chunk": chunk.train_seconds, "init_seconds_chunk": chunk.init_seconds,
        "runs_in_chunk": chunk.runs, "chunk_size": chunk.chunk_size, "devices": chunk.devices,
        # how it trained: in a program fused with other configurations' (see fuse), or its own
        "fused": list(c.fused),
    }
    if ev is not None:
        result["eval_return"] = float(np.mean(ev["return"]))
        result["eval_return_std"] = float(np.std(ev["return"]))
        result["eval_length_mean"] = float(np.mean(ev["length"]))
    result["score"] = result.get("eval_return", result["final_return"])
    atomic_write_json(os.path.join(d, "result.json"), result)


def _write_config_result(spec: SweepSpec, out: str, c: Configuration) -> Optional[Dict[str, Any]]:
    results = [_read_json(os.path.join(run_dir(out, c.config_id, s), "result.json")) for s in spec.seeds]
    if any(r is None for r in results):
        return None
    row: Dict[str, Any] = {"config_id": c.config_id, **{k: v for k, v in c.params.items()},
                           "seeds": len(results), "env_steps": results[0]["env_steps"]}
    keys = ["score", "final_return", "max_return"] + (["eval_return"] if "eval_return" in results[0] else [])
    for key in keys:
        stats = aggregate([r[key] for r in results])
        for stat, v in stats.items():
            row[f"{key}_{stat}"] = v
    row["per_seed_score"] = [r["score"] for r in results]
    atomic_write_json(os.path.join(config_dir(out, c.config_id), "result.json"), row)
    return row


def write_tables(spec: SweepSpec, out: str, configs: List[Configuration]):
    """``results.csv``/``results.json``, ``best.json`` and ``curves.png`` from the finished configurations."""
    rows = []
    for c in configs:
        row = _write_config_result(spec, out, c)  # from the run files: the seeds may have changed
        if row is not None:
            rows.append(row)
    finished = len(rows) == len(configs)
    best = max(rows, key=lambda r: (np.nan_to_num(r["score_iqm"], nan=-np.inf), r["score_mean"])) if rows else None
    summary = {"finished_configurations": len(rows), "configurations": len(configs), "complete": finished,
               "score": "eval_return" if spec.eval_episodes else "final_return",
               "best_by": "score_iqm", "rows": rows}
    atomic_write_json(os.path.join(out, "results.json"), summary)
    if rows:
        columns = []
        for r in rows:
            for k in r:
                if k not in columns and k != "per_seed_score":
                    columns.append(k)
        tmp = os.path.join(out, "results.csv.tmp")
        with open(tmp, "w", newline="") as f:
            w = csv.DictWriter(f, fieldnames=columns, extrasaction="ignore")
            w.writeheader()
            for r in rows:
                w.writerow({k: (json.dumps(v) if isinstance(v, (list, tuple)) else v) for k, v in r.items()})
        os.replace(tmp, os.path.join(out, "results.csv"))
        atomic_write_json(os.path.join(out, "best.json"), {**best, "complete": finished})
        curves = []
        for c in configs:
            if not any(r["config_id"] == c.config_id for r in rows):
                continue
            ms = [load_run_metrics(run_dir(out, c.config_id, s)) for s in spec.seeds]
            label = ", ".join(f"{k}={_fmt(v)}" for k, v in c.params.items()) or c.config_id
            curves.append((label, ms[0]["env_steps"], np.stack([forward_fill(m["episode_return"]) for m in ms])))
        plot_curves(curves, os.path.join(out, "curves.png"), "env steps", "episode return (training)",
                    f"{spec.algo} on {spec.env}: mean ± std over {len(spec.seeds)} seeds")
    return rows, best


def _fmt(v: Any) -> str:
    return f"{v:.4g}" if isinstance(v, float) else str(v)


def plot_curves(curves, path: str, xlabel: str, ylabel: str, title: str, logx: bool = False,
                max_curves: int = 12, ax=None) -> str:
    """``curves``: ``[(label, x [T], y [seeds, T])]``; draws the mean with a ± std band per curve."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    own = ax is None
    if own:
        fig, ax = plt.subplots(figsize=(7, 4.5))
    if len(curves) > max_curves:  # keep the best ones readable
        curves = sorted(curves, key=lambda c: -np.nanmean(c[2][:, -max(1, c[2].shape[1] // 10):]))[:max_curves]
    for label, x, y in curves:
        y = np.asarray(y, np.float64)
        with warnings.catch_warnings():  # iterations before any episode ended are NaN for every seed
            warnings.simplefilter("ignore", RuntimeWarning)
            mean = np.nanmean(y, axis=0) if np.isfinite(y).any() else y[0]
            std = np.nanstd(y, axis=0) if np.isfinite(y).any() else np.zeros_like(mean)
        (line,) = ax.plot(x, mean, lw=1.5, label=label)
        ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2, lw=0)
    if logx:
        ax.set_xscale("log")
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title, fontsize=10)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7)
    if own:
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
    return path
