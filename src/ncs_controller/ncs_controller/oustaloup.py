"""Oustaloup's recursive approximation of the fractional operator ``s^gamma``.

Oustaloup, Levron, Mathieu & Nanot, "Frequency-band complex noninteger differentiator:
characterization and synthesis", IEEE Trans. Circuits Syst. I 47(1), 25-39, 2000. With
``(2N+1)`` pole/zero pairs on ``(wb, wh)`` (paper eq. (3)-(4)):

``s^gamma ~ K prod_{k=-N}^{N} (s + w'_k) / (s + w_k)``,
``w_k  = wb (wh/wb)^((k + N + (1+gamma)/2) / (2N+1))``,
``w'_k = wb (wh/wb)^((k + N + (1-gamma)/2) / (2N+1))``, ``K = wh^gamma``.

Valid for ``-1 <= gamma <= 1``; larger orders are split into an integer part and a
fractional remainder by :mod:`ncs_controller.fopid`.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from ncs_core import validate as v
from ncs_core.errors import NCSValueError
from ncs_core.lti import StateSpace, first_order, gain, series


def cancel_coincident(zs: list[float], ps: list[float]) -> tuple[list[float], list[float]]:
    """The zeros and poles left when every zero/pole pair within 1e-12 relative cancels (the
    lists are changed in place)."""
    for z in list(zs):
        for p in ps:
            if abs(z - p) <= 1e-12 * max(z, p):
                zs.remove(z)
                ps.remove(p)
                break
    return zs, ps


@dataclass(frozen=True)
class OustaloupFilter:
    """Zeros ``w'_k``, poles ``w_k`` (as positive corner frequencies, rad/s) and gain ``K``."""

    gamma: float
    N: int
    wb: float
    wh: float

    def __post_init__(self) -> None:
        v.real("oustaloup order gamma", self.gamma, lo=-1.0, hi=1.0)
        v.integer("oustaloup N", self.N, lo=0, hi=20)
        wb = v.positive("oustaloup band low (wb)", self.wb)
        wh = v.positive("oustaloup band high (wh)", self.wh)
        if not wh > wb:
            raise NCSValueError("oustaloup band", "wb < wh", (wb, wh))

    @property
    def order(self) -> int:
        return 2 * self.N + 1

    def _corners(self, sign: float) -> list[float]:
        """``w_k`` (``sign = +1``) or ``w'_k`` (``-1``), ``k = -N .. N``, as plain floats (short
        vectors, built once per candidate of a tuning)."""
        r = self.wh / self.wb
        a = 0.5 * (1 + sign * self.gamma)
        return [self.wb * r ** ((k + self.N + a) / self.order) for k in range(-self.N, self.N + 1)]

    @property
    def poles(self) -> np.ndarray:
        return np.array(self._corners(+1.0))

    @property
    def zeros(self) -> np.ndarray:
        return np.array(self._corners(-1.0))

    @property
    def gain(self) -> float:
        return float(self.wh ** self.gamma)

    def freqresp(self, w: np.ndarray) -> np.ndarray:
        s = 1j * np.asarray(w, float)[:, None]
        return self.gain * np.prod((s + self.zeros) / (s + self.poles), axis=1)

    def reduced(self) -> tuple[list[float], list[float], float]:
        """Zeros, poles and gain with coincident pole/zero pairs cancelled (exact for gamma = +-1,
        where Oustaloup's filter collapses to one lag or lead; nothing cancels otherwise)."""
        zs, ps = self._corners(-1.0), self._corners(+1.0)
        # w'_k / w_j = (wh/wb)^((k - j - gamma)/(2N+1)): no pair can come within the 1e-12 below
        # unless gamma is within about 1e-12 (2N+1) / ln(wh/wb) of an integer; skip the search
        # where it is a thousand times further
        if abs(self.gamma - round(self.gamma)) * math.log(self.wh / self.wb) / self.order > 1e-9:
            return zs, ps, self.gain
        return (*cancel_coincident(zs, ps), self.gain)

    def state_space(self) -> StateSpace:
        """Cascade of first-order sections of :meth:`reduced`."""
        if self.gamma == 0.0:
            return gain(1.0)
        zs, ps, k = self.reduced()
        sys = gain(k)
        for z, p in zip(zs, ps):
            sys = series(sys, first_order(z, p))
        return sys
