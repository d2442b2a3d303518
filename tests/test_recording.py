"""Recordings of the stamped protocol, without any node: written here with the recorder's own
writer (:class:`ncs_bringup.recording.EpisodeWriter`) from the signals of the reference loop,
then scored, damaged, cut short, recovered and read by the two independent readers.

The messages' CDR comes from rosbags' serializer (an implementation independent of the
project's decoders, the types read from the installed ``ncs_interfaces`` .msg files) and from
rclpy's.
"""
from __future__ import annotations

import json
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from ncs_core import TimeGrid
from ncs_core.errors import NCSValueError
from ncs_engine import LoopSpec, simulate
from ncs_engine import reference
from ncs_netem import COUNT_FIELDS, ChannelSpec, NetworkSpec
from ncs_netem import delay as dl

REPO = Path(__file__).resolve().parents[1]


# ---- messages ----------------------------------------------------------------------------------

class Cdr:
    """CDR bytes of the recorded types from rosbags' serializer (types from the .msg text)."""

    def __init__(self, little_endian: bool = True):
        from rosbags.typesys import Stores, get_types_from_msg, get_typestore

        from ncs_bringup.schemas import _msg_text
        self.ts = get_typestore(Stores.ROS2_JAZZY)
        types = {}
        for n in ("Sample", "Ticks", "LaneBlock"):
            types.update(get_types_from_msg(_msg_text("ncs_interfaces", n), f"ncs_interfaces/msg/{n}"))
        self.ts.register(types)
        self.le = little_endian
        T = self.ts.types
        self.Time, self.Header = T["builtin_interfaces/msg/Time"], T["std_msgs/msg/Header"]

    def time(self, ns: int):
        return self.Time(sec=-1, nanosec=0) if ns < 0 else self.Time(*divmod(int(ns), 1_000_000_000))

    def header(self, ns: int, frame: str = ""):
        return self.Header(stamp=self.time(ns), frame_id=frame)

    def ser(self, msg, typ: str) -> bytes:
        return bytes(self.ts.serialize_cdr(msg, typ, little_endian=self.le))

    def sample(self, ns: int, origin_ns: int, value: float, frame: str = "") -> bytes:
        S = self.ts.types["ncs_interfaces/msg/Sample"]
        return self.ser(S(header=self.header(ns, frame), origin=self.time(origin_ns), value=float(value)),
                        "ncs_interfaces/msg/Sample")

    def ticks(self, ns: int, h: float, values, frame: str = "") -> bytes:
        T = self.ts.types["ncs_interfaces/msg/Ticks"]
        return self.ser(T(header=self.header(ns, frame), tick=h, values=np.asarray(values, np.float64)),
                        "ncs_interfaces/msg/Ticks")

    def block(self, ns: int, first: int, period: float, data, origin=None, frame: str = "") -> bytes:
        B = self.ts.types["ncs_interfaces/msg/LaneBlock"]
        data = np.asarray(data, np.float64)
        org = np.zeros(0, np.int64) if origin is None else np.asarray(origin, np.int64).ravel()
        return self.ser(B(header=self.header(ns, frame), first=first, row_period=period, rows=data.shape[0],
                          lanes=data.shape[1], data=data.ravel(), origin=org), "ncs_interfaces/msg/LaneBlock")

    def clock(self, ns: int) -> bytes:
        C = self.ts.types["rosgraph_msgs/msg/Clock"]
        return self.ser(C(clock=self.time(ns)), "rosgraph_msgs/msg/Clock")

    def diagnostics(self, ns: int, counts: np.ndarray) -> bytes:
        T = self.ts.types
        KV, St = T["diagnostic_msgs/msg/KeyValue"], T["diagnostic_msgs/msg/DiagnosticStatus"]
        status = [St(level=0, name=f"netem/{p}", message="counts", hardware_id="",
                     values=[KV(key=f, value=str(int(counts[:, i, j].sum()))) for j, f in enumerate(COUNT_FIELDS)])
                  for i, p in enumerate(("sc", "ca"))]
        return self.ser(T["diagnostic_msgs/msg/DiagnosticArray"](header=self.header(ns), status=status),
                        "diagnostic_msgs/msg/DiagnosticArray")


# ---- an episode's signals, from the reference loop ----------------------------------------------

def reference_signals(loop: LoopSpec, params, seeds) -> dict:
    """Every signal the nodes would publish, as the reference loop computes it: the model objects'
    own calls are tapped (plant samples, the cost's ticks, commands and applied inputs, the
    controller's held measurement), nothing is recomputed here."""
    taps: dict[str, list] = {"sample": [], "ticks": [], "cmd": [], "applied": [], "meas": []}
    rxs: list = []

    class Plant(reference.PlantSimulator):
        def sample(self):
            y = super().sample()
            taps["sample"].append(y.copy())
            return y

    class Cost(reference.CostAccumulator):
        def add_ticks(self, first_tick, y):
            taps["ticks"].append(np.array(y))
            super().add_ticks(first_tick, y)

        def add_command(self, u):
            taps["cmd"].append(np.array(u))
            super().add_command(u)

        def add_applied(self, ua):
            taps["applied"].append(np.array(ua))
            super().add_applied(ua)

    class Rx(reference.Receiver):
        def __init__(self, *a, **k):
            super().__init__(*a, **k)
            rxs.append(self)

    class Ctrl(reference.ControllerBank):
        def step(self, e):
            taps["meas"].append((rxs[0].value.copy(), rxs[0].stamp.copy()))
            return super().step(e)

    with pytest.MonkeyPatch.context() as mp:
        for name, cls in (("PlantSimulator", Plant), ("CostAccumulator", Cost), ("Receiver", Rx),
                          ("ControllerBank", Ctrl)):
            mp.setattr(reference, name, cls)
        batch = reference.simulate_reference(loop, params, seeds)
    return {"y": np.array(taps["sample"]),                              # (K + 1, L)
            "u": np.array(taps["cmd"]),                                  # (K, L)
            "ua": np.array(taps["applied"]),                             # (K m, L)
            "yt": np.concatenate([t.T for t in taps["ticks"]], axis=0),  # (K m, L)
            "meas": np.array([v for v, _ in taps["meas"]]),              # (K, L)
            "origin": np.array([s for _, s in taps["meas"]]),            # (K, L) sampling index, -1 none
            "counts": batch.counts, "J": batch.J}


def write_episode(out: Path, loop: LoopSpec, params, seeds, protocol: str = "single", block: int = 1,
                  name: str = "episode", cdr: Cdr | None = None, close: bool = True, chunk_size: int = 4096) -> Path:
    """A recording in the stamped protocol's layout, in the order the nodes publish (small chunks
    by default, so that a cut or a flipped bit meets many)."""
    from ncs_bringup.recording import EpisodeWriter, loop_json, topic
    cdr = cdr or Cdr()
    seeds = list(np.atleast_1d(seeds))
    s = reference_signals(loop, params, seeds)
    g = loop.grid
    K, m = g.n_samples, g.m
    ts, hs = round(g.Ts * 1e9), round(g.h * 1e9)
    w = EpisodeWriter(out, 1, name, seeds, block, protocol, loop_json(loop), library="tests", chunk_size=chunk_size)
    T = {sig: topic(protocol, sig) for sig in ("sensor", "measurement", "command", "actuation", "output")}
    if protocol == "single":
        for k in range(K + 1):
            w.add("/clock", cdr.clock(k * ts))
            w.add(T["sensor"], cdr.sample(k * ts, k * ts, s["y"][k, 0]))
            if k == K:
                break
            o = int(s["origin"][k, 0])
            w.add(T["measurement"], cdr.sample(k * ts, o * ts if o >= 0 else -1, s["meas"][k, 0]))
            w.add(T["command"], cdr.sample(k * ts, k * ts, s["u"][k, 0]))
            w.add(T["actuation"], cdr.ticks(k * ts, g.h, s["ua"][k * m:(k + 1) * m, 0]))
            w.add(T["output"], cdr.ticks(k * ts, g.h, s["yt"][k * m:(k + 1) * m, 0]))
    else:
        for k0 in range(0, K, block):
            k1 = min(K, k0 + block)
            w.add("/clock", cdr.clock(k0 * ts))
            w.add(T["sensor"], cdr.block(k0 * ts, k0, g.Ts, s["y"][k0:k1]))
            w.add(T["measurement"], cdr.block(k0 * ts, k0, g.Ts, s["meas"][k0:k1], s["origin"][k0:k1]))
            w.add(T["command"], cdr.block(k0 * ts, k0, g.Ts, s["u"][k0:k1]))
            w.add(T["actuation"], cdr.block(k0 * ts, k0 * m, g.h, s["ua"][k0 * m:k1 * m]))
            w.add(T["output"], cdr.block(k0 * ts, k0 * m, g.h, s["yt"][k0 * m:k1 * m]))
        w.add("/clock", cdr.clock(K * ts))
        w.add(T["sensor"], cdr.block(K * ts, K, g.Ts, s["y"][K:]))
    w.add("/diagnostics", cdr.diagnostics(K * ts, s["counts"]))
    if not close:
        return w.abort()
    c = s["counts"]
    counts = {"count_fields": list(COUNT_FIELDS), "sc": c[:, 0].tolist(), "ca": c[:, 1].tolist()}
    return w.close(json.dumps(counts), {t: n for t, n in w.got.items() if n})


SHORT = TimeGrid(0.01, 0.001, 1.0)         # 100 instants of 10 ticks: quick, every rule exercised
PID = [2.598, 1.330, 0.049]


def _loops():
    p1 = LoopSpec.paper("P1").replace(grid=SHORT)
    applied = p1.replace(cost=p1.cost.__class__(isco_signal="applied"))
    gamma = p1.replace(network=NetworkSpec(ChannelSpec(dl.Gamma(2, 0.02, 0, 0.1), 0.2, True),
                                           ChannelSpec(dl.Uniform(0, 0.05), 0.05, False, "inclusive")),
                       disturbance=p1.disturbance.__class__(0.5, 0.3))
    trace = p1.replace(network=NetworkSpec.symmetric(ChannelSpec(dl.Trace([0.0, 0.012, np.nan, 0.031, 0.005]), 0.0)))
    tight = p1.replace(cost=p1.cost.__class__(divergence_bound=5.0))
    from ncs_engine import Saturation
    saturated = p1.replace(saturation=Saturation(1.5), cost=p1.cost.__class__(overshoot_max=0.1, settling_max=0.8))
    return {"p1": p1, "applied": applied, "gamma-disturbance": gamma, "trace-by-value": trace, "tight-bound": tight,
            "saturated-limits": saturated}


LOOPS = _loops()


@pytest.fixture(scope="module")
def single(tmp_path_factory) -> Path:
    return write_episode(tmp_path_factory.mktemp("single"), LOOPS["p1"], PID, 3)


@pytest.fixture(scope="module")
def lanes(tmp_path_factory) -> Path:
    return write_episode(tmp_path_factory.mktemp("lanes"), LOOPS["gamma-disturbance"], PID, [0, 1, 2], "lanes", 7)


# ---- scoring -----------------------------------------------------------------------------------

@pytest.mark.parametrize("loop, protocol, block, seeds, params", [
    ("p1", "single", 1, [3], PID),
    ("p1", "lanes", 1, [0, 1, 2], PID),
    ("p1", "lanes", 7, [4, 5, 6, 7], PID),
    ("applied", "lanes", 21, [0, 9], PID),
    ("gamma-disturbance", "lanes", 3, [1, 2, 3], [[1.0, 0.4, 0.05], [2.0, 1.0, 0.1], [0.5, 0.2, 0.0]]),
    ("trace-by-value", "single", 1, [8], PID),
    ("tight-bound", "lanes", 5, [0, 1], [PID, [40.0, 30.0, 0.0]]),
    ("saturated-limits", "lanes", 5, [0, 1, 2], [PID, [40.0, 30.0, 0.0], [0.3, 0.2, 0.0]]),
], ids=["single", "lanes-block1", "lanes-block7-last-short", "applied-isco-block21", "gamma-tso-off-disturbance",
        "trace-single", "one-lane-diverges", "umax-and-limits"])
def test_scored_J_equals_the_engines(tmp_path, loop, protocol, block, seeds, params):
    """J from the recording alone equals ncs_engine.simulate on the same seeds (relative 1e-9),
    with the same packet counts; a lane that diverges gets the engine's penalty."""
    from ncs_bringup.score import score
    lp = LOOPS[loop]
    path = write_episode(tmp_path, lp, params, seeds, protocol, block)
    sc = score(path)
    b = simulate(lp, params, seeds)
    assert np.all(np.abs(sc["J"] - b.J) <= 1e-9 * np.abs(b.J)), (sc["J"], b.J)
    assert np.array_equal(sc["counts"], b.counts)
    assert np.allclose(sc["metrics"][:, 1:7], b.metrics[:, 1:7], rtol=1e-9, equal_nan=True)
    assert np.array_equal(sc["metrics"][:, 7], b.metrics[:, 7])
    assert np.allclose(sc["metrics"][:, 8:], b.metrics[:, 8:], rtol=1e-9, equal_nan=True)  # overshoot, settling, peak |u|
    if loop == "tight-bound":
        assert sc["metrics"][1, 7] >= 0 and sc["J"][1] >= lp.penalty   # the second lane diverged, penalised
    if loop == "saturated-limits":  # every command within umax; a lane past a limit scores in (B, 2B]
        assert np.all(sc["metrics"][:, 10] <= 1.5)
        assert np.any(sc["J"] > lp.cost_bound) and np.all(sc["J"] <= 2 * lp.cost_bound)
    assert sc["episode"]["protocol"] == protocol and sc["episode"]["seeds"] == seeds


def test_stored_trace_is_its_values_never_a_file(tmp_path):
    """A loop whose delay law came from a trace file is stored with the trace's values; a stored
    description naming a file is refused by the writer and by the reader, and the file is never
    opened (watched with an audit hook)."""
    from ncs_bringup.recording import EpisodeWriter, RecordingError, loop_dict, loop_from_stored
    f = tmp_path / "trace.txt"
    f.write_text("0.01\n0.02\nnan\n")
    lp = LOOPS["p1"].replace(network=NetworkSpec.symmetric(ChannelSpec(dl.parse(f"trace:{f}"))))
    d = loop_dict(lp)
    assert d["network"]["sc"]["delay"] == {"kind": "trace", "values": [0.01, 0.02, None]}
    assert loop_from_stored(json.loads(json.dumps(d)), "x").network.sc.delay.values.tolist() == [0.01, 0.02, -1.0]
    opened = []
    sys.addaudithook(lambda ev, args: opened.append(args[0]) if ev == "open" and str(args[0]) == str(f) else None)
    named = lp.to_dict()                   # names the file
    assert named["network"]["sc"]["delay"] == {"kind": "trace", "path": str(f)}
    with pytest.raises(RecordingError, match="stored by value.*not opened"):
        loop_from_stored(named, "rec.mcap")
    with pytest.raises(NCSValueError, match="not opened"):
        EpisodeWriter(tmp_path, 1, "e", [0], 1, "single", json.dumps(named))
    assert opened == []


def _rewritten(src: Path, dst: Path, episode_meta) -> Path:
    """A copy of recording ``src`` whose ``ncs_episode`` metadata is ``episode_meta(old)``, written
    with the mcap library directly (the project's writer would refuse what the tests need)."""
    from mcap.writer import Writer

    from ncs_bringup.recording import META_EPISODE, read_recording
    from ncs_bringup.schemas import schema
    r = read_recording(src)
    with open(dst, "wb") as g:
        w = Writer(g, enable_crcs=True, enable_data_crcs=True)
        w.start(profile="ros2", library="tests")
        cid = {}
        for t, typ in r.channels.values():
            cid[t] = w.register_channel(t, "cdr", w.register_schema(typ, "ros2msg", schema(typ).encode()))
        for name, meta in r.metadata.items():
            w.add_metadata(name, episode_meta(dict(meta)) if name == META_EPISODE else meta)
        for lt, _n, t, data in sorted((lt, n, t, d) for t, m in r.messages.items() for lt, n, d in m):
            w.add_message(cid[t], lt, bytes(data), lt)
        w.finish()
    return dst


def test_recording_naming_a_trace_file_is_refused_and_the_file_never_opened(single, tmp_path):
    """Issue #15: a recording whose stored loop names a trace file made ``ncs replay --no-publish``
    open it and print a line of it. Now: refused in one line (exit 2), the file's content never
    shown, the file never opened (audit hook, in this process)."""
    from ncs_bringup.recording import RecordingError
    from ncs_bringup.score import score
    secret = tmp_path / "secret.txt"
    secret.write_text("TOP-SECRET-LINE\n")

    def name_the_file(meta):
        loop = json.loads(meta["loop"])
        loop["network"]["ca"]["delay"] = {"kind": "trace", "path": str(secret)}
        return dict(meta, loop=json.dumps(loop))
    f = _rewritten(single, tmp_path / "names_a_file.mcap", name_the_file)
    opened = []
    sys.addaudithook(lambda ev, args: opened.append(args[0]) if ev == "open" and str(args[0]) == str(secret)
                     else None)
    with pytest.raises(RecordingError, match=r"ca delay trace stored by value.*not opened"):
        score(f)
    assert opened == []
    r = subprocess.run([sys.executable, "-m", "ncs_cli", "replay", str(f), "--no-publish"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and "TOP-SECRET" not in r.stdout + r.stderr, (r.stdout, r.stderr)
    assert len(r.stderr.strip().splitlines()) == 1 and "not opened" in r.stderr, r.stderr


# ---- the file: typed records, CRCs, readers ------------------------------------------------------

def test_round_trip_of_the_typed_records(single):
    """What the writer stored reads back as written: channels and types, metadata, log and
    publish times equal to each message's stamp, sequence numbers 0, 1, ... per channel, counts,
    and the messages decode to their values."""
    from ncs_bringup.recording import RECORDED, decode_sample, read_recording, stamp_ns
    r = read_recording(single)
    assert r.profile == "ros2"
    assert {t: typ for t, typ in r.channels.values()} == RECORDED
    ep = r.episode()
    assert (ep["episode"], ep["name"], ep["seeds"], ep["block"], ep["protocol"]) == (1, "episode", [3], 1, "single")
    assert LoopSpec.from_dict(ep["loop"]).to_dict() == LOOPS["p1"].to_dict()
    counts, announced = r.close_counts()
    assert counts["count_fields"] == list(COUNT_FIELDS) and announced == {t: n for t, n in r.counts.items()}
    assert announced == {"/clock": 101, "/ncs/sensor": 101, "/ncs/measurement": 100, "/ncs/command": 100,
                         "/ncs/actuation": 100, "/ncs/output": 100, "/diagnostics": 1}
    for lt, _n, data in r.messages["/ncs/command"]:
        st, origin, _v = decode_sample(data)
        assert lt == st == origin and st % 10_000_000 == 0
    s = reference_signals(LOOPS["p1"], PID, [3])
    got = np.array([decode_sample(d)[2] for _lt, _n, d in r.messages["/ncs/sensor"]])
    assert np.array_equal(got, s["y"][:, 0])
    from mcap.reader import make_reader
    seq: dict[str, list] = {}
    with open(single, "rb") as f:
        for _s, ch, m in make_reader(f).iter_messages(log_time_order=False):
            seq.setdefault(ch.topic, []).append((m.sequence, m.log_time == m.publish_time == stamp_ns(m.data)))
    assert all([q for q, _ in v] == list(range(len(v))) and all(ok for _, ok in v) for v in seq.values())


@pytest.mark.parametrize("endian", ["little", "big"], ids=["little-endian", "big-endian"])
@pytest.mark.parametrize("frame", ["", "plant_frame"], ids=["no-frame", "frame-id"])
def test_decoders_read_what_rosbags_serializes(endian, frame):
    """The hand-written CDR decoders give what an independent serializer wrote, whatever the
    byte order or the frame_id's length (alignment)."""
    from ncs_bringup.recording import decode_lane_block, decode_sample, decode_ticks, stamp_ns
    c = Cdr(little_endian=endian == "little")
    rng = np.random.default_rng(1)
    assert decode_sample(c.sample(12_340_000_000, -1, -0.25, frame)) == (12_340_000_000, -1_000_000_000, -0.25)
    v = rng.normal(size=10)
    st, tick, vals = decode_ticks(c.ticks(5_000_000_123, 1e-3, v, frame))
    assert (st, tick) == (5_000_000_123, 1e-3) and np.array_equal(vals, v)
    assert decode_ticks(c.ticks(0, 1e-3, [], frame))[2].size == 0
    d, o = rng.normal(size=(3, 4)), rng.integers(-1, 99, size=(3, 4))
    b = decode_lane_block(c.block(70_000_000, 7, 0.01, d, o, frame))
    assert (b.stamp_ns, b.first, b.row_period) == (70_000_000, 7, 0.01)
    assert np.array_equal(b.data, d) and np.array_equal(b.origin, o)
    assert decode_lane_block(c.block(0, 0, 0.01, d, None, frame)).origin is None
    assert stamp_ns(c.clock(3_000_000_001)) == 3_000_000_001


def test_decoders_read_what_rclpy_serializes():
    """The decoders against rclpy's own serialization of the generated message classes."""
    from rclpy.serialization import serialize_message

    from ncs_bringup.recording import decode_lane_block, decode_sample, decode_ticks
    from ncs_interfaces.msg import LaneBlock, Sample, Ticks
    s = Sample()
    s.header.stamp.sec, s.header.stamp.nanosec, s.header.frame_id = 3, 20_000_000, "x"
    s.origin.sec, s.value = -1, 1.5
    assert decode_sample(serialize_message(s)) == (3_020_000_000, -1_000_000_000, 1.5)
    t = Ticks(tick=1e-3, values=[0.5, 1.0, -2.0])
    assert decode_ticks(serialize_message(t))[2].tolist() == [0.5, 1.0, -2.0]
    b = LaneBlock(first=4, row_period=0.01, rows=2, lanes=2, data=[1.0, 2.0, 3.0, 4.0], origin=[0, 1, 2, -1])
    got = decode_lane_block(serialize_message(b))
    assert got.data.tolist() == [[1, 2], [3, 4]] and got.origin.tolist() == [[0, 1], [2, -1]]


def test_mcap_ros2_support_and_rosbags_read_every_message(tmp_path):
    """Both independent readers decode every message of a recording of each protocol, with the
    values the recording was written from."""
    from mcap.reader import make_reader
    from mcap_ros2.decoder import DecoderFactory
    from rosbags.highlevel import AnyReader
    for protocol, path in (("single", write_episode(tmp_path / "s", LOOPS["p1"], PID, 3)),
                           ("lanes", write_episode(tmp_path / "l", LOOPS["p1"], PID, [3, 4], "lanes", 7))):
        mc: dict[str, int] = {}
        first_cmd = None
        with open(path, "rb") as f:
            for _s, ch, _m, msg in make_reader(f, decoder_factories=[DecoderFactory()]).iter_decoded_messages():
                mc[ch.topic] = mc.get(ch.topic, 0) + 1
                if ch.topic.endswith("/command") and first_cmd is None:
                    first_cmd = msg
        rb: dict[str, int] = {}
        with AnyReader([path]) as reader:
            for conn, _t, raw in reader.messages():
                m = reader.deserialize(raw, conn.msgtype)
                rb[conn.topic] = rb.get(conn.topic, 0) + 1
                if conn.topic.endswith("/output") and rb[conn.topic] == 1:
                    out0 = m
        assert mc == rb and sum(mc.values()) == (603 if protocol == "single" else 93)
        s = reference_signals(LOOPS["p1"], PID, [3] if protocol == "single" else [3, 4])
        if protocol == "single":
            assert first_cmd.value == s["u"][0, 0] and first_cmd.header.stamp.sec == 0
            assert np.array_equal(out0.values, s["yt"][:10, 0])
        else:
            assert list(first_cmd.data) == s["u"][:7].ravel().tolist() and first_cmd.lanes == 2
            assert np.array_equal(np.asarray(out0.data).reshape(70, 2), s["yt"][:70])


def _flip(data: bytes, bit: int) -> bytes:
    b = bytearray(data)
    b[bit // 8] ^= 1 << (bit % 8)
    return bytes(b)


def _fuzz(rec: Path, out: Path, n: int, seed: int) -> None:
    """``n`` single-bit flips of ``rec`` at seeded random positions, plus one in each region
    (header, first chunk, metadata, data end, summary, footer): each refused with one line naming
    the file, or scored exactly as the intact file; never another exception, never another J."""
    from ncs_bringup.recording import RecordingError
    from ncs_bringup.score import score
    out.mkdir(parents=True, exist_ok=True)
    data = rec.read_bytes()
    J = score(rec)["J"]
    rng = np.random.default_rng(seed)
    bits = [int(x) for x in rng.integers(0, 8 * len(data), n)]
    bits += [8 * 9 + 3, 8 * 200, 8 * data.index(b"ncs_episode") + 1, 8 * (len(data) - 60), 8 * (len(data) - 30),
             8 * (len(data) - 10) + 7]
    refused = 0
    for i, bit in enumerate(bits):
        f = out / f"flip{i}.mcap"
        f.write_bytes(_flip(data, bit))
        try:
            got = score(f)["J"]
        except RecordingError as exc:
            msg = str(exc)
            assert "\n" not in msg and str(f) in msg and msg.startswith("recording: expected"), msg
            refused += 1
        else:
            assert np.array_equal(got, J), (bit, got, J)
    # stronger than "refused or identical": every byte is under a CRC (data section, summary) or
    # checked (magic, footer), and CRC-32 detects every single-bit error
    assert refused == len(bits)


@pytest.mark.parametrize("which", ["single", "lanes"], ids=["single-lane", "lanes-blocks"])
def test_bit_flips_are_refused_or_scored_identically(which, request, tmp_path):
    """40 seeded flips and 6 placed ones (:func:`_fuzz`) in a recording of each protocol."""
    _fuzz(request.getfixturevalue(which), tmp_path, 40, seed=20261216 + len(which))


def test_damaged_recording_gives_one_line_and_exit_2_from_the_cli(single, tmp_path):
    """``ncs replay --no-publish`` on a damaged file: exit 2, one line on stderr, no traceback."""
    data = single.read_bytes()
    f = tmp_path / "damaged.mcap"
    f.write_bytes(_flip(data, 8 * 300 + 2))
    r = subprocess.run([sys.executable, "-m", "ncs_cli", "replay", str(f), "--no-publish"],
                       capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, (r.stdout, r.stderr)
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and str(f) in lines[0] and "CRC" in lines[0], r.stderr


@pytest.mark.parametrize("writer_kw, match", [
    ({}, "no data section CRC"),
    ({"enable_data_crcs": True, "enable_crcs": False}, "no summary CRC"),
], ids=["mcap-default-no-data-crc", "no-crcs"])
def test_recording_without_crcs_is_refused(single, tmp_path, writer_kw, match):
    """A file whose CRCs were not written cannot be validated: refused, not scored."""
    from mcap.writer import Writer

    from ncs_bringup.recording import RecordingError, read_recording
    from ncs_bringup.score import score
    r = read_recording(single)
    f = tmp_path / "nocrc.mcap"
    with open(f, "wb") as g:
        w = Writer(g, **writer_kw)
        w.start(profile="ros2", library="tests")
        sid = w.register_schema("x", "ros2msg", b"")
        cid = w.register_channel("/ncs/sensor", "cdr", sid)
        for lt, _n, d in r.messages["/ncs/sensor"]:
            w.add_message(cid, lt, d, lt)
        w.finish()
    with pytest.raises(RecordingError, match=match):
        score(f)


# ---- cut short, recovered ------------------------------------------------------------------------

def test_truncated_recording_is_refused_then_recovered(single, tmp_path):
    """Cut anywhere, a recording is refused (never scored); recover keeps what is intact; the
    rebuilt file is valid MCAP and, when every message and the close-out survived, scores as the
    original."""
    from ncs_bringup.recording import RecordingError, read_recording
    from ncs_bringup.replay import recover
    from ncs_bringup.score import score
    data = single.read_bytes()
    J = score(single)["J"]
    summary_start = int.from_bytes(data[-8 - 29 + 9:-8 - 29 + 17], "little")
    for cut in (len(data) // 3, len(data) // 2, summary_start - 3, summary_start + 5, len(data) - 1):
        f = tmp_path / f"cut{cut}.mcap.part"
        f.write_bytes(data[:cut])
        with pytest.raises(RecordingError) as e:
            score(f)
        assert str(f) in str(e.value) and "\n" not in str(e.value)
        out, n = recover(f)
        assert out.name == f"cut{cut}.recovered.mcap" and not Path(str(out) + ".tmp").exists()
        r = read_recording(out)                          # valid, with summary and CRCs
        assert sum(r.counts.values()) == n > 0
        if cut >= summary_start - 13:                    # all before the data end record (13 bytes) is there
            assert np.array_equal(score(out)["J"], J)
        else:
            with pytest.raises(RecordingError, match="cut short|instants|close-out"):
                score(out)


def test_recover_of_a_killed_recorders_part_file(tmp_path):
    """A ``.part`` left by an episode that never closed (finished as is): recover reads it all."""
    from ncs_bringup.replay import recover
    part = write_episode(tmp_path, LOOPS["p1"], PID, 3, close=False)
    assert part.name == "episode.mcap.part"
    out, n = recover(part)
    assert n == 603 and out.name == "episode.recovered.mcap"


@pytest.mark.parametrize("content, match", [
    (b"", "no MCAP magic"),
    (b"hello world, not a recording", "no MCAP magic"),
    (b"\x89MCAP0\r\n\x01\x10\x00\x00", "no 'ncs_episode' metadata"),
], ids=["empty", "not-mcap", "header-cut"])
def test_recover_refuses_what_it_cannot_rebuild(tmp_path, content, match):
    from ncs_bringup.recording import RecordingError
    from ncs_bringup.replay import recover
    f = tmp_path / "bad.mcap"
    f.write_bytes(content)
    with pytest.raises(RecordingError, match=match) as e:
        recover(f)
    assert str(f) in str(e.value) and "\n" not in str(e.value)
    assert list(tmp_path.iterdir()) == [f]               # nothing written


def test_recover_output_is_atomic(single, tmp_path, monkeypatch):
    """A failure while the rebuilt file is written leaves neither it nor its temporary file."""
    from mcap.writer import Writer

    from ncs_bringup.replay import recover
    f = tmp_path / "cut.mcap"
    f.write_bytes(single.read_bytes()[:-100])

    def boom(self):
        raise OSError(28, "No space left on device")
    monkeypatch.setattr(Writer, "finish", boom)
    with pytest.raises(OSError, match="No space"):
        recover(f)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.mcap"]


@pytest.mark.parametrize("kw, match", [
    ({"name": "../escape"}, "episode name"), ({"name": ".hidden"}, "episode name"),
    ({"protocol": "multi"}, "protocol"), ({"loop": "{not json"}, "loop_json"),
    ({"loop": json.dumps({"plant": "P1", "camera": 1})}, "valid loop description"),
], ids=["path-in-name", "dot-name", "bad-protocol", "loop-not-json", "loop-unknown-key"])
def test_episode_writer_refuses_bad_requests(tmp_path, kw, match):
    """What ``~/prepare`` passes on is checked before a file is opened."""
    from ncs_bringup.recording import EpisodeWriter, loop_json
    args = {"name": "e", "protocol": "single", "loop": loop_json(LOOPS["p1"])} | kw
    with pytest.raises(NCSValueError, match=match):
        EpisodeWriter(tmp_path, 1, args["name"], [0], 1, args["protocol"], args["loop"])
    assert list(tmp_path.iterdir()) == []


def test_incomplete_or_inconsistent_episode_is_refused(tmp_path):
    """A recording missing a period, or closed with counts that differ from what it holds, or
    whose stamps are off the sampling grid: refused with the reason."""
    from ncs_bringup.recording import EpisodeWriter, RecordingError, loop_json
    from ncs_bringup.score import score
    c = Cdr()
    lp = LOOPS["p1"]
    w = EpisodeWriter(tmp_path, 1, "a", [0], 1, "single", loop_json(lp))
    for k in range(101):
        w.add("/ncs/sensor", c.sample(k * 10_000_000, k * 10_000_000, 0.0))
    for k in range(100):
        if k != 50:
            w.add("/ncs/command", c.sample(k * 10_000_000, k * 10_000_000, 0.0))
        w.add("/ncs/output", c.ticks(k * 10_000_000 + (3000 if k == 7 else 0), 1e-3, np.zeros(10)))
    p = w.close("{}", {"/ncs/sensor": 101, "/ncs/command": 100})
    with pytest.raises(RecordingError, match=r"/ncs/command holds 99 of 100"):
        score(p)
    w = EpisodeWriter(tmp_path, 2, "b", [0], 1, "single", loop_json(lp))
    for k in range(101):
        w.add("/ncs/sensor", c.sample(k * 10_000_000, k * 10_000_000, 0.0))
    for k in range(100):
        if k != 50:
            w.add("/ncs/command", c.sample(k * 10_000_000, k * 10_000_000, 0.0))
    p = w.close("{}", dict(w.got))
    with pytest.raises(RecordingError, match=r"/ncs/command has 99 of 100 instants \(first missing: 50\)"):
        score(p)


# ---- the recorder node over DDS (private network namespace) -------------------------------------

def _netns_ok() -> bool:
    if shutil.which("unshare") is None or shutil.which("ip") is None:
        return False
    return subprocess.run(["unshare", "-n", "bash", "-c", "ip link set lo up"], capture_output=True).returncode == 0


@pytest.mark.ros
@pytest.mark.skipif(not _netns_ok(), reason="needs 'unshare -n' (root) for a private network namespace")
def test_recorder_node_records_what_it_is_sent_and_closes_on_request(single, tmp_path):
    """The recorder node alone (tests/recording_scenario.py, inside ``unshare -n``): ``~/prepare``
    opens the file (and refuses a loop naming a trace file), every message published to it is
    recorded, ``~/close`` with the announced counts gives a recording that scores as its source,
    and ``replay`` re-publishes it to a subscriber that hears every command; 30 bit flips of the
    node's file are each refused or scored identically (:func:`_fuzz`). A close announcing more
    than was sent is answered at once with ``pending`` (naming the topic that is short), and, asked
    again, with false once ``close_timeout`` has passed, leaving a ``.part``; the node exits 0 on
    SIGTERM."""
    from ncs_bringup.score import score
    cmd = f"ip link set lo up && exec {sys.executable} {REPO / 'tests' / 'recording_scenario.py'} {single} {tmp_path}"
    r = subprocess.run(["unshare", "-n", "bash", "-c", cmd], capture_output=True, text=True, timeout=240)
    lines = [ln for ln in r.stdout.splitlines() if ln.startswith("SCENARIO ")]
    assert r.returncode == 0 and lines, (r.stdout[-3000:], r.stderr[-3000:])
    res = json.loads(lines[-1][len("SCENARIO "):])
    report = json.dumps(res, indent=1)
    assert res["ready"], report
    assert res["refused_trace"][0] is False and "not opened" in res["refused_trace"][1], report
    assert res["close_not_open"] == [False, "recorder: no recording of episode 9 is open"], report
    assert res["prepared"][0], report
    ok, _msg, path = res["closed"]
    assert ok and Path(path).name == "ep1.mcap", report
    a, b = score(path), score(single)
    assert np.array_equal(a["J"], b["J"]) and np.array_equal(a["counts"], b["counts"]), report
    assert a["topics"] == b["topics"] and a["episode"]["name"] == "ep1", report
    _fuzz(Path(path), tmp_path / "fuzz", 30, seed=7)     # what the node wrote: validated as well
    assert res["replay"]["exit"] == 0 and "REPLAYED 603" in res["replay"]["out"], report
    assert res["replay"]["commands_heard"] == 100, report
    assert res["short_first"] == [False, True, "recorder: waiting for /ncs/sensor has 1 of 2"], report
    ok, msg, path, waited, pending = res["short"]
    assert not ok and not pending and "/ncs/sensor has 1 of 2" in msg and path == "" and 1.5 <= waited <= 15, report
    assert res["recorder_cpu_while_waiting"] < 0.5 * waited, report   # waits, does not spin
    assert res["files"] == ["ep1.mcap", "ep2.mcap.part"], report
    assert res["recorder_exit"] == 0, report


def test_chunk_crc_is_checked_even_when_the_data_section_crc_agrees(single, tmp_path):
    """A chunk whose contents do not match its own CRC is refused although the data section's CRC
    was recomputed over the damage (what a writer bug, not a flipped bit, would leave)."""
    import struct
    import zlib

    from ncs_bringup.recording import RecordingError
    from ncs_bringup.score import score
    data = bytearray(single.read_bytes())
    pos = 8
    while data[pos] != 0x06:                             # the first chunk record (after header, ...)
        pos += 9 + struct.unpack_from("<Q", data, pos + 1)[0]
    data[pos + 9 + 24] ^= 0x10                           # its uncompressed_crc field
    summary_start = struct.unpack_from("<Q", data, len(data) - 8 - 20)[0]
    data_end = summary_start - 13                        # DataEnd: opcode, length, crc
    assert data[data_end] == 0x0F
    struct.pack_into("<I", data, data_end + 9, zlib.crc32(bytes(data[:data_end])))
    f = tmp_path / "chunk.mcap"
    f.write_bytes(bytes(data))
    with pytest.raises(RecordingError, match=r"chunk CRC mismatch \(the chunk of messages from 0 ns\)"):
        score(f)
