"""Expected cost of each damping mode over a look-ahead horizon, thesis (5.11)–(5.32), corrected.

For mode ``i``, ``J_i = E[½∫ xᵀQx dt]`` over ``[t0, t0 + T]`` for the quarter-car
``ẋ = A_i x + B_r ṙ_o + B_w w`` from ``x(t0) ~ N(μ0, Σ0)``, with pothole resets
``x ← x + J_j`` at ``t_j``, each hit with probability ``p_j`` (5.32),
independently.  Two independent methods that must agree, and a Monte Carlo:

* :func:`cost_exact` — no step error: the mean trajectory by exact first-order-hold
  steps (``ṙ_o`` linear between preview samples) computed for all steps at once
  in modal coordinates, the per-step quadratic integral from a Van Loan matrix,
  ``∫ e^{Aᵀs}Qe^{As}ds`` and its integral from two Lyapunov equations
  (``AᵀP + PA = e^{AᵀT}Qe^{AT} − Q``, ``AᵀS + SA = P − TQ``).  Costs add as
  ``½[∫ m̄ᵀQm̄ + tr(Σ0 P_T) + B_wᵀ S_T B_w + Σ_j p_j(1 − p_j) J_jᵀ P(T − t_j) J_j]``
  with ``m̄`` the mean trajectory with expected jumps ``p_j J_j``.
* :func:`cost_rk4` — the backward equations of the cost-to-go
  ``V = ½xᵀPx − xᵀg + φ`` (5.18), corrected (errata, chapter 5), with RK4::

      Ṗ + AᵀP + PA + Q = 0                    (5.19 without the trace·I term)
      ġ = P B_r ṙ_o − Aᵀ g                     (5.20)
      φ̇ = ṙ_oᵀ B_rᵀ g − ½ B_wᵀ P B_w           (5.21 with the trace term moved here)
      P(T) = 0, g(T) = 0, φ(T) = 0             (5.22)

  stepping exactly to each pothole time, where the expected reset gives
  ``g ← g − p P J``, ``φ ← φ + p(½JᵀPJ − Jᵀg)``; then (5.29) corrected:
  ``E[V] = ½tr(PΣ) + ½μᵀPμ − μᵀg + φ``.
* :func:`cost_monte_carlo` — sample paths of the stochastic system (exact discrete
  noise), the sample mean of the cost with its standard error.

Pure numerics: arrays and dataclasses in, numbers out.
"""
from __future__ import annotations

from dataclasses import dataclass, field
from functools import lru_cache

import numpy as np
from scipy.linalg import expm, solve_continuous_lyapunov
from scipy.signal import lfilter

from gateway.modes.quartercar import B_ROAD, QuarterCar


@dataclass(frozen=True)
class Pothole:
    t: float                   # hit time from t0 (s)
    jump: tuple[float, ...]    # x(t⁺) − x(t⁻)
    prob: float = 1.0


@dataclass(frozen=True)
class CostProblem:
    qc: QuarterCar
    q1: float
    q2: float
    horizon_s: float
    dt: float                          # spacing of the ṙ_o preview samples
    rdot: np.ndarray                   # ṙ_o at t = 0, dt, …, horizon (len N + 1)
    b_w: float                         # noise scale: B_w = b_w · B_r (already scaled with speed, 5.5)
    mu0: np.ndarray = field(default_factory=lambda: np.zeros(4))
    sigma0: np.ndarray = field(default_factory=lambda: np.zeros((4, 4)))
    potholes: tuple[Pothole, ...] = ()

    def __post_init__(self) -> None:
        n = int(round(self.horizon_s / self.dt))
        if abs(n * self.dt - self.horizon_s) > 1e-9 * max(1.0, self.horizon_s):
            raise ValueError("horizon must be a whole number of preview steps")
        if len(self.rdot) != n + 1:
            raise ValueError(f"rdot must have {n + 1} samples (t = 0 … horizon), got {len(self.rdot)}")
        for p in self.potholes:
            if not 0.0 <= p.t <= self.horizon_s:
                raise ValueError(f"pothole at t={p.t} outside the horizon")
            if not 0.0 <= p.prob <= 1.0:
                raise ValueError(f"hit probability {p.prob} not in [0, 1]")

    def rdot_at(self, t: float) -> float:
        return float(np.interp(t, np.arange(len(self.rdot)) * self.dt, self.rdot))


# ------------------------------------------------------------------ exact
def _foh_aug(A: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """expm of the 6×6 augmented system z = [x; u; u̇] with ẋ = Ax + B_r u, u̇ constant (and that system)."""
    F = np.zeros((6, 6))
    F[:4, :4] = A
    F[:4, 4] = B_ROAD
    F[4, 5] = 1.0
    return expm(F * h), F


def _van_loan_w(F: np.ndarray, Qz: np.ndarray, h: float) -> np.ndarray:
    """W = ∫₀ʰ e^{Fᵀs} Qz e^{Fs} ds."""
    return _van_loan(F, Qz, h)[0]


def _van_loan(F: np.ndarray, Qz: np.ndarray, h: float) -> tuple[np.ndarray, np.ndarray]:
    """``(W, e^{Fh})`` from one exponential: W = ∫₀ʰ e^{Fᵀs} Qz e^{Fs} ds (Van Loan, 1978)."""
    n = F.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -F.T
    M[:n, n:] = Qz
    M[n:, n:] = F
    E = expm(M * h)
    W = E[n:, n:].T @ E[:n, n:]
    return 0.5 * (W + W.T), E[n:, n:]


def _p_of(A: np.ndarray, Q: np.ndarray, tau: float) -> np.ndarray:
    """P(τ) = ∫₀^τ e^{Aᵀs}Qe^{As}ds from AᵀP + PA = e^{AᵀT}Qe^{AT} − Q (reference form)."""
    E = expm(A * tau)
    P = solve_continuous_lyapunov(A.T, E.T @ Q @ E - Q)
    return 0.5 * (P + P.T)


class _Modal:
    """Closed forms in the eigenbasis of A (A = U Λ U⁻¹, distinct eigenvalues):
    P(τ) = U⁻ᵀ[Q̃ ∘ (e^{sτ} − 1)/s]U⁻¹, ∫₀ᵀP = U⁻ᵀ[Q̃ ∘ ((e^{sT} − 1)/s − T)/s]U⁻¹,
    with Q̃ = UᵀQU and s_ij = λ_i + λ_j."""

    def __init__(self, A: np.ndarray, Q: np.ndarray) -> None:
        lam, U = np.linalg.eig(A)
        self.Ui = np.linalg.inv(U)
        self.Qt = U.T @ Q @ U
        self.s = lam[:, None] + lam[None, :]

    def _back(self, M: np.ndarray) -> np.ndarray:
        R = (self.Ui.T @ M @ self.Ui).real
        return 0.5 * (R + R.T)

    def P(self, tau: float) -> np.ndarray:
        return self._back(self.Qt * np.expm1(self.s * tau) / self.s)

    def S(self, T: float) -> np.ndarray:
        return self._back(self.Qt * (np.expm1(self.s * T) / self.s - T) / self.s)


@lru_cache(maxsize=256)
def _mode_mats(qc: QuarterCar, mode: int, q1: float, q2: float, h: float):
    """What depends only on the model, the mode, the weights and the step (cached across requests)."""
    A = qc.A(mode)
    Q = qc.Q(mode, q1, q2)
    Eh, F = _foh_aug(A, h)
    Qz = np.zeros((6, 6)); Qz[:4, :4] = Q
    W = _van_loan_w(F, Qz, h)
    lam, V = np.linalg.eig(Eh[:4, :4])
    return A, Q, Eh, F, Qz, W, lam, V, np.linalg.inv(V), _Modal(A, Q)


def cost_exact(prob: CostProblem, mode: int) -> float:
    """Expected cost of ``mode`` with no discretisation error (module docstring)."""
    T, h = prob.horizon_s, prob.dt
    A, Q, Eh, F, Qz, W, lam, V, Vi, modal = _mode_mats(prob.qc, mode, float(prob.q1), float(prob.q2), float(h))
    u = np.asarray(prob.rdot, float)
    N = len(u) - 1
    Phi, G0, G1 = Eh[:4, :4], Eh[:4, 4], Eh[:4, 5]        # G1 multiplies u̇ = Δu/h
    du = np.diff(u) / h
    c = np.outer(u[:-1], G0) + np.outer(du, G1)           # (N, 4) input to each step
    # expected jumps enter as exact impulses inside their step
    jump_steps = []
    for p in prob.potholes:
        J = np.asarray(p.jump, float) * p.prob
        k = min(int(p.t // h), N - 1)
        h1 = p.t - k * h
        h2 = (k + 1) * h - p.t
        W1, E1 = _van_loan(F, Qz, h1) if h1 > 1e-15 else (np.zeros((6, 6)), np.eye(6))
        W2, E2 = _van_loan(F, Qz, h2) if h2 > 1e-15 else (np.zeros((6, 6)), np.eye(6))
        c[k] += E2[:4, :4] @ J
        jump_steps.append((k, W1, E1, W2, J))
    # x_k for all k: modal coordinates, one first-order recurrence per eigenvalue
    xi0 = Vi @ np.asarray(prob.mu0, complex)
    cin = c @ Vi.T
    X = np.empty((N + 1, 4))
    xi = np.empty((N + 1, 4), complex)
    xi[0] = xi0
    for j in range(4):
        y, _ = lfilter([1.0], [1.0, -lam[j]], cin[:, j], zi=[lam[j] * xi0[j]])
        xi[1:, j] = y
    X[:] = (xi @ V.T).real
    Z = np.column_stack([X[:-1], u[:-1], du])
    mean_cost = float(((Z @ W) * Z).sum())
    # steps with a jump: replace the smooth-step integral by the two exact pieces
    for k, W1, E1, W2, J in jump_steps:
        z = Z[k]
        mean_cost -= float(z @ W @ z)
        mean_cost += float(z @ W1 @ z)
        z1 = E1 @ z
        z1[:4] += J
        mean_cost += float(z1 @ W2 @ z1)
    P_T = modal.P(T)
    S_T = modal.S(T)
    bw = prob.b_w * B_ROAD
    var_cost = float(np.trace(np.asarray(prob.sigma0) @ P_T)) + float(bw @ S_T @ bw)
    for p in prob.potholes:
        if 0.0 < p.prob < 1.0:
            J = np.asarray(p.jump, float)
            var_cost += p.prob * (1 - p.prob) * float(J @ modal.P(T - p.t) @ J)
    return 0.5 * (mean_cost + var_cost)


# -------------------------------------------------------------------- RK4
def cost_rk4(prob: CostProblem, mode: int, h: float | None = None) -> float:
    """Expected cost of ``mode`` from the corrected backward equations (5.19)–(5.22) with RK4."""
    qc = prob.qc
    A = qc.A(mode)
    Q = qc.Q(mode, prob.q1, prob.q2)
    Br = B_ROAD
    bw = prob.b_w * Br
    T = prob.horizon_s
    h = h or prob.dt
    knots = sorted({0.0, T, *[p.t for p in prob.potholes]})
    resets: dict[float, list[Pothole]] = {}
    for p in prob.potholes:
        resets.setdefault(p.t, []).append(p)
    t_grid = np.arange(len(prob.rdot)) * prob.dt
    r_of = lambda t: float(np.interp(t, t_grid, prob.rdot))

    def f(t, P, g):
        dP = -(A.T @ P + P @ A + Q)
        r = r_of(t)
        dg = P @ Br * r - A.T @ g
        dphi = r * (Br @ g) - 0.5 * (bw @ P @ bw)
        return dP, dg, dphi

    P = np.zeros((4, 4)); g = np.zeros(4); phi = 0.0
    for seg_end, seg_start in zip(knots[::-1][:-1], knots[::-1][1:]):
        t = seg_end
        if t in resets and t < T:
            pass
        n = max(int(np.ceil((seg_end - seg_start) / h - 1e-9)), 1)
        hh = (seg_end - seg_start) / n
        for _ in range(n):
            k1 = f(t, P, g)
            k2 = f(t - hh / 2, P - hh / 2 * k1[0], g - hh / 2 * k1[1])
            k3 = f(t - hh / 2, P - hh / 2 * k2[0], g - hh / 2 * k2[1])
            k4 = f(t - hh, P - hh * k3[0], g - hh * k3[1])
            P = P - hh / 6 * (k1[0] + 2 * k2[0] + 2 * k3[0] + k4[0])
            g = g - hh / 6 * (k1[1] + 2 * k2[1] + 2 * k3[1] + k4[1])
            phi = phi - hh / 6 * (k1[2] + 2 * k2[2] + 2 * k3[2] + k4[2])
            t -= hh
        t = seg_start
        for p in resets.get(seg_start, ()):   # crossing t_p backwards: V(t_p⁻) from V(t_p⁺)
            J = np.asarray(p.jump, float)
            phi = phi + p.prob * (0.5 * J @ P @ J - J @ g)
            g = g - p.prob * (P @ J)
    mu, S = np.asarray(prob.mu0, float), np.asarray(prob.sigma0, float)
    return float(0.5 * np.trace(P @ S) + 0.5 * mu @ P @ mu - mu @ g + phi)


# ------------------------------------------------------------- Monte Carlo
def cost_monte_carlo(prob: CostProblem, mode: int, n_paths: int = 4000, h: float = 0.001,
                     seed: int = 0) -> tuple[float, float]:
    """Sample mean of the cost over ``n_paths`` paths and its standard error."""
    rng = np.random.default_rng(seed)
    qc = prob.qc
    A = qc.A(mode)
    Q = qc.Q(mode, prob.q1, prob.q2)
    T = prob.horizon_s
    n = int(round(T / h))
    Eh, F = _foh_aug(A, h)
    Phi, G0, G1 = Eh[:4, :4], Eh[:4, 4], Eh[:4, 5]
    # exact discrete noise covariance over one step (Van Loan)
    bw = prob.b_w * B_ROAD
    M = np.zeros((8, 8)); M[:4, :4] = -A; M[:4, 4:] = np.outer(bw, bw); M[4:, 4:] = A.T
    E = expm(M * h)
    Qd = E[4:, 4:].T @ E[:4, 4:]
    Qd = 0.5 * (Qd + Qd.T)
    Lq = np.linalg.cholesky(Qd + 1e-300 * np.eye(4)) if np.any(Qd) else np.zeros((4, 4))
    tg = np.arange(n + 1) * h
    u = np.interp(tg, np.arange(len(prob.rdot)) * prob.dt, prob.rdot)
    du = np.diff(u) / h
    S0 = np.asarray(prob.sigma0, float)
    L0 = np.linalg.cholesky(S0 + 1e-30 * np.eye(4)) if np.any(S0) else np.zeros((4, 4))
    x = np.asarray(prob.mu0, float)[None, :] + rng.standard_normal((n_paths, 4)) @ L0.T
    jumps: dict[int, list[tuple[np.ndarray, np.ndarray]]] = {}
    for p in prob.potholes:
        k = int(round(p.t / h))
        hits = rng.random(n_paths) < p.prob
        jumps.setdefault(k, []).append((np.asarray(p.jump, float), hits))
    cost = np.zeros(n_paths)
    q_prev = np.einsum("pi,ij,pj->p", x, Q, x)
    for k in range(n):
        for J, hits in jumps.get(k, ()):
            x = x + np.outer(hits, J)
            q_prev = np.einsum("pi,ij,pj->p", x, Q, x)
        x = x @ Phi.T + (G0 * u[k] + G1 * du[k]) + rng.standard_normal((n_paths, 4)) @ Lq.T
        q = np.einsum("pi,ij,pj->p", x, Q, x)
        cost += 0.5 * h * (q_prev + q)
        q_prev = q
    cost *= 0.5
    return float(cost.mean()), float(cost.std(ddof=1) / np.sqrt(n_paths))


def select_mode(prob: CostProblem, modes: list[int] | None = None) -> tuple[list[float], int]:
    """Costs of every mode (exact method) and the best one (5.24)."""
    modes = list(range(len(prob.qc.damping))) if modes is None else modes
    costs = [cost_exact(prob, m) for m in modes]
    return costs, modes[int(np.argmin(costs))]


# ------------------------------------------------------- delay prediction
@lru_cache(maxsize=256)
def _predict_mats(qc: QuarterCar, mode: int, h: float):
    A = qc.A(mode)
    Eh, F = _foh_aug(A, h)
    # ∫₀ʰ e^{As} B_r B_rᵀ e^{Aᵀs} ds: Van Loan with F = Aᵀ
    Qd, _ = _van_loan(A.T, np.outer(B_ROAD, B_ROAD), h)
    return Eh[:4, :4], Eh[:4, 4], Eh[:4, 5], 0.5 * (Qd + Qd.T)


def predict_state(qc: QuarterCar, mode: int, mu: np.ndarray, sigma: np.ndarray, rdot: np.ndarray, dt: float,
                  b_w: float) -> tuple[np.ndarray, np.ndarray]:
    """The state at ``t0`` predicted from the estimate at ``t_s`` (5.25)–(5.26), exactly.

    Over ``[t_s, t0]`` (``len(rdot) − 1`` steps of ``dt``) the mode in force ``mode``
    (``i⁻``) applies: ``μ̇ = A μ + B_r ṙ_o``, ``Σ̇ = AΣ + ΣAᵀ + B_w B_wᵀ`` with
    ``B_w = b_w·B_r`` (5.26 prints ``B Bᵀ``); steps are exact with ``ṙ_o`` linear
    between samples and the noise integral ``∫e^{As}B_wB_wᵀe^{Aᵀs}ds`` from Van Loan.
    """
    Phi, G0, G1, Qd = _predict_mats(qc, mode, float(dt))
    m = np.asarray(mu, float).copy()
    S = np.asarray(sigma, float).copy()
    u = np.asarray(rdot, float)
    Qs = (b_w * b_w) * Qd
    for k in range(len(u) - 1):
        m = Phi @ m + G0 * u[k] + G1 * (u[k + 1] - u[k]) / dt
        S = Phi @ S @ Phi.T + Qs
    return m, 0.5 * (S + S.T)
