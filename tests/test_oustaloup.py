"""Oustaloup filters and the PI^lambda D^mu realisation.

Reference: the ideal operator (j w)^gamma. Tolerances: for the paper's filter (N = 2, 5th order,
band [1e-2, 1e2]) Oustaloup's approximation ripples by up to ~1% in magnitude and ~6 degrees in
phase a decade inside the band (measured here: <= 0.98% and <= 5.8 deg); we allow 2% and 6.5 deg.
A higher order N shrinks the ripple in the middle of the band.
"""
from __future__ import annotations

import numpy as np
import pytest

from ncs_controller import FOPID, OustaloupFilter, OustaloupOptions
from ncs_controller.oustaloup import cancel_coincident
from ncs_core.errors import NCSValueError

GAMMAS = [-1.0, -0.9, -0.5, -0.1, 0.3, 0.77, 1.0]


@pytest.mark.parametrize("gamma", GAMMAS, ids=[f"g{g:+.2f}" for g in GAMMAS])
def test_frequency_response_inside_band(gamma, N=2, mag_tol=0.02, deg_tol=6.5):
    f = OustaloupFilter(gamma, N, 1e-2, 1e2)
    w = np.logspace(-1, 1, 81)  # a decade inside each band edge
    H = f.freqresp(w)
    ref = (1j * w) ** gamma
    assert np.max(np.abs(np.abs(H) / np.abs(ref) - 1)) < mag_tol
    assert np.max(np.abs(np.angle(H / ref, deg=True))) < deg_tol


@pytest.mark.parametrize("gamma", [-0.5, 0.3, 0.77], ids=str)
def test_higher_order_is_closer_mid_band(gamma):
    w = np.logspace(-0.5, 0.5, 41)
    err = [np.max(np.abs(OustaloupFilter(gamma, N, 1e-2, 1e2).freqresp(w) / (1j * w) ** gamma - 1)) for N in (2, 4)]
    assert err[1] < err[0]


@pytest.mark.parametrize("gamma", GAMMAS, ids=[f"g{g:+.2f}" for g in GAMMAS])
def test_poles_zeros_stable_and_interlaced(gamma):
    f = OustaloupFilter(gamma, 2, 1e-2, 1e2)
    p, z = f.poles, f.zeros
    assert np.all(p > 0) and np.all(z > 0)  # corner frequencies: poles at -p, left half-plane
    assert np.all(np.diff(p) > 0) and np.all(np.diff(z) > 0)
    merged = np.sort(np.concatenate([p, z]))
    first, second = (z, p) if gamma > 0 else (p, z)  # differentiator: zero first; integrator: pole first
    assert np.allclose(merged[0::2], first) and np.allclose(merged[1::2], second)
    assert f.gain == pytest.approx(1e2 ** gamma)


def test_state_space_matches_zpk():
    f = OustaloupFilter(0.37, 2, 1e-2, 1e2)
    w = np.logspace(-3, 3, 25)
    assert np.allclose(f.state_space().freqresp(w), f.freqresp(w), rtol=1e-9)


@pytest.mark.parametrize("lam", [0.5, 0.99, 1.0, 1.4], ids=lambda x: f"lam{x}")
def test_split_fopid_keeps_integral_action(lam):
    """|C(jw)| grows like Ki * wb^(ceil(lam)-lam) / w^ceil(lam) below the band: no floor."""
    c = FOPID(1.0, 2.0, 0.0, lam, 1.0)
    w = np.array([1e-6, 1e-5])
    mag = np.abs(c.freqresp(w))
    n = np.ceil(lam)
    assert mag[0] / mag[1] == pytest.approx(10.0 ** n, rel=1e-3)


def test_direct_fopid_has_finite_dc_gain():
    c = FOPID(1.0, 2.0, 0.0, 0.99, 1.0, fractional="direct")
    mag = np.abs(c.freqresp(np.array([1e-7, 1e-6])))
    assert mag[0] == pytest.approx(mag[1], rel=1e-3)
    assert mag[0] == pytest.approx(1.0 + 2.0 * 1e-2 ** -0.99, rel=1e-3)


def test_pid_is_exact_integrator_plus_filtered_derivative():
    c = FOPID.pid(2.0, 3.0, 0.5)
    w = np.logspace(-2, 3, 30)
    s = 1j * w
    ref = 2.0 + 3.0 / s + 0.5 * s / (1 + s / 100.0)
    assert np.allclose(c.freqresp(w), ref, rtol=1e-10)


def test_fractional_derivative_in_band():
    c = FOPID(0.0, 0.0, 1.0, 1.0, 0.6)
    w = np.logspace(-1, 1, 21)
    assert np.allclose(np.abs(c.freqresp(w)), w ** 0.6, rtol=0.02)


@pytest.mark.parametrize("lam,mu", [(2.0, 2.0), (0.0, 0.0), (1.5, 1.5), (0.3, 1.7)], ids=str)
def test_whole_order_range_realises(lam, mu):
    for mode in ("split", "direct"):
        d = FOPID(1.0, 1.0, 0.1, lam, mu, fractional=mode).discretise(0.01)
        assert np.all(np.isfinite(d.Ad)) and np.all(np.abs(np.linalg.eigvals(d.Ad)) <= 1.0 + 1e-12)


@pytest.mark.parametrize("kw,name", [
    (dict(Kp=-1.0), "Kp"), (dict(Ki=float("nan")), "Ki"), (dict(Kd=float("inf")), "Kd"),
    (dict(lam=2.5), "lambda"), (dict(mu=-0.1), "mu"), (dict(fractional="best"), "fractional"),
], ids=["Kp<0", "Ki-nan", "Kd-inf", "lam>2", "mu<0", "mode"])
def test_bad_controller_input(kw, name):
    args = dict(Kp=1.0, Ki=1.0, Kd=1.0, lam=1.0, mu=1.0) | kw
    with pytest.raises(NCSValueError) as ei:
        FOPID(**args)
    assert str(ei.value).startswith(f"{name}: expected ") and ei.value.name == name  # names the input at fault


@pytest.mark.parametrize("kw", [dict(wb=0.0), dict(wb=10.0, wh=1.0), dict(N=-1)], ids=["wb0", "inverted", "N<0"])
def test_bad_oustaloup_options(kw):
    with pytest.raises(NCSValueError):
        OustaloupOptions(**kw)


def test_bad_discretisation():
    with pytest.raises(NCSValueError, match="Ts"):
        FOPID.pid(1, 1, 1).discretise(0.0)
    with pytest.raises(NCSValueError, match="method"):
        FOPID.pid(1, 1, 1).discretise(0.01, "euler")


@pytest.mark.parametrize("x", [[2.5, 1.5, 0.2, 0.99, 0.77], [2.5, 1.5, 0.2, 1, 1], [1, 1, 1, 1.4, 1.6],
                               [1, 1, 0.1, 2, 0.5], [2, 0.3, 0.1, 1.99, 1.2], [1, 1, 0.1, 0, 0]], ids=str)
@pytest.mark.parametrize("mode", ["split", "direct"])
@pytest.mark.parametrize("method", ["zoh", "tustin"])
def test_fast_realisation_equals_state_space_path(x, mode, method, monkeypatch):
    """The partial-fraction (per-mode) discretisation equals the generic state-space one:
    discrete frequency responses agree to 1e-8 relative from 1e-3 rad/s to 0.9 Nyquist."""
    from ncs_controller.fopid import DiscreteController
    c = FOPID(*x, fractional=mode)
    fast = c.discretise(0.01, method)
    monkeypatch.setattr(FOPID, "partial_fractions", lambda self: None)
    slow = DiscreteController.from_fopid(c, 0.01, method)
    z = np.exp(1j * np.logspace(-3, np.log10(0.9 * np.pi / 0.01), 30) * 0.01)

    def H(d):
        return np.array([(d.Cd @ np.linalg.solve(zz * np.eye(d.n) - d.Ad, d.Bd) if d.n else 0.0) + d.Dd for zz in z])
    assert np.allclose(H(fast), H(slow), rtol=1e-8)
    # O(n) form except for a repeated pole off the origin (direct mode, lambda = 2: two lags at wb)
    assert fast.modal or (mode == "direct" and x[3] == 2)


REDUCE_CASES = [(1.0, 2, 1e-2, 1e2), (-1.0, 2, 1e-2, 1e2), (1.0 - 1e-14, 2, 1e-2, 1e2), (0.0, 3, 1e-3, 1e3),
                (0.5, 2, 1e-2, 1e2), (0.999999, 2, 1e-2, 1e2), (0.5, 1, 1.0, 1.0 + 1e-9), (-0.3, 4, 0.1, 0.1 + 1e-8)]


@pytest.mark.parametrize("gamma, N, wb, wh", REDUCE_CASES, ids=[f"g{g}-N{n}-band{wh / wb:.3g}" for g, n, wb, wh in REDUCE_CASES])
def test_reduced_cancels_exactly_the_coincident_pairs(gamma, N, wb, wh):
    """reduced() skips its pair search where no pair can come close (gamma far from an integer
    for the band's width); it returns what the search returns, bit for bit: for gamma = +-1 one
    lag or lead (2N pairs cancel), for gamma = 0 nothing, otherwise all 2N+1 pairs, also in a
    band so narrow that the search must run."""
    f = OustaloupFilter(gamma, N, wb, wh)
    zs, ps, k = f.reduced()
    assert (zs, ps) == cancel_coincident(f._corners(-1.0), f._corners(+1.0)) and k == f.gain
    if abs(gamma) == 1.0:
        assert len(zs) == len(ps) == 1
    elif gamma == 0.0:
        assert zs == ps == []
