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
