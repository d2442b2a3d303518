"""Exact zero-order-hold discretisation of a delayed plant on the internal grid ``h``.

The actuator output is piecewise constant on the grid (it changes only at ticks), so the
discretisation is exact, including a transport delay that is not a whole number of ticks:
with ``L = (d + f) h``, ``0 <= f < 1``, and ``v_j`` the actuator value of tick ``j - d``,

``x[j+1] = Phi x[j] + Ga v[j-1] + Gb v[j]``,  ``Phi = e^{Ah}``,
``Gb = int_0^{(1-f)h} e^{As} ds B``,  ``Ga = e^{A(1-f)h} int_0^{fh} e^{As} ds B``,

``y[j] = C x[j] + D u(jh - L)`` with ``u(jh - L) = v[j-1]`` if ``f > 0`` else ``v[j]``.
"""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ncs_core import validate as v
from ncs_core.lti import zoh_integral

from .transfer_function import TransferFunction

DELAY_EPS = 1e-9


@dataclass(frozen=True, eq=False)
class DiscretePlant:
    """The plant on the grid ``h``; ``modal`` tells whether ``Phi`` is diagonal."""

    Phi: np.ndarray
    Ga: np.ndarray
    Gb: np.ndarray
    C: np.ndarray
    D: float
    d: int
    f: float
    h: float
    modal: bool

    @property
    def n(self) -> int:
        return self.Phi.shape[0]

    @classmethod
    def from_tf(cls, tf: TransferFunction, h: float, *, prefer_modal: bool = True) -> "DiscretePlant":
        h = v.positive("h", h)
        ss = tf.state_space()
        modal = False
        if prefer_modal and ss.n:
            m = ss.modal()
            if m is not None:
                ss, modal = m, True
        ratio = tf.delay / h
        d = int(np.floor(ratio + DELAY_EPS))
        f = ratio - d
        if f < DELAY_EPS:
            f = 0.0
        if ss.n == 0:
            return cls(np.zeros((0, 0)), np.zeros(0), np.zeros(0), np.zeros(0), ss.D, d, f, h, True)
        Phi, _ = zoh_integral(ss.A, ss.B, h)
        if f == 0.0:
            Ga = np.zeros(ss.n)
            _, Gb = zoh_integral(ss.A, ss.B, h)
        else:
            E1, Gb = zoh_integral(ss.A, ss.B, (1.0 - f) * h)
            _, Gf = zoh_integral(ss.A, ss.B, f * h)
            Ga = E1 @ Gf
        if modal:
            Phi = np.diag(np.diag(Phi))
        return cls(np.ascontiguousarray(Phi), Ga, Gb, np.ascontiguousarray(ss.C), float(ss.D), d, f, h, modal)
