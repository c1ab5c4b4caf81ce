"""Pothole detection by mode confidence, thesis (2.11)–(2.15): one Unscented Kalman Filter per mode.

Over each interval (``interval_s``, 0.01 s as §2.4.3) the three filters (filterpy's
``UnscentedKalmanFilter``, 12 states as (2.12)) start from the same estimate and run on the
measurements ``y = [v_x, a_z, ω]`` (2.13) taken at the sensor rate; each innovation's Gaussian
likelihood (2.14)–(2.15) updates the mode probabilities by Bayes' rule (2.11), from 1/3 each at
each interval's start as the thesis initialises (``transitions`` can instead carry the previous
interval's confidences through a Markov chain of Fig. 2.7's switching diagram).  The interval's most probable mode is its
mode, and its filter's estimate starts the next interval.  A pothole is detected when the
interval modes run 1 → 2 → 3 → 1 (Fig. 2.7; repeats allowed, 2 and 3 within ``max_crossing_s``),
starting from steady flat rolling and not within the rebound of the previous crossing
(``min_flat_before``, ``refractory_s``): after a crossing the wheel-hop rebound is explained by
modes 2 and 3 about as well as by flat rolling, and the interval modes flicker for a while.

What each mode means to its filter (the pothole parameters ν of (2.12) are hypotheses about
where the contact is, placed at each interval's start from the estimate): mode 1 rolls on
flat ground at the height under the wheel (the tread at its static compression); mode 2 rolls about an edge just behind the contact
point (the road falls away ahead); mode 3 meets an edge ahead, touching the ring at an angle
``theta_hit_deg`` ahead of the bottom point — several angles, equally likely, a mode's likelihood
the mean of its hypotheses' (the unknown ν marginalised).  The dynamics are those of
:mod:`onboard.pothole.multiphase` with that single contact.  Pure numerics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
from filterpy.kalman import MerweScaledSigmaPoints, UnscentedKalmanFilter

from onboard.pothole.multiphase import FLAT, FRONT_EDGE, REAR_EDGE, WheelParams, accelerations, contact_force, equilibrium


@dataclass(frozen=True)
class DetectorConfig:
    rate_hz: float = 1000.0
    interval_s: float = 0.01       # used when interval_samples is None
    interval_samples: int | None = 5   # samples per confidence interval (1 kHz: 5 ms; 100 Hz: 50 ms)
    sd_vx: float = 0.05            # measurement noise (m/s, m/s², rad/s)
    sd_az: float = 0.5
    sd_omega: float = 0.2
    behind_m: tuple[float, ...] = (0.01,)             # mode 2: the edge this far behind the contact point
    theta_hit_deg: tuple[float, ...] = (20.0, 35.0)   # mode 3: the edge met this far ahead of the bottom point
    process_sd: float = 0.02       # process noise scale
    max_crossing_s: float = 0.3
    min_confidence: float = 0.5
    model_sd_az: float = 0.0       # model error added to the a_z noise in the filters (m/s²)
    min_flat_before: int = 3       # a crossing starts from at least this many intervals of mode 1
    refractory_s: float = 0.3      # no new crossing this soon after one (the rebound)
    # mode transitions between intervals (rows from, columns to), the switching diagram of Fig. 2.7 as a
    # Markov chain (no way from 3 back to 2); None: 1/3 each interval, as the thesis initialises
    transitions: tuple | None = ((0.90, 0.08, 0.02), (0.05, 0.60, 0.35), (0.30, 0.0, 0.70))


def _contact(Y: np.ndarray, mode: int, ground: float, corner: np.ndarray, p: WheelParams):
    O = Y[:, 3:5]
    if mode == FLAT:
        n = np.tile([0.0, 1.0], (len(Y), 1))
        a = O[:, 1] - ground - p.radius
    else:
        rel = O - corner
        d = np.maximum(np.hypot(rel[:, 0], rel[:, 1]), 1e-6)
        n, a = rel / d[:, None], d - p.radius
    return n, a


def batch_rhs(Y: np.ndarray, mode: int, ground: float, corner: np.ndarray, p: WheelParams, tau: float) -> np.ndarray:
    """d/dt of states ``Y`` (m×12, as (2.12)) with the single contact of ``mode``."""
    n, a = _contact(Y, mode, ground, corner, p)
    Fx, Fz, f = contact_force(n, a, Y[:, 9:11], Y[:, 11], p)
    return np.hstack([Y[:, 6:], accelerations(Y, Fx, Fz, f, a, p, tau)])


def batch_measure(Y: np.ndarray, mode: int, ground: float, corner: np.ndarray, p: WheelParams, tau: float) -> np.ndarray:
    """``[v_x, a_z, ω]`` of states ``Y`` (2.13)."""
    acc = batch_rhs(Y, mode, ground, corner, p, tau)
    return np.column_stack([Y[:, 6], acc[:, 7], Y[:, 11]])


def rk4(Y, h, steps, *args):
    for _ in range(steps):
        k1 = batch_rhs(Y, *args)
        k2 = batch_rhs(Y + 0.5 * h * k1, *args)
        k3 = batch_rhs(Y + 0.5 * h * k2, *args)
        k4 = batch_rhs(Y + h * k3, *args)
        Y = Y + h / 6.0 * (k1 + 2 * k2 + 2 * k3 + k4)
    return Y


class _ModeUKF(UnscentedKalmanFilter):
    """filterpy's UKF with the sigma points propagated and measured as one batch."""

    def compute_process_sigmas(self, dt, fx=None, **fx_args):
        sig = self.points_fn.sigma_points(self.x, self.P)
        self.sigmas_f = (fx or self.fx)(sig, dt)


@dataclass
class Detection:
    modes: list = field(default_factory=list)          # (t, mode, confidences [3]) per interval
    detections: list = field(default_factory=list)     # (t_start of mode 2, t of the return to mode 1)

    @property
    def sequence(self) -> list[int]:
        out: list[int] = []
        for _, m, _ in self.modes:
            if not out or out[-1] != m:
                out.append(m)
        return out


class ModeConfidenceDetector:
    def __init__(self, p: WheelParams, v0: float, cfg: DetectorConfig | None = None) -> None:
        self.p, self.cfg = p, cfg or DetectorConfig()
        self.x0, self.tau = equilibrium(p, v0)
        self.a0 = self.x0[4] - p.radius                      # static tread deflection (ground at 0)
        c = self.cfg
        self.dt = 1.0 / c.rate_hz
        self.sub = max(1, int(math.ceil(self.dt / 5e-4)))
        self.R = np.diag([c.sd_vx ** 2, c.sd_az ** 2 + c.model_sd_az ** 2, c.sd_omega ** 2])
        self.T = None if c.transitions is None else np.asarray(c.transitions, float)
        if self.T is not None and (self.T.shape != (3, 3) or np.any(self.T < 0) or not np.allclose(self.T.sum(axis=1), 1.0)):
            raise ValueError("transitions: a 3×3 row-stochastic matrix")
        # process noise: white accelerations of intensity process_sd² on the velocity states (ω: ×10),
        # integrated over a step; positions take theirs through the dynamics
        q = c.process_sd
        self.Q = np.diag([1e-10] * 6 + [(q * s) ** 2 * self.dt for s in (0.2, 1, 1, 1, 1, 10)])

    def _filter(self, x, P, mode, ground, corner) -> _ModeUKF:
        pts = MerweScaledSigmaPoints(12, alpha=1e-3, beta=2.0, kappa=0.0)
        args = (mode, ground, corner, self.p, self.tau)
        h = self.dt / self.sub
        f = _ModeUKF(dim_x=12, dim_z=3, dt=self.dt, hx=None, fx=lambda S, dt: rk4(S, h, self.sub, *args), points=pts)
        f.x, f.P, f.Q, f.R = x.copy(), P.copy(), self.Q, self.R
        f._args = args
        return f

    def run(self, t: np.ndarray, Y: np.ndarray, x0: np.ndarray | None = None) -> Detection:
        """Measurements ``Y`` (k×3: v_x, a_z, ω) at times ``t`` (at ``rate_hz``) → interval modes and detections."""
        c, p = self.cfg, self.p
        x = (self.x0 if x0 is None else x0).copy()
        P = np.diag([1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-3, 1e-3, 1e-3, 1e-3, 1e-3, 1e-2])
        per = c.interval_samples or max(1, int(round(c.interval_s * c.rate_hz)))
        out = Detection()
        ths = [math.radians(a) for a in np.atleast_1d(c.theta_hit_deg)]
        behind = list(np.atleast_1d(c.behind_m))
        conf_prev = np.array([1 / 3, 1 / 3, 1 / 3])          # the thesis's initial confidences
        for k0 in range(0, len(t) - per + 1, per):
            ground = x[4] - (p.radius + self.a0)             # the road under the wheel, from the estimate
            O = x[3:5]
            # the hypotheses ν of each mode (equally likely a priori; a mode's likelihood is their mean)
            hyps = [(FLAT, np.zeros(2))] + [(FRONT_EDGE, np.array([O[0] - b, ground])) for b in behind] + \
                   [(REAR_EDGE, O + (p.radius + self.a0) * np.array([math.sin(a), -math.cos(a)])) for a in ths]
            filters = [(m, self._filter(x, P, m, ground, corner)) for m, corner in hyps]
            # p(m^j | Y_{k−1}) of (2.11): 1/3 each interval as the thesis, or carried through the transitions
            prior = np.full(3, 1 / 3) if self.T is None or k0 == 0 else self.T.T @ conf_prev
            ll = np.zeros(len(filters))
            for k in range(k0, k0 + per):
                z = Y[k]
                for i, (m, f) in enumerate(filters):
                    f.predict()
                    H = batch_measure(f.sigmas_f, *f._args)
                    it = iter(H)
                    f.update(z, hx=lambda s, it=it: next(it))
                    ll[i] += float(f.log_likelihood)
            logp = np.empty(3)
            for m in (FLAT, FRONT_EDGE, REAR_EDGE):
                sel = ll[[i for i, (mm, _) in enumerate(filters) if mm == m]]
                logp[m - 1] = math.log(max(prior[m - 1], 1e-300)) + sel.max() + math.log(np.mean(np.exp(sel - sel.max())))
            w = np.exp(logp - logp.max())
            conf = list(w / w.sum())
            conf_prev = np.array(conf)
            best = int(np.argmax(conf)) + 1
            if conf[best - 1] < c.min_confidence:
                best = FLAT
            out.modes.append((float(t[k0 + per - 1]), best, conf))
            i_best = max((i for i, (mm, _) in enumerate(filters) if mm == best), key=lambda i: ll[i])
            x, P = filters[i_best][1].x.copy(), filters[i_best][1].P.copy()
            P = 0.5 * (P + P.T) + np.eye(12) * 1e-9
        out.detections = _matches(out.modes, c.max_crossing_s, c.min_flat_before, c.refractory_s)
        return out


def _matches(modes: list, max_crossing_s: float, min_flat_before: int = 3, refractory_s: float = 0.3
             ) -> list[tuple[float, float]]:
    """Runs 1 → 2 … → 3 … → 1 (Fig. 2.7): 2 after at least ``min_flat_before`` intervals of 1, 3 and
    the return to 1 within ``max_crossing_s`` of it, none within ``refractory_s`` of the last."""
    found = []
    seq = [(t, m) for t, m, _ in modes]
    flat_run, i, last_end = 0, 0, -math.inf
    while i < len(seq):
        t, m = seq[i]
        if m == FLAT:
            flat_run += 1
            i += 1
            continue
        if m == FRONT_EDGE and flat_run >= min_flat_before and t - last_end > refractory_s:
            j = i
            while j < len(seq) and seq[j][1] == FRONT_EDGE:
                j += 1
            if j < len(seq) and seq[j][1] == REAR_EDGE:
                while j < len(seq) and seq[j][1] == REAR_EDGE:
                    j += 1
                if j < len(seq) and seq[j][1] == FLAT and seq[j][0] - t <= max_crossing_s:
                    found.append((t, seq[j][0]))
                    last_end = seq[j][0]
            i = max(j, i + 1)
        else:
            i += 1
        flat_run = 0
    return found


def sensor_samples(tr, rate_hz: float, rng: np.random.Generator, cfg: DetectorConfig | None = None
                   ) -> tuple[np.ndarray, np.ndarray]:
    """Measurements of a simulated trajectory at ``rate_hz``: each the mean over its sample period
    (the sensor's bandwidth) plus Gaussian noise."""
    cfg = cfg or DetectorConfig()
    dt_sim = float(tr.t[1] - tr.t[0])
    m = max(1, int(round(1.0 / (rate_hz * dt_sim))))
    n = (len(tr.t) // m) * m
    raw = np.column_stack([tr.y[:n, 6], tr.az[:n], tr.y[:n, 11]]).reshape(-1, m, 3).mean(axis=1)
    t = tr.t[:n].reshape(-1, m)[:, -1]
    noise = rng.normal(0, 1, raw.shape) * np.array([cfg.sd_vx, cfg.sd_az, cfg.sd_omega])
    return t, raw + noise
