"""Engine speed: P1 over the paper's network (T = 40 s, h = 1 ms), figures and ratios in one run.

    .venv/bin/python bench/bench_engine.py [--lanes 400] [--repeat 3]

Prints episodes/s of the compiled kernel (1 thread = per core, and all threads; distinct seeds per
lane, and a tuning generation's shape where 10 seeds are shared by 20 candidates), of the network
schedule alone (the random draws and receiver events), of the reference loop (numpy over lanes,
and one lane), the ratios between them, and the JIT compile time measured in a fresh process with
an empty numba cache.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numba
import numpy as np

from ncs_engine import LoopSpec, simulate
from ncs_engine.reference import simulate_reference
from ncs_netem import path_arrays
from ncs_netem.channel import packet_arrivals, receiver_events

PID = [2.598099, 1.329863, 0.049072]
FOPID = [2.253134, 1.849129, 0.458813, 0.986248, 0.567254]


def rate(fn, n, repeat):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n / best


@numba.njit(cache=False)  # not cached: numba's cache would not see a change in ncs_netem
def _schedules(n, K, m, h, thr, q, tr):
    keys = np.empty(K, np.int64)
    order = np.empty(K, np.int64)
    et = np.empty(K + 1, np.int64)
    eq = np.empty(K + 1, np.int64)
    cnt = np.zeros(5, np.int64)
    acc = 0
    for s in range(n):
        for stream in (1, 2):
            packet_arrivals(s, stream, K, m, h, thr, q, tr, keys)
            acc += receiver_events(keys, K, K * m, True, True, et, eq, cnt, order)
    return acc


def compile_time() -> float:
    code = ("import time; t0=time.perf_counter(); from ncs_engine import LoopSpec, simulate; "
            "simulate(LoopSpec.paper('P1'), [2.6, 1.3, 0.05], [0], full_metrics=False); "
            "print(time.perf_counter()-t0)")
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, NUMBA_CACHE_DIR=d)
        out = subprocess.run([sys.executable, "-c", code], env=env, capture_output=True, text=True, check=True)
    return float(out.stdout.strip().splitlines()[-1])


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--lanes", type=int, default=400)
    ap.add_argument("--repeat", type=int, default=3)
    a = ap.parse_args()
    loop = LoopSpec.paper("P1")
    L = a.lanes
    seeds = np.arange(L)
    simulate(loop, PID, seeds[:16], full_metrics=False)  # warm (cache load)
    threads = numba.get_num_threads()
    rows = []
    for name, x in (("PID", PID), ("FOPID", FOPID)):
        for full in (False, True):
            numba.set_num_threads(1)
            r1 = rate(lambda: simulate(loop, x, seeds, full_metrics=full), L, a.repeat)
            numba.set_num_threads(threads)
            rn = rate(lambda: simulate(loop, x, seeds, full_metrics=full), L, a.repeat)
            rows.append((name, full, r1, rn))
    # a tuning generation's shape: 20 candidates x 10 repeats on common random numbers (lanes of
    # one seed share its drawn schedule)
    rng = np.random.default_rng(0)
    tune_rows = []
    for name, x in (("PID", PID), ("FOPID", FOPID)):
        X = np.repeat(np.array(x)[None, :] * (1 + 0.05 * rng.standard_normal((20, len(x)))), 10, axis=0)
        S = np.tile(np.arange(10), 20)
        numba.set_num_threads(1)
        r1 = rate(lambda: simulate(loop, X, S, full_metrics=False), 200, a.repeat)
        numba.set_num_threads(threads)
        tune_rows.append((name, r1))
    sc, _ = path_arrays(loop.network)
    g = loop.grid
    _schedules(2, g.n_samples, g.m, g.h, sc.drop_threshold, sc.qtable, sc.trace)
    numba.set_num_threads(1)
    r_sched = rate(lambda: _schedules(L, g.n_samples, g.m, g.h, sc.drop_threshold, sc.qtable, sc.trace), L, a.repeat)
    numba.set_num_threads(threads)
    nref = 200
    r_ref_vec = rate(lambda: simulate_reference(loop, PID, np.arange(nref)), nref, 1)
    r_ref_one = rate(lambda: simulate_reference(loop, PID, [0]), 1, 1)
    ct = compile_time()
    print(f"P1 over the paper's network, T = {g.T} s, h = {g.h * 1e3:g} ms ({g.n_ticks} plant ticks), "
          f"batches of {L} lanes, {threads} threads available")
    print(f"{'controller':10s} {'metrics':8s} {'1 thread ep/s':>14s} {'all threads':>12s}")
    for name, full, r1, rn in rows:
        print(f"{name:10s} {'all' if full else 'J only':8s} {r1:14.0f} {rn:12.0f}")
    for name, r1 in tune_rows:
        print(f"{name:10s} tuning generation (20 candidates x 10 shared seeds), J only: {r1:.0f} ep/s on 1 thread")
    pid1 = rows[0][2]
    print(f"network schedule alone (2 paths, draws + TSO events): {r_sched:.0f} ep/s on 1 thread "
          f"= {1e6 / r_sched:.1f} us of the {1e6 / pid1:.1f} us per episode")
    print(f"reference loop, numpy over {nref} lanes: {r_ref_vec:.2f} ep/s; one lane: {r_ref_one:.3f} ep/s")
    print(f"ratio kernel(1 thread, PID, J only) / reference(numpy, {nref} lanes): {pid1 / r_ref_vec:.0f}x")
    print(f"ratio kernel(1 thread, PID, J only) / reference(one lane): {pid1 / r_ref_one:.0f}x")
    print(f"JIT compile + first call in a fresh process (empty cache): {ct:.1f} s")


if __name__ == "__main__":
    main()
