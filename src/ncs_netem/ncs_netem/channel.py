"""Network paths: loss, random delay, and the time-stamp ordered (TSO) buffer at the receiver.

Timing rules (written once; docs/modelling.md repeats them with reasons):

* Packet ``k`` of a path is sent at sampling instant ``k`` (tick ``k*m`` of the plant grid) and
  carries time stamp ``k``.
* With probability ``drop_probability`` the network loses it (draw's high 32 bits below
  ``round(p * 2**32)``). Otherwise its delay is ``Q(u)`` (the path's quantile table at the draw's
  low 32 bits).
* It **arrives** at a plant tick fixed by ``arrival``:

  - ``"exclusive"`` (default): the first tick strictly after ``send time + delay``,
    ``tick = floor(key) + 1``. A zero-delay packet sent at instant ``k`` is
    thus used by the time-driven controller at instant ``k+1``, as in the paper's SimEvents
    model, where an entity delivered at a sampling instant is seen by the time-driven block at
    the next one; this is what reproduces Table 1 (docs/modelling.md).
  - ``"inclusive"``: the first tick at or after it, ``tick = ceil(key)``; a zero-delay packet is
    used in the instant it was sent.

  Here ``key = k*m + delay/h`` is the arrival time in ticks, held in fixed point with 2**-20 tick
  resolution (about 1 ns at h = 1 ms), so every comparison is exact integer arithmetic.
  Packets in the same tick are taken in order of arrival time, then stamp (older first).
* TSO buffer on: a packet whose stamp is older than the newest accepted one is discarded. Off:
  every arrival is accepted and the receiver holds the last arrived value.
* A packet still in flight at the end of the horizon is counted ``in_flight``.

``sent = dropped + discarded + delivered + in_flight`` for every path.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any, Mapping

import numpy as np

from ncs_core import validate as v
from ncs_core.errors import NCSConfigError
from ncs_core.loop_schema import default

from . import delay as dl
from .rng import STREAM_CA, STREAM_SC, TWO32, draws

U64 = np.uint64
#: Index of each counter in a counts vector.
COUNT_FIELDS = ("sent", "dropped", "discarded", "delivered", "in_flight")
KEY_BITS = 20
KEY_ONE = 1 << KEY_BITS


@dataclass(frozen=True)
class ChannelSpec:
    """One network path.

    Parameters
    ----------
    delay : DelayDistribution
        Delay law (seconds). Default: no delay.
    drop_probability : float
        Probability that the network loses a packet, in [0, 1].
    tso_buffer : bool
        Time-stamp ordered buffer at the receiver (discard packets older than the newest accepted).
    arrival : {"exclusive", "inclusive"}
        When a packet counts as arrived relative to the plant grid (module docstring).
    """

    delay: dl.DelayDistribution = field(default_factory=dl.Constant)
    drop_probability: float = 0.0
    tso_buffer: bool = default("tso_sc")
    arrival: str = default("arrival")

    def __post_init__(self) -> None:
        if not isinstance(self.delay, dl.DelayDistribution):
            raise v.NCSTypeError("delay", "a DelayDistribution", self.delay)
        object.__setattr__(self, "drop_probability", v.real("drop_probability", self.drop_probability,
                                                            lo=0.0, hi=1.0))
        if not isinstance(self.tso_buffer, (bool, np.bool_)):
            raise v.NCSTypeError("tso_buffer", "true or false", self.tso_buffer)
        v.choice("arrival", self.arrival, ("exclusive", "inclusive"))

    @property
    def drop_threshold(self) -> int:
        """Drop iff the draw's high 32 bits are below this integer."""
        return int(round(self.drop_probability * TWO32))

    @property
    def ideal(self) -> bool:
        return self.drop_probability == 0.0 and isinstance(self.delay, dl.Constant) and self.delay.value == 0.0

    def to_dict(self) -> dict:
        return {"delay": self.delay.to_dict(), "drop_probability": self.drop_probability,
                "tso_buffer": bool(self.tso_buffer), "arrival": self.arrival}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "ChannelSpec":
        unknown = set(d) - {"delay", "drop_probability", "tso_buffer", "arrival"}
        if unknown:
            raise NCSConfigError("channel", "keys delay, drop_probability, tso_buffer, arrival", sorted(unknown))
        delay = d.get("delay", {"kind": "constant", "value": 0.0})
        return cls(delay=dl.from_dict(delay) if isinstance(delay, Mapping) else dl.Constant(delay),
                   drop_probability=d.get("drop_probability", 0.0), tso_buffer=d.get("tso_buffer", default("tso_sc")),
                   arrival=d.get("arrival", default("arrival")))


@dataclass(frozen=True)
class NetworkSpec:
    """The two paths of the loop: sensor->controller (``sc``) and controller->actuator (``ca``)."""

    sc: ChannelSpec = field(default_factory=ChannelSpec)
    ca: ChannelSpec = field(default_factory=ChannelSpec)

    @classmethod
    def ideal(cls) -> "NetworkSpec":
        return cls()

    @classmethod
    def paper(cls, delay_max: float = 0.1, drop: float = default("drop_sc"), tso_buffer: bool = default("tso_sc"),
              arrival: str = default("arrival")) -> "NetworkSpec":
        """The paper's tuning network: uniform [0, delay_max] s and ``drop`` on both paths, TSO buffers."""
        ch = ChannelSpec(dl.Uniform(0.0, delay_max), drop, tso_buffer, arrival)
        return cls(ch, ch)

    @classmethod
    def symmetric(cls, channel: ChannelSpec) -> "NetworkSpec":
        return cls(channel, channel)

    def to_dict(self) -> dict:
        return {"sc": self.sc.to_dict(), "ca": self.ca.to_dict()}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> "NetworkSpec":
        unknown = set(d) - {"sc", "ca"}
        if unknown:
            raise NCSConfigError("network", "keys sc, ca", sorted(unknown))
        return cls(ChannelSpec.from_dict(d.get("sc", {})), ChannelSpec.from_dict(d.get("ca", {})))


@dataclass(frozen=True)
class PathArrays:
    """What the schedule functions (and the engine's kernel) need for one path."""

    drop_threshold: int
    qtable: np.ndarray
    trace: np.ndarray
    tso: bool
    stream: int
    exclusive: bool

    @classmethod
    def of(cls, spec: ChannelSpec, stream: int) -> "PathArrays":
        trace = spec.delay.values if spec.delay.is_trace else np.zeros(0)
        return cls(spec.drop_threshold, np.ascontiguousarray(spec.delay.quantile_table(), dtype=float),
                   np.ascontiguousarray(trace, dtype=float), bool(spec.tso_buffer), stream,
                   spec.arrival == "exclusive")


def path_arrays(net: NetworkSpec) -> tuple[PathArrays, PathArrays]:
    return PathArrays.of(net.sc, STREAM_SC), PathArrays.of(net.ca, STREAM_CA)


# ---------------------------------------------------------------------------------------------
# The schedule: the fate of every packet of one path in one episode (numpy, many lanes at once).
# The engine's C kernel writes these rules again (ncs_engine/ncs_kernel.h, general.c, lockstep.c);
# tests/test_kernel.py ties it to the functions here.
# ---------------------------------------------------------------------------------------------

BIG = np.int64(1) << np.int64(62)


def delay_of_draws(z: np.ndarray, first: np.ndarray, qtable: np.ndarray, trace: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The delays (s) of the draws ``z`` (L, n) of streams whose draw 0 was ``first`` (L,), and
    which packets the trace marks lost (a negative value): the quantile table at the draw's low 32
    bits, linearly interpolated, or the trace replayed from offset ``first % len(trace)``."""
    n_tr = trace.shape[0]
    n = z.shape[1]
    if n_tr > 0:
        offset = (first % U64(n_tr)).astype(np.int64)
        d = trace[(offset[:, None] + np.arange(n, dtype=np.int64)[None, :]) % n_tr]
        return d, d < 0.0
    u = (z & U64(0xFFFFFFFF)).astype(np.int64).astype(np.float64) * (1.0 / TWO32)
    n_q = qtable.shape[0] - 1
    if n_q == 1:
        d = qtable[0] + u * (qtable[1] - qtable[0])
    else:
        pos = u * n_q
        i = pos.astype(np.int64)
        d = qtable[i] + (pos - i) * (qtable[i + 1] - qtable[i])
    return d, np.zeros(z.shape, np.bool_)


def packet_arrivals_batch(seeds, stream: int, n_packets: int, m: int, h: float, drop_thr: int,
                          qtable: np.ndarray, trace: np.ndarray) -> np.ndarray:
    """The fates of packets ``0 .. n_packets-1`` of one path for many lanes at once.

    Parameters
    ----------
    seeds : array_like of int
        One seed per lane, in [0, 2**63).
    stream : int
        The path's stream id (:data:`~ncs_netem.rng.STREAM_SC`, :data:`~ncs_netem.rng.STREAM_CA`).
    n_packets, m, h, drop_thr, qtable, trace
        Packets per lane, plant ticks per sampling period (packet ``k`` is sent at tick ``k m``),
        tick length (s), loss threshold and delay law (:class:`PathArrays`).

    Returns
    -------
    keys : (L, n_packets) int64
        Each packet's arrival time in fixed point, ``k m 2**KEY_BITS + round(delay / h * 2**KEY_BITS)``,
        or -1 if the network lost it.
    """
    qtable = np.asarray(qtable, dtype=float)
    trace = np.asarray(trace, dtype=float)
    first, z = draws(seeds, stream, n_packets)
    d, lost = delay_of_draws(z, first, qtable, trace)
    lost |= (z >> U64(32)) < U64(drop_thr)
    step = np.int64(m) * np.int64(KEY_ONE)
    keys = np.arange(n_packets, dtype=np.int64)[None, :] * step + (d * (KEY_ONE / h) + 0.5).astype(np.int64)
    keys[lost] = -1
    return keys


def packet_arrivals(seed, stream, n_packets, m, h, drop_thr, qtable, trace, keys):
    """Draw the fate of packets ``0 .. n_packets-1`` of one path (one lane of
    :func:`packet_arrivals_batch`), into ``keys``.

    ``keys[k]``: the packet's exact arrival time in fixed point, ``round(t / h * 2**KEY_BITS)``
    (ticks of the plant grid times 2**20), or -1 if the network lost it. Resolution 2**-20 tick
    (about 1 ns at h = 1 ms); packets whose keys are equal arrived together (older first).
    """
    keys[:n_packets] = packet_arrivals_batch(np.array([seed], np.int64), stream, n_packets, m, h, drop_thr,
                                             qtable, trace)[0]


def arrival_tick(key, exclusive):
    """Plant tick at which a packet with arrival ``key`` is taken (module docstring)."""
    if exclusive:
        return (key >> KEY_BITS) + 1
    return (key + (KEY_ONE - 1)) >> KEY_BITS


def tso_accepted(keys: np.ndarray, n_ticks: int, exclusive: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The TSO buffer's verdict on every packet of many lanes, ``keys`` (L, n) (-1: lost).

    Packet ``q`` is accepted iff it arrives within the horizon and strictly before every newer
    packet that arrives within the horizon (equal keys: the older goes first, and is accepted); it
    changes the held value at its tick iff no newer packet lands at or before that tick. Returns
    ``(accepted, changes, late)`` boolean arrays (L, n).
    """
    bias = np.int64(KEY_ONE) if exclusive else np.int64(KEY_ONE - 1)
    late_key = (np.int64(n_ticks) << np.int64(KEY_BITS)) - bias
    lost = keys < 0
    kq = np.where(lost, BIG, keys)
    # the smallest key of the newer packets (a lost one counts as BIG; none: BIG)
    newer = np.full(kq.shape, BIG, np.int64)
    if kq.shape[1] > 1:
        newer[:, :-1] = np.minimum.accumulate(kq[:, :0:-1], axis=1)[:, ::-1]
    accepted = kq <= np.minimum(newer, late_key - 1)
    tick = (kq + bias) >> KEY_BITS
    newer_tick = np.minimum((newer + bias) >> KEY_BITS, n_ticks)
    changes = tick < newer_tick
    late = (kq >= late_key) & ~lost
    return accepted, changes, late


def receiver_events_batch(keys: np.ndarray, n_ticks: int, tso: bool,
                          exclusive: bool) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """The receiver's hold changes of many lanes at once, ``keys`` (L, n) (-1: lost).

    Returns one ``(ev_tick, ev_q)`` pair per lane (sorted by tick, at most one event per tick:
    after the events with ``ev_tick <= j`` the receiver holds packet ``ev_q[last]`` at tick ``j``)
    and the counts (L, 5): sent, dropped, discarded, delivered, in_flight.
    """
    keys = np.asarray(keys, dtype=np.int64)
    L, n = keys.shape
    lost = keys < 0
    counts = np.zeros((L, 5), np.int64)
    counts[:, 0] = n
    counts[:, 1] = lost.sum(axis=1)
    events = []
    if tso:
        accepted, changes, late = tso_accepted(keys, n_ticks, exclusive)
        counts[:, 4] = late.sum(axis=1)
        counts[:, 2] = n - counts[:, 1] - counts[:, 4] - accepted.sum(axis=1)
        ticks = arrival_tick(keys, exclusive)
        for lane in range(L):
            q = np.flatnonzero(changes[lane])
            events.append((ticks[lane, q], q))
    else:
        t_all = arrival_tick(keys, exclusive)
        counts[:, 4] = (~lost & (t_all >= n_ticks)).sum(axis=1)
        for lane in range(L):
            k, t = keys[lane], t_all[lane]
            qv = np.flatnonzero(~lost[lane] & (t < n_ticks))
            qv = qv[np.argsort(k[qv], kind="stable")]  # by arrival time, older first on ties
            tv = t[qv]
            last = np.ones(qv.size, np.bool_)  # the last arrival of a tick is what the receiver holds
            last[:-1] = tv[1:] != tv[:-1]
            events.append((tv[last], qv[last]))
    counts[:, 3] = n - counts[:, 1] - counts[:, 2] - counts[:, 4]
    return events, counts


def receiver_events(keys, n_packets, n_ticks, tso, exclusive, ev_tick, ev_q, counts, order=None):
    """Turn arrivals into the receiver's hold changes (one lane of :func:`receiver_events_batch`).

    After all events with ``ev_tick <= j`` are applied in order, the receiver holds packet
    ``ev_q[last]`` at tick ``j``. Events are sorted by tick, at most one per tick. Also fills
    ``counts`` (sent, dropped, discarded, delivered, in_flight). Returns the number of events;
    ``ev_tick[n]`` is set to a sentinel past the horizon. ``order`` (scratch space of an earlier
    version) is accepted and not used.
    """
    events, c = receiver_events_batch(np.asarray(keys[:n_packets], dtype=np.int64)[None, :], n_ticks, tso, exclusive)
    t, q = events[0]
    ne = q.size
    ev_tick[:ne] = t
    ev_q[:ne] = q
    counts[:5] = c[0]
    ev_tick[ne] = BIG
    ev_q[ne] = -1
    return ne


@dataclass
class PathSchedule:
    """The drawn fate of one path's packets for one lane.

    ``keys`` (fixed-point arrival times, -1 lost), ``ticks`` (arrival tick, -1 lost), ``delays``
    (seconds as quantised, nan if lost), the receiver's hold changes ``ev_tick``/``ev_q`` and the
    counters.
    """

    keys: np.ndarray
    ticks: np.ndarray
    delays: np.ndarray
    ev_tick: np.ndarray
    ev_q: np.ndarray
    counts: np.ndarray
    n_events: int

    def counts_dict(self) -> dict:
        return dict(zip(COUNT_FIELDS, (int(c) for c in self.counts)))


def schedules(path: PathArrays, seeds, n_packets: int, m: int, h: float, n_ticks: int) -> list[PathSchedule]:
    """Draw many lanes' schedules of one path at once, one :class:`PathSchedule` per seed.

    The draws, fates and TSO verdicts of all lanes are computed together
    (:func:`packet_arrivals_batch`, :func:`receiver_events_batch`).
    """
    s = np.atleast_1d(np.asarray(seeds))
    if s.dtype.kind not in "iu" or (s.size and (s.min() < 0 or s.max() > 2**63 - 1)):
        bad = [x for x in s.ravel().tolist() if not (isinstance(x, int) and 0 <= x < 2**63)]
        v.integer("seed", bad[0] if bad else s.ravel()[0], lo=0, hi=2**63 - 1)
    keys = packet_arrivals_batch(s.astype(np.int64), path.stream, n_packets, m, h, path.drop_threshold,
                                 path.qtable, path.trace)
    events, counts = receiver_events_batch(keys, n_ticks, path.tso, path.exclusive)
    lost = keys < 0
    ticks = np.where(lost, -1, arrival_tick(keys, path.exclusive))
    sent = np.arange(n_packets, dtype=np.int64) * m * KEY_ONE
    delays = np.where(lost, np.nan, (keys - sent[None, :]) / KEY_ONE * h)
    out = []
    for lane, (t, q) in enumerate(events):
        ne = q.size
        ev_tick = np.empty(n_packets + 1, np.int64)
        ev_q = np.empty(n_packets + 1, np.int64)
        ev_tick[:ne], ev_q[:ne] = t, q
        ev_tick[ne], ev_q[ne] = BIG, -1
        out.append(PathSchedule(keys[lane], ticks[lane], delays[lane], ev_tick, ev_q, counts[lane], int(ne)))
    return out


def schedule(path: PathArrays, seed: int, n_packets: int, m: int, h: float, n_ticks: int) -> PathSchedule:
    """Draw one lane's schedule for one path (:func:`schedules` of one seed)."""
    seed = v.integer("seed", seed, lo=0, hi=2**63 - 1)
    return schedules(path, [seed], n_packets, m, h, n_ticks)[0]
