"""Replay and recovery of testbed recordings.

:func:`recover` rebuilds a complete MCAP (with summary) from one cut short (a ``.part`` left by a
killed recorder, or any truncated file): every record up to the first damaged one is kept.
:func:`replay` re-publishes a recording on its own clock (``/clock`` from the recording, at
``rate`` times real time, or as fast as possible) to whoever listens.
"""
from __future__ import annotations

import os
import time
from pathlib import Path

from ncs_core.errors import NCSValueError


def recover(path: str | Path, out: str | Path | None = None) -> tuple[Path, int]:
    """Write ``out`` (default ``<path without .part>.recovered.mcap``); returns (path, messages kept)."""
    from mcap.exceptions import McapError
    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.stream_reader import StreamReader
    from mcap.writer import Writer
    path = Path(path)
    with open(path, "rb") as f:
        if f.read(5) != b"\x89MCAP":
            raise NCSValueError("recording", "an MCAP file", str(path))
    name = path.name.removesuffix(".part").removesuffix(".mcap")
    out = Path(out) if out else path.with_name(name + ".recovered.mcap")
    tmp = out.with_name(out.name + ".tmp")
    n = 0
    with open(path, "rb") as f, open(tmp, "wb") as g:
        w = Writer(g)
        w.start(profile="ros2", library="ncs-testbed recover")
        sid, cid = {}, {}
        try:
            for rec in StreamReader(f, skip_magic=False).records:
                if isinstance(rec, Schema):
                    sid[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel):
                    cid[rec.id] = w.register_channel(rec.topic, rec.message_encoding, sid.get(rec.schema_id, 0),
                                                     dict(rec.metadata))
                elif isinstance(rec, Message) and rec.channel_id in cid:
                    w.add_message(cid[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    n += 1
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, dict(rec.metadata))
        except (McapError, EOFError, ValueError, Exception):  # the damaged tail ends the copy
            pass
        w.finish()
        g.flush()
        os.fsync(g.fileno())
    os.replace(tmp, out)
    return out, n


def replay(path: str | Path, rate: float = 0.0, ns_prefix: str = "", wait_subscribers: float = 3.0) -> int:
    """Re-publish every message of a recording in log-time order; returns the count published.

    Publishers are created first; publishing starts once each has a subscriber or after
    ``wait_subscribers`` seconds (DDS discovery), and the node stays until its subscribers have
    acknowledged every message (or a few seconds pass), so a listener started beforehand hears
    everything.
    """
    import rclpy
    from mcap.reader import make_reader
    from rclpy.node import Node

    from ncs_core.rosnode import qos

    from .recorder import _type
    rclpy.init()
    node = Node("ncs_replay")
    pubs = {}
    n = 0
    try:
        with open(path, "rb") as f:
            reader = make_reader(f)
            summary = reader.get_summary()
            if summary is None:
                raise NCSValueError("recording", "an MCAP file with a summary (use --recover first)", str(path))
            types = {c.id: (c.topic, summary.schemas[c.schema_id].name) for c in summary.channels.values()}
            for cid, (topic, typ) in types.items():
                pubs[cid] = node.create_publisher(_type(typ), ns_prefix + topic, qos(keep_all=True))
            t_end = time.monotonic() + wait_subscribers
            while time.monotonic() < t_end and not all(p.get_subscription_count() for p in pubs.values()):
                time.sleep(0.05)
            t_first = None
            t_wall = time.monotonic()
            for _schema, channel, message in reader.iter_messages(log_time_order=True):
                topic, typ = types[channel.id]
                if rate > 0:
                    t_first = message.log_time if t_first is None else t_first
                    due = t_wall + (message.log_time - t_first) / 1e9 / rate
                    while time.monotonic() < due:
                        time.sleep(min(0.01, due - time.monotonic()))
                pubs[channel.id].publish(message.data)
                n += 1
        # a reliable writer drops what is still in its history when it is destroyed: at full
        # speed the last samples may not have reached a listener yet (seen: 292 of 300 heard)
        from rclpy.duration import Duration
        for p in pubs.values():
            p.wait_for_all_acked(Duration(seconds=wait_subscribers + 2.0))
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    return n
