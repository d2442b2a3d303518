"""The distributed testbed's speed, beside the in-process engine on the same lanes, in one run.

    .venv/bin/python bench/bench_ros.py [--lanes 100] [--horizon 40]

Runs inside a private network namespace it creates (``unshare -n``; DDS cannot leave it). Prints
the wall time of one DE generation's episode (20 candidates x 5 repeats = 100 lanes, P1 over the
paper's network, T = 40 s, Ts = 0.01 s) through the DDS testbed with MCAP recording and scoring,
with one sampling period per message and with as many as the plant's dead time allows (the
tuner's default), the in-process engine's time on the same lanes and the ratios, and the
real-time factor of a single-lane episode.
"""
from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time


def inner(lanes: int, horizon: float) -> dict:
    import numpy as np

    from ncs_bringup.driver import episode_block
    from ncs_bringup.launch import Session
    from ncs_bringup.params import node_params, write_params
    from ncs_bringup.score import score
    from ncs_core import TimeGrid
    from ncs_engine import LoopSpec, simulate
    import tempfile
    from pathlib import Path
    loop = LoopSpec.paper("P1").replace(grid=TimeGrid(0.01, 0.001, horizon))
    rng = np.random.default_rng(0)
    P = np.column_stack([2.4 + 0.4 * rng.random(lanes), 1.2 + 0.3 * rng.random(lanes), 0.05 * rng.random(lanes),
                         0.9 + 0.1 * rng.random(lanes), 0.6 + 0.4 * rng.random(lanes)])
    seeds = np.arange(lanes)
    out = Path(tempfile.mkdtemp(prefix="ncs-bench-ros-"))
    pf = write_params(out / "params.yaml", node_params(loop, P, str(out / "rec")))
    res = {}
    with Session(pf, log_dir=out / "logs") as s:
        for block in (1, "auto"):
            for label, n in (("generation", lanes), ("single", 1)):
                t0 = time.perf_counter()
                s.driver.set_controller(P[:n])
                rec = s.driver.run_episode(seeds[:n], loop.to_dict(), P[:n], name=f"{label}_b{block}", block=block)
                sc = score(rec["path"])
                res[f"{label}_{block}"] = {"wall_s": time.perf_counter() - t0, "episode_s": rec["wall_s"],
                                           "J": sc["J"].tolist(), "counts": sc["counts"].tolist()}
    res["auto_block"] = episode_block(loop.to_dict(), "auto")[0]
    simulate(loop, P[:2], seeds[:2])
    t0 = time.perf_counter()
    b = simulate(loop, P, seeds)
    res["engine_s"] = time.perf_counter() - t0
    for block in (1, "auto"):
        g = res[f"generation_{block}"]
        g["max_rel_diff"] = float(np.max(np.abs(np.array(g["J"]) - b.J) / np.abs(b.J)))
        g["counts_equal"] = bool(np.array_equal(np.array(g.pop("counts")), b.counts))
        res[f"single_{block}"].pop("counts")
    return res


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lanes", type=int, default=100)
    ap.add_argument("--horizon", type=float, default=40.0)
    ap.add_argument("--inner", action="store_true", help=argparse.SUPPRESS)
    a = ap.parse_args()
    if a.inner:
        print("BENCH " + json.dumps(inner(a.lanes, a.horizon)))
        return
    cmd = f"ip link set lo up && exec {sys.executable} {__file__} --inner --lanes {a.lanes} --horizon {a.horizon}"
    r = subprocess.run(["unshare", "-n", "bash", "-c", cmd], capture_output=True, text=True)
    line = [ln for ln in r.stdout.splitlines() if ln.startswith("BENCH ")]
    if not line:
        sys.exit(f"benchmark failed:\n{r.stdout[-2000:]}\n{r.stderr[-2000:]}")
    res = json.loads(line[0][6:])
    B = res["auto_block"]
    print(f"one generation over DDS ({a.lanes} lanes, P1 over the paper's network, T = {a.horizon:g} s, "
          f"recorded and scored from MCAP); in-process engine on the same lanes: {res['engine_s']:.3f} s")
    print(f"{'periods per message':20s} {'wall s':>8s} {'episode s':>10s} {'DDS/engine':>11s} "
          f"{'max rel. J diff':>16s} {'counts':>7s} {'1-lane x real time':>19s}")
    for block, label in ((1, "1"), ("auto", f"{B} (auto)")):
        g, s1 = res[f"generation_{block}"], res[f"single_{block}"]
        print(f"{label:20s} {g['wall_s']:8.2f} {g['episode_s']:10.2f} {g['wall_s'] / res['engine_s']:10.0f}x "
              f"{g['max_rel_diff']:16.1e} {'same' if g['counts_equal'] else 'DIFFER':>7s} "
              f"{a.horizon / s1['episode_s']:18.1f}x")
    w1, wb = res["generation_1"]["wall_s"], res["generation_auto"]["wall_s"]
    print(f"ratio one period per message / {B} per message: {w1 / wb:.1f}x")


if __name__ == "__main__":
    main()
