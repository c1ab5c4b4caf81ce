"""Where the car is during a long GPS outage: dead reckoning along the yaw angle against a straight line.

After the last fix the runtime places the car (and a report whose wait for later fixes,
``runtime.gps_wait_s``, ran out) by dead reckoning from the fixes before the outage
(``onboard/positioning.py``).  The cloud map's lookups (``pipeline._known_threshold``), the tile
subscription and the mode requests (``gateway/link/vehicle.py``) all ask for the car's position now.
This drives the benchmark suite's drives with one GPS outage of ``--outage`` seconds each (30–60 s by
default: a tunnel, an urban canyon) and, every second of the outage, compares the position a
``GpsTrack`` gives for the front axle *now* (from the fixes before the outage and the yaw angle up to
now, as the runtime has them) with the true one, for two dead reckonings measured in the same run:

* a straight line along the heading of the last 30 m of fixes (the only dead reckoning before the
  forty-first session; still that of a car whose wheel speeds carry no yaw), the baseline;
* the shipped one: the path the yaw angle from the rear wheel speeds (rounded to the DBC's 0.01 rad/s)
  draws, fitted by a rotation and a shift to the last ``GpsTrack.RECKON_FIT_M`` of fixes
  (``onboard.heading.yaw_reckon``).

Errors are grouped by the distance travelled since the last fix.  ``--tyre-mismatch X`` makes the
right rear tyre's rolling radius X larger than the left's (the yaw angle drifts; the check measures
the drift before the outage); ``--wheels-without-yaw`` sends the left rear wheel's speed for the right.
``--yaw-scale-error X`` makes the wheel speeds' yaw rate (1 + X) times the car's (a rolling radius or
a track off the vehicle file).

Run: python benchmarks/dead_reckoning.py [--drives 24] [--seed0 200] [--urban] [--outage 30,60]
     [--tyre-mismatch 0.003] [--yaw-scale-error 0.03] [--wheels-without-yaw] [--plot dr.png]
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from collections import Counter
from pathlib import Path

import numpy as np
from tqdm import tqdm

from onboard.heading import HeadingTrack
from onboard.positioning import EARTH_R, GpsTrack
from onboard.vehicle import load_vehicle
from replay.sim.drive import enu_to_latlon, route
from replay.sim.urban import UrbanSpec

sys.path.insert(0, str(Path(__file__).resolve().parent))
from detection_accuracy import suite  # noqa: E402
from outage_drives import drive_fixes, outage_range  # noqa: E402

#: distance since the last fix, metres: the bins the errors are grouped in
BINS = (0.0, 50.0, 100.0, 200.0, 400.0, np.inf)


def drive_errors(spec, v, tyre_mismatch: float = 0.0, no_yaw: bool = False,
                 paths: dict[str, list] | None = None, yaw_scale_error: float = 0.0) -> tuple[dict[str, list], Counter]:
    """Per dead reckoning ("straight", "shipped"), (distance since the last fix, error) pairs, metres,
    every second of the drive's longest outage; and how the shipped track placed the car
    (``Position.method`` counts).  ``paths`` (a dict to fill), for a plot: east/north in metres of
    the truth ("truth", every sample), the fixes ("fixes") and each dead reckoning's positions."""
    d = drive_fixes(spec, v, tyre_mismatch, no_yaw, yaw_scale_error)
    T, S, lat, lon, odo, t_s = d.fix_t, d.fix_s, d.lat, d.lon, d.odo, d.t
    out: dict[str, list] = {"straight": [], "shipped": []}
    methods: Counter = Counter()
    gaps = np.diff(T)
    if not len(gaps) or gaps.max() < 5.0:
        return out, methods
    j = int(np.argmax(gaps))
    # the truth: the route at the simulator's own distance (it starts a wheelbase and 5 m on)
    te, tn = route(spec, odo + v.wheelbase_m + 5.0)
    tla, tlo = enu_to_latlon(te, tn, spec.origin_latlon)
    lat0 = float(lat[0])
    m_lat = np.radians(1.0) * EARTH_R
    m_lon = m_lat * np.cos(np.radians(lat0))
    heading = HeadingTrack()
    yaw_rate, dts = d.yaw_rate, d.dt
    straight, shipped = GpsTrack(), GpsTrack(heading=heading, heading_lead_m=v.wheelbase_m)
    if paths is not None:
        lo0 = float(lon[0])
        paths["truth"] = list(zip((tlo - lo0) * m_lon, (tla - lat0) * m_lat))
        paths["fixes"] = list(zip((lon - lo0) * m_lon, (lat - lat0) * m_lat))
        paths["straight"], paths["shipped"] = [], []
    k = 0
    for t_fix, s_fix, la, lo in zip(T[:j + 1], S[:j + 1], lat[:j + 1], lon[:j + 1]):
        while k < len(odo) and t_s[k] <= t_fix:              # the yaw angle up to this fix
            heading.add(float(odo[k]), float(yaw_rate[k]), float(dts[k]))
            k += 1
        straight.add_fix(float(s_fix), float(la), float(lo))
        shipped.add_fix(float(s_fix), float(la), float(lo))
    due = T[j] + 1.0
    while k < len(odo) and t_s[k] < T[j + 1]:
        heading.add(float(odo[k]), float(yaw_rate[k]), float(dts[k]))
        if t_s[k] >= due:
            due += 1.0
            s = float(odo[k])
            for name, tr in (("straight", straight), ("shipped", shipped)):
                p = tr.position(s)
                assert p is not None
                err = float(np.hypot((p.lon - tlo[k]) * m_lon, (p.lat - tla[k]) * m_lat))
                out[name].append((s - S[j], err))
                if name == "shipped":
                    methods[p.method] += 1
                if paths is not None:
                    paths[name].append(((p.lon - float(lon[0])) * m_lon, (p.lat - lat0) * m_lat))
        k += 1
    return out, methods


def plot_paths(path: str, paths: dict[str, list], title: str) -> None:
    """The drive's true path, its fixes, and each dead reckoning's positions every second of the outage."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(8, 7))
    tr, fx = np.asarray(paths["truth"]), np.asarray(paths["fixes"])
    ax.plot(tr[:, 0], tr[:, 1], color="0.6", lw=1, label="true path")
    ax.plot(fx[:, 0], fx[:, 1], ".", ms=2, color="k", label="GPS fixes")
    for key, colour, label in (("straight", "tab:red", "straight line along the last fixes"),
                               ("shipped", "tab:blue", "along the yaw angle (shipped)")):
        q = np.asarray(paths[key]).reshape(-1, 2)
        ax.plot(q[:, 0], q[:, 1], "o-", ms=3, lw=0.8, color=colour, label=label)
    ax.set_aspect("equal", adjustable="datalim")
    ax.set_xlabel("east, m")
    ax.set_ylabel("north, m")
    ax.set_title(title)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drives", type=int, default=24)
    ap.add_argument("--seed0", type=int, default=200, help="first seed (default 200: the second set)")
    ap.add_argument("--urban", action="store_true", help="drive in town: stops and right-angle turns "
                    "(replay/sim/urban.py), as detection_accuracy.py --urban")
    ap.add_argument("--outage", type=outage_range, default=(30.0, 60.0), metavar="LO,HI",
                    help="each drive's one GPS outage lasts between LO and HI seconds (default 30,60)")
    ap.add_argument("--tyre-mismatch", type=float, default=0.0,
                    help="the right rear tyre's radius this much larger than the left's (0.003: 0.3 %%)")
    ap.add_argument("--yaw-scale-error", type=float, default=0.0, metavar="X",
                    help="the wheel speeds' yaw rate (1 + X) times the car's: a rolling radius or a track off the file")
    ap.add_argument("--wheels-without-yaw", action="store_true",
                    help="the right rear wheel speed is the left's: wheel speeds that carry no yaw")
    ap.add_argument("--plot", metavar="PNG", help="draw the drive with the longest dead-reckoned stretch: its "
                    "path, its fixes and both dead reckonings every second of the outage")
    args = ap.parse_args()
    if args.drives < 1:
        ap.error("--drives: at least 1")
    if not abs(args.tyre_mismatch) < 0.05:
        ap.error("--tyre-mismatch: |X| < 0.05")
    logging.basicConfig(level=logging.WARNING)
    v = load_vehicle()
    errs: dict[str, list] = {"straight": [], "shipped": []}
    methods: Counter = Counter()
    specs = [dataclasses.replace(s, gps_outages=1, gps_outage_s=args.outage)
             for s in suite(args.drives, 120.0, seed0=args.seed0, urban=UrbanSpec() if args.urban else None)]
    best: tuple[float, dict, int] = (-1.0, {}, -1)
    for spec in tqdm(specs, desc="drives", file=sys.stderr):
        paths: dict[str, list] | None = {} if args.plot else None
        e, m = drive_errors(spec, v, args.tyre_mismatch, args.wheels_without_yaw, paths, args.yaw_scale_error)
        for name in errs:
            errs[name] += e[name]
        methods += m
        far = max((d for d, _ in e["shipped"]), default=-1.0)
        if paths is not None and far > best[0]:
            best = (far, paths, spec.seed)
    print(f"{args.drives} drives from seed {args.seed0}{' in town' if args.urban else ''}, one GPS outage of "
          f"{args.outage[0]:g}-{args.outage[1]:g} s each{f', right rear tyre {args.tyre_mismatch:+.1%}' if args.tyre_mismatch else ''}"
          f"{', wheel speeds without yaw' if args.wheels_without_yaw else ''}"
          f"{f', yaw rate {args.yaw_scale_error:+.1%} off' if args.yaw_scale_error else ''}: the car's position every second "
          f"of the outage, error in metres (median / 90th percentile / largest) by distance since the last fix")
    for name, key in (("straight line (baseline)", "straight"), ("shipped", "shipped")):
        a = np.asarray(errs[key]).reshape(-1, 2)
        cells = []
        for lo, hi in zip(BINS, BINS[1:]):
            e = a[(a[:, 0] >= lo) & (a[:, 0] < hi), 1]
            label = f"{lo:g}-{hi:g} m" if np.isfinite(hi) else f"{lo:g} m-"
            cells.append(f"{label} ({len(e)}): {np.median(e):5.1f} / {np.percentile(e, 90):5.1f} / {e.max():6.1f}"
                         if len(e) else f"{label}: none")
        print(f"  {name:26s} " + "   ".join(cells))
    if args.plot and best[2] >= 0:
        plot_paths(args.plot, best[1], f"seed {best[2]}: {best[0]:.0f} m without GPS")
        print(f"  wrote {args.plot} (seed {best[2]}, {best[0]:.0f} m dead-reckoned)")
    a, b = np.asarray(errs["straight"]).reshape(-1, 2), np.asarray(errs["shipped"]).reshape(-1, 2)
    if len(a):
        print(f"  median error, shipped / baseline: {np.median(b[:, 1]) / max(np.median(a[:, 1]), 1e-9):.2f}; "
              f"the shipped track placed the car by {dict(methods)}")


if __name__ == "__main__":
    main()
