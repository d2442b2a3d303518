"""Packet-level objects: the relay that holds packets for their delay, and the receiver buffer.

These are what the ROS netem relay and receivers run, packet by packet; the engine's kernel
reaches the same result from the precomputed schedule. Both use :func:`ncs_netem.schedule`.
"""
from __future__ import annotations

import heapq
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .channel import COUNT_FIELDS, PathArrays, schedules


@dataclass(order=True)
class Packet:
    """A stamped sample in flight; ordered by (arrival key, stamp)."""

    key: int
    stamp: int
    lane: int = field(compare=False)
    value: Any = field(compare=False)


class Relay:
    """Holds each sent packet until its arrival tick; loses the ones the schedule drops.

    One relay serves ``n_lanes`` lanes of one path; each lane has its own seed and schedule.
    """

    def __init__(self, path: PathArrays, seeds: np.ndarray, n_packets: int, m: int, h: float, n_ticks: int):
        self.sched = schedules(path, [int(s) for s in seeds], n_packets, m, h, n_ticks)  # every lane at once
        self.exclusive = path.exclusive
        self._heap: list[tuple[int, Packet]] = []

    def send(self, stamp: int, values: np.ndarray) -> None:
        """Sample ``stamp`` of every lane enters the network."""
        for lane, sch in enumerate(self.sched):
            tick = int(sch.ticks[stamp])
            if tick >= 0:
                heapq.heappush(self._heap, (tick, Packet(int(sch.keys[stamp]), stamp, lane, values[lane])))

    def due(self, tick: int) -> list[Packet]:
        """Packets whose arrival tick is ``<= tick``, in order of arrival (then stamp)."""
        out = []
        while self._heap and self._heap[0][0] <= tick:
            out.append(heapq.heappop(self._heap)[1])
        out.sort()
        return out

    def in_flight(self) -> int:
        return len(self._heap)


class Receiver:
    """The receiving end of a path for ``n_lanes`` lanes: optional TSO filter, then hold."""

    def __init__(self, n_lanes: int, tso: bool, initial: float = 0.0):
        self.tso = tso
        self.value = np.full(n_lanes, initial, dtype=float)
        self.stamp = np.full(n_lanes, -1, dtype=np.int64)
        self.counts = {f: np.zeros(n_lanes, np.int64) for f in COUNT_FIELDS}

    def offer(self, pkt: Packet) -> bool:
        """Accept or discard one arriving packet; returns whether it was accepted."""
        if self.tso and pkt.stamp < self.stamp[pkt.lane]:
            self.counts["discarded"][pkt.lane] += 1
            return False
        self.value[pkt.lane] = pkt.value
        self.stamp[pkt.lane] = pkt.stamp
        self.counts["delivered"][pkt.lane] += 1
        return True

    def held(self, lane: int) -> tuple[int, float]:
        return int(self.stamp[lane]), float(self.value[lane])
