"""The reports' figures: a grid of axes, a curve's mean across seeds with its band, and the PNG.
matplotlib is imported on first use, with the Agg backend (files only, no window)."""

from __future__ import annotations

import os

import numpy as np


def figure(ncols: int, nrows: int = 1, width: float = 5.5, height: float = 4.0):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(nrows, ncols, figsize=(width * ncols, height * nrows), squeeze=False)
    return fig, axes


def save(fig, out: str, name: str) -> str:
    import matplotlib.pyplot as plt

    for ax in fig.axes:
        try:
            ax.ticklabel_format(axis="x", style="sci", scilimits=(-3, 4))
        except AttributeError:  # a log or categorical axis
            pass
    fig.tight_layout()
    fig.savefig(os.path.join(out, name), dpi=90)
    plt.close(fig)
    return name


def band(ax, x, y, label: str, logy: bool = False) -> None:
    """Mean across seeds with a ± std band (for a log axis: the geometric mean and its ± 1 std)."""
    import warnings

    warnings.filterwarnings("ignore", message="Mean of empty slice")
    warnings.filterwarnings("ignore", message="Degrees of freedom")
    y = np.asarray(y, np.float64)
    if logy:
        ly = np.log10(np.maximum(y, 1e-12))
        mean, std = np.nanmean(ly, 0), np.nanstd(ly, 0)
        (line,) = ax.plot(x, 10 ** mean, lw=1.4, label=label)
        ax.fill_between(x, 10 ** (mean - std), 10 ** (mean + std), color=line.get_color(), alpha=0.2, lw=0)
        ax.set_yscale("log")
    else:
        mean, std = np.nanmean(y, 0), np.nanstd(y, 0)
        (line,) = ax.plot(x, mean, lw=1.4, label=label)
        ax.fill_between(x, mean - std, mean + std, color=line.get_color(), alpha=0.2, lw=0)
    ax.grid(alpha=0.3)
