"""Score an episode from its MCAP recording alone: J, every metric, packet counts.

The recording holds the plant's output at every tick (``plant_ticks``), the commanded control
(``command``) and the sensor samples (``sensor``); the cost follows exactly the engine's rules
(:class:`ncs_engine.cost.CostAccumulator`), including the divergence penalty.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ncs_core import wire
from ncs_core.errors import NCSValueError
from ncs_engine import LoopSpec
from ncs_engine.cost import METRIC_FIELDS, CostAccumulator


def _decoder():
    """rclpy's C deserialiser (about 50x faster than a pure-Python CDR decoder), if available."""
    try:
        from rclpy.serialization import deserialize_message
    except ImportError:
        return None
    from .recorder import _type
    types: dict = {}

    def decode(name: str, data: bytes):
        if name not in types:
            types[name] = _type(name)
        return deserialize_message(data, types[name])
    return decode


def read_episode(path: str | Path):
    """``(config, messages by topic suffix, counts)`` of a recording; clear errors for bad files."""
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(8)
        if head[:5] != b"\x89MCAP":
            raise NCSValueError("recording", "an MCAP file", f"{path} (starts {head!r})")
        by_topic: dict[str, list] = {}
        meta: dict = {}
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for m in reader.iter_metadata():
                meta[m.name] = dict(m.metadata)
        decode = _decoder()
        with open(path, "rb") as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            if decode is None:  # no rclpy here: the pure-Python CDR decoder of mcap-ros2-support
                for _schema, channel, message, decoded in reader.iter_decoded_messages():
                    by_topic.setdefault(channel.topic.rsplit("/", 1)[-1], []).append((message.log_time, decoded))
            else:
                for schema, channel, message in reader.iter_messages():
                    by_topic.setdefault(channel.topic.rsplit("/", 1)[-1], []).append(
                        (message.log_time, decode(schema.name, message.data)))
    except FileNotFoundError:
        raise NCSValueError("recording", "an existing MCAP file", str(path)) from None
    except (McapError, EOFError, ValueError, KeyError) as exc:
        if isinstance(exc, NCSValueError):
            raise
        raise NCSValueError("recording", "a complete, readable MCAP file (truncated? try 'ncs replay --recover')",
                            f"{path}: {type(exc).__name__}: {exc}") from None
    if "ncs_episode" not in meta:
        raise NCSValueError("recording", "an ncs testbed episode (metadata 'ncs_episode')", str(path))
    cfg = json.loads(meta["ncs_episode"]["config"])
    counts = json.loads(meta["ncs_counts"]["counts"]) if "ncs_counts" in meta else None
    return cfg, by_topic, counts


def score(path: str | Path) -> dict:
    """J and the other metrics per lane, and the packet counts, from the recording alone."""
    cfg, msgs, counts = read_episode(path)
    loop = LoopSpec.from_dict(cfg["loop"])
    g = loop.grid
    K, m = g.n_samples, g.m
    L = len(cfg["seeds"])
    acc = CostAccumulator(L, g.h, g.Ts, loop.setpoint, loop.cost)
    if loop.cost.isco_signal != "commanded":
        raise NCSValueError("isco_signal", "'commanded' for scoring from a recording", loop.cost.isco_signal)
    ticks = sorted((wire.decode(d) for _, d in msgs.get("plant_ticks", [])), key=lambda x: x[0])
    cmds = sorted((wire.decode(d) for _, d in msgs.get("command", [])), key=lambda x: x[0])
    sens = sorted((wire.decode(d) for _, d in msgs.get("sensor", [])), key=lambda x: x[0])
    if len(ticks) != K + 1 or len(cmds) != K or len(sens) != K:
        raise NCSValueError("recording", f"a whole episode ({K} sensor, {K} command, {K + 1} plant_ticks messages)",
                            f"{len(sens)}, {len(cmds)}, {len(ticks)} in {path}")
    y = np.stack([p for _, _, p in sens], axis=1)               # (L, K) samples
    bound = loop.cost.divergence_bound
    bad = (np.abs(y) > bound) | ~np.isfinite(y)
    t_div = np.where(bad.any(axis=1), bad.argmax(axis=1) * g.Ts, -1.0)
    for (k, _, yt), (kc, _, u) in zip(ticks[:K], cmds):
        acc.add_ticks(k * m, yt)
        acc.add_command(u)
    res = acc.finish(ticks[K][2][:, 0], g.n_ticks)
    metrics = np.full((L, 8), np.nan)
    for c, name in enumerate(METRIC_FIELDS[:7]):
        metrics[:, c] = res[name]
    metrics[:, 7] = t_div
    dead = t_div >= 0
    metrics[dead, 0] = loop.cost.penalty * (2.0 - t_div[dead] / g.T)
    metrics[dead, 1:7] = np.nan
    cnt = None
    if counts is not None:
        cnt = np.stack([np.array(counts["sc"]), np.array(counts["ca"])], axis=1)  # (L, 2, 5)
    return {"loop": loop, "params": np.array(cfg.get("params")) if cfg.get("params") is not None else None,
            "seeds": np.array(cfg["seeds"], dtype=np.int64), "metrics": metrics, "J": metrics[:, 0], "counts": cnt,
            "topics": {k: len(v) for k, v in msgs.items()}}
