"""The recorder node: every episode's topics to one MCAP file, as ``ros2 bag record`` would.

Services (namespace ``/ncs``):

``~/prepare`` (``ncs_interfaces/srv/PrepareEpisode``)
    opens ``<out_dir>/<name>.mcap.part`` and stores the episode's number, name, seeds, block,
    protocol and the loop's description as metadata ``ncs_episode``; records from then on. A
    recording still open (an episode that never closed) is finished and left as ``.part``.
``~/close`` (``ncs_interfaces/srv/CloseRecording``)
    waits until each announced topic has its announced number of messages (at most
    ``close_timeout`` seconds of wall time; then it answers ``success=false`` naming the topic
    that is short), stores the counts as metadata ``ncs_counts``, closes, fsyncs, renames to
    ``<name>.mcap`` and answers with the path.

Every recorded topic (:data:`ncs_bringup.recording.RECORDED`: both protocols' data topics,
``/clock``, ``/diagnostics``) is subscribed raw (CDR exactly as it came off the wire) with
reliable keep-all QoS; log and publish times are the message's own stamp in integer
nanoseconds of simulated time. The file format and its checks: :mod:`ncs_bringup.recording`.
"""
from __future__ import annotations

import importlib
import time

from rclpy.node import Node

from ncs_ros.rosnode import lean_events, log_prepared, recorded_qos, spin_main, traced

from .recording import RECORDED, EpisodeWriter


def msg_class(full: str):
    """The Python class of a ROS message type ``pkg/msg/Name``; only types the testbed records."""
    if full not in RECORDED.values():
        raise KeyError(f"not a recorded type: {full}")
    pkg, _, name = full.split("/")
    return getattr(importlib.import_module(f"{pkg}.msg"), name)


class RecorderNode(Node):
    def __init__(self):
        super().__init__("recorder")
        from rclpy.callback_groups import ReentrantCallbackGroup
        from rclpy.clock import Clock, ClockType

        from ncs_interfaces.srv import CloseRecording, PrepareEpisode
        from ncs_ros.params import Parameters, node_specs
        self.prm = Parameters(self, node_specs("recorder"))
        self.writer: EpisodeWriter | None = None
        self.pending = None        # (future, announced, counts_json, deadline) while ~/close waits
        self.subs = []
        for t, typ in RECORDED.items():
            cb = (lambda data, t=t: self.on_raw(t, data))
            self.subs.append(self.create_subscription(msg_class(typ), t, cb, recorded_qos(), raw=True,
                                                      event_callbacks=lean_events("sub")))
        self.create_service(PrepareEpisode, "~/prepare", self.on_prepare)
        # its own reentrant group: while ~/close waits, the subscriptions go on taking messages
        self.create_service(CloseRecording, "~/close", self.on_close, callback_group=ReentrantCallbackGroup())
        self.create_timer(0.2, self._check_deadline, clock=Clock(clock_type=ClockType.STEADY_TIME))

    def on_prepare(self, req, resp):
        try:
            if self.pending is not None:          # a close still waiting: it will not complete now
                fut = self.pending[0]
                self.pending = None
                fut.set_result((False, f"recorder: episode {req.episode} was prepared before episode "
                                       f"{self.writer.episode} had all its messages", ""))
            if self.writer is not None:
                path = self.writer.abort()
                self.get_logger().warning(f"episode {self.writer.episode} never closed: left as {path}")
                self.writer = None
            self.writer = EpisodeWriter(self.get_parameter("out_dir").value, req.episode, req.name, list(req.seeds),
                                        req.block, req.protocol, req.loop_json)
        except (ValueError, TypeError, OSError) as exc:
            resp.success, resp.message = False, f"recorder: {exc}"
            log_prepared(self, req, resp)
            return resp
        resp.success, resp.message = True, f"recording to {self.writer.part}"
        log_prepared(self, req, resp)
        return resp

    @traced
    def on_raw(self, topic: str, data: bytes) -> None:
        if self.writer is None:
            return
        self.writer.add(topic, data)
        if self.pending is not None and not self.writer.missing(self.pending[1]):
            self._finish()

    async def on_close(self, req, resp):
        from rclpy.task import Future
        w = self.writer
        if w is None or int(req.episode) != w.episode:
            resp.success = False
            resp.message = (f"recorder: no recording of episode {req.episode} is open"
                            + (f" (episode {w.episode} is)" if w is not None else ""))
            return resp
        if len(req.topics) != len(req.counts) or any(t not in RECORDED for t in req.topics):
            resp.success = False
            resp.message = (f"recorder: expected one count per recorded topic, got {len(req.topics)} topics "
                            f"({', '.join(t for t in req.topics if t not in RECORDED) or 'all known'} unknown) "
                            f"and {len(req.counts)} counts")
            return resp
        fut = Future()
        deadline = time.monotonic() + float(self.get_parameter("close_timeout").value)
        self.pending = (fut, dict(zip(req.topics, (int(n) for n in req.counts))), req.counts_json, deadline)
        if not w.missing(self.pending[1]):
            self._finish()
        ok, message, path = await fut
        resp.success, resp.message, resp.path = ok, message, path
        return resp

    def _finish(self) -> None:
        fut, announced, counts_json, _ = self.pending
        self.pending = None
        try:
            path = self.writer.close(counts_json, announced)
        except (ValueError, OSError) as exc:
            path = self.writer.abort()
            fut.set_result((False, f"recorder: {exc}; left as {path}", ""))
        else:
            fut.set_result((True, f"recorded {sum(self.writer.got.values())} messages", str(path)))
        self.writer = None

    def _check_deadline(self) -> None:
        if self.pending is None or time.monotonic() < self.pending[3]:
            return
        fut, announced, _, _ = self.pending
        self.pending = None
        short = self.writer.missing(announced)
        path = self.writer.abort()
        self.writer = None
        what = "; ".join(f"{t} has {got} of {n}" for t, (got, n) in short.items())
        fut.set_result((False, f"recorder: timed out waiting for the announced messages ({what}); "
                               f"left as {path}", ""))

    def destroy_node(self):
        if self.writer is not None:  # stopped mid-episode: close what we have, keep it as .part
            try:
                self.writer.abort()
            except (OSError, ValueError):
                pass
            self.writer = None
        return super().destroy_node()


def main(args=None) -> int:
    return spin_main(RecorderNode, args)


if __name__ == "__main__":
    import sys
    sys.exit(main())
