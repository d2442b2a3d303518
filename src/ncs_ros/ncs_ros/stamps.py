"""Sampling instants as stamps: instant ``k`` of period ``Ts`` is ``k Ts`` of simulated time, held
as integer nanoseconds so that the instant is recovered exactly."""
from __future__ import annotations

from ncs_core.errors import NCSValueError


def period_ns(Ts: float) -> int:
    """``Ts`` in whole nanoseconds (refused if it is not one)."""
    ns = round(Ts * 1e9)
    if ns <= 0 or abs(ns - Ts * 1e9) > 1e-6:
        raise NCSValueError("Ts", "a positive whole number of nanoseconds", Ts)
    return int(ns)


def time_msg(ns: int, msg=None):
    """A ``builtin_interfaces/Time`` for ``ns`` nanoseconds (``ns < 0``: sec = -1, "none yet")."""
    if msg is None:
        from builtin_interfaces.msg import Time
        msg = Time()
    if ns < 0:
        msg.sec, msg.nanosec = -1, 0
    else:
        msg.sec, msg.nanosec = divmod(int(ns), 1_000_000_000)
    return msg


def ns_of(t) -> int:
    """Nanoseconds of a ``builtin_interfaces/Time`` (-1 for sec = -1)."""
    return -1 if t.sec < 0 else t.sec * 1_000_000_000 + t.nanosec


def instant_of(t, ts_ns: int) -> int:
    """The sampling instant a stamp names; refused if it is not a whole instant."""
    ns = ns_of(t)
    k, r = divmod(ns, ts_ns)
    if ns < 0 or r:
        raise NCSValueError("stamp", f"a sampling instant (a multiple of {ts_ns} ns)", f"{t.sec} s {t.nanosec} ns")
    return k
