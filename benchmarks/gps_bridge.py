"""How far from the road a GPS outage's bridge puts the road features inside it.

The runtime places a report at the GPS track's position for the odometer reading where the front
axle met the anomaly (``onboard/positioning.py``).  Across an outage (the simulated drives lose GPS
0–2 times, 3–12 s each) that position is a bridge between the fixes on either side.  For every road
feature that lies inside an outage of a set of simulated drives, this feeds the drive's valid fixes
(against the drive's true odometer) to a ``GpsTrack`` and compares the position it gives with the
feature's true one as soon as the track can place it (as the runtime places a report), for three
bridges measured in the same run:

* one straight line fitted to the fixes on both sides (the bridge shipped until the twenty-third
  session), the baseline;
* the cubic Hermite curve between the two sides' directions (shipped until the fortieth session;
  still the bridge of a car without rear wheel speeds);
* the yaw bridge (``onboard/heading.py``): the path the car's yaw angle draws, from its rear wheel
  speeds (rounded to the DBC's 0.01 rad/s), fitted to the fixes on both sides.

``--outage LO,HI`` gives each drive one outage of that many seconds instead (30,60: a tunnel, an urban
canyon): past 400 m (``GpsTrack.max_bridge_m``) the Hermite curve is not drawn and that track
dead-reckons along the last fixes, while the yaw bridge spans up to 2 km (``max_yaw_bridge_m``).
``--tyre-mismatch X`` makes the right rear tyre's rolling radius X larger than the left's (0.003:
0.3 %), which the wheel speeds do not know: the yaw angle drifts, what the yaw bridge's fit
takes out.  ``--yaw-scale-error X`` makes the wheel speeds' yaw rate (1 + X) times the car's (a rolling radius or a
track off the vehicle file).  ``--wheels-without-yaw`` sends the left rear wheel's speed for the right (a log whose
wheel speeds carry no yaw): the runtime's check finds the angle does not follow the GPS course and
bridges by the Hermite curve.  The detection benchmark matches a report within 8 m, so a bridge error above that
turns a found anomaly into a miss and a false report.

Run: python benchmarks/gps_bridge.py [--drives 24] [--seed0 200] [--urban] [--outage 30,60]
     [--tyre-mismatch 0.003] [--yaw-scale-error 0.03] [--wheels-without-yaw]
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

import numpy as np
from tqdm import tqdm

from onboard.heading import HeadingTrack
from onboard.positioning import EARTH_R, GpsTrack
from onboard.vehicle import load_vehicle
from replay.sim.urban import UrbanSpec

sys.path.insert(0, str(Path(__file__).resolve().parent))
from detection_accuracy import suite  # noqa: E402
from outage_drives import drive_fixes, outage_range  # noqa: E402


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


def drive_errors(spec, v, tyre_mismatch: float = 0.0, no_yaw: bool = False,
                 yaw_scale_error: float = 0.0) -> dict[str, list[float]]:
    """Position errors, metres, of the drive's features inside outages, per bridge: "straight",
    "hermite", "yaw" (the shipped bridge: the cubic where the yaw angle is not shown to follow the
    course; "yaw_fallback" counts those, one 1.0 each).  As the runtime does, each feature is placed
    as soon as the track can interpolate it (``GpsTrack.resolvable``: the fixes after the outage
    reach a fit window past it), from the fixes and the yaw angle up to then (the straight baseline
    takes the fixes on both sides whenever they come).  ``no_yaw``: the right rear wheel's
    speed is the left's (wheel speeds that carry no yaw)."""
    d = drive_fixes(spec, v, tyre_mismatch, no_yaw, yaw_scale_error)
    r, odo, T, S, lat, lon = d.r, d.odo, d.fix_t, d.fix_s, d.lat, d.lon
    tt = r.truth_traces
    heading = HeadingTrack()
    yaw_rate, dts = d.yaw_rate, d.dt
    cubic, yaw = GpsTrack(), GpsTrack(heading=heading, heading_lead_m=v.wheelbase_m)
    lat0, lon0 = float(lat[0]), float(lon[0])                     # the track's own local plane
    m_lat = np.radians(1.0) * EARTH_R
    m_lon = m_lat * np.cos(np.radians(lat0))
    E, N = (lon - lon0) * m_lon, (lat - lat0) * m_lat
    w = cubic.fit_half_window_m
    due: list[tuple[float, float, float]] = []                     # (s, east, north) not yet placed
    for f in r.truth_features:
        if f.get("time") is None or f.get("lat") is None:
            continue
        s = float(np.interp(f["time"], tt["t"], odo))
        i = int(np.searchsorted(S, s))
        if not 0 < i < len(S) or not 2 * w <= S[i] - S[i - 1] <= yaw.max_yaw_bridge_m:
            continue                                              # not inside a bridged outage
        due.append((s, (f["lon"] - lon0) * m_lon, (f["lat"] - lat0) * m_lat))
    out: dict[str, list[float]] = {"straight": [], "hermite": [], "yaw": [], "yaw_fallback": []}
    k = 0
    for j, (t_fix, s_fix, la, lo) in enumerate(zip(T, S, lat, lon)):
        while k < len(odo) and tt["t"][k] <= t_fix:               # the yaw angle up to this fix
            heading.add(float(odo[k]), float(yaw_rate[k]), float(dts[k]))
            k += 1
        cubic.add_fix(float(s_fix), float(la), float(lo))
        yaw.add_fix(float(s_fix), float(la), float(lo))
        ready = [d for d in due if yaw.resolvable(d[0]) or j == len(T) - 1]
        due = [d for d in due if d not in ready]
        for s, te, tn in ready:
            for name, tr in (("hermite", cubic), ("yaw", yaw)):
                p = tr.position(s)
                assert p is not None and p.method in ("bridge", "yaw_bridge", "dead_reckoning",
                                                      "yaw_dead_reckoning"), (name, p)
                out[name].append(float(np.hypot((p.lon - lon0) * m_lon - te, (p.lat - lat0) * m_lat - tn)))
            if p.method != "yaw_bridge":
                out["yaw_fallback"].append(1.0)
            e, n = straight_bridge(S, E, N, s, w)
            out["straight"].append(float(np.hypot(e - te, n - tn)))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drives", type=int, default=24)
    ap.add_argument("--seed0", type=int, default=200, help="first seed (default 200: the second set)")
    ap.add_argument("--urban", action="store_true", help="drive in town: stops and right-angle turns "
                    "(replay/sim/urban.py), as detection_accuracy.py --urban")
    ap.add_argument("--outage", type=outage_range, default=None, metavar="LO,HI",
                    help="one GPS outage of LO to HI seconds a drive (default: the suite's 0-2 of 3-12 s); "
                         "past max_bridge_m (400 m) the Hermite curve is not drawn and that track dead-reckons, "
                         "while the yaw bridge spans up to max_yaw_bridge_m (2 km)")
    ap.add_argument("--tyre-mismatch", type=float, default=0.0,
                    help="the right rear tyre's radius this much larger than the left's (0.003: 0.3 %%)")
    ap.add_argument("--yaw-scale-error", type=float, default=0.0, metavar="X",
                    help="the wheel speeds' yaw rate (1 + X) times the car's: a rolling radius or a track off the file")
    ap.add_argument("--wheels-without-yaw", action="store_true",
                    help="the right rear wheel speed is the left's: wheel speeds that carry no yaw")
    args = ap.parse_args()
    if args.drives < 1:
        ap.error("--drives: at least 1")
    if not abs(args.tyre_mismatch) < 0.05:
        ap.error("--tyre-mismatch: |X| < 0.05")
    logging.basicConfig(level=logging.WARNING)
    v = load_vehicle()
    errs: dict[str, list[float]] = {"straight": [], "hermite": [], "yaw": [], "yaw_fallback": []}
    outages = dict(gps_outages=1, gps_outage_s=args.outage) if args.outage else {}
    for spec in tqdm(list(suite(args.drives, 120.0, seed0=args.seed0, urban=UrbanSpec() if args.urban else None,
                                **outages)), desc="drives", file=sys.stderr):
        for k, e in drive_errors(spec, v, args.tyre_mismatch, args.wheels_without_yaw, args.yaw_scale_error).items():
            errs[k] += e
    print(f"{args.drives} drives from seed {args.seed0}{' in town' if args.urban else ''}"
          f"{f', one GPS outage of {args.outage[0]:g}-{args.outage[1]:g} s' if args.outage else ''}"
          f"{f', right rear tyre {args.tyre_mismatch:+.1%}' if args.tyre_mismatch else ''}"
          f"{', wheel speeds without yaw' if args.wheels_without_yaw else ''}"
          f"{f', yaw rate {args.yaw_scale_error:+.1%} off' if args.yaw_scale_error else ''}: "
          f"{len(errs['yaw'])} road features inside a bridged GPS outage")
    base = np.asarray(errs["straight"])
    for name, key in (("straight line (baseline)", "straight"), ("Hermite curve", "hermite"),
                      ("yaw bridge (shipped)", "yaw")):
        e = np.asarray(errs[key])
        if not len(e):
            print(f"  {name:26s} none")
            continue
        print(f"  {name:26s} median {np.median(e):5.2f} m  90th percentile {np.percentile(e, 90):5.2f} m  "
              f"largest {e.max():5.1f} m  more than 8 m off: {int(np.sum(e > 8))} ({np.mean(e > 8):.0%})  "
              f"median / baseline's {np.median(e) / max(np.median(base), 1e-9):.2f}")
    print(f"  the shipped bridge placed {len(errs['yaw_fallback'])} of {len(errs['yaw'])} by the Hermite curve "
          f"or dead reckoning (the yaw angle not shown to follow the GPS course, or its fit disagreeing with the fixes)")


if __name__ == "__main__":
    main()
