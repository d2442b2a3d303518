"""The shared time grid: integer ticks of the plant's internal step, integer nanoseconds on the wire.

Both runtimes count time in integer ticks of ``h`` (the plant's internal resolution); the
controller and sensor run every ``m = Ts / h`` ticks. Messages carry integer nanoseconds
(``tick * h_ns``) so that no time stamp is ever a rounded float.
"""
from __future__ import annotations

from dataclasses import dataclass

from . import validate as v
from .loop_schema import default


@dataclass(frozen=True)
class TimeGrid:
    """Plant step ``h``, sampling period ``Ts`` and horizon ``T`` (seconds).

    Parameters
    ----------
    Ts : float
        Sampling period of the time-driven sensor and controller.
    h : float
        Internal resolution of the plant simulation. ``Ts`` must be an integer multiple of ``h``.
    T : float
        Horizon. Must be an integer multiple of ``Ts``.

    The defaults are the loop table's (:data:`ncs_core.loop_schema.LOOP`: the paper's setting).
    """

    Ts: float = default("Ts")
    h: float = default("h")
    T: float = default("horizon")

    def __post_init__(self) -> None:
        Ts = v.positive("Ts", self.Ts)
        h = v.positive("h", self.h)
        T = v.positive("horizon", self.T)
        if h > Ts:
            raise v.NCSValueError("h", f"a plant step no larger than Ts = {Ts:g} s", h)
        v.multiple_of("Ts", Ts, "the plant step h", h)
        v.multiple_of("horizon", T, "Ts", Ts)
        if round(h * 1e9) != h * 1e9 and abs(round(h * 1e9) - h * 1e9) > 1e-6:
            raise v.NCSValueError("h", "a whole number of nanoseconds", h)

    @property
    def m(self) -> int:
        """Plant ticks per sampling period."""
        return int(round(self.Ts / self.h))

    @property
    def n_samples(self) -> int:
        """Sampling instants in the horizon (k = 0 .. n_samples-1)."""
        return int(round(self.T / self.Ts))

    @property
    def n_ticks(self) -> int:
        return self.n_samples * self.m

    @property
    def h_ns(self) -> int:
        return int(round(self.h * 1e9))

    def tick_ns(self, tick: int) -> int:
        return int(tick) * self.h_ns
