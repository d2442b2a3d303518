"""The network-emulator relay node: both paths of the loop, for every lane.

It holds each packet for its random delay, loses it with its probability and applies the
time-stamp filter of the receiving end: the same channel objects as the engine
(:class:`ncs_netem.lanes.LaneRelay` over :func:`ncs_netem.schedule`), seeded per lane with the
episode's seeds. On a ``sensor`` block (instants k .. k + B - 1, the episode's ``block``) it
releases the measurements that arrived by tick (k + B - 1) m, each with its arrival tick
(``sc_delivered``); on a ``command`` block, the commands that land in the block's ticks
(``ca_delivered``). Per-path packet counts are published with ``done``.
"""
from __future__ import annotations

from rcl_interfaces.msg import ParameterDescriptor
from rclpy.node import Node

from ncs_core import TimeGrid, wire
from ncs_core.rosnode import Handshake, episode_of, lean_events, qos, recorded_qos, spin_main, traced

from . import delay as dl
from .channel import COUNT_FIELDS, ChannelSpec, PathArrays
from .lanes import LaneRelay
from .rng import STREAM_CA, STREAM_SC


class NetemNode(Node):
    def __init__(self):
        super().__init__("netem")
        d = self.declare_parameter
        for path in ("sc", "ca"):
            d(f"delay_{path}", "uniform:0:0.1", ParameterDescriptor(description=f"{path} delay law (ncs_netem.delay.parse)"))
            d(f"drop_{path}", 0.1, ParameterDescriptor(description=f"{path} drop probability in [0, 1]"))
            d(f"tso_{path}", True, ParameterDescriptor(description=f"{path} time-stamp ordered buffer"))
        d("arrival", "exclusive", ParameterDescriptor(description="exclusive | inclusive"))
        d("Ts", 0.01)
        d("h", 0.001)
        d("horizon", 40.0)
        from std_msgs.msg import Float64MultiArray, String
        q = qos()
        rq = recorded_qos()  # topics the recorder must get in full
        self.sc_pub = self.create_publisher(Float64MultiArray, "sc_delivered", rq, event_callbacks=lean_events("pub"))
        self.ca_pub = self.create_publisher(Float64MultiArray, "ca_delivered", rq, event_callbacks=lean_events("pub"))
        self.done_pub = self.create_publisher(String, "done", rq, event_callbacks=lean_events("pub"))
        ack = self.create_publisher(String, "ack", q, event_callbacks=lean_events("pub"))
        self.create_subscription(String, "episode", self.on_episode, q, event_callbacks=lean_events("sub"))
        self.create_subscription(Float64MultiArray, "sensor", self.on_sensor, q, event_callbacks=lean_events("sub"))
        self.create_subscription(Float64MultiArray, "command", self.on_command, q, event_callbacks=lean_events("sub"))
        self.hs = Handshake(self, {self.sc_pub: 2, self.ca_pub: 2}, ack)
        self.sc = self.ca = None

    def channel(self, path: str) -> ChannelSpec:
        p = self.get_parameter
        return ChannelSpec(dl.parse(p(f"delay_{path}").value), p(f"drop_{path}").value, bool(p(f"tso_{path}").value),
                           p("arrival").value)

    def on_episode(self, msg) -> None:
        ep = episode_of(msg)
        if self.hs.repeated(ep):
            return
        p = self.get_parameter
        g = TimeGrid(p("Ts").value, p("h").value, p("horizon").value)
        self.g = g
        seeds = [int(s) for s in ep["seeds"]]
        args = (seeds, g.n_samples, g.m, g.h, g.n_ticks)
        self.sc = LaneRelay(PathArrays.of(self.channel("sc"), STREAM_SC), *args)
        self.ca = LaneRelay(PathArrays.of(self.channel("ca"), STREAM_CA), *args)
        self.episode = ep["episode"]
        self.blocks = 0
        self.hs.request(ep)

    @traced
    def on_sensor(self, msg) -> None:
        if self.sc is None:
            return
        k0, t, y = wire.decode(msg)
        for i in range(y.shape[0]):
            self.sc.send(k0 + i, y[i])
        rows = self.sc.release((k0 + y.shape[0] - 1) * self.g.m)
        self.sc_pub.publish(wire.encode(k0, t, rows, ("field", "packets")))

    @traced
    def on_command(self, msg) -> None:
        if self.ca is None:
            return
        k0, t, u = wire.decode(msg)
        n = u.shape[0]
        for i in range(n):
            self.ca.send(k0 + i, u[i])
        g = self.g
        rows = self.ca.release((k0 + n) * g.m - 1)
        self.ca_pub.publish(wire.encode(k0, t, rows, ("field", "packets")))
        self.blocks += 1
        if k0 + n == g.n_samples:
            counts = {"sc": self.sc.counts_array().tolist(), "ca": self.ca.counts_array().tolist(),
                      "fields": list(COUNT_FIELDS)}
            b = self.blocks
            self.done_pub.publish(wire.control({"episode": self.episode, "node": "netem", "counts": counts,
                                                # what the recorder must have before it closes
                                                # (it hears the same command topic netem relayed)
                                                "messages": {"sc_delivered": b, "ca_delivered": b, "command": b}}))


def main(args=None) -> int:
    return spin_main(NetemNode, args)


if __name__ == "__main__":
    import sys
    sys.exit(main())
