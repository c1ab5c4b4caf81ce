"""Answering a car's mode request (thesis §5.4, Fig. 5.1): pure, time passed in.

A request carries the car's estimate at ``t_s = t_v2c`` (the front half-car's
``x̂``, its covariance, speed, position, heading, odometer and the mode in force
``i⁻``).  The answer:

1. **State.**  The half-car state ``[q1, q2, ż, θ̇]`` maps onto the front-left
   quarter-car ``[x1, x2, x3, x4]`` of (5.1): ``x3 = q1``, ``x4 = ż + L1·θ̇`` (the
   body above that corner), ``x2 = v̂1`` (the half-car's wheel follows the road,
   so the observer's road velocity is the hub's) and ``x1 = 0`` (tyre deflection
   is not estimated), with the covariance ``TΣTᵀ`` plus a prior variance on the two
   corner states the half-car does not have (``prior_sd``).
2. **Delay** (§5.4).  The command takes effect ``δ`` after ``t_s``: the uplink
   delay measured from ``t_v2c`` plus the downlink, which is not known yet, so
   the cost is averaged over delay scenarios ``δ_k = δ_up + f·downlink_s``.  Over
   ``[t_s, t_s + δ]`` the mode ``i⁻`` applies: the state is predicted with
   (5.25)–(5.26) (:func:`~gateway.modes.cost.predict_state`); the car meanwhile
   travels ``v·δ`` (speed constant, as §5.4 assumes).
3. **GPS error.**  The along-track position error shifts the preview and the
   pothole hit times: three-point Gauss–Hermite scenarios ``0, ±√3·σ`` with
   weights ``2/3, 1/6, 1/6`` (exact for the mean of polynomials to degree 5).
4. **Cost.**  For every scenario and mode, (5.11)–(5.18) and (5.32) with the exact
   method; the mode with the least weighted mean cost (5.24) is sent with its
   validity: until ``t_s + δ_max + validity_s`` (at most the contract's 5 s from
   now) and for the stretch of road the car covers until then.

A request that is malformed, for a car too slow to preview, or older than
``max_age_s`` on arrival gets no answer (a reason instead): the car then keeps
its fallback, which is never less safe than a stale command.
"""
from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from gateway.modes.cost import CostProblem, Pothole, cost_exact, predict_state
from gateway.modes.quartercar import QuarterCar, pothole_reset
from gateway.preview.index import RoadPreview


class ModeRequestError(ValueError):
    """A mode request that cannot be answered (the message says why)."""


@dataclass(frozen=True)
class ModeServiceConfig:
    horizon_s: float = 10.0
    dt: float = 0.01
    q1: float = 1e6
    q2: float = 1e3
    validity_s: float = 2.0
    downlink_s: float = 0.05
    delay_factors: tuple[float, ...] = (1.0, 3.0)
    gps_sigma_m: float = 1.0
    min_speed_mps: float = 2.0
    max_age_s: float = 1.5
    max_validity_s: float = 5.0
    prior_sd: tuple[float, float] = (0.003, 0.05)   # x1 (m), x2 (m/s) where the half-car has no estimate

    def __post_init__(self) -> None:
        if not 0 < self.validity_s <= self.max_validity_s:
            raise ValueError(f"validity_s must be in (0, {self.max_validity_s}]")
        if not self.delay_factors:
            raise ValueError("delay_factors: at least one delay scenario")


@dataclass(frozen=True)
class ModeDecision:
    mode: int
    costs: tuple[float, ...]          # weighted mean cost per mode
    delays_s: tuple[float, ...]
    shifts_m: tuple[float, ...]
    potholes: int
    coverage: float
    command: dict = field(default_factory=dict)


def quarter_state(x_hat: np.ndarray, sigma: np.ndarray, l1: float, v1: float | None,
                  prior_sd: tuple[float, float]) -> tuple[np.ndarray, np.ndarray]:
    """Half-car ``[q1, q2, ż, θ̇]`` (and its covariance) → front-left quarter-car ``[x1, x2, x3, x4]``."""
    T = np.array([[0.0, 0.0, 0.0, 0.0],
                  [0.0, 0.0, 0.0, 0.0],
                  [1.0, 0.0, 0.0, 0.0],
                  [0.0, 0.0, 1.0, l1]])
    mu = T @ np.asarray(x_hat, float)
    mu[1] = 0.0 if v1 is None else float(v1)
    S = T @ np.asarray(sigma, float) @ T.T
    S[0, 0] += prior_sd[0] ** 2
    S[1, 1] += prior_sd[1] ** 2
    return mu, 0.5 * (S + S.T)


def _finite(req: dict, key: str) -> float:
    """``req[key]`` as a finite number; :class:`ModeRequestError` otherwise."""
    return float(_finite_array(req, key, ()))


def _finite_array(req: dict, key: str, shape: tuple[int, ...]) -> np.ndarray:
    """``req[key]`` as a finite array of ``shape``; :class:`ModeRequestError` otherwise."""
    try:
        a = np.asarray(req[key], float)
    except (KeyError, TypeError, ValueError):
        raise ModeRequestError(f"{key}: missing or not numeric") from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise ModeRequestError(f"{key}: must be finite with shape {shape or 'scalar'}")
    return a


def parse_request(req: object) -> dict:
    """The fields the service uses, checked; :class:`ModeRequestError` otherwise."""
    if not isinstance(req, dict):
        raise ModeRequestError("a mode request must be a JSON object")
    if req.get("schema") != 1:
        raise ModeRequestError(f"schema: must be 1, got {req.get('schema')!r}")
    for k in ("request_id", "vehicle_id"):
        if not isinstance(req.get(k), str) or not req[k]:
            raise ModeRequestError(f"{k}: must be a non-empty string")
    out = {"request_id": req["request_id"], "vehicle_id": req["vehicle_id"],
           "t_v2c": _finite(req, "t_v2c"), "x_hat": _finite_array(req, "x_hat", (4,)),
           "sigma": _finite_array(req, "sigma", (4, 4)), "speed_mps": _finite(req, "speed_mps")}
    mode = req.get("mode_now")
    if not isinstance(mode, int) or isinstance(mode, bool) or mode < 0:
        raise ModeRequestError("mode_now: must be a mode index >= 0")
    out["mode_now"] = mode
    for k in ("lat", "lon", "heading_deg"):
        if req.get(k) is None:
            raise ModeRequestError(f"{k}: needed to preview the road")
        out[k] = _finite(req, k)
    if abs(out["lat"]) > 90 or abs(out["lon"]) > 180:
        raise ModeRequestError("lat/lon out of range")
    out["odometer_m"] = _finite(req, "odometer_m") if req.get("odometer_m") is not None else None
    w = req.get("w_hat")
    out["v1"] = float(_finite_array(req, "w_hat", (2,))[0]) if w is not None else None
    return out


def preview_distance(cfg: ModeServiceConfig, speed: float, uplink_s: float) -> float:
    """How far ahead the preview must reach for every scenario."""
    d_max = uplink_s + max(cfg.delay_factors) * cfg.downlink_s
    return speed * (d_max + cfg.horizon_s) + 3.0 * cfg.gps_sigma_m + 2.0


def decide(req: dict, preview: RoadPreview, qc: QuarterCar, l1: float, now: float,
           cfg: ModeServiceConfig, reset_table=None) -> ModeDecision:
    """The best mode for a parsed request (:func:`parse_request`) given the road preview ahead;
    ``l1`` is the vehicle's CG-to-left-wheel distance (the corner the quarter-car stands for).
    ``reset_table`` (:class:`onboard.pothole.reset.ResetTable`) gives the pothole resets of the chapter 2
    multi-phase model; without it, the free-fall reset of :func:`~gateway.modes.quartercar.pothole_reset`."""
    v = req["speed_mps"]
    if v < cfg.min_speed_mps:
        raise ModeRequestError(f"too slow to preview: {v:.2f} m/s < {cfg.min_speed_mps} m/s")
    if not 0 <= req["mode_now"] < len(qc.damping):
        raise ModeRequestError(f"mode_now: {req['mode_now']} not a mode of this vehicle")
    uplink = max(0.0, now - req["t_v2c"])
    if uplink > cfg.max_age_s:
        raise ModeRequestError(f"stale: {uplink:.2f} s old on arrival > {cfg.max_age_s} s")
    dt, T = cfg.dt, cfg.horizon_s
    mu_s, sig_s = quarter_state(req["x_hat"], req["sigma"], l1, req["v1"], cfg.prior_sd)
    b_w = preview.b_w(v)
    delays = tuple(round((uplink + f * cfg.downlink_s) / dt) * dt for f in cfg.delay_factors)
    a = math.sqrt(3.0) * cfg.gps_sigma_m
    shifts, weights = (0.0, -a, a), (2 / 3, 1 / 6, 1 / 6)
    n_modes = len(qc.damping)
    total = np.zeros(n_modes)
    resets = {}
    for delay in delays:
        for shift, w in zip(shifts, weights):
            pre = preview.rdot(v, dt, delay, shift) if delay > 0 else np.zeros(1)
            mu0, sig0 = predict_state(qc, req["mode_now"], mu_s, sig_s, pre, dt, b_w)
            s0 = shift + v * delay
            rdot = preview.rdot(v, dt, T, s0)
            pots = []
            for p in preview.potholes:
                t_hit = (p.distance_m - s0) / v
                if 0.0 <= t_hit <= T and p.prob > 0:
                    key = (p.length_m, p.edge_diff_m, p.depth_m)
                    if key not in resets:
                        resets[key] = tuple(reset_table(p.length_m, p.depth_m, v) if reset_table is not None else
                                            pothole_reset(qc, p.length_m, p.edge_diff_m, v, p.depth_m))
                    pots.append(Pothole(t_hit, resets[key], min(1.0, p.prob)))
            prob = CostProblem(qc, cfg.q1, cfg.q2, T, dt, rdot, b_w, mu0, sig0, tuple(pots))
            total += (w / len(delays)) * np.array([cost_exact(prob, m) for m in range(n_modes)])
    best = int(np.argmin(total))
    valid_until = min(req["t_v2c"] + max(delays) + cfg.validity_s, now + cfg.max_validity_s)
    valid_from = min(now, valid_until - 1e-3)
    cmd = {"schema": 1, "vehicle_id": req["vehicle_id"], "request_id": req["request_id"], "mode": best,
           "t_c2v": now, "valid_from": valid_from, "valid_until": valid_until}
    if req["odometer_m"] is not None:
        cmd["road_from_m"] = req["odometer_m"]
        cmd["road_to_m"] = req["odometer_m"] + v * (valid_until - req["t_v2c"]) + 3.0 * cfg.gps_sigma_m
    return ModeDecision(best, tuple(float(c) for c in total), delays, shifts, len(preview.potholes),
                        preview.coverage, cmd)
