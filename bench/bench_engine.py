"""Engine speed: P1 over the paper's network (T = 40 s, h = 1 ms), figures and ratios in one run.

    .venv/bin/python bench/bench_engine.py [--lanes 400] [--repeat 3]

Prints episodes/s on one thread (= per core) and on all threads of the C kernel's two paths
(:mod:`ncs_engine.kernel`), the lock-step path (AVX2, where it applies) and the general path,
measured side by side, with distinct seeds per lane and in a tuning generation's shape (10 seeds
shared by 20 candidates), J only and with all metrics; the network schedules alone as
:mod:`ncs_netem.channel` draws them in numpy (100 lanes x 2 paths, what the ROS relay draws per
episode); the reference loop (numpy over lanes, and one lane) and the ratios; and the one-off cost
in a fresh process: the C kernel's build with an empty build cache.
"""
from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time

import numpy as np

from ncs_engine import LoopSpec, kernel, simulate
from ncs_engine.reference import simulate_reference
from ncs_netem import path_arrays
from ncs_netem.channel import schedules

PID = [2.598099, 1.329863, 0.049072]
FOPID = [2.253134, 1.849129, 0.458813, 0.986248, 0.567254]


def rate(fn, n, repeat):
    best = np.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        best = min(best, time.perf_counter() - t0)
    return n / best


def fresh_process_time() -> float:
    """Seconds to import the engine, build the kernel into an empty cache and run one P1 batch in
    a new process (the one-off cost; scripts/setup.sh pays it once)."""
    code = ("import time; t0=time.perf_counter(); from ncs_engine import LoopSpec, simulate; "
            "simulate(LoopSpec.paper('P1'), [2.6, 1.3, 0.05], [0], full_metrics=False); "
            "print(time.perf_counter()-t0)")
    with tempfile.TemporaryDirectory() as d:
        env = dict(os.environ, NCS_KERNEL_CACHE=d)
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
    lib = kernel.library()
    paths = (("lock-step", True), ("general", False)) if lib.has_lockstep else (("general", False),)
    for _, use in paths:  # warm (library load)
        simulate(loop, PID, seeds[:16], full_metrics=False, use_lockstep=use)
    threads = kernel.threads()
    rng = np.random.default_rng(0)
    shapes = {}
    for name, x in (("PID", PID), ("FOPID", FOPID)):
        X = np.repeat(np.array(x)[None, :] * (1 + 0.05 * rng.standard_normal((20, len(x)))), 10, axis=0)
        shapes[name] = (x, X, np.tile(np.arange(10), 20))
    rows = []
    # the paths alternate within each row, so that both see the same state of the machine
    for name, (x, X, S) in shapes.items():
        for label, fn, n in (("J only", lambda u, x=x: simulate(loop, x, seeds, full_metrics=False, use_lockstep=u), L),
                             ("tuning shape", lambda u, X=X, S=S: simulate(loop, X, S, full_metrics=False, use_lockstep=u),
                              200),
                             ("all metrics", lambda u, x=x: simulate(loop, x, seeds, full_metrics=True, use_lockstep=u),
                              L)):
            r = {}
            for pname, use in paths:
                kernel.set_threads(1)
                r1 = rate(lambda: fn(use), n, a.repeat)
                kernel.set_threads(threads)
                rn = rate(lambda: fn(use), n, a.repeat)
                r[pname] = (r1, rn)
            rows.append((name, label, r))
    kernel.set_threads(None)
    sc, ca = path_arrays(loop.network)
    g = loop.grid
    schedules(sc, np.arange(100), g.n_samples, g.m, g.h, g.n_ticks)  # warm (the jump matrices)
    t_sched = 1.0 / rate(lambda: [schedules(p, np.arange(100), g.n_samples, g.m, g.h, g.n_ticks) for p in (sc, ca)],
                         1, a.repeat)
    nref = 200
    r_ref_vec = rate(lambda: simulate_reference(loop, PID, np.arange(nref)), nref, 1)
    r_ref_one = rate(lambda: simulate_reference(loop, PID, [0]), 1, 1)
    t_build = fresh_process_time()
    print(f"P1 over the paper's network, T = {g.T} s, h = {g.h * 1e3:g} ms ({g.n_ticks} plant ticks), "
          f"batches of {L} lanes (tuning shape: 200), {threads} threads")
    if not lib.has_lockstep:
        print("lock-step path: not in this build (no AVX2 here); the general path runs everything")
    print(f"{'controller':10s} {'batch':13s} " + " ".join(f"{k + ' 1 thread':>18s} {'all':>8s}" for k, _ in paths)
          + ("   lock-step / general (1 thread)" if lib.has_lockstep else ""))
    for name, label, r in rows:
        line = f"{name:10s} {label:13s} " + " ".join(f"{r[k][0]:18.0f} {r[k][1]:8.0f}" for k, _ in paths)
        if lib.has_lockstep:
            line += f"   {r['lock-step'][0] / r['general'][0]:.2f}x"
        print(line + ("   (all metrics: general path for both)" if label == "all metrics" and lib.has_lockstep else ""))
    print(f"network schedules in numpy (ncs_netem.channel.schedules), 100 lanes x 2 paths x {g.n_samples} packets: "
          f"{t_sched * 1e3:.0f} ms")
    print(f"reference loop, numpy over {nref} lanes: {r_ref_vec:.2f} ep/s; one lane: {r_ref_one:.3f} ep/s")
    best_name = paths[0][0]
    best = rows[0][2][best_name][0]
    print(f"ratio {best_name} (1 thread, PID, J only) / reference(numpy, {nref} lanes): {best / r_ref_vec:.0f}x")
    print(f"ratio {best_name} (1 thread, PID, J only) / reference(one lane): {best / r_ref_one:.0f}x")
    print(f"one-off, fresh process with an empty build cache: C kernel build + first call {t_build:.1f} s "
          f"(scripts/setup.sh builds it; later processes load it)")


if __name__ == "__main__":
    main()
