"""The controller node: a time-driven PI^lambda D^mu (or PID) for every lane.

Gains and orders are ROS parameters (``kp``, ``ki``, ``kd``, ``lambda``, ``mu``): arrays with one
value per lane, or a single value for every lane; declared with their ranges and descriptions and
validated on every set (a value out of range is refused with the reason, the running value
unchanged). New values take effect at the next episode. Per block of instants k .. k + B - 1 (the episode's
``block``, default 1) it takes the relay's ``sc_delivered`` (the measurements accepted by the TSO
buffer, each with its arrival tick), and at each instant j of the block computes u[j] from the
newest measurement held at tick j m (0 before the first); the block's u go out as one ``command``.
"""
from __future__ import annotations

import numpy as np
from rcl_interfaces.msg import FloatingPointRange, ParameterDescriptor, SetParametersResult
from rclpy.node import Node
from rclpy.parameter import Parameter

from ncs_core import wire
from ncs_core.rosnode import Handshake, episode_of, lean_events, qos, recorded_qos, spin_main, traced

from .fopid import ControllerBank, FOPID, OustaloupOptions

RANGES = {"kp": (0.0, 1e6), "ki": (0.0, 1e6), "kd": (0.0, 1e6), "lambda": (0.0, 2.0), "mu": (0.0, 2.0)}
DESCR = {"kp": "proportional gain Kp", "ki": "integral gain Ki (of 1/s^lambda)", "kd": "derivative gain Kd (of s^mu)",
         "lambda": "integral order", "mu": "derivative order"}


class ControllerNode(Node):
    def __init__(self):
        super().__init__("controller")
        for name, (lo, hi) in RANGES.items():
            self.declare_parameter(name, [1.0] if name in ("lambda", "mu") else [0.0], ParameterDescriptor(
                description=f"{DESCR[name]}: one value per lane, or one for all lanes; each in [{lo:g}, {hi:g}]",
                floating_point_range=[FloatingPointRange(from_value=lo, to_value=hi, step=0.0)]))
        d = self.declare_parameter
        d("oustaloup_N", 2, ParameterDescriptor(description="Oustaloup filters of order 2N+1"))
        d("band", [1e-2, 1e2], ParameterDescriptor(description="Oustaloup band [wb, wh] rad/s"))
        d("fractional", "split", ParameterDescriptor(description="split | direct (docs/modelling.md)"))
        d("derivative_filter", 0.0, ParameterDescriptor(description="pole of an integer derivative; 0 = wh"))
        d("method", "zoh", ParameterDescriptor(description="zoh | tustin"))
        d("Ts", 0.01, ParameterDescriptor(description="sampling period [s]"))
        d("setpoint", 1.0, ParameterDescriptor(description="set-point step size"))
        self.add_on_set_parameters_callback(self._check)
        from std_msgs.msg import Float64MultiArray, String
        q = qos()
        rq = recorded_qos()  # topics the recorder must get in full
        self.cmd_pub = self.create_publisher(Float64MultiArray, "command", rq, event_callbacks=lean_events("pub"))
        ack = self.create_publisher(String, "ack", q, event_callbacks=lean_events("pub"))
        self.create_subscription(String, "episode", self.on_episode, q, event_callbacks=lean_events("sub"))
        self.create_subscription(Float64MultiArray, "sc_delivered", self.on_measurements, q, event_callbacks=lean_events("sub"))
        self.hs = Handshake(self, {self.cmd_pub: 2}, ack)
        self.bank = None

    def _check(self, params: list[Parameter]) -> SetParametersResult:
        for prm in params:
            if prm.name in RANGES:
                vals = np.atleast_1d(np.asarray(prm.value, dtype=float))
                lo, hi = RANGES[prm.name]
                if vals.size == 0 or not np.all(np.isfinite(vals)) or np.any(vals < lo) or np.any(vals > hi):
                    return SetParametersResult(successful=False,
                                               reason=f"{prm.name}: expected values in [{lo:g}, {hi:g}], got "
                                                      f"{vals.tolist()}")
            if prm.name == "fractional" and prm.value not in ("split", "direct"):
                return SetParametersResult(successful=False, reason=f"fractional: expected split or direct, got {prm.value!r}")
            if prm.name == "method" and prm.value not in ("zoh", "tustin"):
                return SetParametersResult(successful=False, reason=f"method: expected zoh or tustin, got {prm.value!r}")
        return SetParametersResult(successful=True)

    def params(self, L: int) -> np.ndarray:
        cols = []
        for name in RANGES:
            v = np.atleast_1d(np.asarray(self.get_parameter(name).value, dtype=float))
            if v.size not in (1, L):
                raise ValueError(f"{name}: expected 1 or {L} values (one per lane), got {v.size}")
            cols.append(np.broadcast_to(v, (L,)))
        return np.stack(cols, axis=1) + 0.0  # -0.0 as 0.0, as the engine takes it (ncs_engine.as_params)

    def on_episode(self, msg) -> None:
        ep = episode_of(msg)
        if self.hs.repeated(ep):
            return
        L = len(ep["seeds"])
        p = self.get_parameter
        wb, wh = p("band").value
        opts = OustaloupOptions(int(p("oustaloup_N").value), wb, wh)
        wf = p("derivative_filter").value or None
        Ts = p("Ts").value
        ctrls = [FOPID.from_vector(row, oustaloup=opts, fractional=p("fractional").value, derivative_filter=wf)
                 .discretise(Ts, p("method").value) for row in self.params(L)]
        self.bank = ControllerBank(ctrls)
        self.held = np.zeros(L)
        self.stamp = np.full(L, -1)
        self.r = p("setpoint").value
        self.Ts = Ts
        self.B = int(ep.get("block", 1))
        self.K = int(ep.get("n_samples", 0))
        self.m = int(ep.get("ticks_per_period", 0))
        if self.B > 1 and not (self.K and self.m):
            raise ValueError("episode: a block of more than one period needs n_samples and ticks_per_period, "
                             f"got {ep.get('n_samples')!r} and {ep.get('ticks_per_period')!r}")
        self.hs.request(ep)

    @traced
    def on_measurements(self, msg) -> None:
        if self.bank is None:
            return
        k0, t, rows = wire.decode(msg)
        n = 1 if self.B == 1 else min(self.B, self.K - k0)
        lane, tick, value = rows[0].astype(int), rows[2], rows[3]
        # rows are in arrival order, already TSO-filtered: at instant j the last of those arrived
        # by tick j m is held, per lane (one period per message: the relay released just those)
        ends = [lane.size] if n == 1 else np.searchsorted(tick, (k0 + np.arange(n)) * self.m, side="right")
        u = np.empty((n, self.held.size))
        i0 = 0
        for j in range(n):
            i1 = int(ends[j])
            if i1 > i0:
                ln = lane[i0:i1]
                _, first_rev = np.unique(ln[::-1], return_index=True)
                last = ln.size - 1 - first_rev
                self.held[ln[last]] = value[i0:i1][last]
                i0 = i1
            u[j] = self.bank.step(self.r - self.held)
        self.cmd_pub.publish(wire.encode(k0, k0 * self.Ts, u, ("instants", "lanes")))


def main(args=None) -> int:
    return spin_main(ControllerNode, args)


if __name__ == "__main__":
    import sys
    sys.exit(main())
