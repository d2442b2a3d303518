"""The loop relay's model (ncs_netem.loop.LoopNetwork): the measurement and actuator holds the ROS
relay delivers, stepped here in-process with the plant and controller objects the nodes run, in
the order of the single-lane and lanes protocols (docs/ros2.md). J and packet counts must be the
engine's, for one period per message and for blocks, through both forms of the hold rule."""
from __future__ import annotations

import numpy as np
import pytest

from ncs_controller import ControllerBank
from ncs_core import TimeGrid
from ncs_core.errors import NCSValueError
from ncs_engine import LoopSpec, simulate
from ncs_engine.cost import CostAccumulator
from ncs_engine.engine import _plant, as_params, controllers_for
from ncs_netem import NetworkSpec
from ncs_netem import loop as loop_mod
from ncs_netem.loop import LoopNetwork
from ncs_plant import PlantSimulator

PID = [2.598099, 1.329863, 0.049072, 1.0, 1.0]
FOPID = [2.522454, 1.470881, 0.182351, 0.989966, 0.766836]


def run_protocol(loop: LoopSpec, P, seeds, B: int) -> tuple[np.ndarray, np.ndarray]:
    """The lock-step of the ROS testbed in one process: plant samples a block, the relay's model
    holds the measurements, the controller steps, the relay's model holds the actuator's input per
    tick, the plant lands it and samples the next block."""
    g = loop.grid
    K, m, L = g.n_samples, g.m, len(seeds)
    net = LoopNetwork(loop.network, seeds, g)
    plant = PlantSimulator(_plant(loop), L, block=m)
    ctrl = ControllerBank(controllers_for(loop, as_params(P, L)))
    us, yt, period = [], [], 0

    def sample_block(k0):
        nonlocal period
        ys = []
        for k in range(k0, k0 + min(B, K - k0)):
            while period < k:
                yt.append(plant.advance_block())
                period += 1
            ys.append(plant.sample())
        return np.array(ys)
    k0, Y = 0, sample_block(0)
    while k0 < K:
        value, origin = net.measure(k0, Y)
        assert np.all(origin <= np.arange(k0, k0 + len(Y))[:, None])   # never a sample from the future
        U = np.array([ctrl.step(loop.setpoint - v) for v in value])
        us.append(U)
        plant.land(k0 * m, net.actuate(k0, U))
        k0 += len(Y)
        if k0 < K:
            Y = sample_block(k0)
    while period < K:
        yt.append(plant.advance_block())
        period += 1
    acc = CostAccumulator(L, g.h, g.Ts, loop.setpoint, loop.cost)
    acc.add_block(0, np.concatenate(yt, axis=1))
    acc.add_commands(np.concatenate(us).T)
    c = net.counts()
    return acc.finish(plant.sample(), g.n_ticks)["J"], np.stack([np.array(c["sc"]), np.array(c["ca"])], axis=1)


@pytest.mark.parametrize("vectorised", [True, False], ids=["vectorised-hold", "loop-hold"])
@pytest.mark.parametrize("lanes, block", [(1, 1), (6, 1), (6, 7), (6, 21)],
                         ids=["single-lane", "lanes", "block7", "block21"])
def test_relay_model_gives_the_engines_J_and_counts(monkeypatch, lanes, block, vectorised):
    monkeypatch.setattr(loop_mod, "_LOOP_MAX", -1 if vectorised else 10**9)
    loop = LoopSpec.paper("P1").replace(grid=TimeGrid(0.01, 0.001, 2.0))
    P = np.array([PID, FOPID] * 3)[:lanes]
    seeds = [1, 2, 3, 4, 2**40, 6][:lanes]
    J, counts = run_protocol(loop, P, seeds, block)
    b = simulate(loop, P, seeds)
    assert np.all(np.abs(J - b.J) <= 1e-9 * np.abs(b.J))
    assert np.array_equal(counts, b.counts)


@pytest.mark.parametrize("call, match", [
    (lambda n: n.measure(1, np.zeros(2)), "instants from 0 on"),
    (lambda n: n.actuate(0, np.zeros(2)), "already measured"),
    (lambda n: n.measure(0, np.zeros(3)), "samples of 2 lanes"),
], ids=["out-of-order-sample", "command-before-measurement", "wrong-lanes"])
def test_relay_model_refuses_out_of_protocol_calls(call, match):
    net = LoopNetwork(NetworkSpec.paper(), [1, 2], TimeGrid(0.01, 0.001, 1.0))
    with pytest.raises(NCSValueError, match=match):
        call(net)
