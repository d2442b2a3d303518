"""Continuous LTI helpers shared by plant and controller: ZOH discretisation and modal form."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.linalg import expm


def zoh_integral(A: np.ndarray, B: np.ndarray, tau: float) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(exp(A tau), int_0^tau exp(A s) ds B)`` by the augmented matrix exponential."""
    n = A.shape[0]
    M = np.zeros((n + 1, n + 1))
    M[:n, :n] = A * tau
    M[:n, n] = B * tau
    E = expm(M)
    return E[:n, :n], E[:n, n]


@dataclass(frozen=True)
class StateSpace:
    """SISO continuous state space ``x' = A x + B u``, ``y = C x + D u``."""

    A: np.ndarray
    B: np.ndarray
    C: np.ndarray
    D: float

    @property
    def n(self) -> int:
        return self.A.shape[0]

    def modal(self, cond_max: float = 1e8) -> "StateSpace | None":
        """The same system in diagonal (modal) form if A has real, well-separated eigenvalues.

        Returns ``None`` when A is defective, has complex eigenvalues, or its eigenvector matrix
        has a condition number above ``cond_max`` (then the dense form is kept).
        """
        if self.n == 0:
            return self
        lam, V = np.linalg.eig(self.A)
        if np.max(np.abs(lam.imag)) > 1e-12 * max(1.0, np.max(np.abs(lam))):
            return None
        lam, V = lam.real, V.real
        if not np.isfinite(np.linalg.cond(V)) or np.linalg.cond(V) > cond_max:
            return None
        Vinv = np.linalg.inv(V)
        return StateSpace(np.diag(lam), Vinv @ self.B, self.C @ V, self.D)

    def freqresp(self, w: np.ndarray) -> np.ndarray:
        """Complex frequency response at angular frequencies ``w`` (rad/s)."""
        out = np.empty(len(w), complex)
        eye = np.eye(self.n)
        for i, wi in enumerate(np.asarray(w, float)):
            out[i] = (self.C @ np.linalg.solve(1j * wi * eye - self.A, self.B) if self.n else 0.0) + self.D
        return out


def parallel(systems: list[StateSpace]) -> StateSpace:
    """Sum of SISO systems driven by the same input."""
    n = sum(s.n for s in systems)
    A = np.zeros((n, n))
    B = np.zeros(n)
    C = np.zeros(n)
    D = 0.0
    i = 0
    for s in systems:
        A[i:i + s.n, i:i + s.n] = s.A
        B[i:i + s.n] = s.B
        C[i:i + s.n] = s.C
        D += s.D
        i += s.n
    return StateSpace(A, B, C, D)


def series(first: StateSpace, second: StateSpace) -> StateSpace:
    """``second`` driven by the output of ``first``."""
    n1, n2 = first.n, second.n
    A = np.zeros((n1 + n2, n1 + n2))
    A[:n1, :n1] = first.A
    A[n1:, :n1] = np.outer(second.B, first.C)
    A[n1:, n1:] = second.A
    B = np.concatenate([first.B, second.B * first.D])
    C = np.concatenate([second.D * first.C, second.C])
    return StateSpace(A, B, C, second.D * first.D)


def gain(k: float) -> StateSpace:
    return StateSpace(np.zeros((0, 0)), np.zeros(0), np.zeros(0), float(k))


def first_order(zero: float | None, pole: float, k: float = 1.0) -> StateSpace:
    """``k (s + zero) / (s + pole)``, or ``k / (s + pole)`` when ``zero`` is None."""
    if zero is None:
        return StateSpace(np.array([[-pole]]), np.array([1.0]), np.array([k]), 0.0)
    # k (s+z)/(s+p) = k + k (z-p)/(s+p)
    return StateSpace(np.array([[-pole]]), np.array([1.0]), np.array([k * (zero - pole)]), k)


def scale(s: StateSpace, k: float) -> StateSpace:
    return StateSpace(s.A, s.B, s.C * k, s.D * k)
