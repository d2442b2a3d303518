"""A controller realisation is finite or refused: a high Oustaloup order over a wide band makes
the partial-fraction residues overflow, and that is an input error naming the cure, never a loop
run on NaN. (The state-space realisation of the same filters is finite but wrong by up to a
factor of 3 in its frequency response, so it is no fallback.)"""
from __future__ import annotations

import numpy as np
import pytest

from ncs_controller.fopid import DiscreteController, FOPID, OustaloupOptions
from ncs_core.errors import NCSValueError

#: Found by a random search over gains, orders, N in 1..29 and bands (1e-8..1, 10..1e9) rad/s: the
#: partial fractions of these overflow (residues of 35- and 39-state filters).
OVERFLOWING = [
    ([56.8647, 0.00221419, 343.897, 0.433539, 0.644169], 0.0146874, 19, 0.377786, 4.9419e8),
    ([9.18764, 2206.91, 0.0420646, 0.36177, 0.671329], 0.0607139, 17, 2.68202e-7, 7.79493e8),
]


@pytest.mark.parametrize("x, Ts, N, wb, wh", OVERFLOWING, ids=["N19", "N17"])
def test_overflowing_realisation_is_refused(x, Ts, N, wb, wh):
    c = FOPID.from_vector(x, oustaloup=OustaloupOptions(N=N, wb=wb, wh=wh))
    with pytest.raises(NCSValueError, match="controller realisation: expected finite discrete matrices "
                                            r"\(a lower Oustaloup N or a narrower band\), got .non-finite values with Oustaloup N = 1"):
        c.discretise(Ts)


def test_the_paper_realisation_is_finite():
    assert FOPID.from_vector([2.2531, 1.8491, 0.4588, 0.9862, 0.5673]).discretise(0.01).finite()


def test_a_realisation_non_finite_either_way_is_an_input_error(monkeypatch):
    c = FOPID.from_vector([1.0, 1.0, 0.1, 0.5, 0.5])
    broken = DiscreteController(np.array([[np.inf]]), np.ones(1), np.ones(1), 0.0, 0.01, True)
    monkeypatch.setattr(DiscreteController, "_from_partial_fractions", classmethod(lambda cls, *a, **k: broken))
    monkeypatch.setattr(DiscreteController, "_from_state_space", classmethod(lambda cls, *a, **k: broken))
    with pytest.raises(NCSValueError, match="controller realisation: expected finite discrete matrices"):
        c.discretise(0.01)
