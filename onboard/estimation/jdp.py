"""JDP-based state estimator, thesis eq. (3.8) with the gain of Theorem 3.1.

For the road input modelled as a jump-diffusion ``w = η̇ + σ_ζ ζ̇`` (3.7)::

    dx̂/dt = A x̂ + F (C x̂ − y) + (Γ + F D) λ μ_η                         (3.8)
    F = −(Γ Σ̄ Dᵀ + Q Cᵀ) V₂⁻¹                                           (3.12)
    Ā Q + Q Āᵀ + V₁ − Q Cᵀ V₂⁻¹ C Q = 0,  Ā = A − Γ Σ̄ Dᵀ V₂⁻¹ C            (3.13)
    V₁ = Γ Σ̄ Γᵀ − Γ Σ̄ Dᵀ V₂⁻¹ D Σ̄ Γᵀ,  V₂ = D₂σ_ξσ_ξᵀD₂ᵀ + D Σ̄ Dᵀ,
    Σ̄ = σ_ζσ_ζᵀ + λ μ_η μ_ηᵀ + λ Σ_η.

(3.13) is solved with ``scipy.linalg.solve_continuous_are(Āᵀ, Cᵀ, V₁, V₂)``
(errata).  Departures from the printed text, per ``errata.md``: σ_ξ is
``0.01·I_p`` with ``D₂ = I_p`` (Table 3.1's ``I₂`` makes ``D₂D₂ᵀ`` singular for
three outputs); the model carries bias states for ``BodyAccelZ``/``RollRate``
(see :mod:`onboard.estimation.base`), driven by their own unit-intensity noise
with ``Σ̄`` extended block-diagonally and no jumps.

Discretisation: the closed-loop ODE ``dx̂/dt = (A + FC) x̂ − F y + c`` is
discretised exactly for the loop period with a first-order hold on ``y``
(:func:`onboard.estimation.discretize.foh`): ``x̂[k+1]`` uses the measurements
of ticks k and k+1.  One gain and one discrete filter per damping mode.

With ``load_transfer`` the known input ``u = [F, M]`` enters as ``ẋ = A x + Γ w + B_u u``,
``y = C x + D w + D_u u``, so (3.8) gains ``(B_u + F D_u) u`` and the filter's input is
``[y; 1; u]`` (first-order hold on u as on y).

The start: (3.8) from ``x̂(0) = 0`` splits an accelerometer bias between the bias and force states
and excites the slow heave-velocity mode for some 15 s.  So for the first ``settle_s`` after each
(re)start the filter keeps its measurements; at the window's end it starts again from the steady
state their means imply (:func:`~onboard.estimation.base.equilibrium`) and re-runs them, handing
the re-run ticks to :meth:`take_rerun` for the observer (docs/estimation.md, "A settled start").
"""
from __future__ import annotations

import numpy as np
from scipy.linalg import solve_continuous_are

from onboard.estimation.base import AugmentedModel, EstimatorConfig, StateEstimator, equilibrium, sigma_xi_diag
from onboard.estimation.discretize import FohStep, foh


def jdp_gain(m: AugmentedModel, cfg: EstimatorConfig) -> tuple[np.ndarray, np.ndarray]:
    """Return ``(F, Q)`` of Theorem 3.1 for the augmented model ``m``."""
    mu = np.asarray(cfg.mu_eta, float)
    sig_bar_w = (cfg.sigma_zeta**2) * np.eye(2) + cfg.lam * np.outer(mu, mu) + cfg.lam * cfg.sigma_eta * np.eye(2)
    nb = m.Gamma_b.shape[1]
    G = np.hstack([m.Gamma, m.Gamma_b])
    Sb = np.zeros((2 + nb, 2 + nb)); Sb[:2, :2] = sig_bar_w; Sb[2:, 2:] = np.eye(nb)
    D = np.hstack([m.D, np.zeros((m.D.shape[0], nb))])
    C = m.C
    p = C.shape[0]
    V2 = np.diag(sigma_xi_diag(m.base.outputs, cfg) ** 2) + D @ Sb @ D.T
    V2i = np.linalg.inv(V2)
    S = G @ Sb @ D.T                      # process/measurement cross term ΓΣ̄Dᵀ
    V1 = G @ Sb @ G.T - S @ V2i @ S.T
    V1 = 0.5 * (V1 + V1.T)
    Abar = m.A - S @ V2i @ C
    Q = solve_continuous_are(Abar.T, C.T, V1, V2)
    F = -(S + Q @ C.T) @ V2i
    return F, Q


class JDPEstimator(StateEstimator):
    """Steady-gain JDP estimator (3.8), one discrete filter per damping mode."""

    def __init__(self, vehicle, cfg: EstimatorConfig, period_s: float) -> None:
        self.gains: list[np.ndarray] = []
        self.q_bounds: list[np.ndarray] = []   # Q[:4, :4] of Theorem 3.1 per mode (an error bound)
        super().__init__(vehicle, cfg, period_s)
        self._filters = [self._filter(m, keep=True) for m in self.models]
        self._ne = self.models[0].A.shape[0]
        self._settle_ticks = int(round(cfg.settle_s / period_s))
        self._sd = sigma_xi_diag(self.outputs, cfg)
        self.reset()

    def _filter(self, m: AugmentedModel, keep: bool = False) -> FohStep:
        """The discrete filter (3.8) of augmented model ``m`` (``keep``: record its gain and bound)."""
        cfg = self.cfg
        F, Q = jdp_gain(m, cfg)
        Acl = m.A + F @ m.C
        if np.max(np.linalg.eigvals(Acl).real) >= 0:
            raise RuntimeError("JDP gain does not stabilise A + FC")
        c = (m.Gamma + F @ m.D) @ (cfg.lam * np.asarray(cfg.mu_eta, float)) if cfg.apply_mean_jump \
            else np.zeros(m.A.shape[0])
        B = np.hstack([-F, c[:, None]])
        if cfg.load_transfer:
            B = np.hstack([B, m.Bu + F @ m.Du])
        if keep:
            self.gains.append(F)
            self.q_bounds.append(Q[:4, :4])
        return FohStep(*foh(Acl, B, self.period_s))

    def reset(self) -> None:
        self._x = np.zeros(getattr(self, "_ne", 4 + 2))
        for f in getattr(self, "_filters", ()):
            f.reset()
        self._last: FohStep | None = None
        #: the settling window's measurements (y, mode, u), until it ends (then None)
        self._window: list[tuple[np.ndarray, int, np.ndarray | None]] | None = \
            [] if getattr(self, "_settle_ticks", 0) else None
        self._rerun: list[tuple[np.ndarray, int, np.ndarray | None, np.ndarray]] | None = None

    def step(self, y: np.ndarray, mode: int, u: np.ndarray | None = None) -> np.ndarray:
        self._rerun = None
        win = self._window
        if win is not None:
            win.append((y.copy(), mode, None if u is None else np.array(u, float)))
            if len(win) >= self._settle_ticks:
                return self._settle(win)
        return self._advance(y, mode, u)

    def _advance(self, y: np.ndarray, mode: int, u: np.ndarray | None) -> np.ndarray:
        f = self._filters[mode]
        if f is not self._last:
            # the start or a mode change: this filter takes over the state and the last input
            f.reset(self._x, None if self._last is None else self._last.u_prev)
            self._last = f
        slot = f.u_slot
        p = len(y)
        slot[:p] = y
        slot[p] = 1.0
        if self.cfg.load_transfer:
            slot[p + 1:] = 0.0 if u is None else u
        self._x = f.advance()
        return self._x[:4]

    def _settle(self, win: list[tuple[np.ndarray, int, np.ndarray | None]]) -> np.ndarray:
        """End of the settling window: start again from the steady state its mean measurements imply
        (:func:`~onboard.estimation.base.equilibrium`) and run the window's ticks from there.  The
        window's own estimates (from zero) only stood in for it during the warm-up."""
        self._window = None
        y_mean = np.mean([w[0] for w in win], axis=0)
        us = [w[2] for w in win if w[2] is not None]
        u_mean = np.mean(us, axis=0) if self.cfg.load_transfer and len(us) == len(win) else None
        # the statics do not depend on the damping (c_s multiplies velocities, zero at rest): any mode's model
        x0 = equilibrium(self.models[win[0][1]], y_mean, u_mean, self._sd)
        for f in self._filters:
            f.reset()
        self._last = None
        self._x = x0
        rerun = []
        for y, mode, u in win:
            x = self._advance(y, mode, u)
            rerun.append((x, mode, u, self.force))
        self._rerun = rerun
        return x

    def take_rerun(self) -> list[tuple[np.ndarray, int, np.ndarray | None, np.ndarray]] | None:
        rerun, self._rerun = self._rerun, None
        return rerun

    @property
    def bias(self) -> dict[str, float]:
        names = self.models[0].bias_outputs
        return {n: float(self._x[4 + i]) for i, n in enumerate(names)}

    def _state(self) -> np.ndarray:
        return self._x

    @property
    def covariance(self) -> np.ndarray:
        """The measured error covariance (``jdp_error_sd``), not Q of Theorem 3.1 (a bound, see config)."""
        return np.diag(np.square(self.cfg.jdp_error_sd))
