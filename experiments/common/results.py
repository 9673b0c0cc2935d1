"""Reading a finished sweep: its configurations by their parameters, each seed's metrics, and
the summaries of a return curve that the reports compare."""

from __future__ import annotations

import json
import os
from typing import Dict, List

import numpy as np

from rl_jax import sweep as sweeplib


def find(result: sweeplib.SweepResult, **params) -> sweeplib.Configuration:
    for c in result.configurations:
        if all(_same(c.params.get(k), v) for k, v in params.items()):
            return c
    raise KeyError(f"no configuration with {params} in {[c.params for c in result.configurations]}")


def _same(a, b) -> bool:
    if isinstance(a, float) or isinstance(b, float):
        return a is not None and b is not None and abs(float(a) - float(b)) <= 1e-9 * max(1.0, abs(float(b)))
    return a == b


def metrics(result: sweeplib.SweepResult, conf: sweeplib.Configuration) -> List[Dict[str, np.ndarray]]:
    """Per seed, the run's metrics ``{name: [iterations]}``."""
    seeds = json.load(open(os.path.join(result.out, "sweep.json")))["seeds"]
    return [sweeplib.load_run_metrics(sweeplib.run_dir(result.out, conf.config_id, s)) for s in seeds]


def trained_fused(result: sweeplib.SweepResult, conf: sweeplib.Configuration) -> bool:
    """Whether any seed of ``conf`` trained in a fused program (its ``result.json`` says so: a
    resumed sweep may have trained it in an earlier call, fused or not)."""
    seeds = json.load(open(os.path.join(result.out, "sweep.json")))["seeds"]
    return any(json.load(open(os.path.join(sweeplib.run_dir(result.out, conf.config_id, s), "result.json"))).get("fused")
               for s in seeds)


def stacked(ms: List[Dict[str, np.ndarray]], key: str, fill: bool = False) -> np.ndarray:
    y = np.stack([m[key] for m in ms])
    return np.stack([sweeplib.forward_fill(r) for r in y]) if fill else y


def smooth(y: np.ndarray, frac: float = 0.05) -> np.ndarray:
    """Moving average over ``frac`` of the iterations along the last axis (edges: shorter windows)."""
    y = np.asarray(y, np.float64)
    w = max(1, int(round(y.shape[-1] * frac)))
    if w == 1:
        return y
    kernel = np.ones(w)
    pad = np.isfinite(y)
    num = np.apply_along_axis(lambda r: np.convolve(np.nan_to_num(r), kernel, "same"), -1, y)
    den = np.apply_along_axis(lambda r: np.convolve(r.astype(float), kernel, "same"), -1, pad)
    with np.errstate(invalid="ignore", divide="ignore"):
        return num / den


def returns_summary(ms: List[Dict[str, np.ndarray]]) -> Dict[str, float]:
    """Per-seed initial (first 10 %), peak (smoothed) and final (last 10 %) returns, aggregated."""
    r = stacked(ms, "episode_return", fill=True)
    # the first 10 % of the episodes that ended (an iteration may end none: NaN until one does)
    initial = np.array([np.mean(row[np.isfinite(row)][: max(1, int(np.isfinite(row).sum()) // 10)])
                        if np.isfinite(row).any() else np.nan for row in r])
    final = np.array([sweeplib.final_return(m["episode_return"]) for m in ms])
    peak = np.nanmax(smooth(r), axis=1)
    gain = np.maximum(peak - initial, 1e-9)
    drop = (peak - final) / gain  # 0: ended at its peak; 1: fell back to where it started
    return {
        "initial": float(np.mean(initial)), "peak": float(np.mean(peak)),
        "final_mean": float(np.mean(final)), "final_std": float(np.std(final)), "final_iqm": sweeplib.iqm(final),
        "drop_mean": float(np.mean(drop)), "drop_max": float(np.max(drop)),
        "auc": float(np.nanmean(r)),  # mean return over training: higher = learned sooner
        "auc_std": float(np.std(np.nanmean(r, axis=1))),
        "seeds": int(len(ms)),
        "ceiling": bool(np.all(final == np.nanmax(r))),  # every seed ended at the best return seen
    }
