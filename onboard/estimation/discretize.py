"""Exact discretisation of linear ODEs for a fixed loop period.

``foh`` discretises ``ẋ = A x + B u`` with a first-order hold on ``u`` (``u``
linear between samples), exact for such inputs::

    x[k+1] = Φ x[k] + G0 u[k] + G1 (u[k+1] − u[k])

from ``expm([[A, B, 0], [0, 0, I], [0, 0, 0]]·T) = [[Φ, G0, G1·T], …]``.  The
estimators use it so that ``x̂[k+1]`` takes the measurement of the same tick and
a fast continuous gain (poles well beyond the Nyquist rate) stays exact and
stable at 100 Hz — forward Euler would diverge there.
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import expm


def foh(A: np.ndarray, B: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Return ``(Φ, G0, G1)`` of the first-order-hold discretisation (see module doc)."""
    n, m = B.shape
    M = np.zeros((n + 2 * m, n + 2 * m))
    M[:n, :n] = A
    M[:n, n:n + m] = B
    M[n:n + m, n + m:] = np.eye(m)
    E = expm(M * T)
    return E[:n, :n].copy(), E[:n, n:n + m].copy(), E[:n, n + m:].copy() / T


def zoh(A: np.ndarray, B: np.ndarray, T: float) -> tuple[np.ndarray, np.ndarray]:
    """Zero-order-hold discretisation ``(Φ, Γ)``."""
    n, m = B.shape
    M = np.zeros((n + m, n + m))
    M[:n, :n] = A
    M[:n, n:] = B
    E = expm(M * T)
    return E[:n, :n].copy(), E[:n, n:].copy()


def van_loan_q(A: np.ndarray, Qc: np.ndarray, T: float) -> np.ndarray:
    """Discrete process-noise covariance of white noise of intensity ``Qc`` over ``T`` (Van Loan)."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Qc
    M[n:, n:] = A.T
    E = expm(M * T)
    Phi = E[n:, n:].T
    Qd = Phi @ E[:n, n:]
    return 0.5 * (Qd + Qd.T)


class FohStep:
    """One tick of ``x[k+1] = Φ x[k] + G0 u[k] + G1 (u[k+1] − u[k])`` as one matrix product.

    ``[Φ | G0 − G1 | G1]`` times the stacked ``[x[k]; u[k]; u[k+1]]``, kept in one buffer:
    the same recursion as :func:`foh`'s three products, at a third of the numpy calls per
    tick (the 100 Hz loop runs it twice, for the estimator and the observer).  The first
    input holds ``u[k] = u[k+1]`` (no slope before the data starts).
    """

    def __init__(self, Phi: np.ndarray, G0: np.ndarray, G1: np.ndarray) -> None:
        self.n, self.m = G0.shape
        self.M = np.hstack([Phi, G0 - G1, G1])
        self._z = np.zeros(self.n + 2 * self.m)
        # views into the one buffer (it is only ever changed in place, so they stay valid):
        #: where the caller writes ``u[k+1]`` before :meth:`advance`
        self.u_slot: np.ndarray = self._z[self.n + self.m:]
        #: ``x[k]``, the state held
        self.state: np.ndarray = self._z[:self.n]
        #: the input of the last tick, ``u[k]``
        self.u_prev: np.ndarray = self._z[self.n:self.n + self.m]
        self._started = False

    def reset(self, x0: np.ndarray | None = None, u_prev: np.ndarray | None = None) -> None:
        """Start from state ``x0`` (zero if None); with ``u_prev``, as if that had been the last
        input (a hand-over from another filter), else the first input holds."""
        self._z[:] = 0.0
        if x0 is not None:
            self._z[:self.n] = x0
        self._started = u_prev is not None
        if u_prev is not None:
            self._z[self.n:self.n + self.m] = u_prev

    def advance(self) -> np.ndarray:
        """``x[k+1]`` from the state held and the input in :attr:`u_slot`; the input becomes ``u[k]``."""
        z, n, m = self._z, self.n, self.m
        if not self._started:
            z[n:n + m] = z[n + m:]
            self._started = True
        x = self.M @ z
        z[:n] = x
        z[n:n + m] = z[n + m:]
        return x
