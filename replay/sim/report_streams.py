"""Generated anomaly-report streams for the clustering tests and benchmarks. Pure.

* :func:`thesis_4_4` — the simulation of thesis §4.4: 15 days around the
  University of Michigan North Campus, anomalies 1–9 present on days 1–5,
  6–8 repaired and 10 appearing on day 6, 100–150 reports a day with a
  5·I₂ m² covariance, two false alarms on day 3 and two on day 5; anomalies
  1–3 and 6–8 lie close enough to form one cluster each.
* :func:`city_stream` — many anomalies over a city for many days, GPS error
  2–8 m, false alarms, repairs and new anomalies, with per-anomaly report
  rates from 1 to 30 a day (about 300k reports for 1,500 anomalies over 30 days).
"""
from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

EARTH_R = 6_378_137.0
DAY = 86_400.0
T0 = 1_765_497_600.0     # 2025-12-12 00:00 UTC


@dataclass(frozen=True)
class TrueAnomaly:
    aid: int
    lon: float
    lat: float
    label: str
    first_day: int
    last_day: int             # repaired after this day (inclusive)
    rate_per_day: float


def _offset(lat0: float, lon0: float, east_m: float, north_m: float) -> tuple[float, float]:
    return (lon0 + math.degrees(east_m / (EARTH_R * math.cos(math.radians(lat0)))),
            lat0 + math.degrees(north_m / EARTH_R))


def thesis_4_4(seed: int = 0) -> tuple[list[dict], list[TrueAnomaly], list[tuple[float, float, int]]]:
    """Reports (dicts per the contract), the true anomalies, and the false alarms (lon, lat, day)."""
    rng = np.random.default_rng(seed)
    lat0, lon0 = 42.2935, -83.7150
    layout = {1: (0, 0), 2: (3, 1), 3: (6, 0), 4: (180, 90), 5: (-150, 160), 6: (300, -120), 7: (303, -118),
              8: (306, -120), 9: (-220, -140), 10: (90, -260)}
    labels = ["small_pothole_right", "large_pothole_left", "speed_bump", "road_joint"]
    anomalies = []
    for aid, (e, n) in layout.items():
        lon, lat = _offset(lat0, lon0, e, n)
        first, last = (6, 15) if aid == 10 else (1, 5 if aid in (6, 7, 8) else 15)
        anomalies.append(TrueAnomaly(aid, lon, lat, labels[aid % 4], first, last, 0.0))
    false_alarms = []
    for day, (e, n) in [(3, (60, 300)), (3, (-300, 20)), (5, (250, 200)), (5, (-80, -330))]:
        lon, lat = _offset(lat0, lon0, e, n)
        false_alarms.append((lon, lat, day))
    reports: list[dict] = []
    k = 0
    for day in range(1, 16):
        present = [a for a in anomalies if a.first_day <= day <= a.last_day]
        n_rep = int(rng.integers(100, 151))
        times = np.sort(rng.uniform(0, DAY - 600, n_rep))
        picks = rng.integers(0, len(present), n_rep)
        for t, i in zip(times, picks):
            a = present[i]
            e, nn = rng.normal(0, math.sqrt(5.0), 2)
            lon, lat = _offset(a.lat, a.lon, e, nn)
            reports.append(_report(k, T0 + (day - 1) * DAY + t, lat, lon, a.label)); k += 1
        for lon, lat, fd in false_alarms:
            if fd == day:
                reports.append(_report(k, T0 + (day - 1) * DAY + DAY / 2, lat, lon, "small_pothole_left")); k += 1
    reports.sort(key=lambda r: r["time"])
    return reports, anomalies, false_alarms


def _report(k: int, t: float, lat: float, lon: float, label: str, vehicle: str = "veh-sim") -> dict:
    return {"schema": 1, "report_id": f"sim-{k:07d}", "vehicle_id": vehicle, "time": round(t, 3),
            "lat": round(lat, 7), "lon": round(lon, 7), "label": label, "speed_mps": 10.0,
            "peak_left_mps": 0.5, "peak_right_mps": 0.2}


def city_stream(n_anomalies: int = 1500, days: int = 30, seed: int = 0, false_alarm_rate: float = 0.05,
                repair_fraction: float = 0.25, new_fraction: float = 0.25, lat0: float = 42.33, lon0: float = -71.08,
                extent_m: float = 8000.0, locations: list[tuple[float, float]] | None = None,
                rate_range: tuple[float, float] = (1.0, 30.0)) -> tuple[list[dict], list[TrueAnomaly]]:
    """A city-scale stream: anomalies with log-uniform report rates (1–30 a day), GPS error 2–8 m
    (a per-report σ), false alarms as stray single reports, repairs and new anomalies."""
    rng = np.random.default_rng(seed)
    labels = ["large_pothole_left", "large_pothole_right", "small_pothole_left", "small_pothole_right",
              "speed_bump", "road_joint"]
    anomalies: list[TrueAnomaly] = []
    for aid in range(n_anomalies):
        if locations is not None:
            lat, lon = locations[aid % len(locations)]
        else:
            lon, lat = _offset(lat0, lon0, rng.uniform(-extent_m, extent_m), rng.uniform(-extent_m, extent_m))
        first, last = 1, days
        u = rng.random()
        if u < repair_fraction:
            last = int(rng.integers(5, days - 5))
        elif u < repair_fraction + new_fraction:
            first = int(rng.integers(3, days - 8))
        rate = float(math.exp(rng.uniform(math.log(rate_range[0]), math.log(rate_range[1]))))
        anomalies.append(TrueAnomaly(aid, lon, lat, labels[int(rng.integers(0, 6))], first, last, rate))
    reports: list[dict] = []
    k = 0
    mean_lat = float(np.mean([a.lat for a in anomalies]))
    mean_lon = float(np.mean([a.lon for a in anomalies]))
    for day in range(1, days + 1):
        for a in anomalies:
            if not a.first_day <= day <= a.last_day:
                continue
            n = rng.poisson(a.rate_per_day)
            if n == 0:
                continue
            sig = rng.uniform(2.0, 8.0, n)
            e = rng.normal(0, 1, n) * sig
            nn = rng.normal(0, 1, n) * sig
            t = rng.uniform(0, DAY - 600, n)
            for j in range(n):
                lon, lat = _offset(a.lat, a.lon, e[j], nn[j])
                reports.append(_report(k, T0 + (day - 1) * DAY + t[j], lat, lon, a.label)); k += 1
        n_false = rng.poisson(false_alarm_rate * len(anomalies))
        for _ in range(n_false):
            lon, lat = _offset(mean_lat, mean_lon, rng.uniform(-extent_m, extent_m), rng.uniform(-extent_m, extent_m))
            reports.append(_report(k, T0 + (day - 1) * DAY + rng.uniform(0, DAY - 600), lat, lon, labels[0])); k += 1
    reports.sort(key=lambda r: r["time"])
    return reports, anomalies
