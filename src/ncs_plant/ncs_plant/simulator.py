"""Step-by-step plant simulator over many lanes (numpy), as the ROS plant node runs it."""
from __future__ import annotations

import numpy as np

from .discrete import DiscretePlant


class PlantSimulator:
    """Advance ``n_lanes`` copies of a :class:`DiscretePlant` one tick at a time.

    The actuator value applied during tick ``j`` enters a delay line; the plant sees it
    ``d`` (+ fraction ``f``) ticks later, exactly as :mod:`ncs_plant.discrete` states.
    """

    def __init__(self, plant: DiscretePlant, n_lanes: int):
        self.p = plant
        self.n_lanes = n_lanes
        self.x = np.zeros((n_lanes, plant.n))
        self._line = np.zeros((plant.d + 1, n_lanes))  # applied values of the last d+1 ticks
        self._v_prev = np.zeros(n_lanes)
        self.tick = 0

    def sample(self) -> np.ndarray:
        """What the sensor reads at the current tick: ``C x + D v`` with ``v`` the input of the last tick."""
        p = self.p
        y = self.x @ p.C if p.n else np.zeros(self.n_lanes)
        return y + p.D * self._v_prev if p.D != 0.0 else y

    def output(self) -> np.ndarray:
        """Plant output during the current tick, after :meth:`push` (``u(jh - L)`` through D)."""
        p = self.p
        y = self.x @ p.C if p.n else np.zeros(self.n_lanes)
        if p.D != 0.0:
            y = y + p.D * (self._v_prev if p.f > 0.0 else self._v_now())
        return y

    def push(self, applied: np.ndarray) -> None:
        """Record the actuator value held during the current tick."""
        self._line[self.tick % (self.p.d + 1)] = applied

    def _v_now(self) -> np.ndarray:
        p = self.p
        return self._line[(self.tick - p.d) % (p.d + 1)] if self.tick >= p.d else np.zeros(self.n_lanes)

    def reset_lanes(self, lanes: np.ndarray) -> None:
        """Zero the state and input history of the given lanes (diverged lanes are frozen)."""
        self.x[lanes] = 0.0
        self._line[:, lanes] = 0.0
        self._v_prev[lanes] = 0.0

    def advance(self) -> None:
        """Step every lane from tick ``j`` to ``j + 1``."""
        p = self.p
        v_cur = self._v_now()
        if p.n:
            if p.modal:
                phi = np.diag(p.Phi)
                if p.f > 0.0:
                    self.x = phi * self.x + p.Ga * self._v_prev[:, None] + p.Gb * v_cur[:, None]
                else:
                    self.x = phi * self.x + p.Gb * v_cur[:, None]
            else:
                self.x = self.x @ p.Phi.T + p.Ga * self._v_prev[:, None] + p.Gb * v_cur[:, None]
        self._v_prev = v_cur.copy()
        self.tick += 1
