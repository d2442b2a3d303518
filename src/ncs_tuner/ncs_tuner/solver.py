"""The solver object: one generation per :meth:`Solver.step`, an injected random generator,
a callback after each generation, checkpoints, and a :class:`TuneResult`.

Modelled on ``scipy.optimize.differential_evolution``'s solver: a thin public function
(:func:`ncs_tuner.tune`) over an object that advances one generation per call.
"""
from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from ncs_core import validate as v

from . import checkpoint as ck
from .problem import TuningProblem


@dataclass
class TuneResult:
    """Outcome of a search.

    Attributes
    ----------
    x : array
        Best parameters by the search's own (noisy) values.
    fun : float
        Their in-search mean J: the lowest noisy value seen, biased low (what the paper reports).
    nfev : int
        Candidate evaluations (each of ``repeats`` episodes).
    nit : int
        Generations completed.
    population, fitness : arrays
        Final population and its in-search values.
    history : list of dict
        Per generation: ``gen``, ``best``, ``mean``, ``nfev``, ``seconds``.
    """

    x: np.ndarray
    fun: float
    nfev: int
    nit: int
    population: np.ndarray
    fitness: np.ndarray
    history: list = field(default_factory=list)
    algorithm: str = ""
    episodes: int = 0
    seconds: float = 0.0


class Solver:
    """Base class: subclasses implement :meth:`_init_population` and :meth:`_generation`."""

    algorithm = "base"
    min_pop = 2

    def __init__(self, problem: TuningProblem, pop_size: int = 20, generations: int = 200,
                 rng: np.random.Generator | int | None = 0,
                 callback: Callable[["Solver"], bool | None] | None = None,
                 checkpoint: str | Path | None = None):
        self.problem = problem
        self.pop_size = v.integer("population", pop_size, lo=1)
        if self.pop_size < self.min_pop:
            raise v.NCSValueError("population", f"at least {self.min_pop} members for {self.algorithm}",
                                  self.pop_size)
        self.generations = v.integer("generations", generations, lo=1)
        if rng is None or isinstance(rng, (int, np.integer)):
            rng = np.random.default_rng(rng)
        if not isinstance(rng, np.random.Generator):
            raise v.NCSTypeError("rng", "a numpy.random.Generator or an int seed", rng)
        self.rng = rng
        self.callback = callback
        self.checkpoint = Path(checkpoint) if checkpoint else None
        self.pop: np.ndarray | None = None
        self.fit: np.ndarray | None = None
        self.gen = 0
        self.nfev = 0
        self.history: list[dict] = []
        self._t0 = time.perf_counter()
        self._elapsed = 0.0

    # -- configuration identity (for checkpoints) --
    def config(self) -> dict:
        return {"algorithm": self.algorithm, "pop_size": self.pop_size, "problem": self.problem.describe(),
                **self._settings()}

    def _settings(self) -> dict:
        return {}

    # -- stepping --
    @property
    def done(self) -> bool:
        return self.gen >= self.generations

    def step(self) -> str:
        """Advance one generation (the first call evaluates the initial population).

        Returns ``"running"`` or ``"finished"``.
        """
        if self.done:
            return "finished"
        if self.pop is None:
            self._init_population()
        else:
            self._generation()
            self.gen += 1
        i = int(np.argmin(self.fit))
        self.history.append({"gen": self.gen, "best": float(self.fit[i]), "mean": float(np.mean(self.fit)),
                             "nfev": self.nfev, "seconds": self.elapsed})
        self._save()
        if self.callback is not None and self.callback(self) is True:
            raise StopIteration("stopped by callback")
        return "finished" if self.done else "running"

    @property
    def elapsed(self) -> float:
        return self._elapsed + (time.perf_counter() - self._t0)

    def run(self) -> TuneResult:
        self._resume()
        while self.step() == "running":
            pass
        return self.result()

    def result(self) -> TuneResult:
        i = int(np.argmin(self.fit))
        return TuneResult(self.pop[i].copy(), float(self.fit[i]), self.nfev, self.gen, self.pop.copy(),
                          self.fit.copy(), list(self.history), self.algorithm, self.problem.episodes, self.elapsed)

    def _evaluate(self, X: np.ndarray, index: int) -> np.ndarray:
        f, _ = self.problem.evaluate(X, index)
        self.nfev += X.shape[0]
        return f

    def _uniform(self, n: int) -> np.ndarray:
        lo, hi = self.problem.bounds[:, 0], self.problem.bounds[:, 1]
        return lo + self.rng.random((n, lo.size)) * (hi - lo)

    # -- checkpoints --
    def _save(self) -> None:
        if self.checkpoint is None:
            return
        meta = {"config_hash": ck.config_hash(self.config()), "gen": self.gen, "nfev": self.nfev,
                "history": self.history, "rng": self.rng.bit_generator.state, "elapsed": self.elapsed,
                "episodes": self.problem.episodes, "extra": self._extra_state()}
        ck.save(self.checkpoint, {"pop": self.pop, "fit": self.fit}, json.loads(json.dumps(meta, default=int)))

    def _resume(self) -> bool:
        if self.checkpoint is None or not self.checkpoint.exists():
            return False
        arrays, meta = ck.load(self.checkpoint, ck.config_hash(self.config()))
        try:
            pop, fit = arrays["pop"], arrays["fit"]
            if pop.shape != (self.pop_size, self.problem.dim) or fit.shape != (self.pop_size,):
                raise KeyError("shape")
            self.rng.bit_generator.state = meta["rng"]
            self.pop, self.fit = pop, fit
            self.gen, self.nfev, self.history = int(meta["gen"]), int(meta["nfev"]), list(meta["history"])
            self._elapsed = float(meta["elapsed"])
            self.problem.episodes = int(meta["episodes"])
            self._load_extra(meta.get("extra", {}))
        except (KeyError, TypeError, ValueError) as exc:
            raise ck.CheckpointError("checkpoint", "a complete checkpoint of this run",
                                     f"{self.checkpoint} missing or malformed {exc}") from None
        self._t0 = time.perf_counter()
        return True

    def _extra_state(self) -> dict:
        return {}

    def _load_extra(self, extra: dict) -> None:
        pass

    def _init_population(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError

    def _generation(self) -> None:  # pragma: no cover - abstract
        raise NotImplementedError
