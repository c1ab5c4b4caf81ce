"""ARSCA on a generated city-scale stream (and on the real Boston 2015 pothole repairs).

Stream: --anomalies (1,500) anomalies over --days (30) days, report rates 1–30 a day, GPS error
2–8 m, stray false alarms, a quarter repaired and a quarter appearing during the period (about
300k reports).  Prints, for the default (robust) and the faithful (--thesis) algorithm: main-cluster
recall and precision at the end, main clusters left for anomalies repaired more than 10 days
earlier, median localisation error of isolated anomalies, reports/s through the ARSCA core (no
JSON), and the wall time of the whole CLI path (JSON parsing, validation, dedup, maintenance).

With ../shared/data present, also a stream whose anomaly locations and repair dates are the City
of Boston's 2015 pothole repairs (boston-311, 5,393 cases).

Run: python benchmarks/arsca_city.py [--anomalies 1500 --days 30]
"""
from __future__ import annotations

import argparse
import csv
import json
import time
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from gateway.cluster_cli import run_cluster
from gateway.clustering.arsca import Arsca, ArscaConfig
from replay.sim.report_streams import DAY, T0, TrueAnomaly, city_stream
from replay.sim.scoring import dist_m

SHARED = Path(__file__).resolve().parent.parent.parent / "shared" / "data"


def evaluate(arsca: Arsca, anomalies: list[TrueAnomaly], last_day: int, radius: float = 10.0) -> dict:
    main = [c for c in arsca.snapshot() if c.kind == "m"]
    present = [a for a in anomalies if a.first_day <= last_day - 3 and a.last_day >= last_day]
    gone = [a for a in anomalies if a.last_day < last_day - 10]
    cells: dict[tuple[int, int], list] = {}
    for c in main:
        cells.setdefault((int(c.v[0] * 2000), int(c.v[1] * 2000)), []).append(c)

    def near(a, pool_anomalies=None):
        key = (int(a.lon * 2000), int(a.lat * 2000))
        out = []
        for dx in (-1, 0, 1):
            for dy in (-1, 0, 1):
                for c in cells.get((key[0] + dx, key[1] + dy), ()):
                    d = dist_m(a.lat, a.lon, c.v[1], c.v[0])
                    if d < radius:
                        out.append((d, c))
        return out
    found = [a for a in present if near(a)]
    live = [a for a in anomalies if a.last_day >= last_day - 10]
    live_ids = set()
    for a in live:
        for _, c in near(a):
            live_ids.add(c.cid)
    stale = {c.cid for a in gone for _, c in near(a)} - live_ids
    errs = [min(d for d, _ in near(a)) for a in found]
    return {"recall": len(found) / max(len(present), 1),
            "precision": len([c for c in main if c.cid in live_ids]) / max(len(main), 1),
            "main_for_repaired_over_10_days": len(stale),
            "median_loc_err_m": float(np.median(errs)) if errs else float("nan"),
            "main_clusters": len(main), "anomalies_present": len(present)}


def core_speed(reports: list[dict], cfg: ArscaConfig) -> float:
    days = [int((r["time"] - T0) // DAY) + 1 for r in reports]
    xs = [(r["lon"], r["lat"], r["label"]) for r in reports]
    a = Arsca(cfg)
    t = time.perf_counter()
    cur = 1
    for d, (lon, lat, lab) in zip(days, xs):
        if d > cur:
            a.end_of_day(cur)
            cur = d
        a.add(d, lon, lat, lab)
    return len(reports) / (time.perf_counter() - t)


def boston_stream(seed: int = 0) -> tuple[list[dict], list[TrueAnomaly]] | None:
    f = SHARED / "boston-311" / "pothole-repair-internal-2015.csv"
    if not f.exists():
        return None
    locs, opens, closes = [], [], []
    with f.open(newline="", encoding="utf-8", errors="replace") as fh:
        for row in csv.DictReader(fh):
            try:
                lat, lon = float(row["LATITUDE"]), float(row["LONGITUDE"])
                o = datetime.strptime(row["OPEN_DT"].strip(), "%m/%d/%Y %I:%M:%S %p").replace(tzinfo=timezone.utc)
                c = datetime.strptime(row["CLOSED_DT"].strip(), "%m/%d/%Y %I:%M:%S %p").replace(tzinfo=timezone.utc)
            except (ValueError, KeyError):
                continue
            if abs(lat - 42.3594) < 1e-4 and abs(lon + 71.0587) < 1e-4:
                continue    # the default city-centre point, not a location
            locs.append((lat, lon)); opens.append(o); closes.append(c)
    # a 60-day window of the year: anomalies open in it, repaired at their CLOSED_DT; a pothole is
    # reported from up to 10 days before its case was opened
    start = datetime(2015, 3, 1, tzinfo=timezone.utc)
    days = 60
    rng = np.random.default_rng(seed)
    sel = [i for i in range(len(locs)) if (opens[i] - start).days < days and (closes[i] - start).days >= 0]
    anomalies = []
    for k, i in enumerate(sel):
        first = max((opens[i] - start).days - int(rng.integers(0, 10)), 0) + 1
        last = min((closes[i] - start).days + 1, days)
        if last < first:
            continue
        rate = float(np.exp(rng.uniform(np.log(1), np.log(30))))
        anomalies.append(TrueAnomaly(k, locs[i][1], locs[i][0], "large_pothole_left", first, last, rate))
    from replay.sim import report_streams as rs   # the generator's report model on these anomalies
    out, k = [], 0
    for day in range(1, days + 1):
        for a in anomalies:
            if not a.first_day <= day <= a.last_day:
                continue
            n = rng.poisson(a.rate_per_day)
            for _ in range(n):
                s = rng.uniform(2, 8)
                lon, lat = rs._offset(a.lat, a.lon, rng.normal(0, s), rng.normal(0, s))
                out.append(rs._report(k, T0 + (day - 1) * DAY + rng.uniform(0, DAY - 600), lat, lon, a.label)); k += 1
        for _ in range(rng.poisson(0.03 * len(anomalies))):
            a = anomalies[int(rng.integers(0, len(anomalies)))]
            lon, lat = rs._offset(a.lat, a.lon, rng.uniform(-3000, 3000), rng.uniform(-3000, 3000))
            out.append(rs._report(k, T0 + (day - 1) * DAY + rng.uniform(0, DAY - 600), lat, lon, a.label)); k += 1
    out.sort(key=lambda r: r["time"])
    return out, anomalies


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--anomalies", type=int, default=1500)
    ap.add_argument("--days", type=int, default=30)
    ap.add_argument("--seed", type=int, default=11)
    args = ap.parse_args()
    t = time.perf_counter()
    reps, anomalies = city_stream(n_anomalies=args.anomalies, days=args.days, seed=args.seed)
    print(f"city stream: {len(reps):,} reports, {len(anomalies)} anomalies, {args.days} days "
          f"(generated in {time.perf_counter() - t:.1f} s)")
    lines = [json.dumps(r) for r in reps]
    for mode in ("robust", "faithful"):
        cfg = ArscaConfig(mode=mode)
        t = time.perf_counter()
        run = run_cluster(lines, cfg)
        wall = time.perf_counter() - t
        ev = evaluate(run.arsca, anomalies, run.arsca.day or args.days)
        speed = core_speed(reps, cfg)
        print(f"{mode:9s} recall {ev['recall']:.3f}  precision {ev['precision']:.3f}  main left for repaired>10d "
              f"{ev['main_for_repaired_over_10_days']}  median loc err {ev['median_loc_err_m']:.2f} m  "
              f"core {speed:,.0f} reports/s  full CLI path {wall:.1f} s  ({ev['main_clusters']} main clusters)")
    b = boston_stream()
    if b is None:
        print("boston-311 data not found at ../shared/data: Boston stream skipped")
        return
    breps, banoms = b
    blines = [json.dumps(r) for r in breps]
    for mode in ("robust", "faithful"):
        run = run_cluster(blines, ArscaConfig(mode=mode))
        ev = evaluate(run.arsca, banoms, run.arsca.day or 60)
        print(f"Boston 2015 repairs ({len(banoms)} anomalies, {len(breps):,} reports, 60 days) {mode:9s} "
              f"recall {ev['recall']:.3f} precision {ev['precision']:.3f} repaired>10d still main "
              f"{ev['main_for_repaired_over_10_days']} median loc err {ev['median_loc_err_m']:.2f} m")


if __name__ == "__main__":
    main()
