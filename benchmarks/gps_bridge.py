"""How far from the road a GPS outage's bridge puts the road features inside it.

The runtime places a report at the GPS track's position for the odometer reading where the front
axle met the anomaly (``onboard/positioning.py``).  Across an outage (the simulated drives lose GPS
0–2 times, 3–12 s each, on a gently curving route) that position is a bridge between the fixes on
either side.  For every road feature that lies inside an outage of a set of simulated drives, this
feeds the drive's valid fixes (against the drive's true odometer) to a ``GpsTrack`` and compares the
position it gives with the feature's true one, for the shipped bridge (a cubic Hermite curve) and,
as the baseline measured in the same run, one straight line fitted to the fixes on both sides (the
bridge shipped until the twenty-third session).  The detection benchmark matches a report within
8 m, so a bridge error above that turns a found anomaly into a miss and a false report.

Run: python benchmarks/gps_bridge.py [--drives 24] [--seed0 200] [--urban]
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from onboard.positioning import EARTH_R, GpsTrack
from onboard.vehicle import load_vehicle
from replay.sim.drive import simulate_drive
from replay.sim.urban import UrbanSpec

sys.path.insert(0, str(Path(__file__).resolve().parent))
from detection_accuracy import suite  # noqa: E402


def straight_bridge(S: np.ndarray, E: np.ndarray, N: np.ndarray, s: float, w: float) -> tuple[float, float]:
    """The baseline: one straight line through the fixes within ±max(w, gap/2 + w/2) of ``s``, with at
    least the last fix before the outage and the first after it (the bridge before the Hermite curve)."""
    i = int(np.searchsorted(S, s))
    gap = S[i] - S[i - 1]
    half = max(w, 0.5 * gap + 0.5 * w)
    lo = min(int(np.searchsorted(S, s - half)), i - 1)
    hi = max(int(np.searchsorted(S, s + half)), i + 1)
    A = np.column_stack([np.ones(hi - lo), S[lo:hi] - s])
    return (float(np.linalg.lstsq(A, E[lo:hi], rcond=None)[0][0]),
            float(np.linalg.lstsq(A, N[lo:hi], rcond=None)[0][0]))


def drive_errors(spec, v) -> tuple[list[float], list[float]]:
    """(Hermite bridge, straight line) position errors, metres, of the drive's features inside outages."""
    r = simulate_drive(spec, v, v)
    tt = r.truth_traces
    odo = np.concatenate([[0.0], np.cumsum(0.5 * (tt["speed"][1:] + tt["speed"][:-1]) * np.diff(tt["t"]))])
    valid = r.gps["GpsFixValid"].astype(bool)
    lat, lon = r.gps["GpsLatitude"][valid], r.gps["GpsLongitude"][valid]
    S = np.interp(r.gps_t[valid], tt["t"], odo)
    track = GpsTrack()
    for s, la, lo in zip(S, lat, lon):
        track.add_fix(float(s), float(la), float(lo))
    lat0, lon0 = float(lat[0]), float(lon[0])                     # the track's own local plane
    m_lat = np.radians(1.0) * EARTH_R
    m_lon = m_lat * np.cos(np.radians(lat0))
    E, N = (lon - lon0) * m_lon, (lat - lat0) * m_lat
    w = track.fit_half_window_m
    hermite, straight = [], []
    for f in r.truth_features:
        if f.get("time") is None or f.get("lat") is None:
            continue
        s = float(np.interp(f["time"], tt["t"], odo))
        i = int(np.searchsorted(S, s))
        if not 0 < i < len(S) or not 2 * w <= S[i] - S[i - 1] <= track.max_bridge_m:
            continue                                              # not inside a bridged outage
        te, tn = (f["lon"] - lon0) * m_lon, (f["lat"] - lat0) * m_lat
        p = track.position(s)
        assert p is not None and p.method == "bridge"
        hermite.append(float(np.hypot((p.lon - lon0) * m_lon - te, (p.lat - lat0) * m_lat - tn)))
        e, n = straight_bridge(S, E, N, s, w)
        straight.append(float(np.hypot(e - te, n - tn)))
    return hermite, straight


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drives", type=int, default=24)
    ap.add_argument("--seed0", type=int, default=200, help="first seed (default 200: the second set)")
    ap.add_argument("--urban", action="store_true", help="drive in town: stops and right-angle turns "
                    "(replay/sim/urban.py), as detection_accuracy.py --urban")
    args = ap.parse_args()
    if args.drives < 1:
        ap.error("--drives: at least 1")
    logging.basicConfig(level=logging.WARNING)
    v = load_vehicle()
    her, st = [], []
    for spec in tqdm(list(suite(args.drives, 120.0, seed0=args.seed0,
                                                 urban=UrbanSpec() if args.urban else None)), desc="drives", file=sys.stderr):
        h, s = drive_errors(spec, v)
        her += h
        st += s
    print(f"{args.drives} drives from seed {args.seed0}{' in town' if args.urban else ''}: {len(her)} road features "
          f"inside a bridged GPS outage")
    for name, errs in (("straight line (baseline)", st), ("Hermite curve (shipped)", her)):
        e = np.asarray(errs)
        if not len(e):
            print(f"  {name:26s} none")
            continue
        print(f"  {name:26s} median {np.median(e):5.2f} m  90th percentile {np.percentile(e, 90):5.2f} m  "
              f"largest {e.max():5.1f} m  more than 8 m off: {int(np.sum(e > 8))} ({np.mean(e > 8):.0%})")


if __name__ == "__main__":
    main()
