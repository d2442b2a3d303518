"""Plants: transfer functions, exact ZOH with fractional delay, presets, bad input."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from ncs_core.errors import NCSValueError
from ncs_plant import PRESETS, DiscretePlant, PlantSimulator, TransferFunction, max_block, preset


def step_response(tf: TransferFunction, h: float, n: int) -> np.ndarray:
    sim = PlantSimulator(DiscretePlant.from_tf(tf, h), 1)
    out = np.empty(n)
    for j in range(n):
        sim.push(np.ones(1))
        out[j] = sim.output()[0]
        sim.advance()
    return out


@pytest.mark.parametrize("delay", [0.2, 0.2005, 0.0], ids=["whole-ticks", "fractional", "none"])
def test_unstable_first_order_step_is_exact(delay):
    """1/(s-1) e^{-Ls}: y(t) = e^{t-L} - 1 for t >= L (analytic; tolerance 1e-10 relative)."""
    h = 0.001
    y = step_response(TransferFunction([1.0], [1.0, -1.0], delay), h, 3000)
    t = np.arange(3000) * h
    ref = np.where(t >= delay, np.exp(t - delay) - 1.0, 0.0)
    assert np.allclose(y, ref, rtol=1e-10, atol=1e-12)


@pytest.mark.parametrize("name", PRESETS)
def test_zoh_matches_scipy_cont2discrete(name):
    """Without the delay, the step response equals scipy's ZOH of the same realisation (1e-8 rel)."""
    tf = preset(name)
    nodelay = TransferFunction(tf.num, tf.den, 0.0)
    h = 0.001
    ours = step_response(nodelay, h, 2000)
    A, B, C, D = signal.tf2ss(tf.num, tf.den)
    Ad, Bd, Cd, Dd, _ = signal.cont2discrete((A, B, C, D), h, method="zoh")
    ref = signal.dlsim((Ad, Bd, Cd, Dd, h), np.ones(2000))[1]
    assert np.allclose(ours, ref.ravel(), rtol=1e-8, atol=1e-10)


def test_presets_are_the_paper_plants(tables):
    for name, spec in tables["plants"].items():
        tf = preset(name)
        assert tf.delay == spec["delay_s"]
        den = np.ones(1)
        for f in spec.get("den_factors", [spec.get("den")]):
            den = np.polymul(den, f)
        assert np.allclose(tf.den, den / den[0])
        assert tf.dc_gain == pytest.approx(np.polyval(spec["num"], 0) / np.polyval(den, 0))


def test_unstable_poles_supported():
    assert np.max(preset("P2").poles.real) == pytest.approx(0.2)


@pytest.mark.parametrize("args,name", [
    (([1, 2, 3], [1, 1]), "num"),
    (([1], [0, 0]), "den"),
    (([1], [1, float("nan")]), "den"),
    (([1], [1, 1], -0.1), "delay"),
], ids=["improper", "zero-den", "nan", "negative-delay"])
def test_bad_plant_input(args, name):
    with pytest.raises(NCSValueError) as ei:
        TransferFunction(*args)
    assert str(ei.value).startswith(f"{name}: expected ") and ei.value.name == name  # names the input at fault


def test_unknown_preset():
    with pytest.raises(NCSValueError, match="one of P1"):
        preset("P3")


PERIOD_PLANTS = {
    **{name: preset(name) for name in PRESETS},
    "fractional-delay": TransferFunction([1.0], [1.0, -1.0], 0.2004),
    "feedthrough-fractional": TransferFunction([2.0, 1.0], [1.0, 3.0], 0.0105),
    "complex-poles": TransferFunction([1.0], [1.0, 0.4, 4.0], 0.05),
}


@pytest.mark.parametrize("name", list(PERIOD_PLANTS))
def test_period_response_equals_the_tick_recurrence(name):
    """The period responses give the same output at every tick and the same end state as m steps
    of the recurrence ``x <- Phi x + Ga v[j-1] + Gb v[j]``, ``y = C x + D v`` (rounding only:
    1e-12 relative to the signal's size), for a random start and input steps at random offsets."""
    from ncs_plant import PeriodResponse
    m = 10
    p = DiscretePlant.from_tf(PERIOD_PLANTS[name], 0.001)
    pr = PeriodResponse.of(p, m)
    rng = np.random.default_rng(7)
    for _ in range(20):
        x0 = rng.normal(size=p.n)
        vp = rng.normal()
        offs = np.sort(rng.choice(m, size=rng.integers(0, 4), replace=False))
        dvs = rng.normal(size=offs.size)
        v = np.full(m, vp)
        for o, dv in zip(offs, dvs):
            v[o:] += dv
        # the recurrence, tick by tick
        x, v_prev = x0.copy(), vp
        y_ref = np.empty(m)
        for i in range(m):
            y_ref[i] = p.C @ x + p.D * (v_prev if p.f > 0.0 else v[i])
            x = p.Phi @ x + p.Ga * v_prev + p.Gb * v[i]
            v_prev = v[i]
        # the period responses, by superposition
        y = pr.CP @ x0 + pr.CYab * vp
        xe = pr.Pm @ x0 + pr.Sab_m * vp
        for o, dv in zip(offs, dvs):
            y = y + pr.CYoff[o] * dv
            xe = xe + pr.Send[o] * dv
        scale = 1.0 + np.abs(x0).sum() + abs(vp) + np.abs(dvs).sum()
        assert np.allclose(y, y_ref, rtol=0, atol=1e-12 * (scale + np.abs(y_ref).max()))
        assert np.allclose(xe, x, rtol=0, atol=1e-12 * (scale + np.abs(x).max()))
        # the bound on how far the output moves from its first tick under a held input
        if offs.size == 0:
            held = pr.Mres * abs(vp) + np.abs(pr.MP) @ np.abs(x0 - pr.Xeq * vp)
            assert np.all(np.abs(y_ref - y_ref[0]) <= held * (1 + 1e-9) + 1e-12 * np.abs(y_ref).max())


@pytest.mark.parametrize("name", list(PERIOD_PLANTS) + ["short-delay"])
@pytest.mark.parametrize("m", [10, 1, 37], ids=["m10", "m1", "m37"])
def test_block_stepping_equals_tick_stepping(name, m):
    """``run_block`` (what the plant node uses: m ticks per matrix product) gives the outputs and
    the state of m ``push``/``output``/``advance`` calls, over 40 blocks of random inputs on 3
    lanes, including delays shorter than a block (1e-12 relative to the signal's size)."""
    tf = PERIOD_PLANTS.get(name) or TransferFunction([1.0], [0.5, -1.0], 0.003)
    p = DiscretePlant.from_tf(tf, 0.001)
    a, b = PlantSimulator(p, 3), PlantSimulator(p, 3, block=m)
    rng = np.random.default_rng(3)
    for _ in range(40):
        U = np.repeat(rng.normal(size=(3, 1 + m // 4)), 4, axis=1)[:, :m]
        y_ref = np.empty((3, m))
        for i in range(m):
            a.push(U[:, i])
            y_ref[:, i] = a.output()
            a.advance()
        y = b.run_block(U)
        scale = 1.0 + np.abs(y_ref).max()
        assert np.allclose(y, y_ref, rtol=0, atol=1e-12 * scale)
        assert np.allclose(b.x, a.x, rtol=0, atol=1e-12 * (1.0 + np.abs(a.x).max()))
        assert np.allclose(b.sample(), a.sample(), rtol=0, atol=1e-12 * scale)
    assert a.tick == b.tick == 40 * m
    with pytest.raises(ValueError, match="expected applied values of shape"):
        b.run_block(np.zeros((3, m + 1)))


@pytest.mark.parametrize("name, m, want", [("P1", 10, 21), ("P2", 10, 94), ("delay_dominated", 10, 101),
                                           ("lag_dominated", 10, 1), ("P1", 37, 6)],
                         ids=["P1", "P2", "delay-dominated", "lag-dominated-no-dead-time", "P1-m37"])
def test_max_block_is_the_dead_time_lookahead(name, m, want):
    """``max_block``: (B - 1) m <= d, d the dead time in ticks of 1 ms (P1 0.2 s: 200 ticks;
    P2 0.939 s: 939; delay-dominated 1 s: 1000; lag-dominated: none)."""
    assert max_block(DiscretePlant.from_tf(preset(name), 0.001), m) == want


@pytest.mark.parametrize("name", ["P1", "P2", "short-delay", "fractional-delay"])
def test_landing_ahead_gives_the_same_outputs_as_run_block(name):
    """What the plant node does with several periods per message: the outputs of the next
    ``max_block`` periods are produced before their inputs land (``advance_block``), the inputs
    land afterwards a block at a time (``land``); outputs and state equal ``run_block``'s
    (bit for bit: the same arithmetic), and a step that would read an input not yet landed, or
    a landing too far ahead, is refused."""
    tf = {"short-delay": TransferFunction([1.0], [0.5, -1.0], 0.013),
          "fractional-delay": PERIOD_PLANTS["fractional-delay"]}.get(name) or preset(name)
    p = DiscretePlant.from_tf(tf, 0.001)
    m = 10
    B = max_block(p, m)
    n_periods = 3 * B + 2
    rng = np.random.default_rng(5)
    U = np.repeat(rng.normal(size=(2, n_periods)), m, axis=1)
    a, b = PlantSimulator(p, 2, block=m), PlantSimulator(p, 2, block=m)
    y_ref = np.concatenate([a.run_block(U[:, k * m:(k + 1) * m]) for k in range(n_periods)], axis=1)
    Y = [b.advance_block() for _ in range(B - 1)]       # before anything landed
    k = 0
    while k < n_periods:
        n = min(B, n_periods - k)
        b.land(k * m, U[:, k * m:(k + n) * m])
        k += n
        Y += [b.advance_block() for _ in range(min(B, n_periods - len(Y)))]
    assert np.array_equal(np.concatenate(Y, axis=1), y_ref)
    assert np.array_equal(b.x, a.x)
    c = PlantSimulator(p, 2, block=m)
    for _ in range(B - 1):
        c.advance_block()
    with pytest.raises(ValueError, match="need the actuator values landed up to tick"):
        c.advance_block()
    with pytest.raises(ValueError, match="expected the values from tick 0 on, got tick 10"):
        c.land(m, U[:, :m])
    with pytest.raises(ValueError, match="reach too far ahead"):
        c.land(0, np.zeros((2, p.d + 3 * m + 2)))
