"""Score an episode from its MCAP recording alone: J, every metric, packet counts.

The recording holds the plant's output at every tick (``plant_ticks``), the commanded control
(``command``) and the sensor samples (``sensor``); the cost follows exactly the engine's rules
(:class:`ncs_engine.cost.CostAccumulator`), including the divergence penalty. Only those three
topics are read, each message decoded straight from its CDR bytes, and the integrals are taken
over the whole episode at once.
"""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from ncs_core import wire
from ncs_core.errors import NCSValueError
from ncs_engine import LoopSpec
from ncs_engine.cost import METRIC_FIELDS, CostAccumulator


#: the recorded topics J is computed from (all std_msgs/Float64MultiArray, see ncs_core.wire)
SCORED = ("plant_ticks", "command", "sensor")


def read_episode(path: str | Path, topics: tuple[str, ...] = SCORED):
    """``(config, decoded messages by topic suffix, packet counts, message count by topic suffix)``
    of a recording; clear errors for bad files.

    Only ``topics`` (data topics) are read, in file order, each decoded straight from its CDR
    bytes to ``(index, t, payload)`` (:func:`ncs_core.wire.decode_cdr`); the message counts of
    every topic come from the file's summary.
    """
    from mcap.exceptions import McapError
    from mcap.reader import make_reader
    path = Path(path)
    try:
        with open(path, "rb") as f:
            head = f.read(8)
        if head[:5] != b"\x89MCAP":
            raise NCSValueError("recording", "an MCAP file", f"{path} (starts {head!r})")
        by_topic: dict[str, list] = {t: [] for t in topics}
        meta: dict = {}
        with open(path, "rb") as f:
            reader = make_reader(f)
            for m in reader.iter_metadata():
                meta[m.name] = dict(m.metadata)
            summary = reader.get_summary()
            names = {c.id: c.topic for c in summary.channels.values()} if summary else {}
            stats = summary.statistics if summary else None
            wanted = [t for t in names.values() if t.rsplit("/", 1)[-1] in topics]
            n_by_topic: dict[str, int] = {}
            for _schema, channel, message in reader.iter_messages(topics=wanted or None, log_time_order=False):
                suffix = channel.topic.rsplit("/", 1)[-1]
                if suffix in by_topic:
                    by_topic[suffix].append(wire.decode_cdr(message.data))
            if stats is not None:
                for cid, n in stats.channel_message_counts.items():
                    suffix = names[cid].rsplit("/", 1)[-1]
                    n_by_topic[suffix] = n_by_topic.get(suffix, 0) + n
    except FileNotFoundError:
        raise NCSValueError("recording", "an existing MCAP file", str(path)) from None
    except (McapError, EOFError, ValueError, KeyError, TypeError) as exc:
        if isinstance(exc, NCSValueError):
            raise
        raise NCSValueError("recording", "a complete, readable MCAP file (truncated? try 'ncs replay --recover')",
                            f"{path}: {type(exc).__name__}: {exc}") from None
    if "ncs_episode" not in meta:
        raise NCSValueError("recording", "an ncs testbed episode (metadata 'ncs_episode')", str(path))
    cfg = json.loads(meta["ncs_episode"]["config"])
    counts = json.loads(meta["ncs_counts"]["counts"]) if "ncs_counts" in meta else None
    return cfg, by_topic, counts, n_by_topic


def score(path: str | Path) -> dict:
    """J and the other metrics per lane, and the packet counts, from the recording alone."""
    cfg, msgs, counts, n_by_topic = read_episode(path)
    loop = LoopSpec.from_dict(cfg["loop"])
    g = loop.grid
    K = g.n_samples
    L = len(cfg["seeds"])
    acc = CostAccumulator(L, g.h, g.Ts, loop.setpoint, loop.cost)
    if loop.cost.isco_signal != "commanded":
        raise NCSValueError("isco_signal", "'commanded' for scoring from a recording", loop.cost.isco_signal)
    # each message holds a block of instants (sensor, command: instants x lanes) or of ticks
    # (plant_ticks: lanes x ticks, from its first period's start; the last one, at instant K,
    # is the final sample); blocks are put in order by their first index
    ticks = sorted(msgs["plant_ticks"], key=lambda x: x[0])
    cmds = sorted(msgs["command"], key=lambda x: x[0])
    sens = sorted(msgs["sensor"], key=lambda x: x[0])
    y = np.concatenate([p for _, _, p in sens], axis=0).T if sens else np.zeros((L, 0))   # (L, K)
    u = np.concatenate([p for _, _, p in cmds], axis=0).T if cmds else np.zeros((L, 0))   # (L, K)
    final = [p for k, _, p in ticks if k == K]
    yt = [p for k, _, p in ticks if k < K]
    yt = np.concatenate(yt, axis=1) if yt else np.zeros((L, 0))                           # (L, K m)
    if y.shape != (L, K) or u.shape != (L, K) or yt.shape != (L, K * g.m) or len(final) != 1:
        raise NCSValueError("recording", f"a whole episode of {L} lanes ({K} samples and commands, "
                            f"{K * g.m} plant ticks and the final sample)",
                            f"{y.shape[1]} samples, {u.shape[1]} commands, {yt.shape[1]} ticks, "
                            f"{len(final)} final samples in {path}")
    bound = loop.cost.divergence_bound
    bad = (np.abs(y) > bound) | ~np.isfinite(y)
    t_div = np.where(bad.any(axis=1), bad.argmax(axis=1) * g.Ts, -1.0)
    acc.add_block(0, yt)
    acc.add_commands(u)
    res = acc.finish(final[0][:, 0], g.n_ticks)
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
            "topics": n_by_topic}
