"""Cost functionals of an episode: J = w1 ITAE + w2 ISCO (paper eq. (1)) and companions.

* ``ITAE = int t |e| dt``, ``IAE = int |e|``, ``ISE = int e^2``, ``ITSE = int t e^2``,
  ``ISTES = int t^2 e^2`` with ``e = r - y`` the plant output error, integrated by the
  trapezoidal rule on the plant grid ``h`` over ``[0, T]``.
* ``ISCO = int u^2 dt`` with ``u`` the controller output as commanded (``isco_signal="commanded"``,
  the paper's "controller output"; piecewise constant over Ts, integrated exactly) or as applied at
  the actuator (``"applied"``).
* A run whose ``|y|`` exceeds ``divergence_bound`` at a sampling instant is stopped there and
  scored ``J = penalty * (2 - t_div / T)``: always above any stable run's J (for the default
  bound and penalty), and worse the earlier it diverged, so a search can still rank unstable
  candidates.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ncs_core import validate as v
from ncs_core.loop_schema import default

METRIC_FIELDS = ("J", "ITAE", "ISCO", "IAE", "ISE", "ITSE", "ISTES", "t_diverged")


@dataclass(frozen=True)
class CostSpec:
    """Weights, ISCO signal and divergence penalty (defaults: :data:`ncs_core.loop_schema.LOOP`,
    the paper's w1 = w2 = 1)."""

    w1: float = default("w1")
    w2: float = default("w2")
    isco_signal: str = default("isco_signal")
    divergence_bound: float = default("divergence_bound")
    penalty: float = default("penalty")

    def __post_init__(self) -> None:
        v.nonneg("w1", self.w1)
        v.nonneg("w2", self.w2)
        v.choice("isco_signal", self.isco_signal, ("commanded", "applied"))
        v.positive("divergence_bound", self.divergence_bound)
        v.positive("penalty", self.penalty)

    def to_dict(self) -> dict:
        return {"w1": self.w1, "w2": self.w2, "isco_signal": self.isco_signal,
                "divergence_bound": self.divergence_bound, "penalty": self.penalty}


def penalised(cost: CostSpec, t_div: float, T: float) -> float:
    """The J of a run that diverged at ``t_div`` seconds."""
    return cost.penalty * (2.0 - t_div / T)


class CostAccumulator:
    """Integrates the cost of ``n_lanes`` episodes from streamed samples.

    The same rules as the compiled kernel (module docstring): feed the plant output of every
    tick with :meth:`add_ticks`, every commanded control value with :meth:`add_command`, then
    :meth:`finish` with the output at ``t = T``. Used by the reference loop and by the tuner
    that scores episodes from their MCAP recordings.
    """

    def __init__(self, n_lanes: int, h: float, Ts: float, r: float, cost: CostSpec, full: bool = True):
        self.h, self.Ts, self.r, self.cost, self.full = h, Ts, r, cost, full
        self.s = np.zeros((6, n_lanes))  # itae, iae, ise, itse, istes, isco
        self.e0 = None

    def add_ticks(self, first_tick: int, y: np.ndarray) -> None:
        """``y`` has shape (n_lanes, n): outputs at ticks ``first_tick .. first_tick + n - 1``."""
        e = self.r - y
        if self.e0 is None and first_tick == 0:
            self.e0 = e[:, 0].copy()
        t = (first_tick + np.arange(y.shape[1])) * self.h
        ae = np.abs(e)
        for j in range(y.shape[1]):  # sequential, in the kernel's order
            self.s[0] += t[j] * ae[:, j]
            if self.full:
                e2 = e[:, j] * e[:, j]
                self.s[1] += ae[:, j]
                self.s[2] += e2
                self.s[3] += t[j] * e2
                self.s[4] += t[j] * t[j] * e2

    def add_block(self, first_tick: int, y: np.ndarray) -> None:
        """:meth:`add_ticks` for many ticks at once: the same integrals, summed by numpy
        (pairwise) instead of tick by tick, so equal to rounding (about 1e-15 relative)."""
        e = self.r - y
        if self.e0 is None and first_tick == 0:
            self.e0 = e[:, 0].copy()
        t = (first_tick + np.arange(y.shape[1])) * self.h
        ae = np.abs(e)
        self.s[0] += ae @ t
        if self.full:
            e2 = e * e
            self.s[1] += ae.sum(axis=1)
            self.s[2] += e2.sum(axis=1)
            self.s[3] += e2 @ t
            self.s[4] += e2 @ (t * t)

    def add_commands(self, U: np.ndarray) -> None:
        """:meth:`add_command` for the commands of many sampling instants: ``U`` is (n_lanes, k)."""
        if self.cost.isco_signal == "commanded":
            self.s[5] += (U * U).sum(axis=1)

    def add_command(self, u: np.ndarray) -> None:
        """The commanded control of one sampling instant (ISCO on the commanded signal)."""
        if self.cost.isco_signal == "commanded":
            self.s[5] += u * u

    def add_applied(self, ua: np.ndarray) -> None:
        """The actuator value held during one tick (ISCO on the applied signal)."""
        if self.cost.isco_signal == "applied":
            self.s[5] += ua * ua

    def finish(self, y_end: np.ndarray, n_ticks: int) -> dict:
        """Close the integrals with the output at the horizon; returns arrays per metric."""
        h, TN = self.h, n_ticks * self.h
        eN = self.r - y_end
        e0 = self.e0 if self.e0 is not None else np.zeros_like(eN)
        itae = h * (self.s[0] + 0.5 * TN * np.abs(eN))
        isco = self.s[5] * (self.Ts if self.cost.isco_signal == "commanded" else h)
        out = {"J": self.cost.w1 * itae + self.cost.w2 * isco, "ITAE": itae, "ISCO": isco}
        if self.full:
            out["IAE"] = h * (self.s[1] + 0.5 * (np.abs(eN) - np.abs(e0)))
            out["ISE"] = h * (self.s[2] + 0.5 * (eN * eN - e0 * e0))
            out["ITSE"] = h * (self.s[3] + 0.5 * TN * eN * eN)
            out["ISTES"] = h * (self.s[4] + 0.5 * TN * TN * eN * eN)
        return out
