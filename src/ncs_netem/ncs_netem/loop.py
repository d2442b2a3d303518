"""The network and both receivers of the loop, as one object: what the netem loop relay runs.

Given the samples the sensor sends (instant by instant, or a block of instants at once) it says
what the time-driven controller holds at each sampling instant (the newest measurement accepted by
the controller's TSO buffer by tick ``k m``, and the instant it was sampled at); given the
commands the controller sends, it says what the event-driven actuator holds in every plant tick
of their periods. The packet fates are those of :func:`ncs_netem.schedule` (through
:class:`~ncs_netem.lanes.LaneRelay`), the hold rule that of :class:`~ncs_netem.relay.Receiver`:
the same model the reference loop and the engine run, written here once for the ROS testbed, so
that neither the controller nor the plant node implements a hold or a landing rule.
"""
from __future__ import annotations

import numpy as np

from ncs_core import TimeGrid
from ncs_core.errors import NCSValueError

from .channel import COUNT_FIELDS, NetworkSpec, PathArrays
from .lanes import LaneRelay
from .rng import STREAM_CA, STREAM_SC


#: above this many packets in one release, the vectorised form; below, a loop in arrival order
_LOOP_MAX = 16


def hold_last(lane: np.ndarray, values: np.ndarray, held: np.ndarray) -> np.ndarray:
    """Apply accepted packets, in arrival order, to a receiver's hold: of several packets of one
    lane the last one counts. ``held`` is changed in place and returned."""
    if lane.size:
        _, first_from_end = np.unique(lane[::-1], return_index=True)
        last = lane.size - 1 - first_from_end
        held[lane[last]] = values[last]
    return held


class LoopNetwork:
    """Both paths of the loop (sensor -> controller, controller -> actuator) for ``L`` lanes.

    Parameters
    ----------
    network : NetworkSpec
        Delay laws, loss and TSO buffers of the two paths.
    seeds : sequence of int
        One seed per lane (the lane's packet fates, as in the engine).
    grid : TimeGrid
        Sampling period, plant tick and horizon.

    Instants must be given in order: :meth:`measure` for instants ``0 .. K - 1`` and
    :meth:`actuate` for the same instants, each at most once.
    """

    def __init__(self, network: NetworkSpec, seeds, grid: TimeGrid):
        if not isinstance(network, NetworkSpec):
            raise NCSValueError("network", "a NetworkSpec", network)
        seeds = [int(s) for s in seeds]
        if not seeds:
            raise NCSValueError("seeds", "at least one seed (one per lane)", seeds)
        self.grid = g = grid
        self.L, self.K, self.m = len(seeds), g.n_samples, g.m
        args = (seeds, g.n_samples, g.m, g.h, g.n_ticks)
        self.sc = LaneRelay(PathArrays.of(network.sc, STREAM_SC), *args)
        self.ca = LaneRelay(PathArrays.of(network.ca, STREAM_CA), *args)
        self.y_held = np.zeros(self.L)                      # no measurement yet: the controller holds 0
        self.y_origin = np.full(self.L, -1, dtype=np.int64)
        self.u_held = np.zeros(self.L)                      # no command yet: the actuator holds 0
        self.next_measure = 0
        self.next_actuate = 0

    def _check(self, what: str, k0: int, n: int, expected: int) -> None:
        if k0 != expected or n < 1 or k0 + n > self.K:
            raise NCSValueError(what, f"instants from {expected} on, within 0..{self.K - 1}",
                                f"{n} instants from {k0}")

    def measure(self, k0: int, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The sensor sends ``y`` (shape ``(n, L)``: instants ``k0 .. k0 + n - 1``, or ``(L,)``
        for one instant): ``(value, origin)`` of shape ``(n, L)``, what the controller holds at
        each of those instants and the instant each held value was sampled at (-1: nothing
        arrived yet, value 0)."""
        y = np.asarray(y, float)
        y = y[None, :] if y.ndim == 1 else y
        n = y.shape[0]
        self._check("measure", k0, n, self.next_measure)
        if y.shape[1:] != (self.L,):
            raise NCSValueError("measure", f"samples of {self.L} lanes", f"shape {y.shape}")
        value = np.empty((n, self.L))
        origin = np.empty((n, self.L), np.int64)
        sc = self.sc
        for i in range(n):
            sc.send(k0 + i, y[i])
        for i in range(n):
            p, q = sc.release_span((k0 + i) * self.m)
            if q - p > _LOOP_MAX:
                lane, stamp = sc.ev_lane[p:q], sc.ev_stamp[p:q]
                hold_last(lane, sc.values[lane, stamp], self.y_held)
                hold_last(lane, stamp, self.y_origin)
            else:                      # few arrivals (one lane): in arrival order, the last one counts
                for j in range(p, q):
                    lane, stamp = sc.ev_lane[j], sc.ev_stamp[j]
                    self.y_held[lane] = sc.values[lane, stamp]
                    self.y_origin[lane] = stamp
            value[i], origin[i] = self.y_held, self.y_origin
        self.next_measure = k0 + n
        return value, origin

    def actuate(self, k0: int, u: np.ndarray) -> np.ndarray:
        """The controller sends ``u`` (shape ``(n, L)`` or ``(L,)``) at instants ``k0 ..``: the
        value the actuator holds in every plant tick of those periods, shape ``(L, n m)`` (0 until
        a first command has landed)."""
        u = np.asarray(u, float)
        u = u[None, :] if u.ndim == 1 else u
        n = u.shape[0]
        self._check("actuate", k0, n, self.next_actuate)
        if k0 + n > self.next_measure:
            raise NCSValueError("actuate", f"commands of instants already measured (up to {self.next_measure - 1})",
                                f"instants {k0}..{k0 + n - 1}")
        if u.shape[1:] != (self.L,):
            raise NCSValueError("actuate", f"commands of {self.L} lanes", f"shape {u.shape}")
        ca = self.ca
        for i in range(n):
            ca.send(k0 + i, u[i])
        nt = n * self.m
        t0 = k0 * self.m
        p, q = ca.release_span(t0 + nt - 1)
        if q - p > _LOOP_MAX:
            lane, stamp, tick = ca.ev_lane[p:q], ca.ev_stamp[p:q], ca.ev_tick[p:q]
            val = ca.values[lane, stamp]
            off = np.maximum(tick - t0, 0)
            # per (lane, tick) the last command landed in it, then held until the next one lands
            cell = lane * nt + off
            landed = np.zeros((self.L, nt), bool)
            value = np.zeros((self.L, nt))
            _, first_from_end = np.unique(cell[::-1], return_index=True)
            keep = cell.size - 1 - first_from_end
            landed[lane[keep], off[keep]] = True
            value[lane[keep], off[keep]] = val[keep]
            last = np.maximum.accumulate(np.where(landed, np.arange(nt), -1), axis=1)
            held = np.where(last >= 0, np.take_along_axis(value, np.maximum(last, 0), axis=1), self.u_held[:, None])
        else:                          # few landings: each holds from its tick on, in landing order
            held = np.repeat(self.u_held[:, None], nt, axis=1)
            for j in range(p, q):
                lane = ca.ev_lane[j]
                held[lane, max(int(ca.ev_tick[j]) - t0, 0):] = ca.values[lane, ca.ev_stamp[j]]
        self.u_held = held[:, -1].copy()
        self.next_actuate = k0 + n
        return held

    @property
    def done(self) -> bool:
        return self.next_actuate == self.K

    def counts(self) -> dict:
        """Per-path packet counts, ``{"fields": COUNT_FIELDS, "sc": (L, 5), "ca": (L, 5)}`` as lists."""
        return {"fields": list(COUNT_FIELDS), "sc": self.sc.counts_array().tolist(),
                "ca": self.ca.counts_array().tolist()}
