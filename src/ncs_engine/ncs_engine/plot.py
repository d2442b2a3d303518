"""PNG plots of episode batches: the spread over seeds, not one lucky run."""
from __future__ import annotations

from pathlib import Path
from typing import Sequence

import numpy as np

from ncs_core.fileio import save_figure

from .result import EpisodeBatch


def _band(ax, t, Y, color, label):
    ok = np.all(np.isfinite(Y), axis=1)
    Y = Y[ok]
    if Y.shape[0] == 0:
        ax.plot([], [], color=color, label=f"{label}: every seed diverged")
        return
    med = np.median(Y, axis=0)
    if Y.shape[0] >= 5:
        lo, hi = np.percentile(Y, [5, 95], axis=0)
        ax.fill_between(t, lo, hi, color=color, alpha=0.25, lw=0, label=f"{label} 5-95% over {Y.shape[0]} seeds")
    ax.plot(t, med, color=color, lw=1.3, label=f"{label} median")


def plot_batches(batches: Sequence[EpisodeBatch], labels: Sequence[str], path: str | Path, title: str = "",
                 caption: str = "") -> Path:
    """Plot y(t) and the commanded u(t) of one or more recorded batches into ``path`` (PNG)."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ay, au) = plt.subplots(2, 1, figsize=(9, 6.5), sharex=True)
    colors = plt.rcParams["axes.prop_cycle"].by_key()["color"]
    for i, (b, lab) in enumerate(zip(batches, labels)):
        if b.y is None:
            raise ValueError("plot_batches: the batch was not recorded (simulate(..., record=True))")
        c = colors[i % len(colors)]
        _band(ay, b.t, b.y, c, lab)
        _band(au, b.t[:-1], b.u, c, lab)
    r = batches[0].loop.setpoint
    ay.axhline(r, color="k", lw=0.6, ls="--", label="set-point")
    ay.set_ylabel("plant output y")
    au.set_ylabel("controller output u")
    au.set_xlabel("time [s]")
    ay.legend(fontsize=7, loc="best")
    au.legend(fontsize=7, loc="best")
    ay.set_title(title, fontsize=10)
    if caption:
        fig.text(0.01, 0.005, caption, fontsize=7, wrap=True, va="bottom")
        fig.subplots_adjust(bottom=0.14)
    path = Path(path)
    try:
        save_figure(fig, path, dpi=110)
    finally:
        plt.close(fig)
    return path
