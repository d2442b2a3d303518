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
from numba import njit

from ncs_core import validate as v
from ncs_core.errors import NCSConfigError

from . import delay as dl
from .rng import STREAM_CA, STREAM_SC, TWO32, next_u64, seed_state

#: Digest of the compiled callees' sources (:mod:`ncs_core.compiled`): renewed by
#: ``scripts/restamp_compiled.py`` whenever they change, so that numba's cache of this file is not
#: reused with their old code.
CALLEES_SHA256 = "39ac49183261f7a72c38949f83e2d09dae8e10069bfd21ee2bb31a6794dc0fb7"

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
    tso_buffer: bool = True
    arrival: str = "exclusive"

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
                   drop_probability=d.get("drop_probability", 0.0), tso_buffer=d.get("tso_buffer", True),
                   arrival=d.get("arrival", "exclusive"))


@dataclass(frozen=True)
class NetworkSpec:
    """The two paths of the loop: sensor->controller (``sc``) and controller->actuator (``ca``)."""

    sc: ChannelSpec = field(default_factory=ChannelSpec)
    ca: ChannelSpec = field(default_factory=ChannelSpec)

    @classmethod
    def ideal(cls) -> "NetworkSpec":
        return cls()

    @classmethod
    def paper(cls, delay_max: float = 0.1, drop: float = 0.1, tso_buffer: bool = True,
              arrival: str = "exclusive") -> "NetworkSpec":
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
    """What the compiled schedule functions need for one path."""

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
# Compiled schedule: the fate of every packet of one path in one episode.
# ---------------------------------------------------------------------------------------------

@njit(cache=True)
def packet_arrivals(seed, stream, n_packets, m, h, drop_thr, qtable, trace, keys):
    """Draw the fate of packets ``0 .. n_packets-1`` of one path.

    Writes ``keys[k]``: the packet's exact arrival time in fixed point, ``round(t / h * 2**KEY_BITS)``
    (ticks of the plant grid times 2**20), or -1 if the network lost it. Resolution 2**-20 tick
    (about 1 ns at h = 1 ms); packets whose keys are equal arrived together (older first).
    The xoshiro256+ step of :func:`ncs_netem.rng.next_u64` is inlined here on local variables.
    """
    state = np.zeros(4, dtype=np.uint64)
    seed_state(seed, stream, state)
    first = next_u64(state)
    s0, s1, s2, s3 = state[0], state[1], state[2], state[3]
    n_tr = trace.shape[0]
    offset = 0
    if n_tr > 0:
        offset = np.int64(first % U64(n_tr))
    n_q = qtable.shape[0] - 1
    q0 = qtable[0]
    span = qtable[1] - qtable[0]
    thr = U64(drop_thr)
    inv32 = 1.0 / TWO32
    scale = KEY_ONE / h
    step = np.int64(m) * np.int64(KEY_ONE)
    for k in range(n_packets):
        z = s0 + s3
        t = s1 << U64(17)
        s2 ^= s0
        s3 ^= s1
        s1 ^= s2
        s0 ^= s3
        s2 ^= t
        s3 = (s3 << U64(45)) | (s3 >> U64(19))
        lost = (z >> U64(32)) < thr
        if n_tr > 0:
            d = trace[(offset + k) % n_tr]
            lost = lost or d < 0.0
        else:
            u = np.float64(np.int64(z & U64(0xFFFFFFFF))) * inv32
            if n_q == 1:
                d = q0 + u * span
            else:
                pos = u * n_q
                i = np.int64(pos)
                d = qtable[i] + (pos - i) * (qtable[i + 1] - qtable[i])
        key = k * step + np.int64(d * scale + 0.5)
        keys[k] = -1 if lost else key


@njit(cache=True)
def arrival_tick(key, exclusive):
    """Plant tick at which a packet with arrival ``key`` is taken (module docstring)."""
    if exclusive:
        return (key >> KEY_BITS) + 1
    return (key + (KEY_ONE - 1)) >> KEY_BITS


@njit(cache=True)
def receiver_events(keys, n_packets, n_ticks, tso, exclusive, ev_tick, ev_q, counts, order):
    """Turn arrivals into the receiver's hold changes.

    After all events with ``ev_tick <= j`` are applied in order, the receiver holds packet
    ``ev_q[last]`` at tick ``j``. Events are sorted by tick, at most one per tick. Also fills
    ``counts`` (sent, dropped, discarded, delivered, in_flight). Returns the number of events;
    ``ev_tick[n]`` is set to a sentinel past the horizon.
    """
    big = np.int64(1) << np.int64(62)
    n_drop = 0
    n_late = 0
    n_disc = 0
    ne = 0
    if tso:
        # Scan from the newest packet back. Packet q is accepted iff it arrives strictly before
        # every newer packet that arrives within the horizon; it changes the held value at its
        # tick iff no such newer packet lands at or before that tick. Written without branches
        # (the outcomes are random) and with the fewest operations per packet: a lost packet's
        # key is taken as ``big``, so that "valid" is one comparison (``key < late_key``, the
        # first key whose tick is past the horizon) and the running minima, started just inside
        # the horizon, are never lowered by an invalid packet; "accepted" then implies valid,
        # and "changes the held value" implies accepted (a newer packet arriving no later has a
        # tick at or before this one's).
        # arrival tick as one shift: floor(key) + 1 = (key + 2**20) >> 20, ceil(key) =
        # (key + 2**20 - 1) >> 20
        bias = np.int64(KEY_ONE) if exclusive else np.int64(KEY_ONE - 1)
        late_key = (np.int64(n_ticks) << np.int64(KEY_BITS)) - bias
        min_key = late_key - 1  # accepted: key <= min_key (equal keys: the older goes first)
        min_tick = np.int64(n_ticks)
        n_acc = 0
        for q in range(n_packets - 1, -1, -1):
            kr = keys[q]
            lost = kr < 0
            kq = big if lost else kr
            t = (kq + bias) >> KEY_BITS
            n_drop += lost
            n_late += (kq >= late_key) & (~lost)
            n_acc += kq <= min_key
            min_key = min(min_key, kq)
            order[ne] = q
            ne += t < min_tick
            min_tick = min(min_tick, t)
        n_disc = n_packets - n_drop - n_late - n_acc
        for i in range(ne):  # newest first -> oldest first
            q = order[ne - 1 - i]
            ev_tick[i] = (keys[q] + bias) >> KEY_BITS
            ev_q[i] = q
    else:
        n = 0
        for q in range(n_packets):
            kq = keys[q]
            if kq < 0:
                n_drop += 1
                continue
            if arrival_tick(kq, exclusive) >= n_ticks:
                n_late += 1
                continue
            # insertion by arrival time, older first on ties (arrivals are nearly sorted)
            i = n
            while i > 0 and keys[order[i - 1]] > kq:
                order[i] = order[i - 1]
                i -= 1
            order[i] = q
            n += 1
        for i in range(n):
            q = order[i]
            t = arrival_tick(keys[q], exclusive)
            if ne > 0 and ev_tick[ne - 1] == t:
                ev_q[ne - 1] = q
            else:
                ev_tick[ne] = t
                ev_q[ne] = q
                ne += 1
    counts[0] = n_packets
    counts[1] = n_drop
    counts[2] = n_disc
    counts[3] = n_packets - n_drop - n_disc - n_late
    counts[4] = n_late
    ev_tick[ne] = big
    ev_q[ne] = -1
    return ne


@dataclass
class PathSchedule:
    """The drawn fate of one path's packets for one lane (a Python view of the compiled output).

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


def schedule(path: PathArrays, seed: int, n_packets: int, m: int, h: float, n_ticks: int) -> PathSchedule:
    """Draw one lane's schedule for one path (the same compiled code the engine runs)."""
    seed = v.integer("seed", seed, lo=0, hi=2**63 - 1)
    keys = np.empty(n_packets, np.int64)
    packet_arrivals(seed, path.stream, n_packets, m, h, path.drop_threshold, path.qtable, path.trace, keys)
    ev_tick = np.empty(n_packets + 1, np.int64)
    ev_q = np.empty(n_packets + 1, np.int64)
    counts = np.zeros(5, np.int64)
    order = np.empty(n_packets, np.int64)
    ne = receiver_events(keys, n_packets, n_ticks, path.tso, path.exclusive, ev_tick, ev_q, counts, order)
    lost = keys < 0
    if path.exclusive:
        ticks = (keys >> KEY_BITS) + 1
    else:
        ticks = (keys + (KEY_ONE - 1)) >> KEY_BITS
    ticks = np.where(lost, -1, ticks)
    sent = np.arange(n_packets, dtype=np.int64) * m * KEY_ONE
    delays = np.where(lost, np.nan, (keys - sent) / KEY_ONE * h)
    return PathSchedule(keys, ticks, delays, ev_tick, ev_q, counts, int(ne))
