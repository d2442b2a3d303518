"""A real-coded genetic algorithm with the paper's settings (MATLAB ``ga`` defaults where it is silent).

Per generation, of ``n`` members: ``elite`` (2) pass unchanged with their values; of the other
``n - elite``, ``round(crossover_fraction * (n - elite))`` (0.8: 14 of 18) are children of scattered
crossover of two parents, the rest (4) are Gaussian mutants of one parent. Parents are chosen by
stochastic universal sampling on rank scaling (expectation proportional to 1/sqrt(rank)).

How this relates to MATLAB's ``ga`` (which the paper used): rank scaling, stochastic uniform
selection, elite count, crossover fraction and scattered crossover are MATLAB's defaults. MATLAB's
default mutation for bounded problems is "adaptive feasible"; here mutation is Gaussian with a
standard deviation of ``mutation_scale`` (0.1) of each parameter's range, shrinking linearly to 0
at the last generation (MATLAB's ``mutationgaussian`` with scale 0.1 and shrink 1), made feasible by
bounce-back. Elites are not re-evaluated, so a run costs ``n + generations * (n - elite)``
evaluations.
"""
from __future__ import annotations

import numpy as np

from ncs_core import validate as v

from .solver import Solver
from .strategies import bounce_back


class GASolver(Solver):
    algorithm = "GA"
    min_pop = 3

    def __init__(self, problem, elite: int = 2, crossover_fraction: float = 0.8, mutation_scale: float = 0.1,
                 **kw):
        self.elite = v.integer("elite count", elite, lo=0)
        self.crossover_fraction = v.real("crossover fraction", crossover_fraction, lo=0.0, hi=1.0)
        self.mutation_scale = v.positive("mutation scale", mutation_scale)
        super().__init__(problem, **kw)
        if self.elite >= self.pop_size:
            raise v.NCSValueError("elite count", f"fewer than the population ({self.pop_size})", self.elite)

    def _settings(self) -> dict:
        return {"elite": self.elite, "crossover_fraction": self.crossover_fraction,
                "mutation_scale": self.mutation_scale, "generations": self.generations}

    def _init_population(self) -> None:
        self.pop = self._uniform(self.pop_size)
        self.fit = self._evaluate(self.pop, 0)

    def _sus(self, n: int) -> np.ndarray:
        """Stochastic universal sampling of ``n`` parents on rank scaling."""
        order = np.argsort(self.fit, kind="stable")
        w = 1.0 / np.sqrt(np.arange(1, self.pop_size + 1))
        w = w / w.sum() * n
        edges = np.cumsum(w)
        pointers = self.rng.random() + np.arange(n)
        idx = np.searchsorted(edges, pointers, side="right")
        chosen = order[np.minimum(idx, self.pop_size - 1)]
        return self.rng.permutation(chosen)

    def _generation(self) -> None:
        n, rng = self.pop_size, self.rng
        b = self.problem.bounds
        order = np.argsort(self.fit, kind="stable")
        elites = order[: self.elite]
        n_kids = n - self.elite
        n_x = int(round(self.crossover_fraction * n_kids))
        n_m = n_kids - n_x
        parents = self._sus(2 * n_x + n_m)
        p1, p2 = self.pop[parents[:n_x]], self.pop[parents[n_x:2 * n_x]]
        mask = rng.random(p1.shape) < 0.5
        kids_x = np.where(mask, p1, p2)
        pm = self.pop[parents[2 * n_x:]]
        sigma = self.mutation_scale * (b[:, 1] - b[:, 0]) * (1.0 - self.gen / self.generations)
        kids_m = bounce_back(pm + sigma * rng.standard_normal(pm.shape), pm, b, rng)
        kids = np.vstack([kids_x, kids_m])
        f_kids = self._evaluate(kids, self.gen + 1) if kids.shape[0] else np.zeros(0)
        self.pop = np.vstack([self.pop[elites], kids])
        self.fit = np.concatenate([self.fit[elites], f_kids])
