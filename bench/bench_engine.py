"""Engine speed: P1 over the paper's network (T = 40 s, h = 1 ms), figures and ratios in one run.

    .venv/bin/python bench/bench_engine.py [--lanes 400] [--repeat 3]

Prints episodes/s on one thread (= per core) and on all threads, for the lock-step C kernel
(:mod:`ncs_engine.lockstep`, where it applies) and the numba kernel measured side by side, with
distinct seeds per lane and in a tuning generation's shape (10 seeds shared by 20 candidates);
the network schedule alone (the numba schedule functions); the reference loop (numpy over lanes,
and one lane) and the ratios; and the one-off costs in a fresh process: the numba kernel's JIT
compilation with an empty numba cache, and the C kernel's build with an empty build cache.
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

from ncs_engine import LoopSpec, lockstep, simulate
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


def fresh_process_time(env_extra: dict, lockstep: bool) -> float:
    """Seconds to import the engine and run one P1 episode batch in a new process (one-off costs)."""
    code = ("import time; t0=time.perf_counter(); from ncs_engine import LoopSpec, simulate; "
            f"simulate(LoopSpec.paper('P1'), [2.6, 1.3, 0.05], [0], full_metrics=False, use_lockstep={lockstep}); "
            "print(time.perf_counter()-t0)")
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, **{k: v.format(tmp=d) for k, v in env_extra.items()})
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
    has_c = lockstep.library() is not None
    kernels = (("lock-step C", True), ("numba", False)) if has_c else (("numba", False),)
    for _, use in kernels:  # warm both (build and cache load)
        simulate(loop, PID, seeds[:16], full_metrics=False, use_lockstep=use)
    threads = numba.get_num_threads()
    rng = np.random.default_rng(0)
    shapes = {}
    for name, x in (("PID", PID), ("FOPID", FOPID)):
        X = np.repeat(np.array(x)[None, :] * (1 + 0.05 * rng.standard_normal((20, len(x)))), 10, axis=0)
        shapes[name] = (x, X, np.tile(np.arange(10), 20))
    rows = []
    # kernels alternate within each row, so that both see the same state of the machine
    for name, (x, X, S) in shapes.items():
        for label, fn, n in (("J only", lambda u, x=x: simulate(loop, x, seeds, full_metrics=False, use_lockstep=u), L),
                             ("tuning shape", lambda u, X=X, S=S: simulate(loop, X, S, full_metrics=False, use_lockstep=u),
                              200),
                             ("all metrics", lambda u, x=x: simulate(loop, x, seeds, full_metrics=True, use_lockstep=u),
                              L)):
            r = {}
            for kname, use in kernels:
                numba.set_num_threads(1)
                r1 = rate(lambda: fn(use), n, a.repeat)
                numba.set_num_threads(threads)
                rn = rate(lambda: fn(use), n, a.repeat)
                r[kname] = (r1, rn)
            rows.append((name, label, r))
    sc, _ = path_arrays(loop.network)
    g = loop.grid
    _schedules(2, g.n_samples, g.m, g.h, sc.drop_threshold, sc.qtable, sc.trace)
    numba.set_num_threads(1)
    r_sched = rate(lambda: _schedules(L, g.n_samples, g.m, g.h, sc.drop_threshold, sc.qtable, sc.trace), L, a.repeat)
    numba.set_num_threads(threads)
    nref = 200
    r_ref_vec = rate(lambda: simulate_reference(loop, PID, np.arange(nref)), nref, 1)
    r_ref_one = rate(lambda: simulate_reference(loop, PID, [0]), 1, 1)
    t_numba = fresh_process_time({"NUMBA_CACHE_DIR": "{tmp}"}, False)
    t_c = fresh_process_time({"NCS_LOCKSTEP_CACHE": "{tmp}"}, True) if has_c else float("nan")
    print(f"P1 over the paper's network, T = {g.T} s, h = {g.h * 1e3:g} ms ({g.n_ticks} plant ticks), "
          f"batches of {L} lanes (tuning shape: 200), {threads} threads available")
    if not has_c:
        print("lock-step C kernel: not available here (no C compiler, no AVX2, or NCS_LOCKSTEP=0)")
    print(f"{'controller':10s} {'batch':13s} " + " ".join(f"{k + ' 1 thread':>20s} {'all':>8s}" for k, _ in kernels)
          + ("   C / numba (1 thread)" if has_c else ""))
    for name, label, r in rows:
        line = f"{name:10s} {label:13s} " + " ".join(f"{r[k][0]:20.0f} {r[k][1]:8.0f}" for k, _ in kernels)
        if has_c:
            line += f"   {r['lock-step C'][0] / r['numba'][0]:.2f}x"
        print(line)
    pid1 = rows[0][2]["numba"][0]
    print(f"numba network schedule alone (2 paths, draws + TSO events): {r_sched:.0f} ep/s on 1 thread "
          f"= {1e6 / r_sched:.1f} us of the numba kernel's {1e6 / pid1:.1f} us per episode")
    print(f"reference loop, numpy over {nref} lanes: {r_ref_vec:.2f} ep/s; one lane: {r_ref_one:.3f} ep/s")
    best = rows[0][2][kernels[0][0]][0]
    print(f"ratio {kernels[0][0]} (1 thread, PID, J only) / reference(numpy, {nref} lanes): {best / r_ref_vec:.0f}x")
    print(f"ratio {kernels[0][0]} (1 thread, PID, J only) / reference(one lane): {best / r_ref_one:.0f}x")
    print(f"one-off, fresh process: numba kernel JIT compilation + first call {t_numba:.1f} s; "
          f"C kernel build + first call {t_c:.1f} s")


if __name__ == "__main__":
    main()
