"""Differential Evolution mutation rules: strategies 1-5 of Storn's DeMat ``deopt.m`` (Storn &
Price 1997; Price, Storn & Lampinen 2005), with its bounce-back bound handling.

Each rule is ``f(pop, i_best, r, F, rng) -> V``: ``pop`` (n, d), ``i_best`` the index of the
current best, ``r`` (n, 3) distinct random indices per target (each different from the target),
``F`` the scale factor. A new variant is one small function added to :data:`STRATEGIES`.

DE/local-to-best/1 is ``v_i = x_i + F (x_best - x_i) + F (x_r1 - x_r2)``, deopt.m's strategy 2;
the paper's eq. (11) prints ``old + (best - old) + x_r0 + F(x_r1 - x_r2)``, which is dimensionally
a different (and not a DE) rule, so we implement deopt.m's.

Each rule has a *base* (deopt.m's ``FM_origin``), the vector toward which an out-of-bounds
component is bounced back (:func:`bounce_back`, :data:`BASE`): ``x_r0`` for strategies 1, 4 and
5, the target ``x_i`` for strategy 2, the best member for strategy 3.

References
----------
Storn, R. DeMat: Differential Evolution for MATLAB, ``deopt.m`` (strategies 1-5 and the
"bounce back" boundary constraint), from Storn's DE page at ICSI, Berkeley.

Storn, R. & Price, K. (1997). Differential evolution: a simple and efficient heuristic for global
optimization over continuous spaces. Journal of Global Optimization 11, 341-359.
"""
from __future__ import annotations

from typing import Callable

import numpy as np

Strategy = Callable[[np.ndarray, int, np.ndarray, float, np.random.Generator], np.ndarray]


def rand_1(pop, i_best, r, F, rng):
    """``v = x_r0 + F (x_r1 - x_r2)``: the classic DE (paper eq. (10))."""
    return pop[r[:, 0]] + F * (pop[r[:, 1]] - pop[r[:, 2]])


def local_to_best_1(pop, i_best, r, F, rng):
    """``v_i = x_i + F (x_best - x_i) + F (x_r1 - x_r2)``."""
    return pop + F * (pop[i_best] - pop) + F * (pop[r[:, 1]] - pop[r[:, 2]])


def best_1_jitter(pop, i_best, r, F, rng):
    """``v = x_best + F_ij (x_r1 - x_r2)`` with ``F_ij = F + 1e-4 U(0,1)`` drawn per component."""
    Fj = F + 1e-4 * rng.random(pop.shape)
    return pop[i_best] + Fj * (pop[r[:, 1]] - pop[r[:, 2]])


def rand_1_dither_vector(pop, i_best, r, F, rng):
    """``v = x_r0 + F_i (x_r1 - x_r2)`` with ``F_i = F + (1 - F) U(0,1)`` drawn per vector."""
    Fi = F + (1.0 - F) * rng.random((pop.shape[0], 1))
    return pop[r[:, 0]] + Fi * (pop[r[:, 1]] - pop[r[:, 2]])


def rand_1_dither_generation(pop, i_best, r, F, rng):
    """``v = x_r0 + F_g (x_r1 - x_r2)`` with ``F_g = F + (1 - F) U(0,1)`` drawn once per generation."""
    Fg = F + (1.0 - F) * rng.random()
    return pop[r[:, 0]] + Fg * (pop[r[:, 1]] - pop[r[:, 2]])


#: The paper's five DE variants, by the names its tables use.
STRATEGIES: dict[str, Strategy] = {
    "DE/rand/1": rand_1,
    "DE/local-to-best/1": local_to_best_1,
    "DE/best/1 with jitter": best_1_jitter,
    "DE/rand/1 with per-vector-dither": rand_1_dither_vector,
    "DE/rand/1 with per-generation-dither": rand_1_dither_generation,
}

#: Each rule's base (deopt.m's ``FM_origin``): ``"r0"`` the random base vector x_r0, ``"target"``
#: x_i, ``"best"`` the current best member.
BASE = {
    "DE/rand/1": "r0",
    "DE/local-to-best/1": "target",
    "DE/best/1 with jitter": "best",
    "DE/rand/1 with per-vector-dither": "r0",
    "DE/rand/1 with per-generation-dither": "r0",
}


def base_vectors(strategy: str, pop: np.ndarray, i_best: int, r: np.ndarray) -> np.ndarray:
    """The (n, d) base vectors of ``strategy`` (:data:`BASE`) for targets ``pop`` and indices ``r``."""
    kind = BASE[strategy]
    if kind == "r0":
        return pop[r[:, 0]]
    if kind == "best":
        return np.broadcast_to(pop[i_best], pop.shape).copy()
    return pop.copy()


#: Vectors each rule needs besides the target (population must exceed it).
NEEDS = {name: 3 for name in STRATEGIES}


def draw_indices(rng: np.random.Generator, n: int, k: int = 3) -> np.ndarray:
    """For each target i, ``k`` distinct indices from ``0..n-1`` other than i."""
    out = np.empty((n, k), np.int64)
    for i in range(n):
        c = rng.choice(n - 1, size=k, replace=False)
        out[i] = c + (c >= i)
    return out


def binomial_crossover(target: np.ndarray, mutant: np.ndarray, CR: float, rng: np.random.Generator) -> np.ndarray:
    """Each component from the mutant with probability CR; one random component always is."""
    n, d = target.shape
    mask = rng.random((n, d)) < CR
    mask[np.arange(n), rng.integers(0, d, n)] = True
    return np.where(mask, mutant, target)


def bounce_back(trial: np.ndarray, base: np.ndarray, bounds: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """deopt.m's bounce-back: a component above its upper bound becomes
    ``hi + U(0,1) (base - hi)``, one below its lower bound ``lo + U(0,1) (base - lo)`` (a fresh
    uniform draw for each component), i.e. a random point between the violated bound and the
    base vector's value (:data:`BASE`). Components inside their bounds are kept.

    ``base`` lies within the bounds, so the result does too (the final clip only removes
    round-off).
    """
    lo, hi = bounds[:, 0], bounds[:, 1]
    u = rng.random(trial.shape)
    out = np.where(trial > hi, hi + u * (base - hi), trial)
    out = np.where(out < lo, lo + u * (base - lo), out)
    return np.clip(out, lo, hi)
