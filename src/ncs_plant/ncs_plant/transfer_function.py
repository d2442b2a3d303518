"""Rational transfer functions with transport delay: ``G(s) = N(s)/D(s) * exp(-L s)``."""
from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from ncs_core import validate as v
from ncs_core.errors import NCSValueError
from ncs_core.lti import StateSpace


def _trim(p: np.ndarray) -> np.ndarray:
    nz = np.flatnonzero(p != 0.0)
    return p[nz[0]:] if nz.size else np.zeros(1)


@dataclass(frozen=True, eq=False)
class TransferFunction:
    """A proper SISO rational transfer function with an input transport delay.

    Parameters
    ----------
    num, den : sequence of float
        Polynomial coefficients, highest power first (``[1, -1]`` is ``s - 1``).
    delay : float
        Transport delay ``L`` in seconds (``exp(-L s)``), >= 0.
    name : str
        Label used in reports.

    Unstable poles are allowed (the paper's plants have them). Improper functions
    (``deg num > deg den``) are refused.
    """

    num: np.ndarray
    den: np.ndarray
    delay: float = 0.0
    name: str = ""

    def __post_init__(self) -> None:
        num = _trim(v.vector("num", self.num))
        den = _trim(v.vector("den", self.den))
        if np.all(den == 0):
            raise NCSValueError("den", "a non-zero polynomial", list(self.den))
        if np.all(num == 0):
            raise NCSValueError("num", "a non-zero polynomial", list(self.num))
        if num.size > den.size:
            raise NCSValueError("num", f"a proper transfer function (degree of num <= degree of den = "
                                f"{den.size - 1})", f"degree {num.size - 1}")
        object.__setattr__(self, "num", num / den[0])
        object.__setattr__(self, "den", den / den[0])
        object.__setattr__(self, "delay", v.nonneg("delay", self.delay))

    @classmethod
    def from_factors(cls, num_factors: Sequence[Sequence[float]] | Sequence[float],
                     den_factors: Sequence[Sequence[float]], delay: float = 0.0, gain: float = 1.0,
                     name: str = "") -> "TransferFunction":
        """Build from products of polynomial factors, e.g. ``den_factors=[[5, -1], [2.07, 1]]``."""
        def prod(factors: Any, label: str) -> np.ndarray:
            if len(factors) and np.isscalar(factors[0]):
                return v.vector(label, factors)
            p = np.ones(1)
            for f in factors:
                p = np.polymul(p, v.vector(label, f))
            return p
        return cls(v.real("gain", gain) * prod(num_factors, "num factors"), prod(den_factors, "den factors"),
                   delay, name)

    @property
    def order(self) -> int:
        return self.den.size - 1

    @property
    def poles(self) -> np.ndarray:
        return np.roots(self.den)

    @property
    def dc_gain(self) -> float:
        return float(np.polyval(self.num, 0.0) / np.polyval(self.den, 0.0))

    def state_space(self) -> StateSpace:
        """Controllable canonical realisation of the rational part (delay excluded)."""
        n = self.order
        num = np.concatenate([np.zeros(n + 1 - self.num.size), self.num])
        D = float(num[0])
        b = num[1:] - D * self.den[1:]
        A = np.zeros((n, n))
        if n:
            A[0, :] = -self.den[1:]
            A[1:, :-1] = np.eye(n - 1)
        B = np.zeros(n)
        if n:
            B[0] = 1.0
        return StateSpace(A, B, b.copy(), D)

    def scaled(self, gain: float = 1.0, time_constant: float = 1.0, dead_time: float = 1.0) -> "TransferFunction":
        """The plant with its gain, time constants and dead time scaled (plant uncertainty).

        ``G(s) = R(s) exp(-L s)`` becomes ``gain * R(time_constant * s) * exp(-dead_time * L s)``:
        every time constant of the rational part is multiplied by ``time_constant`` (its poles and
        zeros divided by it; ``1/(tau s + 1)`` becomes ``1/(alpha tau s + 1)``, ``1/(s - 1)``
        becomes ``1/(alpha s - 1)``), the DC gain multiplied by ``gain`` and the transport delay by
        ``dead_time`` (docs/modelling.md, "Plant uncertainty").

        Parameters
        ----------
        gain, time_constant, dead_time : float
            Positive factors (1 leaves that part unchanged).
        """
        k = v.positive("gain factor", gain)
        a = v.positive("time-constant factor", time_constant)
        b = v.positive("dead-time factor", dead_time)
        if k == a == b == 1.0:
            return self
        # coefficient of s^i (highest power first) times a^i
        num = self.num * a ** np.arange(self.num.size - 1, -1, -1.0) * k
        den = self.den * a ** np.arange(self.den.size - 1, -1, -1.0)
        tag = ",".join(f"{n}x{f:g}" for n, f in (("K", k), ("T", a), ("L", b)) if f != 1.0)
        return TransferFunction(num, den, self.delay * b, f"{self.name or 'plant'}[{tag}]")

    def freqresp(self, w: np.ndarray) -> np.ndarray:
        s = 1j * np.asarray(w, float)
        return np.polyval(self.num, s) / np.polyval(self.den, s) * np.exp(-self.delay * s)

    def to_dict(self) -> dict:
        return {"num": self.num.tolist(), "den": self.den.tolist(), "delay": self.delay, "name": self.name}

    def __repr__(self) -> str:
        return f"TransferFunction(num={self.num.tolist()}, den={self.den.tolist()}, delay={self.delay})"
