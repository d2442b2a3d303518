"""The cost bound B, the divergence rules R1/R2, the penalty and the limits (docs/modelling.md).

* B = w1 (|r| + Yb) T^2 / 2 + w2 T U^2 (U = min(control_bound, umax)) is tight: the
  :class:`~ncs_engine.cost.CostAccumulator` of ``y = -sgn(r) Yb``, ``u = +-U`` throughout gives B.
* Over random loops (presets, gains, networks, saturation, bounds, limits; fixed seeds), every
  non-diverged J <= B < P <= every diverged J; R2 (J > B without an R1 trip, diverged at T) fires
  only for lanes whose output left Yb between instants (seen tick by tick in the reference loop);
  a lane past a limit ranks between the feasible and the diverged.
* The issue's examples now rank correctly.
"""
from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from ncs_core import TimeGrid
from ncs_core.errors import NCSValueError
from ncs_engine import CostSpec, LoopSpec, Saturation, simulate
from ncs_engine import reference as ref
from ncs_engine.cost import METRIC_FIELDS, CostAccumulator, cost_bound, finalise, penalty_of
from ncs_netem import ChannelSpec, NetworkSpec
from ncs_netem import delay as dl
from ncs_plant import PRESETS

COL = {k: i for i, k in enumerate(METRIC_FIELDS)}


# ---- the bound is tight -------------------------------------------------------------------------

@pytest.mark.parametrize("isco,r,umax,Yb,Ub", [
    ("commanded", 1.0, None, 1e3, 1e4),
    ("commanded", -2.5, 3.0, 50.0, 1e4),
    ("applied", 1.0, None, 1e3, 1e4),
    ("applied", 0.5, 7.5, 10.0, 20.0),
    ("commanded", 1.0, 40.0, 1e3, 20.0),          # U = control_bound < umax
], ids=["commanded-default", "commanded-umax-negative-r", "applied-default", "applied-umax", "Ub-below-umax"])
def test_the_bound_is_attained_by_y_at_minus_Yb_and_u_at_plus_minus_U(isco, r, umax, Yb, Ub):
    """(``y = -sgn(r) Yb`` for a negative set-point.)"""
    g = TimeGrid(0.01, 0.001, 2.0)
    loop = LoopSpec.paper("P1", grid=g, setpoint=r, cost=CostSpec(0.7, 1.3, isco, Yb, Ub),
                          saturation=Saturation(umax))
    U = Ub if umax is None else min(Ub, umax)
    K, N = g.n_samples, g.n_ticks
    acc = CostAccumulator(3, g.h, g.Ts, r, loop.cost)
    y = -np.copysign(Yb, r)            # the far side of the bound from r: |e| = |r| + Yb
    acc.add_block(0, np.full((3, N), y))
    sign = np.where(np.arange(K) % 2 == 0, 1.0, -1.0)
    acc.add_commands(U * np.tile(sign, (3, 1)))
    for j in range(N):
        acc.add_applied(np.full(3, U * (1.0 if (j // 7) % 2 else -1.0)))
    J = acc.finish(np.full(3, y), N)["J"]
    B = loop.cost_bound
    assert B == cost_bound(loop) == 0.7 * (abs(r) + Yb) * g.T ** 2 / 2 + 1.3 * g.T * U ** 2
    assert np.all(np.abs(J - B) <= 1e-12 * B), (J, B)
    assert loop.penalty == penalty_of(loop) == 3 * B


def test_the_penalty_must_exceed_twice_the_bound():
    loop = LoopSpec.paper("P1", grid=TimeGrid(0.01, 0.001, 1.0))
    B = loop.cost_bound
    assert loop.replace(cost=CostSpec(penalty=2 * B * (1 + 1e-9))).penalty == 2 * B * (1 + 1e-9)
    with pytest.raises(NCSValueError, match=r"^penalty: expected a number above 2 B = .* got 200000000\.0$"):
        loop.replace(cost=CostSpec(penalty=2e8))
    with pytest.raises(NCSValueError, match=r"^setpoint: expected a nonzero set-point with settling_max given"):
        loop.replace(setpoint=0.0, cost=CostSpec(settling_max=1.0))


def test_finalise_applies_R2_then_the_limits():
    """Hand-made rows: a feasible lane, one with J > B (R2), one past the overshoot limit, one not
    settled (its settling term 1 + IAE / (T band |r|)), one diverged by R1 at 0.5 s (J from the penalty, whatever came)."""
    loop = LoopSpec.paper("P1", grid=TimeGrid(0.01, 0.001, 2.0), cost=CostSpec(overshoot_max=0.1, settling_max=1.0))
    B, P, T = loop.cost_bound, loop.penalty, 2.0
    m = np.full((5, len(METRIC_FIELDS)), np.nan)
    m[:, COL["J"]] = [3.0, 1.5 * B, 4.0, 5.0, 7.0]
    m[:, COL["t_diverged"]] = [-1, -1, -1, -1, 0.5]
    m[:4, COL["overshoot"]] = [0.05, 0.0, 0.3, 0.0]
    m[:4, COL["settling_time"]] = [0.5, 0.5, 0.5, np.inf]
    m[:4, COL["ITAE"]] = 1.0
    m[3, COL["IAE"]] = 0.4          # settling term 1 + 0.4 / (2 s * 0.02 * 1) = 11
    finalise(m, loop)
    J = m[:, COL["J"]]
    assert J[0] == 3.0
    assert J[1] == P and m[1, COL["t_diverged"]] == T and np.isnan(m[1, COL["overshoot"]])
    assert J[2] == pytest.approx(B * (1 + 0.2 / 1.2), rel=1e-15)
    assert J[3] == pytest.approx(B * (1 + 11 / 12), rel=1e-15) and J[3] < 2 * B
    assert J[4] == pytest.approx(P * (2 - 0.5 / T), rel=1e-15)
    assert np.all(m[:4, COL["ITAE"]] == 1.0)   # the raw columns are kept


def test_R2_catches_an_output_that_leaves_the_bound_after_the_last_instant():
    """A fast unstable plant (pole at 1e4 rad/s), left uncontrolled at rest, kicked by a load
    disturbance half a period before T: every sample k < K is 0 (R1 never trips), the output
    explodes between the last instant and T (5.2e17 at T), J exceeds B, and R2 scores the run as
    diverged at T (J = P), in the engine and in the reference loop alike."""
    from ncs_engine import Disturbance
    from ncs_plant import TransferFunction
    g = TimeGrid(0.01, 0.001, 1.0)
    loop = LoopSpec(TransferFunction([1.0], [1.0, -1e4], 0.0, "custom"), NetworkSpec.ideal(), g,
                    disturbance=Disturbance(1.0, g.T - 0.005))
    x = [0.0, 0.0, 0.0, 1.0, 1.0]   # no control: the output stays 0 until the disturbance
    b = simulate(loop, x, 0, record=True)
    br = ref.simulate_reference(loop, x, 0)
    assert np.all(np.abs(b.y[0, :-1]) <= loop.cost.divergence_bound) and abs(b.y[0, -1]) > 1e10
    for batch in (b, br):
        assert batch.metric("t_diverged")[0] == g.T and batch.J[0] == loop.penalty
        assert np.isnan(batch.metric("overshoot")[0])


# ---- a fuzz over random loops ------------------------------------------------------------------

LOOP_SEEDS = list(range(12))
LANES = 40


def random_loop(seed: int) -> tuple[LoopSpec, np.ndarray, np.ndarray]:
    """A random loop (plant preset, network, bounds, saturation, limits) and LANES random
    controllers (some unstable, some with derivative action) with their seeds."""
    rng = np.random.default_rng(1000 + seed)
    plant = str(rng.choice(PRESETS))
    net = rng.integers(3)
    if net == 0:
        network = NetworkSpec.ideal()
    else:
        ch = ChannelSpec(dl.Uniform(0.0, float(rng.uniform(0.0, 0.08))), float(rng.uniform(0.0, 0.3)), bool(net == 1))
        network = NetworkSpec(ch, ch)
    T = float(rng.choice([2.0, 5.0, 8.0]))
    r = float(rng.choice([1.0, -2.0, 0.5]))
    limits = {}
    if seed % 2:
        limits = {"overshoot_max": float(rng.uniform(0.1, 2.0)), "settling_max": float(rng.uniform(0.5 * T, T))}
    cost = CostSpec(float(rng.uniform(0.1, 2.0)), float(rng.uniform(0.1, 2.0)),
                    str(rng.choice(["commanded", "applied"])), float(rng.choice([1e3, 20.0, 3.0])),
                    float(rng.choice([1e4, 200.0, 30.0])), **limits)
    umax = None if seed % 3 == 0 else float(rng.choice([rng.uniform(0.5, 20.0), 1e5]))  # 1e5: above Ub
    loop = LoopSpec.paper(plant, grid=TimeGrid(0.01, 0.001, T), setpoint=r, cost=cost,
                          saturation=Saturation(umax, str(rng.choice(["clamp", "none"]))))
    loop = loop.replace(network=network)
    P = np.column_stack([10 ** rng.uniform(-1, 2, LANES), 10 ** rng.uniform(-1, 1.5, LANES),
                         np.where(rng.random(LANES) < 0.5, 0.0, 10 ** rng.uniform(-2, 1, LANES)),
                         rng.uniform(0.6, 1.4, LANES), rng.uniform(0.6, 1.4, LANES)])
    return loop, P, np.arange(LANES) + 100 * seed


class _TickWatch(CostAccumulator):
    """The reference loop's accumulator, also noting each lane's largest |y| over every tick
    (NaN counts as beyond any bound)."""

    last = None

    def __init__(self, *a, **kw):
        super().__init__(*a, **kw)
        self.y_max = np.zeros(self.s.shape[1])
        _TickWatch.last = self

    def _note(self, y):
        self.y_max = np.fmax(self.y_max, np.where(np.isfinite(y), np.abs(y), np.inf).max(axis=1))

    def add_ticks(self, first_tick, y):
        self._note(y)
        super().add_ticks(first_tick, y)

    def finish(self, y_end, n_ticks):
        self._note(y_end[:, None])
        return super().finish(y_end, n_ticks)


_cache: dict = {}


def runs(seed: int):
    """The engine's and the reference loop's batches of one random loop (computed once)."""
    if seed not in _cache:
        loop, P, s = random_loop(seed)
        b = simulate(loop, P, s)
        orig = ref.CostAccumulator
        ref.CostAccumulator = _TickWatch
        try:
            br = ref.simulate_reference(loop, P, s)
        finally:
            ref.CostAccumulator = orig
        _cache[seed] = (loop, b, br, _TickWatch.last.y_max)
    return _cache[seed]


def _ranks(loop, metrics):
    J, td = metrics[:, COL["J"]], metrics[:, COL["t_diverged"]]
    B, P = loop.cost_bound, loop.penalty
    div = td >= 0
    feasible = ~div & (J <= B)
    infeasible = ~div & (J > B)
    assert np.all(J[~div] <= 2 * B)
    if div.any() and (~div).any():
        assert J[~div].max() <= B * 2 < P <= J[div].min()
    assert np.all((J[div] >= P) & (J[div] <= 2 * P))
    assert np.all(J[div] == pytest.approx(P * (2 - td[div] / loop.grid.T), rel=1e-15))
    if not loop.cost.has_limits:
        assert not infeasible.any()
        assert np.all(J[~div] <= B)
    return feasible, infeasible, div


@pytest.mark.slow
@pytest.mark.parametrize("seed", LOOP_SEEDS, ids=[f"loop{s}" for s in LOOP_SEEDS])
def test_random_loops_rank_feasible_below_B_below_infeasible_below_diverged(seed):
    loop, b, br, y_max = runs(seed)
    for batch in (b, br):
        feasible, infeasible, div = _ranks(loop, batch.metrics)
        m = batch.metrics
        if loop.cost.has_limits:  # a lane is past a limit exactly when its response says so
            c = loop.cost
            past = (m[:, COL["overshoot"]] > c.overshoot_max) | (m[:, COL["settling_time"]] > c.settling_max)
            assert np.array_equal(infeasible, ~div & past)
            raw_feasible = feasible  # within B and within the limits
            assert not np.any(raw_feasible & past)
    # R2 (diverged at exactly T) only where the output left Yb between instants or after the last one
    td = br.metrics[:, COL["t_diverged"]]
    r2 = td == loop.grid.T
    assert np.all(y_max[r2] > loop.cost.divergence_bound), (np.flatnonzero(r2), y_max[r2])
    within = y_max <= loop.cost.divergence_bound
    assert not np.any(within & r2), "a lane within Yb at every tick tripped R2"
    # and the engine agrees with the reference loop on who diverged, and when
    assert np.array_equal(b.metrics[:, COL["t_diverged"]], td)


@pytest.mark.slow
def test_the_fuzz_exercises_every_rule():
    """Across the random loops: lanes diverged by R1 on y and on u, lanes past a limit, feasible
    lanes and saturated ones all occur (the assertions above are not vacuous). R2 is rare among
    them (B leaves room: an output must stay beyond Yb between instants long enough); the test
    above constructs a case."""
    n = {"feasible": 0, "infeasible": 0, "R1": 0, "R1_u": 0, "saturated": 0, "lanes": 0, "R2": 0}
    for seed in LOOP_SEEDS:
        loop, b, br, _ = runs(seed)
        feasible, infeasible, div = _ranks(loop, b.metrics)
        td = b.metrics[:, COL["t_diverged"]]
        n["lanes"] += len(b)
        n["feasible"] += int(feasible.sum())
        n["infeasible"] += int(infeasible.sum())
        n["R2"] += int(np.sum(td == loop.grid.T))
        n["R1"] += int(np.sum((td >= 0) & (td < loop.grid.T)))
        # R1 on u: the lanes that diverge at another time (or not) once the control bound is out of reach
        far = loop.replace(cost=replace(loop.cost, control_bound=1e150))
        n["R1_u"] += int(np.sum((td >= 0) & (td < loop.grid.T) & (simulate(far, b.params, b.seeds)
                                                                   .metric("t_diverged") != td)))
        if loop.saturation.umax is not None:
            n["saturated"] += int(np.sum(~div & (b.metrics[:, COL["peak_u"]] == loop.saturation.umax)))
    print(n)
    assert n["lanes"] == LANES * len(LOOP_SEEDS)
    assert all(v > 0 for k, v in n.items() if k != "R2"), n


# ---- the issue's examples -------------------------------------------------------------------------

def test_issue_example_P2_fopid_ranks_its_diverged_seeds_last():
    """``ncs simulate --plant P2 --params 0.5 0.3 0.5 1.0 1.9 --seeds 20``: 7 of the 20 seeds
    diverge (at 5.2 to 32.9 s). Under the old constant penalty 1e5 they scored J = 1.18e5 to
    1.87e5, while 11 of the 13 others (oscillating within the bound, J from 1.3e5 to 3.1e7) scored
    more: a diverged run ranked better than a stable one. Now every diverged seed (J >= P = 3 B =
    1.2e10) ranks below every other (J <= B = 4.0e9)."""
    loop = LoopSpec.paper("P2")
    b = simulate(loop, [0.5, 0.3, 0.5, 1.0, 1.9], np.arange(20))
    div = b.diverged
    assert int(div.sum()) == 7
    assert b.J[~div].max() <= loop.cost_bound < loop.penalty <= b.J[div].min()
    old = 1e5 * (2.0 - b.metric("t_diverged")[div] / loop.grid.T)   # the old rule's J of the diverged
    assert int(np.sum(b.J[~div] > old.max())) == 11                 # what it ranked wrongly


def test_issue_example_derivative_kick_ranks_above_a_diverged_loop():
    """A PID whose derivative kicks at the set-point step: P2 on ideal paths, derivative filter
    1000 rad/s (``ncs simulate --plant P2 --no-network --params 2 1 2 --derivative-filter 1000``):
    the first command is 2002, the loop stays within the bound and J = 195960.64 (ISCO of the kick
    1.9e5), above the old penalty 1e5: it ranked below loops that diverged after 1.6 s. Now it is
    below B < P. With Kd 20 the kick (about 2e4) exceeds control_bound 1e4: R1 stops that lane at
    t = 0 (J = 2 P)."""
    from ncs_engine import ControllerOptions
    loop = LoopSpec.paper("P2", network=False, controller=ControllerOptions(derivative_filter=1000.0))
    b = simulate(loop, [[2.0, 1.0, 2.0, 1.0, 1.0], [2.0, 1.0, 20.0, 1.0, 1.0]], [0, 0])
    assert not b.diverged[0] and b.metric("peak_u")[0] == pytest.approx(2002.0, rel=1e-9)
    assert b.J[0] == pytest.approx(195960.64, rel=1e-7) and 1e5 < b.J[0] <= loop.cost_bound
    assert b.diverged[1] and b.metric("t_diverged")[1] == 0.0 and b.J[1] == 2 * loop.penalty
