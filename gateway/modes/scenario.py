"""Mode-selection scenarios: the thesis §5.5 scenario built in, others from a TOML file.

A scenario file::

    horizon_s = 10.0
    dt = 0.01
    q1 = 1e6
    q2 = 1e3
    vehicle = "onboard/vehicles/midsize-sedan.toml"   # or a [quarter_car] table
    [road]
    speed_mps = 15.0
    v0_mps = 20.0          # speed at which the noise scale b0 was measured (5.5)
    noise_b0 = 0.01
    segments = [ { t0 = 0.25, t1 = 0.75, kind = "cos", amp = -0.2, freq_hz = 1.0 } ]   # ṙ_o pieces
    [[pothole]]
    t = 2.0                # hit time (s from t0)
    length_m = 0.3
    edge_diff_m = 0.05
    prob = 1.0
    [state]
    mu0 = [0, 0, 0, 0]
    sigma0_diag = [0, 0, 0, 0]

Unknown keys are refused with their name.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from gateway.modes.cost import CostProblem, Pothole
from gateway.modes.quartercar import QuarterCar, pothole_reset
from onboard.errors import ConfigError
from onboard.tomlschema import Table, load_toml

THESIS_QC = QuarterCar(290.0, 60.0, 16800.0, 19000.0, 0.3, (200.0, 400.0, 800.0, 900.0, 1000.0))


def _rdot(segments: list[dict], horizon: float, dt: float) -> np.ndarray:
    t = np.arange(int(round(horizon / dt)) + 1) * dt
    r = np.zeros_like(t)
    for seg in segments:
        sel = (t >= seg["t0"] - 1e-12) & (t <= seg["t1"] + 1e-12)
        w = 2 * math.pi * seg.get("freq_hz", 1.0)
        if seg["kind"] == "cos":
            r[sel] += seg["amp"] * np.cos(w * t[sel])
        elif seg["kind"] == "sin":
            r[sel] += seg["amp"] * np.sin(w * t[sel])
        elif seg["kind"] == "const":
            r[sel] += seg["amp"]
        else:
            raise ConfigError(f"road segment kind must be cos, sin or const, got {seg['kind']!r}")
    return r


def thesis_5_5(pothole: bool) -> CostProblem:
    """§5.5: T = 10 s, ṙ_o = −0.2 cos 2πt on [0.25, 0.75] s and 0.05 sin 2πt on [6.25, 6.75] s,
    unit white noise scaled by 0.01 (at v_car,0 = 20 m/s, so ×15/20 at 15 m/s), Table 5.1–5.2,
    q1 = 10⁶, q2 = 10³, x̂(0) = 0; with the pothole: l = 0.3 m, d = 0.05 m hit at t = 2 s."""
    horizon, dt = 10.0, 0.01
    r = _rdot([{"t0": 0.25, "t1": 0.75, "kind": "cos", "amp": -0.2, "freq_hz": 1.0},
               {"t0": 6.25, "t1": 6.75, "kind": "sin", "amp": 0.05, "freq_hz": 1.0}], horizon, dt)
    pots: tuple[Pothole, ...] = ()
    if pothole:
        pots = (Pothole(2.0, tuple(pothole_reset(THESIS_QC, 0.3, 0.05, 15.0)), 1.0),)
    return CostProblem(THESIS_QC, 1e6, 1e3, horizon, dt, r, 0.01 * 15.0 / 20.0, potholes=pots)


BUILT_IN = {"thesis-5.5": lambda: thesis_5_5(False), "thesis-5.5-pothole": lambda: thesis_5_5(True)}


def load_scenario(path: str | Path) -> CostProblem:
    p = Path(path)
    top = Table(load_toml(p), "", f"{p}: ")
    horizon = top.positive("horizon_s")
    dt = top.positive("dt", 0.01)
    q1 = top.non_negative("q1")
    q2 = top.non_negative("q2")
    if top.has("vehicle"):
        from onboard.vehicle import load_vehicle
        vfile = Path(top.get("vehicle", str))
        qc = QuarterCar.from_vehicle(load_vehicle(vfile if vfile.is_absolute() else p.parent / vfile))
    else:
        t = top.table("quarter_car")
        qc = QuarterCar(t.positive("sprung_kg"), t.positive("unsprung_kg"), t.positive("k_s"), t.positive("k_us"),
                        t.positive("radius_m"), tuple(t.float_list("damping_ns_per_m", positive=True)))
        t.finish()
        if not qc.damping:
            raise ConfigError(f"{p}: quarter_car.damping_ns_per_m: must list at least one mode")
    road = top.table("road")
    speed = road.positive("speed_mps")
    v0 = road.positive("v0_mps", speed)
    b0 = road.non_negative("noise_b0", 0.0)
    segs = []
    for i, seg in enumerate(road.get("segments", list, [])):
        st = Table(seg, f"road.segments[{i}]", f"{p}: ")
        segs.append({"t0": st.get("t0", float), "t1": st.get("t1", float), "kind": st.get("kind", str),
                     "amp": st.get("amp", float), "freq_hz": st.get("freq_hz", float, 1.0)})
        st.finish()
    road.finish()
    pots = []
    for i, pt in enumerate(top.get("pothole", list, [])):
        t = Table(pt, f"pothole[{i}]", f"{p}: ")
        when, L = t.non_negative("t"), t.positive("length_m")
        d, pr = t.non_negative("edge_diff_m", 0.0), t.non_negative("prob", 1.0)
        t.finish()
        if pr > 1:
            raise ConfigError(f"{p}: pothole[{i}].prob: must be <= 1, got {pr}")
        pots.append(Pothole(when, tuple(pothole_reset(qc, L, d, speed)), pr))
    mu0 = np.zeros(4)
    sig = np.zeros((4, 4))
    if top.has("state"):
        st = top.table("state")
        m = st.float_list("mu0", [0.0] * 4)
        s = st.float_list("sigma0_diag", [0.0] * 4)
        st.finish()
        if len(m) != 4 or len(s) != 4 or min(s) < 0:
            raise ConfigError(f"{p}: state.mu0 and state.sigma0_diag must have 4 entries (variances >= 0)")
        mu0, sig = np.array(m), np.diag(s)
    top.finish()
    try:
        return CostProblem(qc, q1, q2, horizon, dt, _rdot(segs, horizon, dt), b0 * speed / v0, mu0, sig, tuple(pots))
    except ValueError as exc:
        raise ConfigError(f"{p}: {exc}") from None


def cmd_modes_evaluate(args) -> int:
    import json

    from gateway.modes.cost import cost_rk4, select_mode
    if args.scenario_name:
        if args.scenario_name not in BUILT_IN:
            raise ConfigError(f"--scenario must be one of {', '.join(BUILT_IN)}, got {args.scenario_name!r}")
        prob = BUILT_IN[args.scenario_name]()
    elif args.scenario:
        prob = load_scenario(args.scenario)
    else:
        raise ConfigError("give a SCENARIO file or --scenario NAME")
    costs, best = select_mode(prob)
    out = {"costs": [round(c, 6) for c in costs], "best_mode": best, "best_mode_number": best + 1,
           "damping_ns_per_m": list(prob.qc.damping), "method": "exact"}
    if args.check:
        rk = [cost_rk4(prob, m, h=prob.dt / 4) for m in range(len(costs))]
        out["rk4_costs"] = [round(c, 6) for c in rk]
        out["max_rel_diff"] = max(abs(a - b) / abs(a) for a, b in zip(costs, rk))
    print(json.dumps(out))
    return 0
