"""Host-side outputs of a run: JSONL/CSV metrics, TensorBoard events, a learning curve."""

from __future__ import annotations

import csv
import json
import math
import os
from typing import Dict, List

import numpy as np


class RunLogger:
    """Appends one row of scalars per iteration to ``metrics.jsonl``, ``metrics.csv`` and TensorBoard."""

    def __init__(self, out_dir: str, tensorboard: bool = True, keep_rows: int | None = None,
                 purge_step: int | None = None):
        """``keep_rows`` continues a resumed run: the first ``keep_rows`` rows of an existing
        ``metrics.jsonl`` are kept and any later ones (logged after the checkpoint the run
        resumes from) are dropped; ``purge_step`` drops TensorBoard events from that step on."""
        os.makedirs(out_dir, exist_ok=True)
        self.out_dir = out_dir
        self.rows: List[Dict[str, float]] = []
        path = os.path.join(out_dir, "metrics.jsonl")
        if keep_rows and os.path.isfile(path):
            with open(path) as f:
                self.rows = [json.loads(line) for line, _ in zip(f, range(keep_rows))]
        self._jsonl = open(path, "w")
        for row in self.rows:
            self._jsonl.write(json.dumps(row) + "\n")
        self._tb = None
        if tensorboard:
            from tensorboardX import SummaryWriter

            # a queue long enough for a chunk's rows: with tensorboardX's default of 10 events each
            # write waits on the writer thread
            self._tb = SummaryWriter(os.path.join(out_dir, "tb"), purge_step=purge_step, max_queue=4096)

    def log_chunk(self, metrics: Dict[str, np.ndarray], extra: Dict[str, np.ndarray] | None = None) -> None:
        """``metrics`` holds arrays ``[n]`` stacked over the chunk's iterations."""
        metrics = {k: np.asarray(v) for k, v in metrics.items()}
        if extra:
            metrics.update({k: np.asarray(v) for k, v in extra.items()})
        n = len(next(iter(metrics.values())))
        for i in range(n):
            row = {k: float(v[i]) for k, v in metrics.items()}
            if row.get("episodes", 1.0) == 0:  # no episode ended in this iteration
                row["episode_return"] = math.nan
                row["episode_length"] = math.nan
            self.rows.append(row)
            self._jsonl.write(json.dumps(row) + "\n")
            if self._tb is not None:
                self._add_scalars("train", row, int(row.get("env_steps", len(self.rows))))
        self._jsonl.flush()

    def _add_scalars(self, prefix: str, values: Dict[str, float], step: int) -> None:
        """One TensorBoard event per step holding all its scalars (the finite ones), where
        ``add_scalar`` writes one event per value: 27 times fewer events, and a sweep's 60 runs
        of 500 iterations write theirs in seconds instead of minutes."""
        from tensorboardX.proto.summary_pb2 import Summary

        summary = Summary(value=[Summary.Value(tag=f"{prefix}/{k}", simple_value=float(v))
                                 for k, v in values.items() if math.isfinite(v)])
        # (through the writer's own file writer, so purge_step applies as for add_scalar)
        self._tb._get_file_writer().add_summary(summary, step)

    def log_scalars(self, prefix: str, values: Dict[str, float], step: int) -> None:
        if self._tb is not None:
            self._add_scalars(prefix, values, step)

    def close(self) -> None:
        self._jsonl.close()
        if self.rows:
            keys = list(self.rows[0])
            with open(os.path.join(self.out_dir, "metrics.csv"), "w", newline="") as f:
                w = csv.DictWriter(f, fieldnames=keys)
                w.writeheader()
                w.writerows(self.rows)
        if self._tb is not None:
            self._tb.close()

    def plot_curve(self, title: str, path: str | None = None) -> str:
        """Episode return against env steps, as a PNG."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        path = path or os.path.join(self.out_dir, "curve.png")
        steps = np.array([r["env_steps"] for r in self.rows])
        ret = np.array([r["episode_return"] for r in self.rows])
        ok = np.isfinite(ret)
        fig, ax = plt.subplots(figsize=(6, 4))
        ax.plot(steps[ok], ret[ok], lw=1.5)
        ax.set_xlabel("env steps")
        ax.set_ylabel("episode return (training)")
        ax.set_title(title)
        ax.grid(alpha=0.3)
        fig.tight_layout()
        fig.savefig(path, dpi=100)
        plt.close(fig)
        return path
