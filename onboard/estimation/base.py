"""Common interface and configuration of the state estimators.

Both estimators work on the front half-car (3.1)–(3.3) augmented, where the
vehicle has those sensors, with a constant-plus-random-walk bias on
``BodyAccelZ`` and ``RollRate``.  The thesis model has none (errata, chapter 3:
with Table 3.1 one pole of ``A + FC`` sits near −0.0014 rad/s, so an
accelerometer bias of 0.02 m/s² grows into a large heave-velocity error);
estimating the bias as a state keeps the estimates from drifting.  The bias
states are observable: ``A`` is non-singular (k_s > 0), so the only
eigenvalue-0 modes are the biases themselves and they reach ``y`` directly.

One discrete filter per damping mode is precomputed (the gain depends on c_s);
:meth:`StateEstimator.step` takes the mode in force each tick and switches.
"""
from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from typing import ClassVar

import numpy as np

from onboard.errors import ConfigError
from onboard.halfcar import HalfCarModel, build_halfcar
from onboard.vehicle import Vehicle

BIASED_OUTPUTS = ("BodyAccelZ", "RollRate")


@dataclass(frozen=True)
class EstimatorConfig:
    """Estimator parameters; defaults from thesis Table 3.1 and §3.3.2 (with the errata)."""

    kind: str = "jdp"                      # "jdp" (Theorem 3.1) or "kf" (filterpy baseline)
    mu_eta: tuple[float, float] = (1.0, 1.0)      # μ_η, mean jump size
    sigma_eta: float = 5.0                 # Σ_η = sigma_eta · I₂
    sigma_zeta: float = 10.0               # σ_ζ = sigma_zeta · I₂
    sigma_xi: float = 0.01                 # σ_ξ = sigma_xi · I_p (errata: I₃, not I₂), D₂ = I
    sigma_xi_by_output: dict[str, float] = field(default_factory=dict)   # per-output overrides of σ_ξ
    lam: float = 0.01                      # λ, jump rate
    kf_w: float = 10.0                     # KF: W = kf_w · I₄ (process noise intensity)
    kf_v: float = 1e-4                     # KF: V = kf_v · I_p (measurement noise covariance)
    bias_states: bool = True               # estimate BodyAccelZ / RollRate bias as states
    bias_walk: dict[str, float] = field(default_factory=lambda: {"BodyAccelZ": 0.5, "RollRate": 0.05})
    apply_mean_jump: bool = True           # the (Γ + FD)λμ_η term of (3.8)
    # the load transfer of braking, pulling away and turning as a known input u = [F, M] on the
    # front half-car (onboard/estimation/load_transfer.py), fed to the estimator and the observer
    load_transfer: bool = False
    # slowly varying forces on the front half-body, estimated: one vertical force at each front corner
    # whose deflection the car measures (the forces it can see), as a random walk of this intensity
    # in heave-acceleration units (m/s² per √s): braking, pulling away and cornering, or anything
    # else steady the load transfer's input does not explain (docs/estimation.md, "Braking, pulling
    # away and turning"); 0: none, the thesis's model
    force_walk: float = 2.0
    # after a (re)start the JDP averages the measurements this long, then starts again from the
    # steady state their means imply (biases, forces and the deflections they hold:
    # :func:`equilibrium`) and re-runs the window from it; 0: it starts from zero (an initial
    # accelerometer bias split between bias and force states excites the slow heave-velocity mode
    # for some 15 s). At most ``runtime.warmup_s``: detection starts on the settled estimate.
    settle_s: float = 2.0
    # standard deviation of the JDP estimate's error per state [q1, q2, ż, θ̇], measured against the
    # simulator's truth: at least the error on class-A roads, at most half that on class C
    # (tests/test_preview.py checks it); reported to the cloud with mode requests (§5.4): the
    # fixed-gain JDP has no error covariance of its own — Q of Theorem 3.1 bounds the error under
    # the jump model and is ~100× larger
    jdp_error_sd: tuple[float, float, float, float] = (0.0015, 0.0015, 0.012, 0.004)

    #: keys an earlier version read, and what took their place (named in the error a config gets)
    REPLACED_KEYS: ClassVar[dict[str, str]] = {
        "force_after_s": "replaced by settle_s: the JDP now starts settled, with its force states from the start"}

    def __post_init__(self) -> None:
        if self.kind not in ("jdp", "kf"):
            raise ConfigError(f"estimator.kind: must be 'jdp' or 'kf', got {self.kind!r}")
        for name in ("sigma_eta", "sigma_zeta", "sigma_xi", "kf_w", "kf_v"):
            if not getattr(self, name) > 0:
                raise ConfigError(f"estimator.{name}: must be > 0, got {getattr(self, name)}")
        if self.lam < 0:
            raise ConfigError(f"estimator.lam: must be >= 0, got {self.lam}")
        if len(self.jdp_error_sd) != 4 or not all(v > 0 for v in self.jdp_error_sd):
            raise ConfigError(f"estimator.jdp_error_sd: four standard deviations > 0, got {self.jdp_error_sd}")
        for k, v in self.sigma_xi_by_output.items():
            if k not in ("SuspDeflFL", "SuspDeflFR", "BodyAccelZ", "RollRate"):
                raise ConfigError(f"estimator.sigma_xi_by_output.{k}: not a measured output of the half-car")
            if not v > 0:
                raise ConfigError(f"estimator.sigma_xi_by_output.{k}: must be > 0, got {v}")
        if not 0 <= self.settle_s <= 10:
            raise ConfigError(f"estimator.settle_s: must be in [0, 10] s, got {self.settle_s}")
        if not self.force_walk >= 0:
            raise ConfigError(f"estimator.force_walk: must be >= 0 (0: no force states), got {self.force_walk}")
        for k, v in self.bias_walk.items():
            if k not in BIASED_OUTPUTS:
                raise ConfigError(f"estimator.bias_walk.{k}: unknown signal (one of {', '.join(BIASED_OUTPUTS)})")
            if not v > 0:
                raise ConfigError(f"estimator.bias_walk.{k}: must be > 0, got {v}")


def sigma_xi_diag(outputs: tuple[str, ...], cfg: "EstimatorConfig") -> "np.ndarray":
    """σ_ξ per measured output: ``sigma_xi`` unless ``sigma_xi_by_output`` names the output."""
    return np.array([cfg.sigma_xi_by_output.get(o, cfg.sigma_xi) for o in outputs])


@dataclass(frozen=True)
class AugmentedModel:
    """The half-car (3.3) with bias states appended, and the force states where configured:
    x_e = [x; b; f], w_e = [w; n_b; n_f]."""

    base: HalfCarModel
    A: np.ndarray
    Gamma: np.ndarray          # n_e × 2 (road inputs only)
    Gamma_b: np.ndarray        # n_e × n_b (bias random walks)
    C: np.ndarray
    D: np.ndarray
    bias_outputs: tuple[str, ...]
    Bu: np.ndarray             # n_e × 2: the known input u = [F, M] (onboard.halfcar.known_inputs)
    Du: np.ndarray             # p × 2
    n_force: int = 0           # force states after the biases: one per measured front corner
    #: 2 × n_force: [F, M] on the front half-body (N, N·m) per unit of each force state
    force_to_u: np.ndarray | None = None


def augment(model: HalfCarModel, cfg: EstimatorConfig) -> AugmentedModel:
    """Append one random-walk bias state per biased output the model measures, then (with
    ``cfg.force_walk``) one random-walk force state per front deflection it measures: a vertical
    force at that corner of the front half-body (3.1), entering as the known input does (heave and
    roll), in units of the heave acceleration it gives.  A car with one front deflection sees one
    such force (a force at the other corner that leaves its deflection alone is not observable)."""
    biased = [o for o in model.outputs if cfg.bias_states and o in BIASED_OUTPUTS]
    n, nb = model.n, len(biased)
    corners = [c for c in ("SuspDeflFL", "SuspDeflFR") if c in model.outputs] if cfg.force_walk else []
    nf = len(corners)
    ne = n + nb + nf
    A = np.zeros((ne, ne)); A[:n, :n] = model.A
    G = np.zeros((ne, 2)); G[:n] = model.Gamma
    Gb = np.zeros((ne, nb + nf))
    C = np.zeros((model.p, ne)); C[:, :n] = model.C
    for j, name in enumerate(biased):
        Gb[n + j, j] = cfg.bias_walk.get(name, 1e-3)
        C[model.outputs.index(name), n + j] = 1.0
    to_u = None
    if nf:
        half_mass = 1.0 / model.Bu[2, 0]                          # ½m_b: F per unit heave acceleration
        arm = {"SuspDeflFL": model.lever_left_m, "SuspDeflFR": -model.lever_right_m}
        to_u = np.array([[half_mass, half_mass * arm[c]] for c in corners]).T    # 2 × nf
        A[:n, n + nb:] = model.Bu @ to_u
        C[:, n + nb:] = model.Du @ to_u
        for j in range(nf):
            Gb[n + nb + j, nb + j] = cfg.force_walk
    Bu = np.zeros((ne, 2)); Bu[:n] = model.Bu
    return AugmentedModel(model, A, G, Gb, C, model.D.copy(), tuple(biased), Bu, model.Du.copy(), nf, to_u)


def equilibrium(m: AugmentedModel, y_mean: np.ndarray, u_mean: np.ndarray | None, sd: np.ndarray) -> np.ndarray:
    """The steady state ``[x; b; f]`` of the augmented model (3.3) that best explains the mean
    measurements ``y_mean`` (and mean known input ``u_mean``) of a still or steadily loaded car on a
    level road (w = 0): the body at rest, ``A x + B_u u = 0`` exactly over the half-car's rows, then
    ``C x + D_u u ≈ y_mean`` in least squares weighted by ``1/sd`` (σ_ξ per output).  With force
    states the system is square: the biases are the mean accelerometer and roll-rate readings, the
    forces those that hold the mean deflections.  Without them the deflections cannot be held (the
    springs return the body to zero) and only the biases are set."""
    from scipy.linalg import lstsq, null_space
    n = m.base.n
    Ad = m.A[:n]
    u = np.zeros(m.Bu.shape[1]) if u_mean is None else np.asarray(u_mean, float)
    zp = lstsq(Ad, -(m.Bu[:n] @ u))[0]             # a particular solution of the half-car's rows
    N = null_space(Ad)                              # the states the half-car leaves free at rest
    r = (np.asarray(y_mean, float) - m.C @ zp - m.Du @ u) / sd
    a = lstsq((m.C @ N) / sd[:, None], r)[0]
    return zp + N @ a


class StateEstimator(ABC):
    """A discrete-time estimator of the half-car states at a fixed period.

    ``step(y, mode)`` takes the measurement vector of this tick (ordered as
    :attr:`outputs`) and the damping mode in force and returns the estimate of
    ``x = [q1, q2, ż, θ̇]``.  ``bias`` gives the current bias estimates.  With
    ``cfg.load_transfer`` it also takes the known input ``u = [F, M]`` of the tick
    (:mod:`onboard.estimation.load_transfer`; None: zero).
    """

    def __init__(self, vehicle: Vehicle, cfg: EstimatorConfig, period_s: float) -> None:
        if not period_s > 0:
            raise ConfigError(f"estimator period must be > 0, got {period_s}")
        self.vehicle = vehicle
        self.cfg = cfg
        self.period_s = period_s
        self.models = [augment(build_halfcar(vehicle, m), cfg) for m in range(vehicle.n_modes)]
        self.outputs = self.models[0].base.outputs
        self.n = 4
        self.reset()

    @abstractmethod
    def reset(self) -> None:
        """Return to the initial estimate (zero states, zero bias)."""

    @abstractmethod
    def step(self, y: np.ndarray, mode: int, u: np.ndarray | None = None) -> np.ndarray:
        """Advance one period with measurement ``y`` (and known input ``u``, where the estimator
        takes one) under damping ``mode``; return x̂ (4,), an array no later step changes (the
        pipeline keeps it in its tick output without a copy)."""

    @property
    @abstractmethod
    def bias(self) -> dict[str, float]:
        """Current bias estimate per biased output."""

    @property
    def force(self) -> np.ndarray:
        """The estimated force on the front half-body as ``[F, M]`` (N, N·m; zero without force
        states): what the observer subtracts with the known input."""
        m = self.models[0]
        if not m.n_force:
            return np.zeros(2)
        i = 4 + len(m.bias_outputs)
        return m.force_to_u @ self._state()[i:i + m.n_force]

    def take_rerun(self) -> list[tuple[np.ndarray, int, np.ndarray | None, np.ndarray]] | None:
        """Once, on the tick a settling window ends (``settle_s``, the JDP): that window's ticks as
        estimated again from its settled start, as ``(x̂, mode, u, force)`` per tick, the last being
        this tick's; what follows the estimator (the observer) runs them again so that it goes on
        from them without a jump.  None on every other tick and for estimators without one."""
        return None

    @abstractmethod
    def _state(self) -> np.ndarray:
        """The full augmented state estimate ``[x; b; f]``."""

    @property
    @abstractmethod
    def covariance(self) -> np.ndarray:
        """Error covariance of x̂ (4 × 4): the KF's own, the JDP's as measured (``jdp_error_sd``)."""


def make_estimator(vehicle: Vehicle, cfg: EstimatorConfig, period_s: float) -> StateEstimator:
    """Build the estimator ``cfg.kind`` names."""
    if cfg.kind == "jdp":
        from onboard.estimation.jdp import JDPEstimator
        return JDPEstimator(vehicle, cfg, period_s)
    from onboard.estimation.kf import KalmanEstimator
    return KalmanEstimator(vehicle, cfg, period_s)
