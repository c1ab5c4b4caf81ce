"""Town driving for simulated drives: stops, the braking before them, the pull-away after them,
and the right-angle turns some of them lead into.

A drive on the open road (the simulator's default) cruises between random target speeds with
|a| ≤ 1.2 m/s² on a gently curving route.  In town a car also brakes to a standstill at 1.5–3.5
m/s², waits, pulls away at 1–2.5 m/s² and turns at junctions, where the lateral acceleration
v²/R reaches about 3 m/s².  Those manoeuvres pitch and roll the body (the plant's load transfer,
:class:`replay.sim.plant.FullCarPlant`) by several centimetres of deflection within a second or
two: what the onboard detector must not take for an anomaly.

:func:`plan` lays the stops and turns along the road (a property of the road: the same for every
drive of a ``road_seed``); :func:`speed_profile` drives them; :func:`turn_curvature` is the
turns' share of the route's curvature.  Pure numerics.
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class UrbanSpec:
    """How often and how hard the car stops and turns (ranges are drawn from uniformly)."""

    stop_spacing_m: tuple[float, float] = (250.0, 600.0)   # road between one stop line and the next
    brake_mps2: tuple[float, float] = (1.5, 3.5)
    pull_away_mps2: tuple[float, float] = (1.0, 2.5)
    dwell_s: tuple[float, float] = (1.0, 6.0)
    turn_share: float = 0.5                                 # of stops followed by a right-angle turn
    turn_radius_m: tuple[float, float] = (10.0, 18.0)
    turn_lateral_mps2: float = 3.0                          # the speed through a turn: √(a·R)
    ramp_m: float = 3.0                                     # curvature ramps in and out over this
    jerk_mps3: float = 5.0                                  # how fast the acceleration changes (brake build-up)

    def __post_init__(self) -> None:
        for name in ("stop_spacing_m", "brake_mps2", "pull_away_mps2", "dwell_s", "turn_radius_m"):
            lo, hi = getattr(self, name)
            if not 0.0 < lo <= hi:
                raise ValueError(f"urban {name} must be 0 < lo <= hi, got {lo}, {hi}")
        if not 0.0 <= self.turn_share <= 1.0:
            raise ValueError(f"urban turn_share must be in [0, 1], got {self.turn_share}")
        if not self.jerk_mps3 > 0.0:
            raise ValueError(f"urban jerk_mps3 must be > 0, got {self.jerk_mps3}")
        if self.turn_lateral_mps2 <= 0.0 or self.ramp_m < 0.0:
            raise ValueError("urban turn_lateral_mps2 must be > 0 and ramp_m >= 0")
        if self.ramp_m >= math.pi / 2 * self.turn_radius_m[0]:
            raise ValueError(f"urban ramp_m {self.ramp_m} is longer than the shortest turn")


@dataclass(frozen=True)
class Stop:
    """A stop line at ``s_m`` along the road, how the car meets it, and the turn after it."""

    s_m: float
    brake_mps2: float
    pull_away_mps2: float
    dwell_s: float
    turn: int            # +1 left, −1 right, 0 straight on
    radius_m: float
    turn_from_m: float   # where the turn's curvature begins (a few metres past the line)

    def turn_length_m(self, ramp_m: float) -> float:
        """Road length from the turn's start to its end: a quarter circle with linear ramps."""
        return math.pi / 2 * self.radius_m + ramp_m if self.turn else 0.0


def plan(spec: UrbanSpec, start_m: float, length_m: float, rng: np.random.Generator) -> list[Stop]:
    """The stops along ``[start_m, length_m]`` (the first one a spacing after ``start_m``)."""
    out: list[Stop] = []
    s = start_m
    while True:
        s += rng.uniform(*spec.stop_spacing_m)
        if s > length_m:
            return out
        turn = int(rng.choice([-1, 1])) if rng.uniform() < spec.turn_share else 0
        out.append(Stop(s, rng.uniform(*spec.brake_mps2), rng.uniform(*spec.pull_away_mps2),
                        rng.uniform(*spec.dwell_s), turn, rng.uniform(*spec.turn_radius_m), s + 3.0))


def turn_curvature(stops: list[Stop], spec: UrbanSpec, s: np.ndarray) -> np.ndarray:
    """Signed curvature (1/m, positive turning right: the route's heading runs clockwise from
    north) of the turns at distances ``s``: a trapezoid per turn whose integral is exactly π/2."""
    s = np.asarray(s, float)
    k = np.zeros_like(s)
    ramp = spec.ramp_m
    for st in stops:
        if not st.turn:
            continue
        plateau = math.pi / 2 * st.radius_m - ramp
        a, b = st.turn_from_m, st.turn_from_m + ramp
        c, d = b + plateau, b + plateau + ramp
        shape = np.interp(s, [a, b, c, d], [0.0, 1.0, 1.0, 0.0], left=0.0, right=0.0)
        k -= st.turn * shape / st.radius_m          # a left turn (+1) turns the heading anticlockwise
    return k


def speed_profile(stops: list[Stop], spec: UrbanSpec, speed_range_mps: tuple[float, float], start_m: float,
                  rng: np.random.Generator, n: int, dt: float) -> np.ndarray:
    """Speed at every simulation step of a town drive starting at ``start_m``.

    Between stops the car cruises towards random targets in ``speed_range_mps`` (held 8–20 s,
    reached at the stop's pull-away rate, or 1.2 m/s² slowing); it brakes at the next stop's rate so
    as to halt on its line, waits there, and through a turn keeps to √(a_lat·R).  The acceleration
    changes at most ``jerk_mps3`` per second (brakes build up, a driver eases off the throttle);
    only the halt itself ends the braking at once.
    """
    lo, hi = speed_range_mps
    v = np.empty(n)
    cur = float(rng.uniform(lo, hi))
    target, hold = cur, 0
    s = start_m
    j = 0                      # the next stop
    braking, wait = False, 0.0
    acc = 0.0
    jerk = spec.jerk_mps3 * dt
    last: Stop | None = None   # the stop just left (its turn may be ahead)
    for k in range(n):
        if hold <= 0:
            target = float(rng.uniform(lo, hi))
            hold = int(rng.uniform(8.0, 20.0) / dt)
        hold -= 1
        if wait > 0.0:                                   # standing at a stop line
            wait -= dt
            cur, acc = 0.0, 0.0
            v[k] = cur
            continue
        want = None
        if j < len(stops):
            st = stops[j]
            d = st.s_m - s
            # braking starts where the stop's rate, built up at the jerk limit, halts the car on the line
            if braking or d <= cur * cur / (2.0 * st.brake_mps2) + cur * st.brake_mps2 / (2.0 * spec.jerk_mps3) + cur * dt:
                braking = True
                if d <= cur * dt or cur <= 0.002:         # on the line: stop, wait, then pull away
                    cur, acc, braking, wait, last, j = 0.0, 0.0, False, st.dwell_s, st, j + 1
                    v[k] = cur
                    s += cur * dt
                    continue
                want = -cur * cur / (2.0 * max(d, 1e-3))  # the constant rate that halts on the line
        if want is None:
            up = last.pull_away_mps2 if last is not None else 1.2
            gap = _cap(target, last, spec, s) - cur
            want = min(max(gap / 0.5, -1.2), up)          # towards the target, easing in over its last 0.5 s
        acc += min(max(want - acc, -jerk), jerk)
        cur = max(cur + acc * dt, 0.0)
        v[k] = cur
        s += cur * dt
    return v


def _cap(target: float, last: Stop | None, spec: UrbanSpec, s: float) -> float:
    """The target speed, kept to √(a_lat·R) while in the turn after the last stop."""
    if last is not None and last.turn and s < last.turn_from_m + last.turn_length_m(spec.ramp_m):
        return min(target, math.sqrt(spec.turn_lateral_mps2 * last.radius_m))
    return target

