"""Differential Evolution (Storn & Price 1997, J. Global Optim. 11, 341-359) on the noisy cost."""
from __future__ import annotations

import numpy as np

from ncs_core import validate as v

from .solver import Solver
from .strategies import NEEDS, STRATEGIES, binomial_crossover, bounce_back, draw_indices


class DESolver(Solver):
    """DE with a mutation rule from :data:`~ncs_tuner.strategies.STRATEGIES`, binomial crossover,
    bounce-back bounds and greedy one-to-one selection (a trial replaces its target if its J is
    not larger). Paper settings: 20 members, 200 generations, F = 0.85, CR = 0.5.

    Generation 0 evaluates a uniform random population; each later generation evaluates one
    trial per member, so a run costs ``pop_size * (generations + 1)`` evaluations.
    """

    def __init__(self, problem, strategy: str = "DE/rand/1", F: float = 0.85, CR: float = 0.5, **kw):
        if strategy not in STRATEGIES:
            raise v.NCSValueError("algorithm", "one of " + ", ".join(repr(s) for s in STRATEGIES) + ", 'GA'",
                                  strategy)
        self.strategy = strategy
        self.algorithm = strategy
        self.min_pop = NEEDS[strategy] + 1
        self.F = v.real("F", F, lo=0.0, hi=2.0, lo_open=True)
        self.CR = v.real("CR", CR, lo=0.0, hi=1.0)
        super().__init__(problem, **kw)

    def _settings(self) -> dict:
        return {"F": self.F, "CR": self.CR, "generations": self.generations}

    def _init_population(self) -> None:
        self.pop = self._uniform(self.pop_size)
        self.fit = self._evaluate(self.pop, 0)

    def _generation(self) -> None:
        rng = self.rng
        r = draw_indices(rng, self.pop_size, 3)
        best = int(np.argmin(self.fit))
        V = STRATEGIES[self.strategy](self.pop, best, r, self.F, rng)
        U = binomial_crossover(self.pop, V, self.CR, rng)
        U = bounce_back(U, self.pop, self.problem.bounds, rng)
        fU = self._evaluate(U, self.gen + 1)
        better = fU <= self.fit
        self.pop = np.where(better[:, None], U, self.pop)
        self.fit = np.where(better, fU, self.fit)
