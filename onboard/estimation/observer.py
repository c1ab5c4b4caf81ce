"""Multi-input observer of the road velocity inputs, thesis eq. (3.5), corrected.

Printed (3.5) has ``γ S A x``; it must be ``γ S K A x`` (errata, chapter 3)::

    ε̇ = −γ S ε + γ S K A x + (γ S)² K x,     ŵ = −ε + γ S K x,

with ``S = ½ I + P/(2γ)``, ``K = (ΓᵀΓ)⁻¹Γᵀ``.  Then ``dŵ/dt = γ S (w − ŵ)``
exactly (using ``ẋ = A x + Γ w`` and ``KΓ = I``): for ``P = I`` a first-order
low-pass of the true input with bandwidth ``(γ + 1)/2`` rad/s.  The observer
is fed the state estimate x̂ and discretised exactly with a first-order hold
on x̂; ``A`` (and so ``K A``) follows the damping mode in force.

With ``known_inputs`` the model is ``ẋ = A x + Γ w + B_u u`` (the load transfer,
:mod:`onboard.estimation.load_transfer`) and the observer subtracts it:
``ε̇ = −γ S ε + γ S K (A x + B_u u) + (γ S)² K x``, which keeps ``dŵ/dt = γ S (w − ŵ)``.
"""
from __future__ import annotations

import numpy as np

from onboard.estimation.discretize import FohStep, foh
from onboard.halfcar import build_halfcar
from onboard.vehicle import Vehicle


class InputObserver:
    """Road velocity input observer (3.5) giving ŵ = [v̂₁, v̂₂]."""

    def __init__(self, vehicle: Vehicle, gamma: float, period_s: float, P: np.ndarray | None = None,
                 known_inputs: bool = False) -> None:
        if not gamma > 0.5:
            raise ValueError(f"observer gamma must be > 1/2 (thesis 3.5), got {gamma}")
        P = np.eye(2) if P is None else np.asarray(P, float)
        self.gamma = gamma
        self.S = 0.5 * np.eye(2) + P / (2.0 * gamma)
        gS = gamma * self.S
        self._steps = []
        for mode in range(vehicle.n_modes):
            m = build_halfcar(vehicle, mode, check=False)
            K = np.linalg.solve(m.Gamma.T @ m.Gamma, m.Gamma.T)
            B = gS @ K @ m.A + gS @ gS @ K
            if known_inputs:
                B = np.hstack([B, gS @ K @ m.Bu])
            self._steps.append((FohStep(*foh(-gS, B, period_s)), gS @ K))
        self.known_inputs = known_inputs
        self.reset()

    @property
    def bandwidth_rad_s(self) -> float:
        """Bandwidth of the equivalent low-pass ``dŵ/dt = γS(w − ŵ)`` (smallest eigenvalue of γS)."""
        return float(np.min(np.linalg.eigvalsh(self.gamma * self.S)))

    def reset(self) -> None:
        for f, _ in self._steps:
            f.reset()
        self._last: FohStep | None = None
        self._w = np.zeros(2)

    def step(self, x_hat: np.ndarray, mode: int, u: np.ndarray | None = None) -> np.ndarray:
        """Advance one period with the state estimate of this tick (and the known input ``u``, with
        ``known_inputs``; None: zero); return ŵ = [v̂₁, v̂₂]."""
        f, gSK = self._steps[mode]
        if f is not self._last:
            if self._last is None:
                # start as if the input had been ŵ = 0 so far: ε = γSK x
                f.reset(gSK @ x_hat)
            else:     # a mode change: this mode's filter takes over ε and the last x̂
                f.reset(self._last.state, self._last.u_prev)
            self._last = f
        if self.known_inputs:
            f.u_slot[:4] = x_hat
            f.u_slot[4:] = 0.0 if u is None else u
        else:
            f.u_slot[:] = x_hat
        eps = f.advance()
        self._w = -eps + gSK @ x_hat
        return self._w
