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


def _mean_of_known(x: np.ndarray) -> float:
    """The mean of the values that are not NaN (NaN if none is)."""
    x = x[~np.isnan(x)]
    return float(x.mean()) if x.size else float("nan")


def response_summary(metrics, loop=None) -> dict:
    """The response metrics of a metrics table (lanes, :data:`~ncs_engine.cost.METRIC_FIELDS`) with
    its ``loop``, or of an :class:`EpisodeBatch` (``loop`` None), over its lanes that did not
    diverge: ``J_mean`` (over every lane), the mean ``overshoot`` (a fraction of |r|) and ``peak_u`` and
    the largest ``peak_u_max``; ``settled``, the fraction that settled within the horizon,
    ``not_settled`` how many did not, ``settling_time`` the mean over the settled ones and
    ``settling_time_median`` the median over all of them (``inf`` when half or more did not
    settle); ``infeasible``, how many broke a limit (``B < J``, :func:`ncs_engine.cost.finalise`),
    ``cost_bound`` B, ``limits`` whether the loop sets any, and ``episodes`` and ``diverged``
    (lanes). NaN where no lane has the value (J alone, or every lane diverged)."""
    metrics, loop = (metrics.metrics, metrics.loop) if loop is None else (np.asarray(metrics, float), loop)
    col = {k: metrics[:, i] for i, k in enumerate(METRIC_FIELDS)}
    ok = col["t_diverged"] < 0
    pu = col["peak_u"][ok]
    st = col["settling_time"][ok]
    st = st[~np.isnan(st)]
    settled = np.isfinite(st)
    B = loop.cost_bound
    return {"overshoot": _mean_of_known(col["overshoot"][ok]), "peak_u": _mean_of_known(pu),
            "peak_u_max": float(np.nanmax(pu)) if np.any(~np.isnan(pu)) else float("nan"),
            "settled": float(settled.mean()) if st.size else float("nan"), "not_settled": int(np.sum(~settled)),
            "settling_time": float(st[settled].mean()) if settled.any() else float("nan"),
            "settling_time_median": float(np.median(st)) if st.size else float("nan"),
            "infeasible": int(np.sum(col["J"][ok] > B)), "cost_bound": B, "limits": bool(loop.cost.has_limits),
            "episodes": int(ok.size), "diverged": int(np.sum(~ok)), "J_mean": float(np.mean(col["J"]))}


def format_response(r: dict) -> str:
    """One line of :func:`response_summary` for the terminal."""
    if np.isnan(r["peak_u"]):
        return "  overshoot, settling time, peak |u|: none (every episode diverged)"
    ns = f", {r['not_settled']} not settled by T" if r["not_settled"] else ""
    st = "none settled by T" if np.isnan(r["settling_time"]) else f"{r['settling_time']:.3f} s{ns}"
    ov = "n/a (setpoint 0)" if np.isnan(r["overshoot"]) else f"{100 * r['overshoot']:.2f} %"
    inf = (f"; {r['infeasible']} of {r['episodes']} past a limit (J > B = {r['cost_bound']:.6g})"
           if r["infeasible"] or r["limits"] else "")
    inf += f"; {r['diverged']} of {r['episodes']} diverged" if r["diverged"] else ""
    return (f"  overshoot {ov}, settling time {st}, peak |u| {r['peak_u']:.4g} (max {r['peak_u_max']:.4g}){inf}"
            "   (means over the non-diverged)")


@dataclass
class EpisodeBatch:
    """Episodes run with one :class:`~ncs_engine.loop.LoopSpec`, one row per lane.

    Attributes
    ----------
    params : (L, 5) array
        ``Kp, Ki, Kd, lambda, mu`` of each lane.
    seeds : (L,) int array
    metrics : (L, len(METRIC_FIELDS)) array
        Columns :data:`~ncs_engine.cost.METRIC_FIELDS` (``J`` first; ``t_diverged`` = -1 if stable;
        the response metrics ``overshoot``, ``settling_time`` (``inf``: not settled at T),
        ``peak_u`` with all metrics only, NaN for a diverged lane).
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
        """Mean J with its confidence interval, lanes diverged, the means of the other metrics over
        the lanes that did not diverge (NaN where none has the value: J alone, or all diverged),
        the response metrics (:func:`response_summary`) and the packet counts."""
        mu, lo, hi = mean_ci(self.J, level)
        ok = ~self.diverged
        out = {"episodes": len(self), "J_mean": mu, "J_ci": (lo, hi), "diverged": int(self.diverged.sum())}
        for name in METRIC_FIELDS[1:7]:
            out[name] = _mean_of_known(self.metric(name)[ok])
        out.update(response_summary(self.metrics, self.loop))
        for p in ("sc", "ca"):
            out[f"{p}_counts"] = {k: int(v.sum()) for k, v in self.path_counts(p).items()}
        return out
