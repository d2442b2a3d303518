"""The relay over many lanes at once, vectorised: what the ROS netem relay node runs.

Same rules and the same compiled schedule as :mod:`ncs_netem.relay` (packet by packet) and the
engine's kernel: each lane's packet fates come from :func:`ncs_netem.schedule`; a TSO buffer
accepts a packet iff it arrives before every newer packet of its lane.
"""
from __future__ import annotations

import numpy as np

from .channel import COUNT_FIELDS, PathArrays, schedules


class LaneRelay:
    """One path for ``L`` lanes: hold values until their arrival tick, release the accepted ones."""

    def __init__(self, path: PathArrays, seeds, n_packets: int, m: int, h: float, n_ticks: int):
        scheds = schedules(path, [int(s) for s in seeds], n_packets, m, h, n_ticks)   # every lane at once
        L, K = len(scheds), n_packets
        self.L, self.K = L, K
        keys = np.array([s.keys for s in scheds])            # (L, K)
        ticks = np.array([s.ticks for s in scheds])
        lost = keys < 0
        late = (~lost) & (ticks >= n_ticks)
        big = np.iinfo(np.int64).max
        kk = np.where(lost | late, big, keys)
        if path.tso:
            # newer packets' earliest arrival: suffix minimum over stamps k+1..K-1
            suf = np.minimum.accumulate(kk[:, ::-1], axis=1)[:, ::-1]
            newer_min = np.concatenate([suf[:, 1:], np.full((L, 1), big)], axis=1)
            accepted = (~lost) & (~late) & (kk <= newer_min)
        else:
            accepted = (~lost) & (~late)
        self.counts = {"sent": np.full(L, K), "dropped": lost.sum(1), "in_flight": late.sum(1),
                       "discarded": ((~lost) & (~late) & ~accepted).sum(1), "delivered": accepted.sum(1)}
        lane, stamp = np.nonzero(accepted)
        t, k = ticks[lane, stamp], keys[lane, stamp]
        order = np.lexsort((stamp, k, t))                   # by tick, then arrival time, then stamp
        self.ev_lane, self.ev_stamp, self.ev_tick = lane[order], stamp[order], t[order]
        self.values = np.zeros((L, K))
        self._p = 0

    def send(self, stamp: int, values: np.ndarray) -> None:
        self.values[:, stamp] = values

    def release_span(self, last_tick: int) -> tuple[int, int]:
        """Like :meth:`release`, as the span ``[p, q)`` of the arrival-ordered events
        (``ev_lane``, ``ev_stamp``, ``ev_tick``; values ``values[lane, stamp]``)."""
        q = int(np.searchsorted(self.ev_tick, last_tick, side="right"))
        p, self._p = self._p, q
        return p, q

    def release(self, last_tick: int) -> np.ndarray:
        """Accepted packets arriving up to ``last_tick`` not yet released: rows (lane, stamp, tick, value)."""
        q = int(np.searchsorted(self.ev_tick, last_tick, side="right"))
        sl = slice(self._p, q)
        self._p = q
        lane, stamp = self.ev_lane[sl], self.ev_stamp[sl]
        return np.stack([lane, stamp, self.ev_tick[sl], self.values[lane, stamp]]).astype(float)

    def counts_array(self) -> np.ndarray:
        return np.stack([self.counts[f] for f in COUNT_FIELDS], axis=1)
