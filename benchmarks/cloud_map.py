"""What the cloud's map adds to a car's recall, end to end: reports → ARSCA → map → the car.

Each of ``--roads`` simulated roads (classes A, B, C in turn; the suite's speeds and mix) is driven
``--passes`` times before the test, by cars of the plant-off family (each pass its own plant
``--off`` off the vehicle file, its own speeds, sensor biases and noise, GPS error and outages:
``DriveSpec.road_seed`` keeps the road), ``--per-day`` passes a day. Every pass runs the default
onboard pipeline with no map; its reports go, in time order, into the cloud's cluster service (ARSCA,
thesis chapter 4, the shipped robust defaults), exactly as the gateway feeds it. The service's main
clusters, as ``GET /clusters`` serves them (the cluster contract's GeoJSON), are the map: it holds
what the cars found, where GPS put it, and their false reports where they repeat. With
``--feedback THR`` the loop runs as deployed: the passes of each day after the first have the map of
the days before (at ``known_threshold`` THR), so a report the map helped make goes back into it.

Then ``--tests`` more passes per road are replayed twice through the runtime path, without the map
and with it (:meth:`~onboard.pipeline.OnboardPipeline.set_known_anomalies`: a candidate whose
onset lies within ``detector.known_radius_m`` of a main cluster is judged against
``detector.known_threshold``), and scored against the truth like detection_accuracy.py (8 m).
Also printed: the map itself (main clusters within 8 m of a true anomaly, the others, and the
median distance of the true ones), so a gain is seen next to what the map got wrong.

Run: python benchmarks/cloud_map.py [--roads 12] [--passes 16] [--tests 2] [--off 0.2] [--jobs 2]
     [--known-threshold 0.1,0.2] [--seed0 500] [--feedback 0.2 [--count-assisted]]
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import time
from contextlib import nullcontext
from pathlib import Path

import numpy as np

from gateway.clustering.service import ClusterService
from onboard.config import PipelineConfig
from onboard.known_map import parse_cluster_map
from onboard.pipeline import OnboardPipeline
from onboard.quiet import quieter
from onboard.replay_run import make_tracker, replay_frames
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, simulate_drive
from replay.sim.scoring import dist_m, fmt, merge, score
from replay.workers import worker_pool

sys.path.insert(0, str(Path(__file__).resolve().parent))
from detection_accuracy import plant_for  # noqa: E402

DAY = 86_400.0
MATCH_M = 8.0
log = logging.getLogger("bench.cloud_map")


def pass_spec(road: int, seed0: int, k: int, per_day: int, duration: float) -> DriveSpec:
    """Pass ``k`` over road ``road``: the road from ``seed0 + road``, the drive from its own seed, on
    day ``k // per_day`` (spread over the day's hours)."""
    start = DriveSpec().start_time + (k // per_day) * DAY + (k % per_day) * (DAY / max(per_day, 1)) * 0.5
    return DriveSpec(duration_s=duration, seed=10_000 * (seed0 + road) + k, road_seed=seed0 + road,
                     speed_range_mps=(5, 25), road_class=["A", "B", "C"][road % 3], start_time=start)


def run_pass(job: tuple) -> tuple[list[dict], dict | None, dict | None, list[dict]]:
    """One pass (a worker's job) and its truth. A map-making pass (no ``thresholds``): its reports,
    without the map, or with ``geojson`` at ``feed`` (``--feedback``). A test pass: its score without
    the map and with it at each of ``thresholds``."""
    with quieter("onboard", logging.WARNING):
        return _run_pass(*job)


def _run_pass(spec: DriveSpec, off: float, vehicle_path: str | None, geojson: dict | None,
              thresholds: tuple[float, ...], feed: float | None) -> tuple[list[dict], dict | None, dict | None, list[dict]]:
    v = load_vehicle(vehicle_path)
    r = simulate_drive(spec, plant_for(v, off, spec.seed), v)
    frames = drive_frames(r)
    cfg = PipelineConfig()

    def with_known(thr: float):
        c = dataclasses.replace(cfg, detector=dataclasses.replace(cfg.detector, known_threshold=thr))
        pipe = OnboardPipeline(v, c)
        pipe.set_known_anomalies(parse_cluster_map(geojson).known)
        return replay_frames(frames, v, c, make_tracker(v, c), pipeline=pipe)

    if not thresholds and geojson is not None:
        return [x.to_dict() for x in with_known(feed).reports], None, None, r.truth_features
    res = replay_frames(frames, v, cfg, make_tracker(v, cfg))
    reports = [x.to_dict() for x in res.reports]
    if not thresholds:
        return reports, None, None, r.truth_features
    base = score(r.truth_features, reports)
    with_map: dict = {}
    for thr in thresholds:
        got = with_known(thr)
        with_map[thr] = score(r.truth_features, [x.to_dict() for x in got.reports])
        with_map[thr]["known_accepted"] = got.pipeline.known_accepted
    for sc in [base, *with_map.values()]:
        sc["per_class"] = dict(sc["per_class"])
    return reports, base, with_map, r.truth_features


def reached(passes: list[tuple]) -> list[dict]:
    """The features of one road that at least one of its ``passes`` drove over (a road is laid out
    for the fastest drive; slower ones stop short of its end)."""
    seen = {round(f["x_m"], 6) for *_, truth in passes for f in truth if f["time"] is not None}
    return [f for f in passes[0][3] if round(f["x_m"], 6) in seen]


def map_quality(features: list[dict], truth: list[dict]) -> tuple[int, int, float, int, set[str]]:
    """(main clusters within 8 m of a true anomaly, the others, their median distance, true anomalies
    with a cluster within 8 m, the ids of the others)."""
    anomalies = [f for f in truth if f["anomaly"] and f.get("lat") is not None]
    true_d = []
    false: set[str] = set()
    for feat in features:
        lon, lat = feat["geometry"]["coordinates"][:2]
        d = min((dist_m(a["lat"], a["lon"], lat, lon) for a in anomalies), default=np.inf)
        if d <= MATCH_M:
            true_d.append(d)
        else:
            false.add(feat["properties"]["cluster_id"])
    covered = sum(any(dist_m(a["lat"], a["lon"], f["geometry"]["coordinates"][1], f["geometry"]["coordinates"][0])
                      <= MATCH_M for f in features) for a in anomalies)
    return len(true_d), len(false), float(np.median(true_d)) if true_d else float("nan"), covered, false


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--roads", type=int, default=12)
    ap.add_argument("--passes", type=int, default=16, help="passes per road before the test (they make the map)")
    ap.add_argument("--per-day", type=int, default=4, help="passes a day")
    ap.add_argument("--tests", type=int, default=2, help="passes per road scored without and with the map")
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--seed0", type=int, default=500, help="road seeds seed0, seed0+1, ...")
    ap.add_argument("--off", type=float, default=0.2, help="each pass's plant this far off the vehicle file")
    ap.add_argument("--vehicle", help="vehicle file (default: the shipped one)")
    ap.add_argument("--known-threshold", default="0.1,0.2", help="thresholds near a main cluster (comma list)")
    ap.add_argument("--feedback", type=float, default=None, metavar="THR",
                    help="map-making passes after the first day use the map so far at this known_threshold "
                         "(the loop as deployed: do reports at a cluster feed a false one?)")
    ap.add_argument("--count-assisted", action="store_true",
                    help="the cloud counts a report the map helped make like any other (ARSCA without rule 5: "
                         "known_cluster stripped before clustering), to measure what the rule does")
    ap.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args(argv)
    try:
        thresholds = [float(x) for x in args.known_threshold.split(",")]
    except ValueError:
        ap.error("--known-threshold: a comma list of numbers")
    if (args.roads < 1 or args.passes < 1 or args.per_day < 1 or args.tests < 1 or args.jobs < 1 or args.seed0 < 0
            or not 0 <= args.off < 1 or not args.duration >= 30 or not all(0 < t < 1 for t in thresholds)
            or (args.feedback is not None and not 0 < args.feedback < 1)):
        ap.error("--roads/--passes/--per-day/--tests/--jobs >= 1, --seed0 >= 0, --off in [0, 1), "
                 "--duration >= 30, --known-threshold and --feedback in (0, 1)")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    t0 = time.perf_counter()
    with worker_pool(args.jobs) if args.jobs > 1 else nullcontext() as ex:
        def run(jobs: list[tuple], what: str) -> list:
            out = []
            for k, res in enumerate(ex.map(run_pass, jobs) if ex is not None else map(run_pass, jobs), 1):
                out.append(res)
                if k % max(len(jobs) // 4, 1) == 0 or k == len(jobs):
                    log.info("  %s: %d/%d passes, %.0f s", what, k, len(jobs), time.perf_counter() - t0)
            return out
        log.info("%d passes over %d roads to make the map%s...", args.roads * args.passes, args.roads,
                 "" if args.feedback is None else f", each day's with the map of the days before at {args.feedback:g}")
        service = ClusterService()
        made: dict[tuple[int, int], tuple] = {}
        reports: list[dict] = []
        geojson: dict = {"type": "FeatureCollection", "features": []}
        for d0 in range(0, args.passes, args.per_day):       # a day at a time: the map as the cars then had it
            ks = range(d0, min(d0 + args.per_day, args.passes))
            feed = args.feedback is not None and bool(geojson["features"])
            jobs = [(pass_spec(r, args.seed0, k, args.per_day, args.duration), args.off, args.vehicle,
                     geojson if feed else None, (), args.feedback) for r in range(args.roads) for k in ks]
            day = run(jobs, f"day {d0 // args.per_day + 1} of {-(-args.passes // args.per_day)}")
            made.update(zip([(r, k) for r in range(args.roads) for k in ks], day))
            todays = sorted((rep for rp, *_ in day for rep in rp), key=lambda rep: rep["time"])
            reports += todays
            service.add_many([{k: v for k, v in rep.items() if k != "known_cluster"} for rep in todays]
                             if args.count_assisted else todays)
            service.advance_to(pass_spec(0, args.seed0, ks[-1] + 1, args.per_day, args.duration).start_time)
            geojson = {"type": "FeatureCollection", "features": service.features(kind="main")}
        truth = [f for r in range(args.roads) for f in reached([made[r, k] for k in range(args.passes)])]
        n_true, n_false, med, covered, false_ids = map_quality(geojson["features"], truth)
        n_anom = sum(f["anomaly"] for f in truth)
        log.info("%.0f s: scoring %d test passes without and with the map...", time.perf_counter() - t0,
                 args.roads * args.tests)
        tests = run([(pass_spec(r, args.seed0, args.passes + k, args.per_day, args.duration), args.off,
                      args.vehicle, geojson, thresholds, None) for r in range(args.roads) for k in range(args.tests)], "test")
    print(f"--- {args.roads} roads, {args.passes} passes each before the test ({args.per_day} a day), plant "
          f"~{args.off:.0%} off, {len(reports)} reports to the cloud"
          + ("" if args.feedback is None else f" (after day 1 from cars with the map at {args.feedback:g})"))
    print(f"map: {len(geojson['features'])} main clusters: {n_true} within {MATCH_M:g} m of one of the "
          f"{n_anom} true anomalies the passes drove over (median {med:.2f} m), {n_false} elsewhere; {covered}/{n_anom} anomalies "
          f"have a cluster")
    n_assisted = sum(rep.get("known_cluster") is not None for rep in reports)
    in_main = [f["properties"] for f in geojson["features"]]
    print(f"reports the map helped make (known_cluster): {n_assisted} of {len(reports)}, the cloud took "
          f"{service.arsca.stats.assisted} as assisted (ARSCA rule 5); in the main clusters "
          f"{sum(p.get('assisted_count', 0) for p in in_main)} of {sum(p['report_count'] for p in in_main)}")
    base: dict = {}
    got: dict[float, dict] = {}
    for _, b, w, _ in tests:
        base = merge(base, b)
        for thr in thresholds:
            got[thr] = merge(got.get(thr, {}), w[thr])
    print(fmt("without the map", base))
    for thr in thresholds:
        acc = sum(w[thr]["known_accepted"] for _, _, w, _ in tests)
        fa = got[thr].get("false_assisted", [])
        at_false = sum(c in false_ids for c in fa)
        print(fmt(f"map, known_threshold {thr:g}", got[thr]) + f"\n{'':28s} accepted at a cluster only: {acc}; "
              f"of them matching nothing: {len(fa)} ({at_false} at a cluster that is no anomaly, "
              f"{len(fa) - at_false} at a true one)")
    print(f"wall time {time.perf_counter() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
