"""Plants: transfer functions, exact ZOH with fractional delay, presets, bad input."""
from __future__ import annotations

import numpy as np
import pytest
from scipy import signal

from ncs_core.errors import NCSValueError
from ncs_plant import PRESETS, DiscretePlant, PlantSimulator, TransferFunction, preset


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
    assert name in str(ei.value) and "expected" in str(ei.value)


def test_unknown_preset():
    with pytest.raises(NCSValueError, match="one of P1"):
        preset("P3")
