"""The lock-step C kernel against the numba kernel: the same numbers, bit for bit, wherever it runs.

Tolerance: none; metrics and packet counts are compared with ``np.array_equal``. The cases are
the engine's test loops (tests/test_engine.py) on the full 40 s horizon, with distinct seeds and in
a tuning generation's shape (candidates sharing seeds), plus wider networks.
"""
from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest

from ncs_core import TimeGrid
from ncs_engine import LoopSpec, lockstep, simulate
from ncs_engine import engine as eng
from ncs_netem import ChannelSpec, Constant, Gamma, NetworkSpec, Trace, Uniform
from ncs_plant import TransferFunction

from test_engine import CASES, FOPID_P1, PID_P1

pytestmark = pytest.mark.skipif(lockstep.library() is None, reason="no C compiler or no AVX2 here")

MORE = {
    "P1-wide-delay-heavy-loss": (LoopSpec.paper("P1").replace(
        network=NetworkSpec.symmetric(ChannelSpec(Uniform(0.0, 0.35), 0.3))), PID_P1),
    "P1-ideal-network": (LoopSpec.paper("P1").replace(
        network=NetworkSpec.symmetric(ChannelSpec(Constant(0.0), 0.0))), FOPID_P1),
    "P1-gamma-delays": (LoopSpec.paper("P1").replace(
        network=NetworkSpec.symmetric(ChannelSpec(Gamma(2.0, 0.02, 0.0, 0.1), 0.05))), FOPID_P1),
    "P2-pid-diverging": (LoopSpec.paper("P2"), [0.4, 0.1, 1.0]),
    "P1-sensor-path-loses-everything": (LoopSpec.paper("P1").replace(network=NetworkSpec(
        ChannelSpec(Uniform(0.0, 0.1), 1.0), ChannelSpec(Uniform(0.0, 0.05), 0.0))), PID_P1),
    "P1-other-grid": (LoopSpec.paper("P1").replace(grid=TimeGrid(0.02, 0.0005, 12.0)), PID_P1),
    # delay laws whose lower bound is not zero: the vector draws add it (the paper's start at zero)
    "P1-delays-from-a-floor": (LoopSpec.paper("P1").replace(
        network=NetworkSpec.symmetric(ChannelSpec(Uniform(0.02, 0.13), 0.1))), PID_P1),
    "P1-floor-on-one-path-constant-on-the-other": (LoopSpec.paper("P1").replace(network=NetworkSpec(
        ChannelSpec(Uniform(0.0, 0.1), 0.1), ChannelSpec(Constant(0.037), 0.2))), FOPID_P1),
    # a period of 1000 ticks over 4400 s: past 2**32 / m, the schedule divides by m in floating point
    "stable-plant-long-horizon-coarse-period": (LoopSpec.paper("P1").replace(
        plant=TransferFunction([1.0], [1.0, 1.0], 0.2), grid=TimeGrid(1.0, 0.001, 4400.0),
        network=NetworkSpec.symmetric(ChannelSpec(Uniform(0.0, 2.5), 0.1))), [0.3, 0.2, 0.0]),
    "biproper-plant": (LoopSpec.paper("P1").replace(plant=TransferFunction([0.5, 1.0], [1.0, 1.0], 0.2)),
                       [0.5, 0.5, 0.0]),  # D != 0
    "biproper-two-states": (LoopSpec.paper("P1").replace(
        plant=TransferFunction([0.3, 0.5, 1.0], [1.0, 3.0, 2.0], 0.1)), [0.8, 0.6, 0.05]),
}
ALL = {**CASES, **MORE}
SEEDS = np.array([0, 1, 2, 3, 5, 8, 13, 2**40 + 3, *range(100, 113)])  # 21: a short last group of four


def run(loop, x, seeds, use):
    return simulate(loop, x, seeds, full_metrics=False, use_lockstep=use)


def takes_lockstep(loop, x) -> bool:
    taken = []
    real = lockstep.run
    lockstep.run = lambda *a, **k: (taken.append(1), real(*a, **k))[1]
    try:
        simulate(loop, x, 0, full_metrics=False)
    finally:
        lockstep.run = real
    return bool(taken)


@pytest.mark.parametrize("name", list(ALL))
def test_same_numbers_as_the_numba_kernel(name):
    loop, x = ALL[name]
    x = np.asarray(x, float)
    scaled = np.repeat(x[None, :] * np.minimum(1 + 0.03 * np.arange(5)[:, None], 2.0 / np.maximum(x, 1e-9)),
                       4, axis=0)  # 5 candidates x 4 shared seeds
    for xx, ss in ((x, SEEDS), (scaled, np.tile(np.arange(4), 5))):
        a, b = run(loop, xx, ss, False), run(loop, xx, ss, True)
        assert np.array_equal(a.metrics, b.metrics, equal_nan=True)
        assert np.array_equal(a.counts, b.counts)


TAKEN = ["P1-pid-paper-net", "P1-fopid-paper-net", "P2-fopid-paper-net", "P1-inclusive-gamma",
         "P1-fractional-delay-isco-applied", "P1-diverging", "P1-dense-controller-lam2", *MORE]


@pytest.mark.parametrize("name", list(ALL))
def test_which_loops_it_takes(name):
    """The comparison above means something only where the lock-step kernel ran: it takes the
    paper's loops (lambda = 2 included: a bidiagonal controller), and leaves the no-TSO,
    dense-plant and disturbance ones."""
    loop, x = ALL[name]
    assert takes_lockstep(loop, x) == (name in TAKEN)


MIXED = np.array([[2.25, 1.85, 0.46, 0.986, 0.567],  # diagonal (11 states)
                  [2.25, 1.85, 0.46, 1.04, 0.567],   # lambda > 1: an integrator chain (bidiagonal)
                  [2.5, 1.3, 0.05, 1.0, 1.0],        # PID among FOPIDs: bidiagonal, padded
                  [2.0, 1.5, 0.3, 1.5, 0.5], [2.2, 1.7, 0.4, 0.9, 1.1], [1.5, 1.2, 0.3, 2.0, 0.3]])


@pytest.mark.parametrize("shared", [True, False], ids=["shared-seeds", "distinct-seeds"])
def test_controllers_of_every_kind_in_one_batch(shared):
    """Diagonal and bidiagonal controllers in one batch: each kind runs in its own groups, with the
    numba kernel's order of operations for that kind."""
    x = np.repeat(MIXED, 7, axis=0)
    seeds = np.tile(np.arange(7), 6) if shared else np.arange(len(x))
    loop = LoopSpec.paper("P1")
    assert takes_lockstep(loop, x)
    a, b = run(loop, x, seeds, False), run(loop, x, seeds, True)
    assert np.array_equal(a.metrics, b.metrics, equal_nan=True) and np.array_equal(a.counts, b.counts)
    kinds = lockstep.controller_rows(*eng.pack_controllers(eng.controllers_for(loop, MIXED))[:4])[1]
    assert set(kinds.tolist()) == {lockstep.DIAGONAL, lockstep.BIDIAGONAL}


@pytest.mark.parametrize("gains", [PID_P1, FOPID_P1], ids=["pid", "fopid-diagonal"])
def test_controllers_that_weight_their_states(gains):
    """The partial-fraction controllers weight every state by 1 in the output, and the kernel then
    adds the states without multiplying (1 x = x, so the numbers do not move). The same
    controllers with each state scaled (B / 2, C x 2), alone and in the groups of four of the
    plain ones, take the multiplying loop: the same numbers as the numba kernel, and J within
    rounding (1e-9 relative) of the plain controllers'."""
    from ncs_controller import DiscreteController
    loop = LoopSpec.paper("P1")
    plain = eng.controllers_for(loop, np.array([gains], float))[0]
    scaled = DiscreteController(plain.Ad, plain.Bd / 2.0, plain.Cd * 2.0, plain.Dd, plain.Ts, plain.modal)
    assert np.all(plain.Cd[:plain.n] == 1.0) and np.all(scaled.Cd == 2.0)
    seeds = np.arange(24)
    cidx = np.array([0, 1, 1, 1] * 3 + [0] * 12)  # groups with one scaled lane, then all scaled
    p = np.repeat(np.asarray(gains, float)[None, :], seeds.size, axis=0)
    taken = []
    real = lockstep.run
    lockstep.run = lambda *a, **k: (taken.append(1), real(*a, **k))[1]
    try:
        b = eng.run_prepared(loop, p, seeds, [scaled, plain], cidx, full_metrics=False)
    finally:
        lockstep.run = real
    a = eng.run_prepared(loop, p, seeds, [scaled, plain], cidx, full_metrics=False, use_lockstep=False)
    assert taken
    assert np.array_equal(a.metrics, b.metrics, equal_nan=True) and np.array_equal(a.counts, b.counts)
    base = eng.run_prepared(loop, p, seeds, [plain], np.zeros(seeds.size, int), full_metrics=False)
    assert np.allclose(b.J, base.J, rtol=1e-9, atol=0)


def test_trace_delays_take_the_one_lane_draws(tmp_path):
    f = tmp_path / "trace.txt"
    f.write_text("\n".join(str(v) for v in np.random.default_rng(3).uniform(0, 0.1, 997)) + "\nnan\n")
    loop = LoopSpec.paper("P1").replace(network=NetworkSpec.symmetric(ChannelSpec(Trace(path=str(f)), 0.05)))
    assert takes_lockstep(loop, PID_P1)
    a, b = run(loop, PID_P1, SEEDS, False), run(loop, PID_P1, SEEDS, True)
    assert np.array_equal(a.metrics, b.metrics, equal_nan=True) and np.array_equal(a.counts, b.counts)


def test_threads_do_not_change_the_numbers():
    import numba
    loop = LoopSpec.paper("P1")
    seeds = np.arange(70)
    n = numba.get_num_threads()
    try:
        numba.set_num_threads(1)
        one = run(loop, FOPID_P1, seeds, True).metrics
    finally:
        numba.set_num_threads(n)
    assert np.array_equal(one, run(loop, FOPID_P1, seeds, True).metrics, equal_nan=True)


CODE = ("import numpy as np; from ncs_engine import LoopSpec, simulate, lockstep; "
        "b = simulate(LoopSpec.paper('P1'), [2.598099, 1.329863, 0.049072], np.arange(9), full_metrics=False); "
        "print(lockstep.library() is not None, repr(b.metrics[:, 0].tolist()))")


FAILING_CC = """#!/bin/sh
# answers --version, then writes half an output file and fails, as a build killed midway would
if [ "$1" = --version ]; then echo "failing-cc 1.0"; exit 0; fi
while [ $# -gt 0 ]; do if [ "$1" = -o ]; then echo partial > "$2"; fi; shift; done
exit 1
"""


@pytest.mark.parametrize("env,built", [({"CC": "/nonexistent/cc"}, False), ({"CC": "FAILING"}, False),
                                       ({"NCS_LOCKSTEP": "0"}, False), ({}, True)],
                         ids=["no-compiler", "failing-compiler", "turned-off", "default"])
def test_without_the_accelerator_the_same_numbers(tmp_path, env, built):
    """No compiler, a compiler that fails, or the switch off: the numba kernel runs, with the same
    J; a failed build leaves nothing in the cache directory."""
    if env.get("CC") == "FAILING":
        cc = tmp_path / "failing-cc"
        cc.write_text(FAILING_CC)
        cc.chmod(0o755)
        env = {"CC": str(cc)}
    cache = tmp_path / "cache"
    out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, check=True,
                         env={**os.environ, "NCS_LOCKSTEP_CACHE": str(cache), **env}).stdout.split(" ", 1)
    assert out[0] == str(built)
    want = run(LoopSpec.paper("P1"), PID_P1, np.arange(9), True).metrics[:, 0].tolist()
    assert out[1].strip() == repr(want)
    files = sorted(p.name for p in cache.glob("*")) if cache.exists() else []
    assert files == ([f"lockstep-{files[0][9:]}"] if built else []) and all(not f.startswith(".") for f in files)
