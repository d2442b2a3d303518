"""DE and GA: mutation rules on hand-built populations, bounds, determinism, resume, bad input."""
from __future__ import annotations

import numpy as np
import pytest

from ncs_core.errors import NCSValueError
from ncs_engine import LoopSpec
from ncs_tuner import DESolver, GASolver, TuningProblem, algorithm_name, make_solver, tune
from ncs_tuner import strategies as st
from ncs_tuner.checkpoint import CheckpointError
from ncs_tuner.problem import as_bounds
from ncs_tuner.ga import MUTATION_SCALES

POP = np.array([[0.0, 0.0], [1.0, 2.0], [4.0, 8.0], [10.0, 20.0], [3.0, 1.0]])
R = np.array([[1, 2, 3], [2, 3, 4], [3, 4, 0], [4, 0, 1], [0, 1, 2]])  # r0, r1, r2 per target
BEST = 4
F = 0.5


class FixedRng:
    """Stands in for the generator where a rule draws: random() returns a fixed array/number."""

    def __init__(self, value):
        self.value = value

    def random(self, shape=None):
        return self.value if shape is None else np.broadcast_to(self.value, shape).copy()


def test_rand_1():
    V = st.rand_1(POP, BEST, R, F, None)
    assert np.allclose(V[0], POP[1] + F * (POP[2] - POP[3]))
    assert np.allclose(V[3], POP[4] + F * (POP[0] - POP[1]))


def test_local_to_best_1():
    V = st.local_to_best_1(POP, BEST, R, F, None)
    for i in range(5):
        assert np.allclose(V[i], POP[i] + F * (POP[BEST] - POP[i]) + F * (POP[R[i, 1]] - POP[R[i, 2]]))


def test_best_1_jitter_per_component():
    u = np.array([[0.0, 1.0]])
    V = st.best_1_jitter(POP, BEST, R, F, FixedRng(u))
    d = POP[R[:, 1]] - POP[R[:, 2]]
    assert np.allclose(V[:, 0], POP[BEST, 0] + F * d[:, 0])
    assert np.allclose(V[:, 1], POP[BEST, 1] + (F + 1e-4) * d[:, 1])


def test_dither_per_vector():
    u = np.array([[0.0], [1.0], [0.5], [0.0], [0.0]])
    V = st.rand_1_dither_vector(POP, BEST, R, F, FixedRng(u))
    d = POP[R[:, 1]] - POP[R[:, 2]]
    assert np.allclose(V[0], POP[R[0, 0]] + F * d[0])
    assert np.allclose(V[1], POP[R[1, 0]] + 1.0 * d[1])
    assert np.allclose(V[2], POP[R[2, 0]] + 0.75 * d[2])


def test_dither_per_generation_same_factor_for_all():
    V = st.rand_1_dither_generation(POP, BEST, R, F, FixedRng(0.5))
    d = POP[R[:, 1]] - POP[R[:, 2]]
    assert np.allclose(V, POP[R[:, 0]] + 0.75 * d)


def test_draw_indices_distinct_and_not_target():
    r = st.draw_indices(np.random.default_rng(1), 6, 3)
    for i, row in enumerate(r):
        assert len(set(row)) == 3 and i not in row and row.min() >= 0 and row.max() < 6


def test_binomial_crossover_takes_at_least_one_mutant_component():
    t, m = np.zeros((50, 4)), np.ones((50, 4))
    U = st.binomial_crossover(t, m, 0.0, np.random.default_rng(0))
    assert np.all(U.sum(axis=1) == 1)
    U = st.binomial_crossover(t, m, 1.0, np.random.default_rng(0))
    assert np.all(U == 1)


def test_bounce_back_stays_inside_between_bound_and_target():
    b = np.array([[0.0, 1.0], [0.0, 1.0]])
    target = np.array([[0.5, 0.2]])
    U = st.bounce_back(np.array([[-3.0, 7.0]]), target, b, np.random.default_rng(0))
    assert 0.0 <= U[0, 0] <= 0.5 and 0.2 <= U[0, 1] <= 1.0


def small_problem(controller="pid", **kw):
    loop = LoopSpec.paper("P1").replace(grid=LoopSpec.paper("P1").grid.__class__(0.01, 0.001, 6.0))
    return TuningProblem(loop, controller, repeats=2, **kw)


@pytest.mark.parametrize("alg", ["DE/rand/1", "DE/best/1 with jitter", "GA"])
def test_same_seed_same_result(alg):
    a = make_solver(small_problem(), alg, pop_size=6, generations=4, seed=3).run()
    b = make_solver(small_problem(), alg, pop_size=6, generations=4, seed=3).run()
    c = make_solver(small_problem(), alg, pop_size=6, generations=4, seed=4).run()
    assert np.array_equal(a.x, b.x) and a.fun == b.fun and a.nfev == b.nfev
    assert not np.array_equal(a.x, c.x)


def test_evaluations_respect_bounds():
    seen = []
    p = small_problem("fopid", bounds=[(0, 5), (0, 3), (0, 1), (0.5, 1.0), (0.2, 0.9)])
    orig = p.evaluate

    def spy(X, g):
        seen.append(np.array(X))
        return orig(X, g)
    p.evaluate = spy
    make_solver(p, "DE/rand/1", pop_size=6, generations=5, seed=0).run()
    X = np.vstack(seen)
    assert np.all(X >= p.bounds[:, 0]) and np.all(X <= p.bounds[:, 1])


def test_de_budget_and_monotone_best():
    r = make_solver(small_problem(), "DE/rand/1", pop_size=6, generations=5, seed=0).run()
    assert r.nfev == 6 * 6 and r.nit == 5
    best = [h["best"] for h in r.history]
    assert all(b2 <= b1 for b1, b2 in zip(best, best[1:]))  # greedy selection never loses the best


def test_ga_budget_keeps_elites():
    r = make_solver(small_problem(), "GA", pop_size=6, generations=5, seed=0).run()
    assert r.nfev == 6 + 5 * 4
    best = [h["best"] for h in r.history]
    assert all(b2 <= b1 for b1, b2 in zip(best, best[1:]))


def _hand_built_ga(**kw) -> GASolver:
    s = GASolver(small_problem("pid", bounds=[(0, 10), (0, 10), (0, 1)]), pop_size=4, **kw)
    s.pop = np.array([[1.0, 2.0, 0.1], [3.0, 2.0, 0.3], [2.0, 6.0, 0.2], [2.0, 4.0, 0.2]])
    s.fit = np.array([4.0, 3.0, 2.0, 1.0])
    return s


def test_ga_blend_crossover_stays_in_the_widened_parent_interval():
    """BLX-0.5: each child component uniform on [lo - d/2, hi + d/2], d = hi - lo, clipped to bounds."""
    s = _hand_built_ga(alpha=0.5)
    p1, p2 = np.repeat(s.pop[:1], 4000, 0), np.repeat(s.pop[1:2], 4000, 0)
    k = s._crossover(p1, p2)
    assert np.all(k[:, 0] >= 0.0) and np.all(k[:, 0] <= 4.0)        # [1, 3] widened by 1 each side
    assert k[:, 0].min() < 0.05 and k[:, 0].max() > 3.95             # and it reaches the ends
    np.testing.assert_array_equal(k[:, 1], 2.0)                       # equal parents: no spread
    assert np.all((k[:, 2] >= 0.0) & (k[:, 2] <= 0.4))
    s = _hand_built_ga(crossover="scattered")
    k = s._crossover(p1, p2)
    assert set(np.unique(k[:, 0])) == {1.0, 3.0} and set(np.unique(k[:, 2])) == {0.1, 0.3}


def test_ga_population_mutation_follows_the_population_spread():
    s = _hand_built_ga(mutation_scale=1.0)
    pm = np.repeat(np.array([[5.0, 5.0, 0.5]]), 20000, 0)
    d = s._mutate(pm) - pm
    # per component: the population's std (0.707, 1.658, 0.0707), floored at 1e-3 of the range;
    # tolerance: 3 % is about 4 standard errors of a standard deviation estimated from 20,000 draws
    np.testing.assert_allclose(d.std(axis=0), s.pop.std(axis=0), rtol=0.03)
    s = _hand_built_ga()                                              # default: twice the spread
    assert s.mutation_scale == MUTATION_SCALES["population"] == 2.0
    d = s._mutate(pm) - pm                                            # components 0 and 2 stay 3.5
    np.testing.assert_allclose(d.std(axis=0)[[0, 2]], 2.0 * s.pop.std(axis=0)[[0, 2]], rtol=0.03)  # sd off bounds
    g = _hand_built_ga(mutation="gaussian", mutation_scale=0.1)
    g.gen, g.generations = 50, 100                                    # half-way: half of 0.1 of the range
    d = g._mutate(pm) - pm
    np.testing.assert_allclose(d.std(axis=0), [0.5, 0.5, 0.05], rtol=0.03)


def test_ga_restarts_a_converged_population_keeping_the_elites():
    """Spread below 1 % of every range: the next generation keeps the two elites and replaces the
    rest, half uniform over the bounds, half near the best; one generation's evaluations."""
    s = _hand_built_ga(restart=0.01, elite=2)
    s.pop = np.array([[2.0, 2.0, 0.2], [2.01, 2.0, 0.2], [2.0, 2.02, 0.2], [2.0, 2.0, 0.201]])
    s.fit = np.array([4.0, 3.0, 2.0, 1.0])
    s.gen, s.generations = 10, 100
    assert s.converged()
    nfev = s.nfev
    s._generation()
    np.testing.assert_array_equal(s.pop[:2], [[2.0, 2.0, 0.201], [2.0, 2.02, 0.2]])  # the elites, best first
    assert s.nfev == nfev + 2 and s.restarts == [11]
    assert np.max(s.pop[2:].std(axis=0) / [10, 10, 1]) > 0.01                         # spread again
    assert np.all(s.pop >= s.problem.bounds[:, 0]) and np.all(s.pop <= s.problem.bounds[:, 1])
    s.pop = np.array([[2.0, 2.0, 0.2], [2.01, 2.0, 0.2], [2.0, 2.02, 0.2], [2.0, 2.0, 0.201]])
    s.gen = 90                                                      # the last tenth: no restart
    assert not s.converged()
    s.gen = 10
    s.restart = 0.0                                                 # off
    assert not s.converged()
    t = _hand_built_ga(restart=0.01)                                # the hand-built population is spread
    assert not t.converged()


def test_crn_gives_identical_episodes_to_identical_candidates():
    p = small_problem(crn=True)
    x = np.array([[2.6, 1.3, 0.05], [2.6, 1.3, 0.05]])
    f, J = p.evaluate(x, 7)
    assert f[0] == f[1] and np.array_equal(J[0], J[1])
    q = small_problem(crn=False)
    f2, _ = q.evaluate(x, 7)
    assert f2[0] != f2[1]


@pytest.mark.parametrize("alg", ["DE/local-to-best/1", "GA"])
def test_resume_after_interruption_gives_identical_result(tmp_path, alg):
    full = make_solver(small_problem(), alg, pop_size=6, generations=6, seed=5).run()
    ck = tmp_path / "run.ckpt"

    def stop_at_3(s):
        return s.gen == 3
    with pytest.raises(StopIteration):
        make_solver(small_problem(), alg, pop_size=6, generations=6, seed=5, checkpoint=ck, callback=stop_at_3).run()
    assert ck.exists() and not (tmp_path / "run.ckpt.tmp").exists()
    resumed = make_solver(small_problem(), alg, pop_size=6, generations=6, seed=5, checkpoint=ck).run()
    assert np.array_equal(resumed.x, full.x) and resumed.fun == full.fun and resumed.nfev == full.nfev
    assert [h["best"] for h in resumed.history] == [h["best"] for h in full.history]


def test_mismatched_and_corrupt_checkpoints_are_refused(tmp_path):
    ck = tmp_path / "c.ckpt"
    make_solver(small_problem(), "DE/rand/1", pop_size=6, generations=2, seed=0, checkpoint=ck).run()
    with pytest.raises(CheckpointError, match="config hash"):
        make_solver(small_problem(), "DE/rand/1", pop_size=6, generations=2, seed=0, F=0.6, checkpoint=ck).run()
    ck.write_bytes(b"not a checkpoint")
    with pytest.raises(CheckpointError, match="corrupt"):
        make_solver(small_problem(), "DE/rand/1", pop_size=6, generations=2, seed=0, checkpoint=ck).run()


def test_tune_reevaluates_on_fresh_seeds():
    p = small_problem()
    rep = tune(p, "DE/rand/1", pop_size=6, generations=3, reeval_seeds=8, select_seeds=5, runners_up=2)
    assert rep.reeval_J.shape == (3, 8)
    search_seeds = set(np.concatenate([p.seeds(1, g, 2) for g in range(4)]).tolist())
    report, select = set(p.seeds(2, 0, 8).tolist()), set(p.seeds(4, 0, 5).tolist())
    assert not search_seeds & report and not search_seeds & select and not report & select
    # every distinct final member is a candidate; the chosen one has the lowest selection J,
    # and its reported J is its J on the report seeds (not the minimum over the candidates)
    assert rep.select_J.shape == (rep.select_x.shape[0], 5) and 2 <= rep.select_x.shape[0] <= 7
    i = int(np.argmin(rep.select_J.mean(axis=1)))
    np.testing.assert_array_equal(rep.x, rep.select_x[i])
    np.testing.assert_allclose(rep.J()[0], p.reevaluate(rep.x[None, :], 8)[0].mean(), rtol=1e-12)
    d = rep.to_dict()
    assert d["J_reeval_ci"][0] <= d["J_reeval"] <= d["J_reeval_ci"][1]


def test_scipy_baseline_runs_same_budget():
    p = small_problem()
    rep = tune(p, "scipy", pop_size=6, generations=3, reeval_seeds=4)
    assert rep.result.algorithm == "scipy" and np.isfinite(rep.J()[0])


@pytest.mark.parametrize("make,name", [
    (lambda: as_bounds([(0, 1), (2, 1), (0, 1)]), "bounds of Ki"),
    (lambda: as_bounds([]), "bounds"),
    (lambda: TuningProblem(LoopSpec.paper("P1"), "pid", bounds=[(0, 1)] * 5), "bounds"),
    (lambda: TuningProblem(LoopSpec.paper("P1"), "pi"), "controller"),
    (lambda: TuningProblem(LoopSpec.paper("P1"), repeats=0), "repeats"),
    (lambda: algorithm_name("DE/rand/2"), "algorithm"),
    (lambda: DESolver(small_problem(), "DE/rand/1", pop_size=3), "population"),
    (lambda: DESolver(small_problem(), "DE/rand/1", generations=0), "generations"),
    (lambda: GASolver(small_problem(), pop_size=4, elite=4), "elite count"),
    (lambda: GASolver(small_problem(), crossover="arithmetic"), "GA crossover"),
    (lambda: GASolver(small_problem(), mutation="uniform"), "GA mutation"),
    (lambda: GASolver(small_problem(), restart=1.5), "restart threshold"),
    (lambda: DESolver(small_problem(), "DE/rand/1", F=0.0), "F"),
], ids=["inverted", "empty", "wrong-dim", "controller", "repeats", "algorithm", "pop-too-small", "budget",
        "elite", "ga-crossover", "ga-mutation", "ga-restart", "F"])
def test_bad_tuner_input(make, name):
    with pytest.raises(NCSValueError) as ei:
        make()
    assert name in str(ei.value) and "expected" in str(ei.value)
