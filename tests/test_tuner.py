"""DE, GA and CMA-ES: rules on hand-built populations, pairing, budgets, bounds, determinism,
resume, scipy's conventions, progress, bad input."""
from __future__ import annotations

import io

import numpy as np
import pytest
from scipy.optimize import Bounds

from ncs_core.errors import NCSTypeError, NCSValueError
from ncs_engine import LoopSpec
from ncs_tuner import DESolver, GASolver, TuningProblem, algorithm_name, make_solver, tune
from ncs_tuner import strategies as st
from ncs_tuner.checkpoint import CheckpointError
from ncs_tuner.cmaes import CMASolver
from ncs_tuner.problem import as_bounds
from ncs_tuner.ga import MUTATION_SCALES
from ncs_tuner.solver import CALLBACK_STOP
from ncs_tuner.tune import does_nothing, progress_printer, search_evaluations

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


@pytest.mark.parametrize("strategy,base", [
    ("DE/rand/1", "r0"), ("DE/local-to-best/1", "target"), ("DE/best/1 with jitter", "best"),
    ("DE/rand/1 with per-vector-dither", "r0"), ("DE/rand/1 with per-generation-dither", "r0"),
], ids=["rand1-r0", "local-to-best-target", "best-jitter-best", "dither-vector-r0", "dither-generation-r0"])
def test_base_vectors_are_deopt_m_origins(strategy, base):
    B = st.base_vectors(strategy, POP, BEST, R)
    want = {"r0": POP[R[:, 0]], "target": POP, "best": np.repeat(POP[BEST:BEST + 1], 5, 0)}[base]
    np.testing.assert_array_equal(B, want)


def test_bounce_back_is_deopt_m_toward_the_base():
    """deopt.m: above hi -> hi + u (base - hi); below lo -> lo + u (base - lo); inside kept."""
    b = np.array([[0.0, 10.0], [0.0, 10.0], [0.0, 10.0]])
    trial = np.array([[12.0, -3.0, 5.0]])
    base = np.array([[8.0, 4.0, 1.0]])
    U = st.bounce_back(trial, base, b, FixedRng(np.array([[0.25, 0.5, 0.9]])))
    np.testing.assert_allclose(U, [[10.0 + 0.25 * (8.0 - 10.0), 0.0 + 0.5 * (4.0 - 0.0), 5.0]])
    # toward the base, not the target: a base at the bound keeps the component at the bound
    U = st.bounce_back(np.array([[15.0, 1.0, 1.0]]), np.array([[10.0, 1.0, 1.0]]), b, np.random.default_rng(0))
    assert U[0, 0] == 10.0


def test_de_generation_bounces_toward_r0_not_the_target(monkeypatch):
    """A whole DE/rand/1 generation: the bound handling gets x_r0 as the base, and every bounced
    component lies between its bound and x_r0's value."""
    import ncs_tuner.de as de
    pop = np.array([[0.9, 0.1, 0.5], [0.1, 0.9, 0.5], [0.5, 0.5, 0.9], [0.95, 0.05, 0.1],
                    [0.05, 0.95, 0.2], [0.6, 0.4, 0.3]])
    s = DESolver(small_problem("pid", bounds=[(0, 1), (0, 1), (0, 1)]), "DE/rand/1", F=2.0, CR=1.0, pop_size=6, rng=0)
    s.pop, s.fit = pop.copy(), np.arange(6.0)
    seen = []

    def spy(trial, base, bounds, rng):
        out = st.bounce_back(trial, base, bounds, rng)
        seen.append((trial, base, out))
        return out
    monkeypatch.setattr(de, "bounce_back", spy)
    r = st.draw_indices(np.random.default_rng(0), 6, 3)             # the solver's first draw
    s._generation()
    trial, base, out = seen[0]
    np.testing.assert_array_equal(base, pop[r[:, 0]])
    hi, lo = trial > 1.0, trial < 0.0
    assert hi.any() and lo.any()                                   # F = 2 pushes components out
    assert np.all(out[hi] >= base[hi]) and np.all(out[hi] <= 1.0)
    assert np.all(out[lo] <= base[lo]) and np.all(out[lo] >= 0.0)


def small_problem(controller="pid", **kw):
    loop = LoopSpec.paper("P1").replace(grid=LoopSpec.paper("P1").grid.__class__(0.01, 0.001, 6.0))
    return TuningProblem(loop, controller, repeats=kw.pop("repeats", 2), **kw)


ALL = ["DE/rand/1", "DE/local-to-best/1", "DE/best/1 with jitter", "DE/rand/1 with per-vector-dither",
       "DE/rand/1 with per-generation-dither", "GA", "CMA-ES"]
IDS = ["rand1", "local-to-best", "best1-jitter", "dither-vector", "dither-generation", "ga", "cma-es"]


@pytest.mark.parametrize("alg", ["DE/rand/1", "DE/best/1 with jitter", "GA", "CMA-ES"],
                         ids=["rand1", "best1-jitter", "ga", "cma-es"])
def test_same_seed_same_result(alg):
    a = make_solver(small_problem(), alg, pop_size=6, generations=4, seed=3).run()
    b = make_solver(small_problem(), alg, pop_size=6, generations=4, seed=3).run()
    c = make_solver(small_problem(), alg, pop_size=6, generations=4, seed=4).run()
    assert np.array_equal(a.x, b.x) and a.fun == b.fun and a.nfev == b.nfev
    assert not np.array_equal(a.x, c.x)


@pytest.mark.parametrize("alg", ALL, ids=IDS)
def test_evaluations_respect_bounds(alg):
    seen = []
    p = small_problem("fopid", bounds=[(0, 5), (0, 3), (0, 1), (0.5, 1.0), (0.2, 0.9)])
    orig = p.evaluate

    def spy(X, g):
        seen.append(np.array(X))
        return orig(X, g)
    p.evaluate = spy
    make_solver(p, alg, pop_size=6, generations=5, seed=0).run()
    X = np.vstack(seen)
    assert np.all(X >= p.bounds[:, 0]) and np.all(X <= p.bounds[:, 1])


def _spy(p):
    """Record every (X, generation) the problem evaluates."""
    calls = []
    orig = p.evaluate

    def spy(X, g):
        calls.append((np.array(X), g))
        return orig(X, g)
    p.evaluate = spy
    return calls


@pytest.mark.parametrize("alg", ["DE/rand/1", "DE/best/1 with jitter", "GA"], ids=["rand1", "best1-jitter", "ga"])
def test_paired_kept_members_are_scored_on_this_generations_seeds(alg):
    """Like with like: after every generation each member's value is its J on that generation's
    seeds (the targets / elites were re-evaluated with their challengers), never an older value."""
    p = small_problem()
    calls = _spy(p)
    seen_fit = []
    s = make_solver(p, alg, pop_size=6, generations=4, seed=1,
                    callback=lambda s: seen_fit.append((s.gen, s.pop.copy(), s.fit.copy())))
    s.run()
    fresh = small_problem()
    for g, pop, fit in seen_fit:
        np.testing.assert_array_equal(fit, fresh.evaluate(pop, g)[0])
    gens = [g for _, g in calls]
    assert gens == list(range(5))                                 # one batch per generation: one seed set


@pytest.mark.parametrize("alg,paired,per_gen", [
    ("DE/rand/1", True, 12), ("DE/rand/1", False, 6), ("GA", True, 6), ("GA", False, 4), ("CMA-ES", True, 6),
], ids=["de-paired", "de-unpaired", "ga-paired", "ga-unpaired", "cma-es"])
def test_budget_counts_every_evaluation(alg, paired, per_gen):
    p = small_problem()
    calls = _spy(p)
    r = make_solver(p, alg, pop_size=6, generations=5, seed=0, **({} if alg == "CMA-ES" else {"paired": paired})).run()
    n = sum(X.shape[0] for X, _ in calls)
    assert r.nfev == n == 6 + 5 * per_gen == search_evaluations(alg, 6, 5, paired)
    assert r.episodes == p.episodes == n * p.repeats and r.nit == 5


@pytest.mark.parametrize("alg", ALL + ["scipy", "scipy-best1bin"], ids=IDS + ["scipy", "scipy-best1bin"])
def test_max_evals_is_an_equal_budget(alg):
    """Every algorithm stops before a generation that would pass the budget, and counts what it spent."""
    p = small_problem()
    calls = _spy(p)
    rep = tune(p, alg, pop_size=6, generations=1000, max_evals=40, reeval_seeds=2, select_seeds=2, runners_up=0)
    n = sum(np.atleast_2d(X).shape[0] for X, _ in calls)
    cost = 12 if alg.startswith("DE") else 6
    assert rep.nfev == n and 40 - cost < n <= 40
    assert rep.result.episodes == n * p.repeats


def test_unpaired_de_never_loses_its_best():
    r = make_solver(small_problem(), "DE/rand/1", pop_size=6, generations=5, seed=0, paired=False).run()
    best = [h["best"] for h in r.history]
    assert all(b2 <= b1 for b1, b2 in zip(best, best[1:]))  # greedy selection on stored values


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


def test_ga_blend_children_past_a_bound_bounce_toward_the_first_parent():
    """A child beyond a bound lands between the bound and its first parent, never on the bound
    (clipping made exact zeros: the open loop)."""
    s = _hand_built_ga(alpha=0.5)
    p1 = np.repeat(np.array([[0.2, 9.8, 0.5]]), 4000, 0)
    p2 = np.repeat(np.array([[2.0, 8.0, 0.5]]), 4000, 0)           # widened: [-0.7, 2.9], [7.1, 10.7]
    k = s._crossover(p1, p2)
    assert np.all(k[:, 0] > 0.0) and np.all(k[:, 1] < 10.0)        # never exactly on the bound
    low = k[:, 0] < 0.2                                               # bounced (or drawn) below p1
    assert low.any() and np.all(k[low, 0] > 0.0)
    assert np.all(k >= s.problem.bounds[:, 0]) and np.all(k <= s.problem.bounds[:, 1])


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
    g = _hand_built_ga(mutation="gaussian")
    assert g.mutation_scale == MUTATION_SCALES["gaussian"] == 1.0 and g.mutation_shrink == 1.0  # MATLAB's
    g = _hand_built_ga(mutation="gaussian", mutation_scale=0.1)
    g.gen, g.generations = 9, 100              # generation 10: MATLAB's sigma_k = sigma_{k-1} (1 - k/G)
    shrink = np.prod([1.0 - k / 100 for k in range(1, 11)])          # 0.5783
    d = g._mutate(pm) - pm
    np.testing.assert_allclose(d.std(axis=0), 0.1 * shrink * np.array([10.0, 10.0, 1.0]), rtol=0.03)
    g.gen = 99                                                        # the last generation: no step
    np.testing.assert_array_equal(g._mutate(pm[:10]), pm[:10])


@pytest.mark.parametrize("paired,cost", [(True, 4), (False, 2)], ids=["paired", "unpaired"])
def test_ga_restarts_a_converged_population_keeping_the_elites(paired, cost):
    """Spread below 1 % of every range: the next generation keeps the two elites and replaces the
    rest, half uniform over the bounds, half near the best; one generation's evaluations."""
    s = _hand_built_ga(restart=0.01, elite=2, paired=paired)
    s.pop = np.array([[2.0, 2.0, 0.2], [2.01, 2.0, 0.2], [2.0, 2.02, 0.2], [2.0, 2.0, 0.201]])
    s.fit = np.array([4.0, 3.0, 2.0, 1.0])
    s.gen, s.generations = 10, 100
    assert s.converged()
    nfev = s.nfev
    s._generation()
    np.testing.assert_array_equal(s.pop[:2], [[2.0, 2.0, 0.201], [2.0, 2.02, 0.2]])  # the elites, best first
    assert s.nfev == nfev + cost and s.restarts == [11]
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


@pytest.mark.parametrize("alg", ["DE/local-to-best/1", "GA", "CMA-ES"], ids=["local-to-best", "ga", "cma-es"])
def test_resume_after_interruption_gives_identical_result(tmp_path, alg):
    full = make_solver(small_problem(), alg, pop_size=6, generations=6, seed=5).run()
    ck = tmp_path / "run.ckpt"

    def stop_at_3(s):
        return s.gen == 3
    part = make_solver(small_problem(), alg, pop_size=6, generations=6, seed=5, checkpoint=ck,
                       callback=stop_at_3).run()
    assert part.nit == 3 and not part.success and part.message == CALLBACK_STOP
    assert ck.exists() and not (tmp_path / "run.ckpt.tmp").exists()
    solver = make_solver(small_problem(), alg, pop_size=6, generations=6, seed=5, checkpoint=ck)
    resumed = solver.run()
    assert solver.first_gen == 4                                    # this process's pace starts there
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


@pytest.mark.parametrize("alg", ["scipy", "scipy-best1bin"], ids=["rand1bin", "best1bin"])
def test_scipy_baseline_counts_evaluations_like_our_de(alg):
    """nfev counts candidates (not vectorised calls): the unpaired DE's count for the same budget."""
    p = small_problem()
    calls = _spy(p)
    rep = tune(p, alg, pop_size=6, generations=3, reeval_seeds=4, select_seeds=2)
    n = sum(np.atleast_2d(X).shape[0] for X, _ in calls)
    assert rep.result.algorithm == alg and rep.nfev == n == 6 * (1 + 3) == search_evaluations("DE/rand/1", 6, 3, False)
    assert rep.nit == 3 and rep.result.episodes == n * 2
    assert sorted(set(g for _, g in calls)) == [0, 1, 2, 3]       # one seed set per generation (CRN within it)


@pytest.mark.parametrize("alg", ALL + ["scipy", "scipy-best1bin"], ids=IDS + ["scipy", "scipy-best1bin"])
def test_callback_returning_true_stops_and_returns_the_result(alg):
    rep = tune(small_problem(), alg, pop_size=6, generations=50, reeval_seeds=2, select_seeds=2,
               callback=lambda s: s.gen >= 2)
    assert rep.nit == 2 and not rep.result.success and rep.result.message == CALLBACK_STOP
    assert np.isfinite(rep.fun)


@pytest.mark.parametrize("alg", ["DE/rand/1", "GA", "CMA-ES", "scipy", "scipy-best1bin"],
                         ids=["rand1", "ga", "cma-es", "scipy", "scipy-best1bin"])
def test_low_equal_high_fixes_a_parameter(alg):
    """A PI tuning: Kd in (0, 0) is never anything but 0; given as scipy.optimize.Bounds."""
    p = small_problem("pid", bounds=Bounds([0, 0, 0], [10, 10, 0]))
    calls = _spy(p)
    rep = tune(p, alg, pop_size=6, generations=3, reeval_seeds=2, select_seeds=2)
    X = np.vstack([np.atleast_2d(X) for X, _ in calls])
    assert np.all(X[:, 2] == 0.0) and rep.x[2] == 0.0
    assert np.ptp(X[:, 0]) > 0 and np.ptp(X[:, 1]) > 0


def test_scipy_bounds_and_pairs_are_the_same_bounds():
    np.testing.assert_array_equal(as_bounds(Bounds([0, 1, 2], [3, 4, 5]), 3), [[0, 3], [1, 4], [2, 5]])
    np.testing.assert_array_equal(as_bounds(Bounds(0, 7), 3), [[0, 7]] * 3)


def test_report_has_scipy_fields_and_named_parameters():
    p = small_problem("fopid", bounds=[(0, 5), (0, 3), (0, 1), (0.5, 1.0), (0.2, 0.9)])
    rep = tune(p, "CMA-ES", pop_size=6, generations=3, reeval_seeds=4, select_seeds=2)
    d = rep.to_dict()
    assert d["params"] == dict(zip(["Kp", "Ki", "Kd", "lambda", "mu"], rep.x.tolist()))
    assert d["fun"] == rep.fun == rep.J()[0] and d["nfev"] == rep.nfev == 6 * 4 and d["nit"] == 3
    assert isinstance(d["success"], bool) and isinstance(d["message"], str) and d["message"]
    assert rep.result.population.shape == (7, 5) and np.isnan(rep.result.fitness[-1])  # + the CMA mean


def test_one_seed_argument():
    """The optimiser's generator comes from the problem's seed unless rng (alias seed) is given."""
    a = make_solver(small_problem(seed=7), "DE/rand/1", pop_size=6, generations=2).run()
    b = make_solver(small_problem(seed=7), "DE/rand/1", pop_size=6, generations=2, rng=7).run()
    c = make_solver(small_problem(seed=7), "DE/rand/1", pop_size=6, generations=2, seed=7).run()
    d = make_solver(small_problem(seed=7), "DE/rand/1", pop_size=6, generations=2, rng=np.random.default_rng(8)).run()
    assert np.array_equal(a.x, b.x) and np.array_equal(a.x, c.x) and not np.array_equal(a.x, d.x)
    with pytest.raises(NCSValueError, match="not both"):
        make_solver(small_problem(), "DE/rand/1", rng=1, seed=1)


@pytest.mark.parametrize("x,J,reason", [
    ([0.0, 0.0, 0.0, 1.0, 1.0], 20.0, "all-zero gains"),
    ([2.6, 1.3, 0.05, 1.0, 1.0], "1.5 P", "diverged"),
    ([2.6, 1.3, 0.05, 1.0, 1.0], 20.0, None),
], ids=["zero-gains", "penalty", "a-controller"])
def test_a_result_that_does_nothing_is_said_so(x, J, reason):
    prob = small_problem("fopid")
    if J == "1.5 P":  # a mean J between the loop's penalty P and 2 P: it diverged on every seed
        J = 1.5 * prob.loop.penalty
    got = does_nothing(prob, np.array(x), J)
    assert got is None if reason is None else reason in got


def test_a_tuning_that_finds_nothing_reports_it():
    """Bounds that hold only the open loop (every gain at most 1e-9): nothing stabilises P1."""
    p = small_problem("pid", bounds=[(0, 1e-9), (0, 1e-9), (0, 0)])
    rep = tune(p, "DE/rand/1", pop_size=6, generations=2, reeval_seeds=2, select_seeds=2)
    assert not rep.success and rep.message.startswith("no stabilising controller found")


class _FakeSolver:
    def __init__(self, history, gen, first_gen=0, generations=20):
        self.history, self.gen, self.generations, self.first_gen = history, gen, generations, first_gen
        self.fit, self.done = np.array([1.0]), False

    def remaining_generations(self):
        return self.generations - self.gen


def test_progress_shows_start_up_apart_and_the_steady_pace():
    """Generation 0 took 100 s (compiling): no time left is printed from it; later, the pace of the
    last generations (1 s and 10 evaluations each) gives 10 evaluations/s and 1 s per generation left."""
    h = [{"gen": 0, "seconds": 100.0, "nfev": 10}]
    out = io.StringIO()
    cb = progress_printer(out, every=1, window=3)
    cb(_FakeSolver(h, 0))
    assert "start-up 100.0 s" in out.getvalue() and "left" not in out.getvalue()
    h += [{"gen": g, "seconds": 100.0 + g, "nfev": 10 + 10 * g} for g in range(1, 6)]
    out.seek(0), out.truncate()
    cb(_FakeSolver(h, 5))
    assert "10 evals/s" in out.getvalue() and "15.0 s left" in out.getvalue()
    h += [{"gen": 6, "seconds": 500.0, "nfev": 70}]                  # resumed at 6: a new start-up
    out.seek(0), out.truncate()
    cb(_FakeSolver(h, 6, first_gen=6))
    assert "start-up 395.0 s" in out.getvalue() and "left" not in out.getvalue()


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
    (lambda: as_bounds([(1, 1), (2, 2), (0, 0)]), "bounds"),
    (lambda: CMASolver(small_problem(), pop_size=3), "population"),
    (lambda: CMASolver(small_problem(), sigma0=0.0), "sigma0"),
    (lambda: CMASolver(small_problem(bounds=[(0, 1), (0, 0), (0, 0)])), "bounds"),
    (lambda: make_solver(small_problem(), "DE/rand/1", max_evals=0), "evaluation budget"),
    (lambda: make_solver(small_problem(), "scipy"), "algorithm"),
], ids=["inverted", "empty", "wrong-dim", "controller", "repeats", "algorithm", "pop-too-small", "budget",
        "elite", "ga-crossover", "ga-mutation", "ga-restart", "F", "all-fixed", "cma-pop", "cma-sigma0",
        "cma-one-free", "max-evals", "scipy-solver"])
def test_bad_tuner_input(make, name):
    with pytest.raises(NCSValueError) as ei:
        make()
    assert name in str(ei.value) and "expected" in str(ei.value)


def test_paired_must_be_a_flag():
    with pytest.raises(NCSTypeError, match="paired"):
        DESolver(small_problem(), paired="yes")


def test_ncs_tune_says_no_stabilising_controller_found_and_exits_3(tmp_path, capsys):
    """Bounds that hold only the open loop: `ncs tune` does not print a tuned controller."""
    import json
    from ncs_cli.cli import main as ncs
    out = tmp_path / "tune"
    rc = ncs(["tune", "--controller", "pid", "--bounds", "0", "1e-9", "0", "1e-9", "0", "0", "--horizon", "2",
              "--algorithm", "CMA-ES", "--generations", "1", "--population", "4", "--repeats", "1",
              "--reeval-seeds", "2", "--select-seeds", "2", "--out", str(out)])
    cap = capsys.readouterr()
    assert rc == 3
    assert "ncs tune: no stabilising controller found: the best candidate" in cap.err
    assert "\nbest PID" not in cap.out
    d = json.loads((out / "result.json").read_text())
    assert d["success"] is False and d["message"].startswith("no stabilising controller found")
    assert set(d["params"]) == {"Kp", "Ki", "Kd"} and d["params"]["Kd"] == 0.0


@pytest.mark.parametrize("argv,opt", [
    (["--algorithm", "CMA-ES", "--F", "0.5"], "--F"),
    (["--algorithm", "GA", "--cma-sigma0", "0.2"], "--cma-sigma0"),
    (["--algorithm", "CMA-ES", "--unpaired"], "--unpaired"),
    (["--algorithm", "scipy-best1bin", "--CR", "0.9"], "--CR"),
], ids=["cma-F", "ga-sigma0", "cma-unpaired", "best1bin-CR"])
def test_ncs_tune_refuses_options_the_algorithm_ignores(argv, opt, capsys):
    from ncs_cli.cli import main as ncs
    assert ncs(["tune", "--generations", "1"] + argv) == 2
    err = capsys.readouterr().err
    assert opt in err and "expected" in err


def test_cma_es_scores_each_generation_on_one_seed_set_inside_the_box():
    """CMA-ES: one batch of lambda candidates per generation, on that generation's seeds (CRN within
    it), every candidate inside the bounds, the distribution's mean offered to the selection."""
    p = small_problem("fopid", bounds=[(0, 5), (0, 3), (0, 1), (0.5, 1.0), (0.2, 0.9)])
    calls = _spy(p)
    s = CMASolver(p, pop_size=6, generations=4, rng=2)
    r = s.run()
    assert [g for _, g in calls] == [0, 1, 2, 3, 4] and all(X.shape == (6, 5) for X, _ in calls)
    X = np.vstack([X for X, _ in calls])
    assert np.all(X >= p.bounds[:, 0]) and np.all(X <= p.bounds[:, 1])
    np.testing.assert_array_equal(r.population[-1], s.mean)
    assert np.all(s.mean >= p.bounds[:, 0]) and np.all(s.mean <= p.bounds[:, 1])
