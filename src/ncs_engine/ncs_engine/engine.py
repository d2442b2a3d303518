"""The in-process engine: many independent episodes ("lanes") of one loop, run at once.

>>> from ncs_engine import LoopSpec, simulate
>>> batch = simulate(LoopSpec.paper("P1"), [2.598, 1.330, 0.049], seeds=range(100))
>>> batch.summary()["J_mean"]  # doctest: +SKIP

Lanes are independent: lane ``i`` depends only on ``params[i]`` and ``seeds[i]``, so the same
seed gives the same trajectory bit for bit whatever the batch size, order or thread count.
"""
from __future__ import annotations

import functools
from typing import Iterable, Sequence

import numba
import numpy as np

from ncs_controller import DiscreteController
from ncs_core import validate as v
from ncs_core.errors import NCSValueError
from ncs_netem import path_arrays
from ncs_plant import DiscretePlant, PeriodResponse

from . import lockstep
from .kernel import N_METRICS, run_lanes
from .loop import LoopSpec
from .result import EpisodeBatch


def as_params(params: Sequence[float] | np.ndarray, n: int | None = None) -> np.ndarray:
    """Return an (L, 5) array of ``Kp, Ki, Kd, lambda, mu``; 3 columns mean PID (orders 1)."""
    try:
        p = np.asarray(params, dtype=float)
    except (TypeError, ValueError):
        raise v.NCSTypeError("params", "numbers (Kp, Ki, Kd[, lambda, mu])", params) from None
    if p.ndim == 1:
        p = p[None, :]
    if p.ndim != 2 or p.shape[1] not in (3, 5):
        raise NCSValueError("params", "shape (3,), (5,), (L, 3) or (L, 5)", f"shape {p.shape}")
    if p.shape[1] == 3:
        p = np.hstack([p, np.ones((p.shape[0], 2))])
    if n is not None and p.shape[0] == 1 and n > 1:
        p = np.repeat(p, n, axis=0)
    if not np.all(np.isfinite(p)):
        raise NCSValueError("params", "finite gains and orders", p[~np.all(np.isfinite(p), axis=1)][0].tolist())
    # -0.0 becomes 0.0: rows that compare equal get one controller, whatever else is in the batch
    return p + 0.0


def unique_rows(p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``np.unique(p, axis=0, return_inverse=True)`` for a 2-D float array without NaN, in a
    tenth of its time: the distinct rows in lexicographic order and each row's index among them."""
    order = np.lexsort(p.T[::-1])
    sp = p[order]
    new = np.empty(sp.shape[0], np.bool_)
    new[:1] = True
    new[1:] = np.any(sp[1:] != sp[:-1], axis=1)
    inverse = np.empty(p.shape[0], np.int64)
    inverse[order] = np.cumsum(new) - 1
    return sp[new], inverse


def as_seeds(seeds: int | Iterable[int] | np.ndarray) -> np.ndarray:
    s = np.atleast_1d(np.asarray(list(seeds) if not isinstance(seeds, (int, np.integer, np.ndarray)) else seeds))
    if s.size == 0 or s.dtype.kind not in "iu" or np.any(s < 0):
        raise NCSValueError("seeds", "one or more non-negative integers", seeds)
    return s.astype(np.int64)


@functools.lru_cache(maxsize=64)
def _plant(loop: LoopSpec) -> DiscretePlant:
    return DiscretePlant.from_tf(loop.plant, loop.grid.h)


@functools.lru_cache(maxsize=64)
def _period(loop: LoopSpec) -> PeriodResponse:
    return PeriodResponse.of(_plant(loop), loop.grid.m)


@functools.lru_cache(maxsize=4096)
def _controller(row: tuple, opts, Ts: float) -> DiscreteController:
    return opts.controller(row).discretise(Ts, opts.method)


def controllers_for(loop: LoopSpec, params: np.ndarray) -> list[DiscreteController]:
    return [_controller(tuple(float(x) for x in row), loop.controller, loop.grid.Ts) for row in params]


def pack_controllers(ctrls: list[DiscreteController]) -> tuple[np.ndarray, ...]:
    L = len(ctrls)
    nc = max(c.n for c in ctrls)
    Ad = np.zeros((L, nc, nc))
    Bd = np.zeros((L, nc))
    Cd = np.zeros((L, nc))
    Dd = np.zeros(L)
    modal = np.zeros(L, np.bool_)
    for i, c in enumerate(ctrls):
        Ad[i, :c.n, :c.n] = c.Ad
        Bd[i, :c.n] = c.Bd
        Cd[i, :c.n] = c.Cd
        Dd[i] = c.Dd
        modal[i] = c.modal
    return Ad, Bd, Cd, Dd, modal


def simulate(loop: LoopSpec, params: Sequence[float] | np.ndarray, seeds: int | Iterable[int] = 0,
             record: bool = False, full_metrics: bool = True, use_lockstep: bool = True) -> EpisodeBatch:
    """Run one episode per (params row, seed) on the compiled kernel.

    Parameters
    ----------
    loop : LoopSpec
    params : array_like
        ``(Kp, Ki, Kd[, lambda, mu])`` for every lane, or one row used for all seeds.
    seeds : int or iterable of int
        One seed per lane (or a single seed for a single row).
    record : bool
        Keep y, u and the applied u at every sampling instant (memory: 3 x 8 x L x T/Ts bytes).
    full_metrics : bool
        Also integrate IAE, ISE, ITSE and ISTES (J needs only ITAE and ISCO; tuning turns this off).
    use_lockstep : bool
        Let the lock-step C kernel (:mod:`ncs_engine.lockstep`) run the batch where it applies;
        False keeps it on the numba kernel. The numbers are the same either way.
    """
    if not isinstance(loop, LoopSpec):
        raise v.NCSTypeError("loop", "a LoopSpec", loop)
    s = as_seeds(seeds)
    p = as_params(params, s.size)
    if s.size == 1 and p.shape[0] > 1:
        s = np.repeat(s, p.shape[0])
    if p.shape[0] != s.size:
        raise NCSValueError("seeds", f"one seed per parameter row ({p.shape[0]})", f"{s.size} seeds")
    # lanes with the same gains (the seeds of one candidate) share one discretised controller
    rows, cidx = unique_rows(p)
    ctrls = controllers_for(loop, rows)
    return run_prepared(loop, p, s, ctrls, cidx, record, full_metrics, use_lockstep)


def run_prepared(loop: LoopSpec, p: np.ndarray, s: np.ndarray, ctrls: list[DiscreteController],
                 cidx: np.ndarray, record: bool = False, full_metrics: bool = True,
                 use_lockstep: bool = True) -> EpisodeBatch:
    """Run lanes whose controller is ``ctrls[cidx[lane]]`` (see :func:`simulate`).

    ``use_lockstep``: as in :func:`simulate`.
    """
    plant = _plant(loop)
    g = loop.grid
    Ad, Bd, Cd, Dd, cmodal = pack_controllers(ctrls)
    sc, ca = path_arrays(loop.network)
    L, K = s.size, g.n_samples
    metrics = np.empty((L, N_METRICS))
    counts = np.empty((L, 2, 5), np.int64)
    shape = (L, K) if record else (1, 1)
    rec_y = np.empty((L, K + 1) if record else (1, 1))
    rec_u = np.empty(shape)
    rec_ua = np.empty(shape)
    c = loop.cost
    pr = _period(loop)
    by_seed = np.argsort(s, kind="stable")  # lanes of one seed share its drawn schedule
    if (use_lockstep and lockstep.library() is not None
            and lockstep.accepts(plant, pr, g, sc, ca, loop.disturbance_tick, full_metrics, record, cmodal)):
        ctl = lockstep.controller_rows(Ad, Bd, Cd, Dd)
        if ctl is not None:
            lockstep.run(plant, pr, g, sc, ca, loop, s, by_seed, cidx, ctl, numba.get_num_threads(), metrics, counts)
            return EpisodeBatch(loop, p, s, metrics, counts)
    run_lanes(s, by_seed, pr.Pm, pr.CP, pr.CYab, pr.CYoff, pr.Sab_m, pr.Send, plant.C, plant.D, plant.d, plant.modal,
              pr.W0P, pr.W1P, pr.MP, pr.W0ab, pr.W1ab, pr.Mres, pr.W0off, pr.W1off, pr.Moff, pr.Xeq,
              Ad, Bd, Cd, Dd, cmodal, cidx,
              g.m, K, g.h, g.Ts,
              sc.drop_threshold, sc.qtable, sc.trace, sc.tso, sc.stream, sc.exclusive,
              ca.drop_threshold, ca.qtable, ca.trace, ca.tso, ca.stream, ca.exclusive,
              float(loop.setpoint), float(loop.disturbance.size), loop.disturbance_tick,
              c.w1, c.w2, c.isco_signal == "applied", c.divergence_bound, c.penalty, full_metrics,
              metrics, counts, record, rec_y, rec_u, rec_ua)
    batch = EpisodeBatch(loop, p, s, metrics, counts)
    if record:
        batch.t = np.arange(K + 1) * g.Ts
        batch.y, batch.u, batch.u_applied = rec_y, rec_u, rec_ua
    return batch
