"""The episode driver: starts an episode on the testbed and waits until it is recorded.

Used by the orchestration script (``ncs launch``) and by the tuner node. It sets the controller's
parameters through the standard parameter services, announces the episode (seeds, the loop's
description for provenance), waits until every node acknowledges (their publishers matched),
says go, and returns the recording's path once the recorder has closed it.
"""
from __future__ import annotations

import time
from typing import Callable

import numpy as np

from ncs_core import wire
from ncs_core.rosnode import qos, recorded_qos

NODES = ("plant", "controller", "netem", "recorder")


class EpisodeError(RuntimeError):
    pass


def episode_block(loop_dict: dict, block: int | str = 1) -> tuple[int, int, int]:
    """``(B, K, m)``: the periods per message for ``block`` (a whole number, or ``"auto"`` for
    the most the loop's plant allows, :func:`ncs_plant.max_block`), the episode's samples and
    the plant ticks per period. A block the plant's dead time does not allow is refused here,
    before any node hears of it."""
    from ncs_core.errors import NCSValueError
    from ncs_engine import LoopSpec
    from ncs_plant import DiscretePlant, max_block
    loop = LoopSpec.from_dict(loop_dict)
    g = loop.grid
    most = max_block(DiscretePlant.from_tf(loop.plant, g.h), g.m)
    if block == "auto":
        return most, g.n_samples, g.m
    if isinstance(block, bool) or not isinstance(block, (int, np.integer)) or not 1 <= block <= most:
        raise NCSValueError("block", f"'auto' or a whole number of sampling periods in [1, {most}] "
                                     f"(the plant's dead time allows {most})", block)
    return int(block), g.n_samples, g.m


class Driver:
    def __init__(self, node, ns: str = "/ncs", watchdog: Callable[[], None] | None = None):
        from std_msgs.msg import String
        self.node, self.ns = node, ns.rstrip("/")
        q = qos()
        self.ep_pub = node.create_publisher(String, f"{self.ns}/episode", recorded_qos())
        self.go_pub = node.create_publisher(String, f"{self.ns}/go", q)
        self.acks: set = set()
        self.started = False
        self.recorded: dict | None = None
        node.create_subscription(String, f"{self.ns}/ack", self._on_ack, q)
        node.create_subscription(String, f"{self.ns}/recorded", self._on_recorded, q)
        self.watchdog = watchdog or (lambda: None)
        self.n = 0
        from rclpy.parameter_client import AsyncParameterClient
        self.params = AsyncParameterClient(node, f"{self.ns}/controller")

    def _on_ack(self, msg) -> None:
        d = wire.uncontrol(msg)
        if d.get("episode") == self.n:
            if d.get("started"):
                self.started = True
            else:
                self.acks.add(d["node"])

    def _on_recorded(self, msg) -> None:
        d = wire.uncontrol(msg)
        if d.get("episode") == self.n:
            self.recorded = d

    def spin_until(self, cond: Callable[[], bool], timeout: float, what: str) -> None:
        import rclpy
        t0 = time.monotonic()
        while not cond():
            self.watchdog()
            if time.monotonic() - t0 > timeout:
                raise EpisodeError(f"timed out after {timeout:.0f} s waiting for {what}")
            rclpy.spin_once(self.node, timeout_sec=0.05)

    def _repeat(self, send: Callable[[], None], cond: Callable[[], bool], timeout: float, what: str,
                every: float = 2.0) -> None:
        t_end = time.monotonic() + timeout
        while True:
            send()
            try:
                self.spin_until(cond, min(every, max(0.1, t_end - time.monotonic())), what)
                return
            except EpisodeError:
                if time.monotonic() >= t_end:
                    raise EpisodeError(f"timed out after {timeout:.0f} s waiting for {what}") from None

    def wait_ready(self, timeout: float = 30.0) -> None:
        """Every node discovered, the episode topic matched to all of them, the parameter service up."""
        def ready():
            names = {n for n, _ns in self.node.get_node_names_and_namespaces() if _ns == self.ns}
            return set(NODES) <= names and self.ep_pub.get_subscription_count() >= len(NODES) \
                and self.go_pub.get_subscription_count() >= 1 and self.params.services_are_ready()
        self.spin_until(ready, timeout, "the nodes " + ", ".join(NODES))

    def set_controller(self, params: np.ndarray, timeout: float = 30.0) -> None:
        from rclpy.parameter import Parameter
        P = np.atleast_2d(params)
        values = [Parameter(name, Parameter.Type.DOUBLE_ARRAY, [float(x) for x in P[:, i]])
                  for i, name in enumerate(("kp", "ki", "kd", "lambda", "mu"))]
        fut = self.params.set_parameters(values)
        self.spin_until(fut.done, timeout, "the controller's set_parameters service")
        bad = [r.reason for r in fut.result().results if not r.successful]
        if bad:
            raise EpisodeError("controller refused the parameters: " + "; ".join(bad))

    def run_episode(self, seeds, loop_dict: dict, params: np.ndarray | None = None, name: str | None = None,
                    timeout: float = 600.0, block: int | str = 1) -> dict:
        """Run one episode of every lane (one per seed) and return the recorder's answer.

        ``block``: sampling periods per message (1: one message per sample; ``"auto"``: as many
        as the plant's dead time allows, :func:`episode_block`)."""
        B, K, m = episode_block(loop_dict, block)
        self.n += 1
        self.acks, self.recorded, self.started = set(), None, False
        ep = {"episode": self.n, "seeds": [int(s) for s in seeds], "loop": loop_dict,
              "params": None if params is None else np.atleast_2d(params).tolist(),
              "block": B, "n_samples": K, "ticks_per_period": m}
        if name:
            ep["name"] = name
        # A sample sent right after discovery can be lost (the writer matched the reader before the
        # reader matched the writer), so the announcement and the go are repeated until answered;
        # nodes treat a repeat of the same episode as the same episode.
        self._repeat(lambda: self.ep_pub.publish(wire.control(ep)), lambda: set(NODES) <= self.acks, 60.0,
                     "every node's acknowledgement")
        self._repeat(lambda: self.go_pub.publish(wire.control({"episode": self.n})), lambda: self.started, 60.0,
                     "the plant to start")
        t0 = time.monotonic()
        self.spin_until(lambda: self.recorded is not None, timeout, "the episode's recording")
        return {**self.recorded, "wall_s": time.monotonic() - t0}
