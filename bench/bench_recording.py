"""Reading and scoring a recording: validation (CRCs), decoding, scoring, beside the alternatives.

Writes two recordings of P1 over the paper's network (T = 40 s, 4000 periods) with the
recorder's writer from the reference loop's signals (``tests/test_recording.py``): one lane in the
single-lane protocol, and 100 lanes in blocks of 21 periods; then times, for each, the validated
read (:func:`ncs_bringup.recording.read_recording`), the same read without validation (the mcap
library's reader), the whole :func:`ncs_bringup.score.score`, and the decoding of every
``Sample``/``Ticks`` message by hand (the project's decoders) against rosbags' and rclpy's
``deserialize_message``. Times are the least CPU time of
the process over ``--repeat`` runs.

With ``--flips N``: N single-bit flips at seeded random positions of a 1 s recording of each
protocol, and what became of them (refused, by damage; scored identically; anything else).

    .venv/bin/python bench/bench_recording.py [--repeat 3] [--flips 2000]
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "tests"))


def best(fn, repeat: int) -> float:
    """Least CPU time of this process over ``repeat`` calls (the machine is shared: CPU time is
    what a busy neighbour disturbs least)."""
    times = []
    for _ in range(repeat):
        t0 = time.process_time()
        fn()
        times.append(time.process_time() - t0)
    return min(times)


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--repeat", type=int, default=3)
    ap.add_argument("--flips", type=int, default=0, help="bit-flip fuzz: flips per recording (0: none)")
    a = ap.parse_args()
    if a.flips:
        return fuzz(a.flips)
    tmp = Path(tempfile.mkdtemp(prefix="bench_recording."))
    import test_recording as T
    from mcap.reader import make_reader

    from ncs_bringup.recording import decode_sample, decode_ticks, read_recording
    from ncs_bringup.score import score
    from ncs_engine import LoopSpec, simulate
    loop = LoopSpec.paper("P1")
    try:
        for label, kw in (("1 lane, single-lane protocol", dict(seeds=[0], protocol="single", block=1)),
                          ("100 lanes, blocks of 21", dict(seeds=list(range(100)), protocol="lanes", block=21))):
            t0 = time.perf_counter()
            path = T.write_episode(tmp / label.split(",")[0].replace(" ", ""), loop, T.PID, chunk_size=128 * 1024, **kw)
            t_write = time.perf_counter() - t0
            n = sum(read_recording(path).counts.values())
            size = path.stat().st_size
            t_valid = best(lambda: read_recording(path), a.repeat)

            def plain():
                with open(path, "rb") as f:
                    for _ in make_reader(f).iter_messages(log_time_order=False):
                        pass
            t_plain = best(plain, a.repeat)
            t_score = best(lambda: score(path), a.repeat)
            sc = score(path)
            b = simulate(loop, T.PID, kw["seeds"])
            rel = float(np.max(np.abs(sc["J"] - b.J) / np.abs(b.J)))
            print(f"{label}: {n} messages, {size / 1e6:.2f} MB (written in {t_write:.1f} s, reference loop "
                  f"included)")
            print(f"  validated read {t_valid * 1e3:.0f} ms, unvalidated mcap read {t_plain * 1e3:.0f} ms, "
                  f"score {t_score * 1e3:.0f} ms; J vs engine max rel. diff {rel:.1e}")
            if kw["protocol"] == "single":
                r = read_recording(path)
                samples = [bytes(d) for _lt, _n, d in r.messages["/ncs/sensor"] + r.messages["/ncs/command"]]
                ticks = [bytes(d) for _lt, _n, d in r.messages["/ncs/output"]]
                hand = best(lambda: ([decode_sample(d) for d in samples], [decode_ticks(d) for d in ticks]),
                            a.repeat)
                c = T.Cdr()
                rb = best(lambda: ([c.ts.deserialize_cdr(d, "ncs_interfaces/msg/Sample") for d in samples],
                                   [c.ts.deserialize_cdr(d, "ncs_interfaces/msg/Ticks") for d in ticks]), a.repeat)
                line = (f"  decode {len(samples)} Sample + {len(ticks)} Ticks: by hand {hand * 1e3:.1f} ms "
                        f"({hand / (len(samples) + len(ticks)) * 1e6:.2f} us each), rosbags {rb * 1e3:.1f} ms")
                from rclpy.serialization import deserialize_message

                from ncs_interfaces.msg import Sample, Ticks
                rc = best(lambda: ([deserialize_message(d, Sample) for d in samples],
                                   [deserialize_message(d, Ticks) for d in ticks]), a.repeat)
                line += f", rclpy deserialize_message {rc * 1e3:.1f} ms"
                print(line)
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


def fuzz(n: int) -> int:
    import collections
    import re

    import test_recording as T

    from ncs_bringup.recording import RecordingError
    from ncs_bringup.score import score
    tmp = Path(tempfile.mkdtemp(prefix="bench_recording."))
    try:
        for which, seed in (("single", 7), ("lanes", 8)):
            p = (T.write_episode(tmp / which, T.LOOPS["p1"], T.PID, 3) if which == "single" else
                 T.write_episode(tmp / which, T.LOOPS["gamma-disturbance"], T.PID, [0, 1, 2], "lanes", 7))
            data, J = p.read_bytes(), score(p)["J"]
            kinds: collections.Counter = collections.Counter()
            for bit in np.random.default_rng(seed).integers(0, 8 * len(data), n):
                f = tmp / "flipped.mcap"
                f.write_bytes(T._flip(data, int(bit)))
                try:
                    kinds["scored identically" if np.array_equal(score(f)["J"], J) else "scored DIFFERENTLY"] += 1
                except RecordingError as exc:
                    kinds["refused: " + re.sub(r"\(.*|: stored.*|near byte \d+", "", exc.damage).strip()] += 1
                except Exception as exc:  # noqa: BLE001  (what the fuzz is there to find)
                    kinds[f"OTHER {type(exc).__name__}"] += 1
            print(f"{which}: {len(data)} bytes, {n} single-bit flips (seed {seed})")
            for k, v in kinds.most_common():
                print(f"  {v:5d} ({100 * v / n:4.1f} %)  {k}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
