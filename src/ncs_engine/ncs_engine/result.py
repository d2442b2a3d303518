"""Result of a batch of episodes: everything a plot or a report needs."""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy import stats

from ncs_netem import COUNT_FIELDS

from .cost import METRIC_FIELDS


def mean_ci(x: np.ndarray, level: float = 0.95) -> tuple[float, float, float]:
    """Mean of ``x`` and the two-sided Student-t confidence interval ``(lo, hi)``."""
    x = np.asarray(x, dtype=float)
    mu = float(np.mean(x))
    if x.size < 2:
        return mu, float("nan"), float("nan")
    half = float(stats.t.ppf(0.5 + level / 2, x.size - 1) * np.std(x, ddof=1) / np.sqrt(x.size))
    return mu, mu - half, mu + half


@dataclass
class EpisodeBatch:
    """Episodes run with one :class:`~ncs_engine.loop.LoopSpec`, one row per lane.

    Attributes
    ----------
    params : (L, 5) array
        ``Kp, Ki, Kd, lambda, mu`` of each lane.
    seeds : (L,) int array
    metrics : (L, 8) array
        Columns :data:`~ncs_engine.cost.METRIC_FIELDS` (``J`` first; ``t_diverged`` = -1 if stable).
    counts : (L, 2, 5) int array
        Per path (sensor->controller, controller->actuator) the counters
        :data:`~ncs_netem.COUNT_FIELDS`.
    t, y, u, u_applied : arrays or None
        Sample times ``k Ts`` (k = 0..K), output at the samples (L, K+1), commanded control
        (L, K) and the actuator's applied value at the samples (L, K); only when recorded.
    """

    loop: Any
    params: np.ndarray
    seeds: np.ndarray
    metrics: np.ndarray
    counts: np.ndarray
    t: np.ndarray | None = None
    y: np.ndarray | None = None
    u: np.ndarray | None = None
    u_applied: np.ndarray | None = None
    info: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return self.metrics.shape[0]

    def metric(self, name: str) -> np.ndarray:
        return self.metrics[:, METRIC_FIELDS.index(name)]

    @property
    def J(self) -> np.ndarray:
        return self.metrics[:, METRIC_FIELDS.index("J")]

    @property
    def diverged(self) -> np.ndarray:
        return self.metrics[:, METRIC_FIELDS.index("t_diverged")] >= 0

    def path_counts(self, path: str) -> dict[str, np.ndarray]:
        """``path`` is ``"sc"`` or ``"ca"``."""
        i = {"sc": 0, "ca": 1}[path]
        return {f: self.counts[:, i, c] for c, f in enumerate(COUNT_FIELDS)}

    def summary(self, level: float = 0.95) -> dict:
        mu, lo, hi = mean_ci(self.J, level)
        out = {"episodes": len(self), "J_mean": mu, "J_ci": (lo, hi), "diverged": int(self.diverged.sum())}
        for name in METRIC_FIELDS[1:7]:
            out[name] = float(np.nanmean(self.metric(name))) if np.any(~self.diverged) else float("nan")
        for p in ("sc", "ca"):
            out[f"{p}_counts"] = {k: int(v.sum()) for k, v in self.path_counts(p).items()}
        return out
