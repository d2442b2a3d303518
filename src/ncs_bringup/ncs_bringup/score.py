"""Score an episode from its MCAP recording alone: J, every metric, packet counts.

J follows the engine's rules (:mod:`ncs_engine.cost`, the signals as the reference loop
:mod:`ncs_engine.reference` feeds them): ITAE and the other error integrals from the plant's
output at every tick (``output``), ISCO from the commands (``command``) or, for
``isco_signal="applied"``, from the input held at the actuator in every tick (``actuation``), the
close-out with the sample at the horizon (the last ``sensor`` message, instant ``K``), the response
metrics (overshoot, settling time, peak |u|) by the same :class:`~ncs_engine.cost.CostAccumulator`, R1
(a lane whose sample left the divergence bound, or whose command left the control bound, at an
instant is diverged there), then :func:`ncs_engine.cost.finalise` (R2, the penalty, the limits).
The recording is validated first (:func:`ncs_bringup.recording.read_recording`: CRCs, summary,
announced message counts); a damaged or incomplete one is refused with one line, never scored.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

from ncs_engine.cost import METRIC_FIELDS, CostAccumulator, finalise
from ncs_netem import COUNT_FIELDS

from .recording import (LANE_BLOCK, RECORDED, SAMPLE, TICKS, WHOLE, Recording, RecordingError, decode_lane_block,
                        decode_sample, decode_ticks, loop_from_stored, read_recording, topic)

#: the signals J is computed from
SCORED = ("sensor", "command", "output", "actuation")

#: a stamp may sit this far (ns) from its grid point: a Time built from k*Ts in floating point
STAMP_SLACK_NS = 1000


def _check_types(rec: Recording) -> None:
    for cid, (t, typ) in rec.channels.items():
        want = RECORDED.get(t)
        if want is not None and typ != want:
            raise RecordingError(rec.path, f"{t} as {want}", f"schema {typ!r}")


def _instants(rec: Recording, t: str, stamps: list[int], Ts: float, n: int) -> np.ndarray:
    """The sampling instants ``stamps`` (ns) name, each on the grid of ``Ts`` within ``[0, n)``."""
    st = np.array(stamps, dtype=np.int64)
    k = np.rint(st / (Ts * 1e9)).astype(np.int64)
    bad = (np.abs(st - k * (Ts * 1e9)) > STAMP_SLACK_NS) | (k < 0) | (k >= n)
    if bad.any():
        raise RecordingError(rec.path, f"{t} stamped on the grid of {n} instants {Ts:g} s apart",
                             f"a message stamped {int(st[np.argmax(bad)])} ns")
    return k


def _rows(rec: Recording, t: str, n_rows: int, L: int, firsts, blocks) -> np.ndarray:
    """The (n_rows, L) array of blocks (each (rows, L)) starting at rows ``firsts``; every row
    exactly once."""
    arr = np.full((n_rows, L), np.nan)
    seen = np.zeros(n_rows, np.int64)
    for first, b in zip(firsts, blocks):
        first = int(first)
        if first < 0 or first + b.shape[0] > n_rows or b.shape[1] != L:
            raise RecordingError(rec.path, f"{t} rows within {n_rows} rows x {L} lanes",
                                 f"a block of {b.shape[0]} x {b.shape[1]} at row {first}")
        arr[first:first + b.shape[0]] = b
        seen[first:first + b.shape[0]] += 1
    _each_once(rec, t, seen, "row")
    return arr


def _each_once(rec: Recording, t: str, seen: np.ndarray, unit: str) -> None:
    """Refuse a recording in which a ``unit`` (row, instant) of topic ``t`` came twice or never
    (``seen``: how often each came)."""
    if (seen > 1).any():
        raise RecordingError(rec.path, f"each {unit} of {t} once", f"{unit} {int(np.argmax(seen > 1))} "
                             f"{int(seen.max())} times")
    if not seen.all():
        raise RecordingError(rec.path, WHOLE, f"{t} has {int((seen > 0).sum())} of {seen.size} {unit}s "
                             f"(first missing: {int(np.argmin(seen))})")


def _periods(rec: Recording, t: str, n_periods: int, k: np.ndarray, values: np.ndarray) -> np.ndarray:
    """Single-lane rows: ``values[i]`` (``r`` rows each) is period ``k[i]``; every period once;
    returns the (n_periods r, 1) array."""
    _each_once(rec, t, np.bincount(k, minlength=n_periods), "instant")
    arr = np.empty((n_periods, values.shape[1]))
    arr[k] = values
    return arr.reshape(-1, 1)


def signals(rec: Recording, protocol: str, L: int, K: int, m: int, Ts: float, h: float,
            need: tuple[str, ...]) -> dict[str, np.ndarray]:
    """The scored signals as arrays: ``sensor`` (K+1, L), ``command`` (K, L), ``output`` and
    ``actuation`` (K m, L); every row present exactly once, or :class:`RecordingError`."""
    n_rows = {"sensor": K + 1, "command": K, "output": K * m, "actuation": K * m}
    out: dict[str, np.ndarray] = {}
    for sig in need:
        t = topic(protocol, sig)
        msgs = rec.messages.get(t, [])
        try:
            if protocol == "single" and RECORDED[t] == SAMPLE:
                dec = [decode_sample(data) for _lt, _n, data in msgs]
                k = _instants(rec, t, [d[0] for d in dec], Ts, n_rows[sig])
                out[sig] = _periods(rec, t, n_rows[sig], k, np.array([d[2] for d in dec]).reshape(-1, 1))
            elif protocol == "single" and RECORDED[t] == TICKS:
                dec = [decode_ticks(data) for _lt, _n, data in msgs]
                k = _instants(rec, t, [d[0] for d in dec], Ts, K)
                for i, (_st, tick, values) in enumerate(dec):
                    if values.size != m or abs(tick - h) > 1e-12 * h:
                        raise RecordingError(rec.path, f"{t} with {m} ticks of {h:g} s per period",
                                             f"{values.size} ticks of {tick!r} s at instant {int(k[i])}")
                out[sig] = _periods(rec, t, K, k, np.array([d[2] for d in dec]).reshape(-1, m))
            else:
                assert RECORDED[t] == LANE_BLOCK
                period = Ts if sig in ("sensor", "command") else h
                blocks = [decode_lane_block(data) for _lt, _n, data in msgs]
                for b in blocks:
                    if abs(b.row_period - period) > 1e-12 * period:
                        raise RecordingError(rec.path, f"{t} rows {period:g} s apart", f"{b.row_period!r} s")
                out[sig] = _rows(rec, t, n_rows[sig], L, [b.first for b in blocks], [b.data for b in blocks])
        except ValueError as exc:
            if isinstance(exc, RecordingError):
                raise
            raise RecordingError(rec.path, f"{t} messages of type {RECORDED[t]}", str(exc)) from None
    return out


def score(path: str | Path) -> dict:
    """J and the other metrics per lane, and the packet counts, from the recording alone.

    Returns
    -------
    dict
        ``loop`` (:class:`ncs_engine.LoopSpec`), ``seeds``, ``metrics`` (lanes x
        :data:`ncs_engine.cost.METRIC_FIELDS`), ``J``, ``counts`` ((lanes, 2, 5) as the engine's
        ``EpisodeBatch.counts``, or None), ``topics`` (messages per topic), ``episode`` (the
        stored episode description).
    """
    rec = read_recording(path, topics=[topic(p, s) for p in ("single", "lanes") for s in SCORED])
    ep = rec.episode()
    protocol = ep["protocol"]
    _check_types(rec)
    announced_counts, announced = rec.close_counts()
    if announced is None:
        raise RecordingError(rec.path, "an episode recording the recorder closed",
                             "no close-out metadata (the episode did not end; what was recorded can be "
                             "replayed, not scored)")
    short = {t: (rec.counts.get(t, 0), n) for t, n in announced.items() if rec.counts.get(t, 0) != n}
    if short:
        t, (got, n) = next(iter(short.items()))
        raise RecordingError(rec.path, "the messages announced at close", f"{t} holds {got} of {n} "
                             f"({len(short)} topic{'s' if len(short) > 1 else ''} differ)")
    loop = loop_from_stored(ep["loop"], str(rec.path))
    g = loop.grid
    K, m, N = g.n_samples, g.m, g.n_ticks
    L = len(ep["seeds"])
    if protocol == "single" and L != 1:
        raise RecordingError(rec.path, "one seed for the single-lane protocol", f"{L} seeds")
    need = ("sensor", "command", "output") + (("actuation",) if loop.cost.isco_signal == "applied" else ())
    sig = signals(rec, protocol, L, K, m, g.Ts, g.h, need)
    y = sig["sensor"].T                                  # (L, K + 1)
    acc = CostAccumulator(L, g.h, g.Ts, loop.setpoint, loop.cost)
    with np.errstate(over="ignore", invalid="ignore"):  # a diverged lane may carry inf: it is penalised below
        acc.add_block(0, sig["output"].T)
        acc.add_commands(sig["command"].T)
        if "actuation" in sig:
            for j in range(N):                           # tick by tick, as the reference loop
                acc.add_applied(sig["actuation"][j])
        res = acc.finish(y[:, K], N)
    u = sig["command"].T                                 # (L, K), after the controller's saturation
    with np.errstate(invalid="ignore"):                  # R1: !(|y_k| <= Yb) or !(|u_k| <= Ub) at instant k
        bad = ~(np.abs(y[:, :K]) <= loop.cost.divergence_bound) | ~(np.abs(u) <= loop.cost.control_bound)
    t_div = np.where(bad.any(axis=1), bad.argmax(axis=1) * g.Ts, -1.0)
    metrics = np.full((L, len(METRIC_FIELDS)), np.nan)
    i_div = METRIC_FIELDS.index("t_diverged")
    for c, name in enumerate(METRIC_FIELDS):
        if c != i_div:
            metrics[:, c] = res[name]
    metrics[:, i_div] = t_div
    dead = t_div >= 0
    metrics[dead] = np.nan
    metrics[dead, i_div] = t_div[dead]
    finalise(metrics, loop)                              # J of the diverged (R1), R2, the limits
    return {"loop": loop, "seeds": np.array(ep["seeds"], dtype=np.int64), "metrics": metrics,
            "J": metrics[:, 0], "counts": _counts(rec, announced_counts, L), "topics": dict(rec.counts),
            "episode": ep}


def _counts(rec: Recording, c: dict | None, L: int) -> np.ndarray | None:
    """The relay's per-path counts as (lanes, 2 paths, 5 fields) in :data:`ncs_netem.COUNT_FIELDS`
    order, from ``{"count_fields": [...], "sc": lanes x fields, "ca": ...}``."""
    if c is None:
        return None
    try:
        fields = list(c.get("count_fields", COUNT_FIELDS))
        order = [fields.index(f) for f in COUNT_FIELDS]
        arr = np.stack([np.asarray(c["sc"], dtype=np.int64), np.asarray(c["ca"], dtype=np.int64)], axis=1)
        if arr.shape != (L, 2, len(fields)):
            raise ValueError(f"shape {arr.shape}")
        return arr[:, :, order]
    except (KeyError, ValueError, TypeError, AttributeError) as exc:
        raise RecordingError(rec.path, f"packet counts for {L} lanes and the fields {', '.join(COUNT_FIELDS)}",
                             f"{type(exc).__name__}: {exc}") from None
