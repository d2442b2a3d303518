"""``tune``: a thin public function over the solvers, with honest re-evaluation of the winner."""
from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ncs_core import validate as v
from ncs_engine import mean_ci

from .de import DESolver
from .ga import CROSSOVERS, MUTATIONS, RESTART, GASolver
from .problem import SELECT, TuningProblem
from .solver import Solver, TuneResult
from .strategies import STRATEGIES

ALGORITHMS = tuple(STRATEGIES) + ("GA", "scipy")
#: Fresh seeds on which a tuned controller is reported, and seeds on which the final candidates
#: are compared to choose it (docs/tuning.md, "Honest reporting"): 500 report seeds put the
#: 95 % CI of a P1 row at about +-0.14 % of J (100 gave +-0.3 %, as wide as the margins by which
#: rows are judged against the paper); the choice compares candidates on common seeds, so 100 do.
REEVAL_SEEDS = 500
SELECT_SEEDS = 100

_ALIASES = {
    "de/rand/1": "DE/rand/1", "rand1": "DE/rand/1",
    "de/local-to-best/1": "DE/local-to-best/1", "local-to-best": "DE/local-to-best/1",
    "de/best/1/jitter": "DE/best/1 with jitter", "best1-jitter": "DE/best/1 with jitter",
    "de/rand/1/dither-vector": "DE/rand/1 with per-vector-dither", "dither-vector": "DE/rand/1 with per-vector-dither",
    "de/rand/1/dither-generation": "DE/rand/1 with per-generation-dither",
    "dither-generation": "DE/rand/1 with per-generation-dither",
    "ga": "GA", "scipy": "scipy", "scipy-de": "scipy",
}


def algorithm_name(name: str) -> str:
    """Canonical name of an algorithm (accepts the paper's names and short aliases)."""
    if name in ALGORITHMS:
        return name
    key = name.lower()
    if key in _ALIASES:
        return _ALIASES[key]
    raise v.NCSValueError("algorithm", "one of " + ", ".join(repr(a) for a in ALGORITHMS) +
                          " (or " + ", ".join(sorted(_ALIASES)) + ")", name)


@dataclass
class TuneReport:
    """A search's result, the choice among its final candidates, and the report on fresh seeds.

    Attributes
    ----------
    result : TuneResult
        The search itself.
    reeval_x : array (k, d)
        The chosen controller (row 0) and its runners-up, in the order of their selection J.
    reeval_J : array (k, n_seeds)
        Their J on the report's fresh seeds (never used by the search or the selection).
    n_seeds : int
        Report seeds per candidate.
    select_x, select_J : arrays (m, d), (m, select_seeds)
        Every distinct candidate of the final population and its J on the selection seeds.
    """

    result: TuneResult
    reeval_x: np.ndarray
    reeval_J: np.ndarray                # (k, n_seeds)
    n_seeds: int
    select_x: np.ndarray | None = None
    select_J: np.ndarray | None = None
    extra: dict = field(default_factory=dict)

    @property
    def best_index(self) -> int:
        """Index (into reeval_x) of the chosen controller: 0, the lowest selection J."""
        return 0

    @property
    def x(self) -> np.ndarray:
        return self.reeval_x[self.best_index]

    def J(self, i: int | None = None) -> tuple[float, float, float]:
        """Mean J on the report seeds and its 95% CI of candidate ``i`` (default: the chosen one)."""
        return mean_ci(self.reeval_J[self.best_index if i is None else i])

    def to_dict(self) -> dict:
        mu, lo, hi = self.J()
        r = self.result
        sel = self.select_J.mean(axis=1) if self.select_J is not None else None
        return {"algorithm": r.algorithm, "x": self.x.tolist(), "J_reeval": mu, "J_reeval_ci": [lo, hi],
                "x_search": r.x.tolist(), "J_search": r.fun,
                "J_select": None if sel is None else float(sel.min()),
                "select_seeds": 0 if self.select_J is None else int(self.select_J.shape[1]),
                "candidates": 0 if self.select_x is None else int(self.select_x.shape[0]),
                "runners_up": [{"x": x.tolist(), "J_reeval": float(j.mean())}
                               for x, j in zip(self.reeval_x, self.reeval_J)],
                "nfev": r.nfev, "nit": r.nit, "episodes": r.episodes, "seconds": r.seconds,
                "reeval_seeds": self.n_seeds, "history": r.history, **self.extra}


def progress_printer(stream=sys.stderr, every: int = 10) -> Callable[[Solver], None]:
    """A callback printing generation, best J, evaluations per second and time left."""
    def cb(s: Solver) -> None:
        if s.gen % every and not s.done:
            return
        el = s.elapsed
        rate = s.nfev / el if el > 0 else float("nan")
        left = (s.generations - s.gen) * (el / max(s.gen, 1))
        print(f"  gen {s.gen:4d}/{s.generations}  best J {s.fit.min():10.4f}  {rate:7.0f} evals/s  "
              f"{left:6.1f} s left", file=stream, flush=True)
    return cb


def make_solver(problem: TuningProblem, algorithm: str = "DE/rand/1", *, pop_size: int = 20,
                generations: int = 200, F: float = 0.85, CR: float = 0.5, seed: int = 0,
                callback=None, checkpoint: str | Path | None = None, elite: int = 2,
                crossover_fraction: float = 0.8, ga_crossover: str = CROSSOVERS[0],
                ga_mutation: str = MUTATIONS[0], ga_mutation_scale: float | None = None,
                ga_restart: float = RESTART) -> Solver:
    name = algorithm_name(algorithm)
    common = dict(pop_size=pop_size, generations=generations, rng=np.random.default_rng(seed),
                  callback=callback, checkpoint=checkpoint)
    if name == "GA":
        return GASolver(problem, elite=elite, crossover_fraction=crossover_fraction, crossover=ga_crossover,
                        mutation=ga_mutation, mutation_scale=ga_mutation_scale, restart=ga_restart, **common)
    if name == "scipy":
        raise v.NCSValueError("algorithm", "a solver of this package (use scipy_baseline for 'scipy')", name)
    return DESolver(problem, name, F=F, CR=CR, **common)


def check_budget(problem: TuningProblem, *, pop_size: int = 20, generations: int = 200,
                 reeval_seeds: int = REEVAL_SEEDS, select_seeds: int = SELECT_SEEDS, runners_up: int = 4,
                 seed: int = 0, plot_seeds: int = 0) -> dict:
    """Check a tuning run's settings and its whole budget against the stated limits
    (:mod:`ncs_core.limits`) before anything is run; returns the estimate.

    The episodes: ``(generations + 1) * pop_size * repeats`` in the search, up to ``pop_size + 1``
    candidates on ``select_seeds``, ``runners_up + 1`` on ``reeval_seeds`` (and ``plot_seeds``
    recorded for a plot); the largest of these batches is held in memory at once.
    """
    from ncs_engine.engine import check_resources
    if not isinstance(problem, TuningProblem):
        raise v.NCSTypeError("problem", "a TuningProblem", problem)
    pop_size = v.integer("population", pop_size, lo=1)
    generations = v.integer("generations", generations, lo=1)
    reeval_seeds = v.integer("reeval seeds", reeval_seeds, lo=2)
    select_seeds = v.integer("selection seeds", select_seeds, lo=2)
    v.integer("seed", seed, lo=0, hi=2**63 - 1)
    R = problem.repeats
    batches = {"search": pop_size * R, "selection": (pop_size + 1) * select_seeds,
               "report": (runners_up + 1) * reeval_seeds}
    episodes = (generations + 1) * batches["search"] + batches["selection"] + batches["report"] + plot_seeds
    what = max(batches, key=batches.get)
    check_resources(problem.loop, batches[what], what=f"tuning's {what} batch")
    check_resources(problem.loop, 1, what="tuning", episodes=episodes)
    if plot_seeds:
        check_resources(problem.loop, plot_seeds, record=True, what="the response plot")
    return {"episodes": episodes, "batches": batches}


def tune(problem: TuningProblem, algorithm: str = "DE/rand/1", *, pop_size: int = 20, generations: int = 200,
         F: float = 0.85, CR: float = 0.5, seed: int = 0, callback=None, checkpoint: str | Path | None = None,
         reeval_seeds: int = REEVAL_SEEDS, select_seeds: int = SELECT_SEEDS, runners_up: int = 4, **kw) -> TuneReport:
    """Tune a controller, choose among the final candidates, report the choice on fresh seeds.

    Parameters
    ----------
    problem : TuningProblem
    algorithm : str
        One of :data:`ALGORITHMS` (the paper's five DE variants, ``"GA"``, or ``"scipy"`` for the
        ``scipy.optimize.differential_evolution`` baseline).
    pop_size, generations, F, CR : paper settings by default (20, 200, 0.85, 0.5).
    seed : int
        Seeds the optimiser's generator (episode seeds come from ``problem.seed``).
    checkpoint : path, optional
        Written atomically after every generation; an existing one is resumed.
    reeval_seeds : int
        Fresh seeds on which the chosen controller (and ``runners_up`` others) is reported
        (default :data:`REEVAL_SEEDS`).
    select_seeds : int
        Seeds (a third set, default :data:`SELECT_SEEDS`) on which every distinct member of the
        final population is evaluated to choose the controller.

    Notes
    -----
    In-search values are noisy minima (the search keeps what was lucky), so the controller is
    chosen again after the search: every distinct member of the final population (and the
    search's own best) is run on ``select_seeds`` common seeds and the lowest mean wins. The
    figure reported is that controller's mean J on ``reeval_seeds`` further seeds, used by
    neither the search nor the choice, so it is not biased low by either.
    """
    check_budget(problem, pop_size=pop_size, generations=generations, reeval_seeds=reeval_seeds,
                 select_seeds=select_seeds, runners_up=runners_up, seed=seed)
    select_seeds = v.integer("selection seeds", select_seeds, lo=2)
    name = algorithm_name(algorithm)
    if name == "scipy":
        res = scipy_baseline(problem, pop_size=pop_size, generations=generations, F=F, CR=CR, seed=seed,
                             callback=callback)
    else:
        res = make_solver(problem, name, pop_size=pop_size, generations=generations, F=F, CR=CR, seed=seed,
                          callback=callback, checkpoint=checkpoint, **kw).run()
    C = [res.x]
    for i in np.argsort(res.fitness, kind="stable"):
        if not any(np.allclose(res.population[i], x) for x in C):
            C.append(res.population[i])
    C = np.array(C)
    Jsel = problem.reevaluate(C, select_seeds, purpose=SELECT)
    order = np.argsort(Jsel.mean(axis=1), kind="stable")
    X = C[order[: runners_up + 1]]
    Jre = problem.reevaluate(X, reeval_seeds)
    return TuneReport(res, X, Jre, reeval_seeds, C, Jsel)


def scipy_baseline(problem: TuningProblem, *, pop_size: int = 20, generations: int = 200, F: float = 0.85,
                   CR: float = 0.5, seed: int = 0, callback=None) -> TuneResult:
    """``scipy.optimize.differential_evolution`` (rand1bin, polish off) on the same noisy cost.

    The same budget: a ``pop_size`` initial population drawn like ours, ``generations`` further
    generations, F and CR as ours, ``repeats`` episodes per evaluation with the same CRN scheme
    (one set of seeds per call of the vectorised objective, i.e. per generation).
    """
    from scipy.optimize import differential_evolution

    rng = np.random.default_rng(seed)
    lo, hi = problem.bounds[:, 0], problem.bounds[:, 1]
    init = lo + rng.random((pop_size, lo.size)) * (hi - lo)
    calls = {"n": 0, "nfev": 0}
    history: list = []
    t0 = time.perf_counter()

    def f(X):  # X: (d, S)
        J, _ = problem.evaluate(X.T, calls["n"])
        calls["n"] += 1
        calls["nfev"] += X.shape[1]
        return J

    def cb(intermediate_result):
        history.append({"gen": len(history) + 1, "best": float(intermediate_result.fun), "mean": float("nan"),
                        "nfev": calls["nfev"], "seconds": time.perf_counter() - t0})

    r = differential_evolution(f, problem.bounds, strategy="rand1bin", maxiter=generations, init=init,
                               mutation=F, recombination=CR, polish=False, rng=rng, vectorized=True,
                               updating="deferred", tol=0.0, atol=0.0, callback=cb)
    return TuneResult(np.asarray(r.x), float(r.fun), int(r.nfev), int(r.nit), np.asarray(r.population),
                      np.asarray(r.population_energies), history, "scipy", problem.episodes,
                      time.perf_counter() - t0)
