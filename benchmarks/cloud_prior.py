"""What the cloud's map could add to the car's recall: an upper bound, measured offline.

The cloud clusters many cars' reports (ARSCA, chapter 4). A car that knew where the map's confirmed
anomalies lie ahead could accept a candidate near one of them at a lower probability than the
learned decision's threshold, and keep its threshold everywhere else. This benchmark bounds what
that would find. For each suite drive the default pipeline runs once, with the window detector
recording every candidate it judges (:attr:`~onboard.detection.window.WindowDetector.judged`: its
onset time, odometer, probability and label). Then, offline, a fraction of the drive's true
anomalies is taken as known to the cloud (drawn per anomaly, seeded). A candidate whose onset lies
within ``--radius`` metres of a known one (along the road: time difference × speed) is accepted at
``--known-threshold``, any other at the model's own threshold. Accepted candidates are chained as
the detector chains them (the most probable within ``layout.nms_m`` of the last), and the reports
are matched to the truth the same way (8 m).

It is an upper bound: the cloud's map here holds only true anomalies, at their exact places. A real
map also has clusters that are not anomalies, and its positions are off by metres. Those would cost
precision that this figure does not show.

Run: python benchmarks/cloud_prior.py [--drives 24] [--seed0 200] [--off 0.2] [--jobs 2]
"""
from __future__ import annotations

import argparse
import logging
import sys
from contextlib import nullcontext
from pathlib import Path

import numpy as np

from onboard.config import PipelineConfig
from onboard.detection.window import JudgedCandidate, WindowDetector, chain_best
from onboard.pipeline import OnboardPipeline
from onboard.replay_run import make_tracker, replay_frames
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames
from replay.sim.drive import simulate_drive
from replay.workers import worker_pool

sys.path.insert(0, str(Path(__file__).resolve().parent))
from detection_accuracy import plant_for, seed_sets, suite  # noqa: E402

MATCH_M = 8.0


def judged_drive(job: tuple) -> tuple[list[JudgedCandidate], list[tuple[float, float]], float, float]:
    """One drive: its judged candidates, its true anomalies as (time, speed), the model's threshold
    and its chaining distance (a worker's job)."""
    spec, off, vehicle_path = job
    logging.getLogger("onboard").setLevel(logging.WARNING)
    v = load_vehicle(vehicle_path)
    r = simulate_drive(spec, plant_for(v, off, spec.seed), v)
    cfg = PipelineConfig()
    pipe = OnboardPipeline(v, cfg)
    det = pipe.detector
    if not isinstance(det, WindowDetector) or det.threshold is None:
        raise SystemExit("cloud_prior.py: the car's default decision is not the learned one")
    det.judged = []
    replay_frames(drive_frames(r), v, cfg, make_tracker(v, cfg), pipeline=pipe)
    truth = [(f["time"], max(f["speed_mps"], 1.0)) for f in r.truth_features if f["anomaly"] and f["time"] is not None]
    return det.judged, truth, det.threshold, det.nms_m


def reports(judged: list[JudgedCandidate], known: list[tuple[float, float]], threshold: float,
            known_threshold: float, radius_m: float, nms_m: float) -> list[JudgedCandidate]:
    """The detector's chaining (:func:`~onboard.detection.window.chain_best`) of the candidates
    accepted under the prior: ``known_threshold`` within ``radius_m`` of a known anomaly."""
    if not judged:
        return []
    thr = np.array([known_threshold if any(abs(c.t_onset - t) * v < radius_m for t, v in known) else threshold
                    for c in judged])
    s = np.array([c.s for c in judged])
    p = np.array([c.p for c in judged])
    return [judged[k] for k in chain_best(s, p, thr, nms_m)]


def matched(reps: list[JudgedCandidate], truth: list[tuple[float, float]]) -> tuple[int, int]:
    """(true positives, false reports): each anomaly takes the nearest unused report within 8 m."""
    used: set[int] = set()
    for t, v in truth:
        best, bd = None, MATCH_M
        for i, r in enumerate(reps):
            d = abs(r.t_onset - t) * v
            if i not in used and d < bd:
                best, bd = i, d
        if best is not None:
            used.add(best)
    return len(used), len(reps) - len(used)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drives", type=int, default=24)
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--seed0", type=seed_sets, default=(100,), metavar="S[,S...]")
    ap.add_argument("--off", type=float, default=0.2, help="also score the plant this far off the file (0: only nominal)")
    ap.add_argument("--vehicle", help="vehicle file (default: the shipped one)")
    ap.add_argument("--known", default="0.25,0.5,1", help="fractions of the anomalies the cloud knows")
    ap.add_argument("--known-threshold", default="0.3,0.2,0.1", help="thresholds near a known anomaly")
    ap.add_argument("--radius", type=float, default=MATCH_M, help="metres around a known anomaly (default 8)")
    ap.add_argument("--jobs", type=int, default=1)
    args = ap.parse_args(argv)
    try:
        fracs = [float(x) for x in args.known.split(",")]
        thresholds = [float(x) for x in args.known_threshold.split(",")]
    except ValueError:
        ap.error("--known and --known-threshold: comma lists of numbers")
    if not all(0 < f <= 1 for f in fracs) or not all(0 < t < 1 for t in thresholds) or args.jobs < 1 \
            or not args.radius > 0 or args.drives < 1 or not 0 <= args.off < 1 or not args.duration >= 30:
        ap.error("--known in (0, 1], --known-threshold in (0, 1), --radius > 0, --jobs >= 1, --drives >= 1, "
                 "--off in [0, 1), --duration >= 30")
    logging.basicConfig(level=logging.WARNING)
    for off in sorted({0.0, args.off}):
        specs = list(suite(args.drives, args.duration, seed0=args.seed0))
        jobs = [(spec, off, args.vehicle) for spec in specs]
        with worker_pool(args.jobs) if args.jobs > 1 else nullcontext() as ex:
            drives = list(ex.map(judged_drive, jobs) if ex is not None else map(judged_drive, jobs))
        n = sum(len(d[1]) for d in drives)
        plant = "nominal plant" if not off else f"plant ~{off:.0%} off"
        print(f"--- {plant}, {len(drives)} drives, {n} anomalies; the model's threshold {drives[0][2]:g}")

        def score(frac: float, known_thr: float) -> tuple[int, int]:
            rng = np.random.default_rng(0)
            tp = fp = 0
            for judged, truth, thr, nms in drives:
                known = [a for a in truth if rng.random() < frac]
                a, b = matched(reports(judged, known, thr, known_thr, args.radius, nms), truth)
                tp, fp = tp + a, fp + b
            return tp, fp
        tp, fp = score(1.0, drives[0][2])
        print(f"no prior:                                 recall {tp / n:.3f}  precision {tp / max(tp + fp, 1):.3f}")
        for frac in fracs:
            for thr in thresholds:
                tp, fp = score(frac, thr)
                print(f"{frac:4.0%} known to the cloud, threshold {thr:g} near them: recall {tp / n:.3f}  "
                      f"precision {tp / max(tp + fp, 1):.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
