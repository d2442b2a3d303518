"""The recorder node: every episode's topics to one MCAP file, as ``ros2 bag record`` would.

ros2 profile, ros2msg schemas, CDR exactly as it came off the wire (raw subscriptions), log and
publish times in integer nanoseconds of simulated time (the instant each message belongs to), and the episode's configuration and seeds
as an MCAP metadata record. The file is written as ``<name>.mcap.part`` and renamed when the
episode is done, so a finished recording is never confused with one cut short; a cut-short one
is still readable (``ncs replay`` rebuilds its summary).
"""
from __future__ import annotations

import json
import os
import struct
from pathlib import Path

from rclpy.node import Node

from ncs_core import wire
from ncs_core.rosnode import episode_of, lean_events, qos, recorded_qos, spin_main, traced

from .schemas import schema

RECORDED = {
    "/clock": "rosgraph_msgs/msg/Clock",
    "sensor": "std_msgs/msg/Float64MultiArray",
    "sc_delivered": "std_msgs/msg/Float64MultiArray",
    "command": "std_msgs/msg/Float64MultiArray",
    "ca_delivered": "std_msgs/msg/Float64MultiArray",
    "plant_ticks": "std_msgs/msg/Float64MultiArray",
    "episode": "std_msgs/msg/String",
    "done": "std_msgs/msg/String",
}


#: the nodes whose ``done`` (with the message counts they published) closes an episode
PRODUCERS = ("plant", "netem")


def _type(full: str):
    import importlib
    pkg, _, name = full.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


class RecorderNode(Node):
    def __init__(self):
        super().__init__("recorder")
        self.declare_parameter("out_dir", "out/recordings")
        from std_msgs.msg import String
        q = qos()
        self.rec_pub = self.create_publisher(String, "recorded", q, event_callbacks=lean_events("pub"))
        self.ack_pub = self.create_publisher(String, "ack", q, event_callbacks=lean_events("pub"))
        self.writer = None
        self.subs = []
        for topic, typ in RECORDED.items():
            cb = (lambda data, topic=topic: self.on_raw(topic, data))
            self.subs.append(self.create_subscription(_type(typ), topic, cb, recorded_qos(), raw=True,
                                                      event_callbacks=lean_events("sub")))
        self.create_subscription(String, "episode", self.on_episode, q, event_callbacks=lean_events("sub"))
        self.create_subscription(String, "done", self.on_done, recorded_qos(),
                                 event_callbacks=lean_events("sub"))
        from ncs_core.rosnode import Handshake
        self.hs = Handshake(self, {self.rec_pub: 1}, self.ack_pub)

    def _now_ns(self) -> int:
        return int(self.get_clock().now().nanoseconds)

    def _stamp_ns(self, topic: str, data: bytes) -> int:
        """Log time of a message: the simulated instant it belongs to, from the message itself
        (a data topic's header ``t``, the clock's own value), so a recording's timeline does not
        depend on the order in which topics happened to arrive; the recorder's (simulated) clock
        for the control messages."""
        if RECORDED[topic] == "std_msgs/msg/Float64MultiArray":
            return int(round(wire.stamp_cdr(data)[1] * 1e9))
        if topic == "/clock":
            sec, nsec = struct.unpack_from("<iI" if data[1] == 1 else ">iI", data, 4)
            return sec * 1_000_000_000 + nsec
        return self._now_ns()

    def on_episode(self, msg) -> None:
        from mcap.writer import Writer
        ep = episode_of(msg)
        if self.hs.repeated(ep):
            return
        self._close(final=False)
        out = Path(self.get_parameter("out_dir").value)
        out.mkdir(parents=True, exist_ok=True)
        self.final = out / f"{ep.get('name', 'episode_%d' % ep['episode'])}.mcap"
        self.part = self.final.with_name(self.final.name + ".part")
        self.fh = open(self.part, "wb")
        self.writer = Writer(self.fh, chunk_size=128 * 1024)  # small chunks: a cut file loses little
        self.writer.start(profile="ros2", library="ncs-testbed recorder")
        self.channels = {}
        for topic, typ in RECORDED.items():
            sid = self.writer.register_schema(name=typ, encoding="ros2msg", data=schema(typ).encode())
            full = topic if topic.startswith("/") else f"{self.get_namespace().rstrip('/')}/{topic}"
            self.channels[topic] = self.writer.register_channel(topic=full, message_encoding="cdr", schema_id=sid)
        self.writer.add_metadata("ncs_episode", {"config": json.dumps(ep)})
        from rclpy.serialization import serialize_message
        t = self._now_ns()
        self.writer.add_message(channel_id=self.channels["episode"], log_time=t, publish_time=t,
                                data=serialize_message(msg), sequence=0)
        self.episode = ep["episode"]
        self.waiting = set(PRODUCERS)
        self.expected: dict = {}
        self.got = {t: 0 for t in RECORDED}
        self.seq = 0
        self.counts = None
        self.hs.request(ep)

    @traced
    def on_raw(self, topic: str, data: bytes) -> None:
        if self.writer is None:
            return
        t = self._stamp_ns(topic, data)
        self.writer.add_message(channel_id=self.channels[topic], log_time=t, publish_time=t, data=bytes(data),
                                sequence=self.seq)
        self.seq += 1
        self.got[topic] += 1
        if not self.waiting:
            self._maybe_finish()

    def on_done(self, msg) -> None:
        if self.writer is None:
            return
        d = wire.uncontrol(msg)
        if d.get("episode") != self.episode:
            return
        if d.get("node") == "netem":
            self.counts = d.get("counts")
        self.expected.update(d.get("messages", {}))
        self.waiting.discard(d.get("node"))
        # the done messages are recorded too, by their own (raw) subscription, which may hear
        # this one after this callback: wait until each producer's done is in the file
        self.expected["done"] = len(PRODUCERS) - len(self.waiting)
        self._maybe_finish()

    def _maybe_finish(self) -> None:
        """Close once both producers said done and every message they announced has arrived
        (topics are not ordered with respect to each other)."""
        if self.waiting or any(self.got.get(t, 0) < n for t, n in self.expected.items()):
            return
        if self.counts is not None:
            self.writer.add_metadata("ncs_counts", {"counts": json.dumps(self.counts)})
        path = self._close(final=True)
        self.rec_pub.publish(wire.control({"episode": self.episode, "path": str(path)}))

    def _close(self, final: bool):
        if self.writer is None:
            return None
        self.writer.finish()
        self.fh.flush()
        os.fsync(self.fh.fileno())
        self.fh.close()
        self.writer = None
        if final:
            os.replace(self.part, self.final)
            return self.final
        return self.part

    def destroy_node(self):
        if self.writer is not None:  # stopped mid-episode: close what we have, keep it as .part
            try:
                self.writer.finish()
                self.fh.close()
            except Exception:
                pass
            self.writer = None
        return super().destroy_node()


def main(args=None) -> int:
    return spin_main(RecorderNode, args)


if __name__ == "__main__":
    import sys
    sys.exit(main())
