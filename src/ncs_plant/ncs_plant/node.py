"""The plant node: simulates the plant, samples the sensor, applies actuator commands on arrival,
and publishes ``/clock`` as the simulation's time master.

With ``real_time_factor`` > 0 (1: real time, for hardware in the loop) each instant is held until
its wall-clock time; instants that are already late are counted as overruns and reported.

Messages carry a block of ``B`` sampling periods (the episode's ``block``, default 1). Per block
starting at instant ``k`` it publishes ``sensor`` (y of every lane at instants ``k .. k + B - 1``)
and ``/clock = k Ts``, waits for the relay's ``ca_delivered`` of the block (the commands that land
in its ticks), lands them, then advances the plant to the next block's instants and publishes that
block's samples (the lock-step waits for them) and the ``plant_ticks`` of the periods it advanced.
Before the first commands have landed the plant can already produce ``B`` samples because it sees
an input only ``d`` ticks after it lands: ``B`` may be at most ``d // m + 1``
(:func:`ncs_plant.max_block`), 1 for a plant without dead time. After the last block it publishes
the remaining ticks, the final sample and ``done``.
"""
from __future__ import annotations

import numpy as np
from rclpy.node import Node

from ncs_core import TimeGrid, wire
from ncs_core.rosnode import Handshake, episode_of, lean_events, qos, recorded_qos, spin_main, traced

from .discrete import DiscretePlant
from .presets import preset
from .simulator import PlantSimulator, max_block
from .transfer_function import TransferFunction


class PlantNode(Node):
    def __init__(self):
        super().__init__("plant")
        d = self.declare_parameter
        d("plant", "P1")
        d("num", [0.0])
        d("den", [0.0])
        d("delay", 0.0)
        d("Ts", 0.01)
        d("h", 0.001)
        d("horizon", 40.0)
        d("disturbance_size", 0.0)
        d("disturbance_start", 0.0)
        d("divergence_bound", 1e3)
        d("real_time_factor", 0.0)  # 0: as fast as the lock-step allows; 1: wall-clock pacing (HIL)
        from rosgraph_msgs.msg import Clock
        from std_msgs.msg import Float64MultiArray, String
        q = qos()
        rq = recorded_qos()  # topics the recorder must get in full
        self.clock_pub = self.create_publisher(Clock, "/clock", rq, event_callbacks=lean_events("pub"))
        self.sensor_pub = self.create_publisher(Float64MultiArray, "sensor", rq, event_callbacks=lean_events("pub"))
        self.ticks_pub = self.create_publisher(Float64MultiArray, "plant_ticks", rq, event_callbacks=lean_events("pub"))
        self.done_pub = self.create_publisher(String, "done", rq, event_callbacks=lean_events("pub"))
        ack = self.ack_pub = self.create_publisher(String, "ack", q, event_callbacks=lean_events("pub"))
        self.create_subscription(String, "episode", self.on_episode, q, event_callbacks=lean_events("sub"))
        self.create_subscription(String, "go", self.on_go, q, event_callbacks=lean_events("sub"))
        self.create_subscription(Float64MultiArray, "ca_delivered", self.on_commands, q, event_callbacks=lean_events("sub"))
        self.hs = Handshake(self, {self.sensor_pub: 2, self.ticks_pub: 1, self.done_pub: 1}, ack)
        self.sim = None

    def _tf(self) -> TransferFunction:
        p = self.get_parameter
        name = p("plant").value
        if name and name != "custom":
            return preset(name)
        return TransferFunction(p("num").value, p("den").value, p("delay").value, name="custom")

    def on_episode(self, msg) -> None:
        ep = episode_of(msg)
        if self.hs.repeated(ep):
            return
        p = self.get_parameter
        self.grid = TimeGrid(p("Ts").value, p("h").value, p("horizon").value)
        self.L = len(ep["seeds"])
        plant = DiscretePlant.from_tf(self._tf(), self.grid.h)
        self.rtf = float(p("real_time_factor").value)
        self.B = block_of(ep, plant, self.grid, self.rtf)
        self.sim = PlantSimulator(plant, self.L, block=self.grid.m)
        self.held = np.zeros(self.L)
        self.alive = np.ones(self.L, bool)
        self.period = 0  # the next period to advance
        self.episode = ep["episode"]
        size = p("disturbance_size").value
        self.jd = int(round(p("disturbance_start").value / self.grid.h)) if size else -1
        self.dsize = size
        self.bound = p("divergence_bound").value
        self.started = False
        self.overruns = 0
        self.sent = {"plant_ticks": 0, "sensor": 0, "/clock": 0}
        self.hs.request(ep)

    def on_go(self, msg) -> None:
        if self.sim is not None and wire.uncontrol(msg).get("episode") == self.episode:
            # say so, every time: the driver repeats go until it hears this (DDS may drop a sample
            # sent just after discovery); a repeated go does not restart the episode
            self.ack_pub.publish(wire.control({"node": "plant", "episode": self.episode, "started": True}))
            if self.started:
                return
            self.started = True
            import time
            self.t_wall0 = time.monotonic()
            self._emit(0)

    def _publish_clock(self, t: float) -> None:
        from rosgraph_msgs.msg import Clock
        c = Clock()
        c.clock.sec = int(t)
        c.clock.nanosec = int(round((t - int(t)) * 1e9))
        self.clock_pub.publish(c)
        self.sent["/clock"] += 1

    def _pace(self, t: float) -> None:
        """Wall-clock mode: hold instant k until ``t / real_time_factor`` seconds after go; an
        instant already late is counted as an overrun (reported with ``done``)."""
        import time
        due = self.t_wall0 + t / self.rtf
        now = time.monotonic()
        if now < due:
            time.sleep(due - now)
        elif now - due > 0.5 * self.grid.Ts / self.rtf:
            self.overruns += 1

    def _sample_at(self, k: int) -> np.ndarray:
        """The sensor's reading at instant ``k`` (the simulator is there); a lane that leaves the
        divergence bound is frozen (its episode is scored by when it left)."""
        g = self.grid
        if self.rtf > 0:
            self._pace(k * g.Ts)
        y = self.sim.sample()
        bad = self.alive & ((np.abs(y) > self.bound) | ~np.isfinite(y)) & (k < g.n_samples)
        if bad.any():
            self.alive &= ~bad
            self.sim.reset_lanes(bad)
        return y

    def _advance_to(self, k: int) -> tuple[int, list]:
        """Advance the plant to instant ``k``: (first period advanced, the outputs of each)."""
        first, Y = self.period, []
        while self.period < k:
            Y.append(self.sim.advance_block())
            self.period += 1
        return first, Y

    def _publish_ticks(self, first: int, Y: list) -> None:
        if Y:
            self.ticks_pub.publish(wire.encode(first, first * self.grid.Ts, np.concatenate(Y, axis=1),
                                               ("lanes", "ticks")))
            self.sent["plant_ticks"] += 1

    def _emit(self, k0: int) -> None:
        """Sample the block of instants from ``k0`` and publish it (then the ticks advanced for it)."""
        g = self.grid
        n = min(self.B, g.n_samples - k0)
        ys, first, Y = [], self.period, []
        for k in range(k0, k0 + n):
            Y += self._advance_to(k)[1]
            ys.append(self._sample_at(k))
        self.sensor_pub.publish(wire.encode(k0, k0 * g.Ts, np.stack(ys), ("instants", "lanes")))
        self.sent["sensor"] += 1
        self._publish_clock(k0 * g.Ts)
        self._publish_ticks(first, Y)  # nobody waits for these: after the samples

    def _finish(self) -> None:
        g = self.grid
        K = g.n_samples
        self._publish_ticks(*self._advance_to(K))
        y = self._sample_at(K)
        self._publish_clock(K * g.Ts)
        self.ticks_pub.publish(wire.encode(K, K * g.Ts, y[:, None], ("lanes", "ticks")))
        self.sent["plant_ticks"] += 1
        self.done_pub.publish(wire.control({"episode": self.episode, "node": "plant",
                                            "messages": dict(self.sent), "overruns": self.overruns}))
        self.sim = None

    @traced
    def on_commands(self, msg) -> None:
        if self.sim is None:
            return
        k0, _, rows = wire.decode(msg)
        g = self.grid
        n = min(self.B, g.n_samples - k0)
        nt = n * g.m  # the block's ticks
        t0 = k0 * g.m
        lane, off, val = rows[0].astype(int), np.maximum(rows[2].astype(int) - t0, 0), rows[3]
        if off.size and off.max() >= nt:
            raise ValueError(f"ca_delivered of the block from instant {k0}: expected landing ticks below "
                             f"{t0 + nt}, got {int(rows[2].max())}")
        # the value each lane holds in each tick of the block: the last command landed by then;
        # commands arrive in landing order, so of several in one (lane, tick) the last one counts
        cell = lane * nt + off
        _, first_from_end = np.unique(cell[::-1], return_index=True)
        keep = cell.size - 1 - first_from_end
        landed = np.zeros((self.L, nt), bool)
        value = np.zeros((self.L, nt))
        landed[lane[keep], off[keep]] = True
        value[lane[keep], off[keep]] = val[keep]
        last = np.maximum.accumulate(np.where(landed, np.arange(nt), -1), axis=1)
        held = np.where(last >= 0, np.take_along_axis(value, np.maximum(last, 0), axis=1), self.held[:, None])
        self.held = held[:, -1].copy()
        applied = held
        if self.jd >= 0:
            applied = applied + np.where(t0 + np.arange(nt) >= self.jd, self.dsize, 0.0)
        self.sim.land(t0, np.where(self.alive[:, None], applied, 0.0))
        if k0 + n < g.n_samples:
            self._emit(k0 + n)
        else:
            self._finish()


def block_of(ep: dict, plant: DiscretePlant, grid: TimeGrid, rtf: float = 0.0) -> int:
    """The episode's periods per message, checked against what the plant's dead time allows."""
    B = ep.get("block", 1)
    if isinstance(B, bool) or not isinstance(B, int) or B < 1:
        raise ValueError(f"episode block: expected a whole number of sampling periods >= 1, got {B!r}")
    if B > max_block(plant, grid.m):
        raise ValueError(f"episode block: expected at most {max_block(plant, grid.m)} periods per message "
                         f"(plant dead time {plant.d} ticks of {grid.m} per period), got {B}")
    if B > 1 and rtf > 0:
        raise ValueError(f"episode block: wall-clock pacing (real_time_factor {rtf:g}) needs one period "
                         f"per message, got {B}")
    return B


def main(args=None) -> int:
    return spin_main(PlantNode, args)


if __name__ == "__main__":
    import sys
    sys.exit(main())
