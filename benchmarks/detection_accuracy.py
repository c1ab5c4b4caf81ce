"""Detection accuracy over a fixed suite of simulated drives (issue: onboard pipeline).

For each drive of the suite (ISO 8608 roads A–C, speeds 5–25 m/s, potholes of
both sizes on both sides, speed bumps, road joints, and the confounders
sunk manhole covers and rough patches; sensor bias and noise, GPS error and
outages) the log goes through the DBC and the full replay pipeline.  A report
matches a true anomaly when it lies within 8 m of it.  Prints recall,
precision, label accuracy, median localisation error, per-class recall
(found/total) and the road feature each false report lies nearest to (a
confounder, a duplicate, or the road itself), for JDP and KF, at nominal plant
parameters and with the plant off the vehicle file (``--operating-points``: the
learned decision at other probability thresholds too, its operating curve);
and, as a baseline measured in the same run, a plain threshold on the
deflection rate, with its operating curve set against what the issue says it
scores on the outside producer's logs (how hard these drives are against
theirs).  Recall and precision carry their 95 % Wilson intervals: the
suite's ~190 anomalies measure recall to about ±0.07, a class to about ±0.17.

With ``--ceiling N`` (default 40) it also bounds what a better estimator
could add: Algorithm 3.1 alone is run over the nominal drives' ŵ traces and
over the simulator's true front wheel (hub) velocities — the quantity ŵ
estimates (3.1), i.e. a perfect estimator — and over the true velocity of
the (tyre-enveloped) road under the front wheels, what the road itself
holds; each with thresholds tuned in
hindsight on the suite itself by an N-sample random search for the highest
recall at precision ≥ 0.95, and scored by odometer (the same for all).

Run: python benchmarks/detection_accuracy.py [--drives 8] [--off 0.2] [--ceiling 40]
[--vehicle FILE] [--plant FILE] [--model FILE] [--runtime-knows-plant] [--jobs N]
"""
from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
from collections import Counter, defaultdict
from contextlib import nullcontext
from pathlib import Path

import numpy as np
from tqdm import tqdm

from onboard.cli import seconds_range
from onboard.config import PipelineConfig
from onboard.replay_run import make_tracker, replay_frames
from onboard.errors import ConfigError
from onboard.detection.select import shipped_models
from onboard.detection.trees import read_meta
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames
from replay.sim.drive import DEFAULT_MIX, DriveSpec, simulate_drive
from replay.sim.road import ISO8608_GD0
from replay.sim.urban import UrbanSpec
from replay.sim.scoring import fmt, merge, score
from replay.workers import worker_pool

sys.path.insert(0, str(Path(__file__).resolve().parent))
from calibrate_detector import detector_trace, evaluate_detail, sample_config  # noqa: E402

log = logging.getLogger("bench.detection")


def suite(n: int, duration: float, pothole_model: str = "envelope", noise: float = 1.0,
          seed0: int | tuple[int, ...] = 100, damping_mode: int | None = None,
          mix: dict[str, float] | None = None, road_classes: str = "ABC",
          speeds: tuple[float, float] = (5.0, 25.0), urban: UrbanSpec | None = None,
          load_transfer: bool = False, gps_outages: int | None = None,
          gps_outage_s: tuple[float, float] = DriveSpec.gps_outage_s):
    """The fixed suite (seeds 100…; ``seed0`` another set, e.g. 200… to confirm an operating point
    chosen on it, or several sets of ``n`` drives each, e.g. (100, 200): 48 drives for ``n`` 24);
    ``pothole_model`` and ``noise`` (× the sensor noise) vary it away from what the detector was
    calibrated and trained on, to see how each decision holds up; ``damping_mode`` drives every
    drive in that mode (None: the car's default, the mode of every training drive); ``mix`` (the
    relative frequency of each feature kind, default the simulator's), ``road_classes`` (drive k
    on ``road_classes[k mod n]``) and ``speeds`` (the range of each drive's speed profile, m/s) make
    suites of other mixes, e.g. as hard for the baseline as the issue says the outside producer's logs
    are; ``urban`` drives them in town (stops, braking, pulling away, junction turns:
    :mod:`replay.sim.urban`) and ``load_transfer`` lets the car's own accelerations pitch and roll
    its body on the open road (always on in town); ``gps_outages`` (None: 0–2 at random) and
    ``gps_outage_s`` (each one's length, drawn in this range) lose GPS for longer than the
    suite's 3–12 s."""
    base = DriveSpec()
    for s0 in ((seed0,) if isinstance(seed0, int) else seed0):
        for seed in range(n):
            yield DriveSpec(duration_s=duration, seed=s0 + seed, speed_range_mps=tuple(speeds),
                            road_class=road_classes[seed % len(road_classes)], pothole_model=pothole_model,
                            accel_noise=base.accel_noise * noise, roll_noise=base.roll_noise * noise,
                            defl_noise=base.defl_noise * noise, damping_mode=damping_mode,
                            mix=dict(DEFAULT_MIX if mix is None else mix), urban=urban,
                            load_transfer=load_transfer, gps_outages=gps_outages, gps_outage_s=tuple(gps_outage_s))


def feature_mix(text: str) -> dict[str, float]:
    """``--mix``: KIND=WEIGHT pairs over the simulator's mix (``replay.sim.drive.DEFAULT_MIX``); a kind
    not named keeps its weight, 0 leaves it out."""
    out = dict(DEFAULT_MIX)
    for item in (x.strip() for x in text.split(",") if x.strip()):
        kind, eq, w = item.partition("=")
        if not eq or kind.strip() not in DEFAULT_MIX:
            raise argparse.ArgumentTypeError(
                f"KIND=WEIGHT with KIND one of {', '.join(DEFAULT_MIX)}, got {item!r}")
        try:
            weight = float(w)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{kind.strip()}: a weight, got {w!r}") from None
        if not np.isfinite(weight) or weight < 0:
            raise argparse.ArgumentTypeError(f"{kind.strip()}: a weight >= 0, got {w!r}")
        out[kind.strip()] = weight
    if not any(out.values()):
        raise argparse.ArgumentTypeError(f"at least one kind with a weight above 0, got {text!r}")
    return out


def speed_range(text: str) -> tuple[float, float]:
    """``--speeds``: LO,HI m/s, 1 <= LO < HI <= 40."""
    try:
        lo, hi = (float(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"LO,HI in m/s, got {text!r}") from None
    if not 1.0 <= lo < hi <= 40.0:
        raise argparse.ArgumentTypeError(f"1 <= LO < HI <= 40 m/s, got {text!r}")
    return lo, hi


def road_class_cycle(text: str) -> str:
    """``--road-classes``: the ISO 8608 classes drive k takes in turn (letters of A–E)."""
    letters = text.strip().upper()
    if not letters or set(letters) - set(ISO8608_GD0):
        raise argparse.ArgumentTypeError(f"letters of {''.join(ISO8608_GD0)}, got {text!r}")
    return letters


def seed_sets(text: str) -> tuple[int, ...]:
    """``--seed0``: one first seed or a comma list of them (each a set of ``--drives`` drives)."""
    try:
        out = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"a seed or a comma list of seeds, got {text!r}") from None
    if not out or min(out) < 0:
        raise argparse.ArgumentTypeError(f"seeds >= 0, got {text!r}")
    return out


def plant_for(v, off: float, seed: int):
    if not off:
        return v
    rng = np.random.default_rng(seed)
    f = lambda: 1 + off * rng.choice([-1.0, 1.0]) * rng.uniform(0.75, 1.25)
    return v.scaled(sprung_mass_kg=f(), spring_rate_n_per_m=f(), damping_modes_ns_per_m=f(),
                    roll_inertia_kgm2=f(), tire_stiffness_n_per_m=f(), unsprung_mass_kg=f())


def pipeline_config(name: str, model: str = "") -> PipelineConfig:
    """``kf``, ``jdp`` (default decision), ``jdp-thresholds`` or ``jdp-learned``, and
    ``jdp-learned@P``: the learned decision at probability threshold P (another point of the
    model's operating curve, ``detector.model_threshold``); a ``+lt`` suffix (``jdp+lt``) feeds the
    load transfer to the estimator and observer as a known input (``estimator.load_transfer``), a
    ``+fwX`` suffix estimates the steady forces on the front corners, at random-walk intensity X
    (``estimator.force_walk``), a ``+noyaw`` suffix bridges GPS outages by the Hermite curve
    alone (``runtime.yaw_bridge = false``);
    ``model``: a learned-decision model file instead of the shipped one (for the JDP's learned
    decision)."""
    name, *extras = name.split("+")
    lt = "lt" in extras
    if set(extras) - {"lt", "noyaw"} - {x for x in extras if x.startswith("fw")}:
        raise ValueError(f"pipeline suffixes are +lt, +noyaw and +fwX, got {'+'.join(extras)!r}")
    try:
        fw = [float(x[2:]) for x in extras if x.startswith("fw")]
    except ValueError:
        raise ValueError(f"+fwX takes a number X (the force states' intensity), got {'+'.join(extras)!r}") from None
    name, _, at = name.partition("@")
    est, _, decision = name.partition("-")
    cfg = PipelineConfig().with_estimator(est)
    if decision:
        cfg = dataclasses.replace(cfg, detector=dataclasses.replace(cfg.detector, decision=decision))
    if at:
        cfg = dataclasses.replace(cfg, detector=dataclasses.replace(cfg.detector, model_threshold=float(at)))
    if model and est == "jdp" and decision != "thresholds":
        cfg = dataclasses.replace(cfg, detector=dataclasses.replace(cfg.detector, model=model))
    if lt:
        cfg = dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator, load_transfer=True))
    if "noyaw" in extras:
        cfg = dataclasses.replace(cfg, runtime=dataclasses.replace(cfg.runtime, yaw_bridge=False))
    if fw:
        cfg = dataclasses.replace(cfg, estimator=dataclasses.replace(cfg.estimator, force_walk=fw[-1]))
    return cfg


BASELINE_THRESHOLDS = (0.2, 0.25, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.2, 1.5, 2.0)

#: what the onboard-pipeline issue says the baseline scores on the outside producer's logs:
#: recall 0.64-0.73 at precision 0.85-0.94 (how hard a set of drives is, set against theirs)
ISSUE_BASELINE_BAND = ((0.64, 0.73), (0.85, 0.94))


def deflection_rate_baseline(r, th: float) -> list[dict]:
    """A simple threshold on |dq/dt| of the front deflections the car has (no model, no labels)."""
    fronts = [c for c in ("FL", "FR") if c in r.plant_vehicle.sensors.susp_defl] or ["FL"]
    dq = np.max([np.abs(np.gradient(r.signals[f"SuspDefl{c}"], 0.01)) for c in fronts], axis=0)
    out, last = [], -1e9
    ok = r.gps["GpsFixValid"] > 0
    lat = np.interp(r.t, r.gps_t[ok], r.gps["GpsLatitude"][ok])
    lon = np.interp(r.t, r.gps_t[ok], r.gps["GpsLongitude"][ok])
    for k in np.nonzero(dq > th)[0]:
        if r.t[k] - last > 0.6:
            out.append({"lat": lat[k], "lon": lon[k], "label": "small_pothole_left"})
            last = r.t[k]
    return out


def precise_baseline(scores: dict[float, dict], min_precision: float = 0.95) -> tuple[float, dict]:
    """The baseline's threshold with the highest recall at precision ≥ ``min_precision`` (the
    issue's bar; in hindsight), or its most precise one if none gets there."""
    prec = lambda sc: sc["tp"] / max(sc["tp"] + sc["fp"], 1)
    ok = [k for k in scores if prec(scores[k]) >= min_precision]
    th = max(ok, key=lambda k: scores[k]["tp"]) if ok else max(scores, key=lambda k: prec(scores[k]))
    return th, scores[th]


def baseline_curve(scores: dict[float, dict]) -> str:
    """The baseline's operating curve, threshold: recall / precision, and its highest recall at the
    precision floor of the issue's band (``ISSUE_BASELINE_BAND``): a set of drives on which that
    recall is below the band's is harder for the baseline than the outside producer's logs."""
    prec = lambda sc: sc["tp"] / max(sc["tp"] + sc["fp"], 1)
    rec = lambda sc: sc["tp"] / max(sc["n_true"], 1)
    (r_lo, r_hi), (p_lo, p_hi) = ISSUE_BASELINE_BAND
    pts = "  ".join(f"{th:g}: {rec(sc):.3f}/{prec(sc):.3f}" for th, sc in sorted(scores.items()))
    ok = [rec(sc) for sc in scores.values() if prec(sc) >= p_lo]
    at = f"{max(ok):.3f}" if ok else "none"
    return (f"{pts}\n{'':29}recall at precision >= {p_lo:g}: {at} (the issue's band: recall "
            f"{r_lo:g}-{r_hi:g} at precision {p_lo:g}-{p_hi:g})")


def best_baseline(scores: dict[float, dict]) -> tuple[float, dict]:
    """The baseline's threshold with the best F1 on this very suite (tuned in hindsight: generous to it)."""
    def f1(sc: dict) -> float:
        return 2 * sc["tp"] / max(2 * sc["tp"] + sc["fp"] + (sc["n_true"] - sc["tp"]), 1)
    th = max(scores, key=lambda k: f1(scores[k]))
    return th, scores[th]


def hindsight_best(drives: list[dict], base, wheelbase: float, samples: int, seed: int = 11,
                   min_precision: float = 0.95, scale: tuple[float, float] = (1.0, 3.0)) -> tuple[dict, object]:
    """The random-search detector parameters with the highest recall at precision ≥ ``min_precision``
    on ``drives`` themselves (tuned in hindsight: an upper bound for this detector on these drives)."""
    rng = np.random.default_rng(seed)
    best, best_cfg = evaluate_detail(base, drives, wheelbase), base
    if best["tp"] / max(best["tp"] + best["fp"], 1) < min_precision:
        best = {"tp": 0, "fp": 0, "n_true": best["n_true"], "correct": 0, "per_class": {}}
    for _ in range(samples):
        cfg = sample_config(base, rng, scale=float(rng.uniform(*scale)))
        if cfg is None:
            continue
        r = evaluate_detail(cfg, drives, wheelbase)
        if r["tp"] / max(r["tp"] + r["fp"], 1) >= min_precision and r["tp"] > best["tp"]:
            best, best_cfg = r, cfg
    return best, best_cfg


def print_ceiling(traces: list[dict], v, samples: int) -> None:
    """Algorithm 3.1 offline on the JDP's ŵ, on the true wheel velocities and on the true road
    velocities under the wheels, tuned in hindsight."""
    det = PipelineConfig().detector
    print(f"--- ceiling: Algorithm 3.1 alone on the nominal drives, scored by odometer; "
          f"'tuned' = best of {samples} random parameter sets at precision >= 0.95 on these drives")
    print(fmt("JDP w-hat, shipped thresholds", evaluate_detail(det, traces, v.wheelbase_m), 46))
    r, cfg = hindsight_best(traces, det, v.wheelbase_m, samples)
    print(fmt("JDP w-hat, tuned", r, 46))
    for name, key, scale in (("true wheel velocities (perfect estimator), tuned", "w_true", (1.0, 3.0)),
                             ("true road velocities under the wheels, tuned", "w_road", (1.0, 8.0))):
        r, cfg = hindsight_best([dict(d, w=d[key]) for d in traces], det, v.wheelbase_m, samples, scale=scale)
        print(fmt(name, r, 46))
        log.info("%s: th1 %s th2 %s th_perc %.2f roughness_k %.2f", key, [round(x, 3) for x in cfg.th1_mps],
                 [round(x, 3) for x in cfg.th2_mps], cfg.th_perc, cfg.roughness_k)


def probabilities(text: str) -> list[float]:
    """``--operating-points``: a comma list of probability thresholds in (0, 1)."""
    try:
        ps = [float(p) for p in text.split(",") if p.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"a comma list of numbers, got {text!r}") from None
    if not all(0.0 < p < 1.0 for p in ps):
        raise argparse.ArgumentTypeError(f"each threshold must lie in (0, 1), got {text!r}")
    return ps


def training_seeds(models: list[Path]) -> list[tuple[str, int, int]]:
    """Each model file's training drives as (name, first seed, last seed), from its metadata
    (``training.seed0`` and ``drives``); a file without them is left out."""
    out = []
    for path in models:
        try:
            meta = read_meta(path)
            lo = int(meta["training.seed0"])
            out.append((path.name, lo, lo + int(meta["drives"]) - 1))
        except (ConfigError, KeyError, ValueError):
            continue
    return out


def score_drive(job: tuple) -> tuple[dict[str, dict], dict[float, dict], dict | None]:
    """One drive of the suite: simulate it, replay it through each pipeline, score the reports and the
    deflection-rate baseline; keep the JDP's traces for the ceiling when asked (a worker's job)."""
    spec, off, car, v, pipelines, model, ceiling, knows_plant = job
    logging.getLogger("onboard").setLevel(logging.WARNING)
    plant = plant_for(car, off, spec.seed)
    r = simulate_drive(spec, plant, v)
    frames = drive_frames(r)
    scores: dict[str, dict] = {}
    trace = None
    for kind in pipelines:
        cfg = pipeline_config(kind, model)
        keep = kind == "jdp" and not off and ceiling > 0
        rv = plant if knows_plant else v
        res = replay_frames(frames, rv, cfg, make_tracker(rv, cfg), keep_traces=keep)
        if keep:
            d = detector_trace(r, res, cfg.runtime.warmup_s)
            tt = r.truth_traces
            d["w_true"] = np.column_stack([np.interp(d["t"], tt["t"], tt["v1"]),
                                           np.interp(d["t"], tt["t"], tt["v2"])])
            d["w_road"] = np.column_stack([np.interp(d["t"], tt["t"], tt["r1dot"]),
                                           np.interp(d["t"], tt["t"], tt["r2dot"])])
            trace = d
        scores[kind] = score(r.truth_features, [x.to_dict() for x in res.reports])
    base = {th: score(r.truth_features, deflection_rate_baseline(r, th)) for th in BASELINE_THRESHOLDS}
    for sc in [*scores.values(), *base.values()]:
        sc["per_class"] = dict(sc["per_class"])          # a plain dict crosses the process boundary
    return scores, base, trace


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--drives", type=int, default=8)
    ap.add_argument("--duration", type=float, default=120.0)
    ap.add_argument("--seed0", type=seed_sets, default=(100,), metavar="S[,S...]",
                    help="first drive's seed (default 100, the suite; 200… is a second set, disjoint from the "
                         "training (1000–2199: each model file records its own), calibration (500–) and test seeds; road classes A, B, C in turn either "
                         "way); a comma list scores several sets of --drives drives together, e.g. 100,200")
    ap.add_argument("--off", type=float, default=0.2, help="plant off the file by about this fraction")
    ap.add_argument("--estimators", default="jdp,jdp-thresholds,kf",
                    help="pipelines to score: jdp (default decision: learned where it applies), "
                         "jdp-thresholds (Algorithm 3.1's th1/th2 tables), jdp-learned, kf; a +lt suffix "
                         "(jdp+lt) feeds them the load transfer as a known input (estimator.load_transfer), +fwX "
                         "estimates the steady forces on the front corners (estimator.force_walk = X), +noyaw "
                         "bridges GPS outages by the Hermite curve alone (runtime.yaw_bridge = false)")
    ap.add_argument("--pothole-model", choices=("envelope", "multiphase"), default="envelope",
                    help="how the simulator renders pothole crossings (training and calibration used envelope)")
    ap.add_argument("--noise", type=float, default=1.0, help="sensor noise, times the simulator's default")
    ap.add_argument("--mix", type=feature_mix, default=None, metavar="KIND=W,...",
                    help="relative frequency of feature kinds over the simulator's "
                         f"({', '.join(f'{k}={w:g}' for k, w in DEFAULT_MIX.items())}); a kind not named "
                         "keeps its weight, 0 leaves it out")
    ap.add_argument("--road-classes", type=road_class_cycle, default="ABC", metavar="LETTERS",
                    help="the ISO 8608 classes drive k takes in turn, LETTERS[k mod n] (default ABC)")
    ap.add_argument("--speeds", type=speed_range, default=(5.0, 25.0), metavar="LO,HI",
                    help="range of the drives' speed profiles, m/s (default 5,25)")
    ap.add_argument("--urban", action="store_true",
                    help="drive in town: stops every 250-600 m (braking at 1.5-3.5 m/s², pulling away at "
                         "1-2.5 m/s²), half of them followed by a right-angle turn at about 3 m/s² lateral; "
                         "the body pitches and rolls with them (replay/sim/urban.py)")
    ap.add_argument("--load-transfer", action="store_true",
                    help="on the open road too, the car's own accelerations (speed changes, the route's "
                         "bends) pitch and roll its body")
    ap.add_argument("--gps-outages", type=int, default=None, metavar="N",
                    help="GPS outages per drive (default: 0-2 at random, as the suite)")
    ap.add_argument("--gps-outage-s", type=seconds_range, default=DriveSpec.gps_outage_s, metavar="LO,HI",
                    help="each GPS outage lasts between LO and HI seconds (default 3,12, the suite's; "
                         "longer than runtime.gps_wait_s, a report inside one is dead-reckoned)")
    ap.add_argument("--damping-mode", type=int, default=None, metavar="M",
                    help="drive in damping mode M (default: the vehicle file's default_mode, as in training)")
    ap.add_argument("--plot", help="write recall by kind and speed (JDP, nominal plant) to this PNG")
    ap.add_argument("--defl", default="",
                    help="suspension deflection sensors of the car, e.g. FL or FL,FR,RL,RR (default: the "
                         "vehicle file's [sensors].susp_defl)")
    ap.add_argument("--model", default="", help="learned-decision model file (default: the shipped one)")
    ap.add_argument("--vehicle", help="the car's vehicle file, the runtime's and the simulator's nominal plant "
                                      "(default: the shipped one; --defl overrides its deflection sensors)")
    ap.add_argument("--plant", help="the simulator's plant from this vehicle file instead (the car is not its "
                                    "file: the runtime keeps --vehicle; 'plant off' then moves this one)")
    ap.add_argument("--runtime-knows-plant", action="store_true",
                    help="the runtime's vehicle file is each drive's true plant (an identification that is "
                         "never wrong: what adapting the JDP, the observer and c_s alone to the car can win "
                         "back; the decision's model and template bank stay the shipped ones)")
    ap.add_argument("--operating-points", type=probabilities, default=[], metavar="P,P,...",
                    help="also score the learned decision at these probability thresholds (its operating "
                         "curve on the suite: recall against precision, and what the false reports are)")
    ap.add_argument("--ceiling", type=int, default=40, metavar="N",
                    help="random-search samples for the ceiling rows (0: skip them)")
    ap.add_argument("--jobs", type=int, default=1, metavar="N",
                    help="drives simulated and replayed in N processes at once (the same figures as one)")
    args = ap.parse_args()
    if args.jobs < 1:
        ap.error(f"--jobs: at least 1, got {args.jobs}")
    if args.gps_outages is not None and args.gps_outages < 0:
        ap.error(f"--gps-outages: 0 or more, got {args.gps_outages}")
    logging.basicConfig(level=logging.WARNING)
    seeds = [s0 + k for s0 in args.seed0 for k in range(args.drives)]
    if len(set(seeds)) < len(seeds):
        ap.error(f"--seed0 {','.join(map(str, args.seed0))}: the sets of {args.drives} drives overlap")
    for s0 in args.seed0:
        for name, lo, hi in training_seeds([Path(args.model)] if args.model else shipped_models()):
            if s0 <= hi and s0 + args.drives > lo:
                log.warning("--seed0 %d: drives %d-%d overlap %s's training drives (seeds %d-%d)", s0,
                            s0, s0 + args.drives - 1, name, lo, hi)
    pipelines = args.estimators.split(",") + [f"jdp-learned@{p:g}" for p in args.operating_points]
    for name in pipelines:                  # a bad name or suffix is refused here, not in a worker
        try:
            pipeline_config(name, args.model)
        except (ValueError, ConfigError) as e:
            ap.error(f"--estimators {name!r}: {e}")
    try:
        v = load_vehicle(args.vehicle)
        if args.defl:
            defl = tuple(c.strip() for c in args.defl.split(","))
            if not defl or set(defl) - {"FL", "FR", "RL", "RR"}:
                ap.error(f"--defl: a comma list of FL, FR, RL, RR, got {args.defl!r}")
            v = dataclasses.replace(v, sensors=dataclasses.replace(v.sensors, susp_defl=defl))
        car = dataclasses.replace(load_vehicle(args.plant), sensors=v.sensors) if args.plant else v
    except ConfigError as e:
        ap.error(str(e))
    if args.damping_mode is not None and not 0 <= args.damping_mode < car.n_modes:
        ap.error(f"--damping-mode: 0 to {car.n_modes - 1} for vehicle {car.name!r}, got {args.damping_mode}")
    for off in (0.0, args.off):
        totals: dict[str, dict] = {}
        by_class: dict[str, dict] = {}
        base: dict[float, dict] = {}
        traces: list[dict] = []
        label = "nominal plant" if not off else f"plant ~{off:.0%} off"
        specs = list(suite(args.drives, args.duration, args.pothole_model, args.noise, args.seed0,
                           args.damping_mode, args.mix, args.road_classes, args.speeds,
                           UrbanSpec() if args.urban else None, args.load_transfer, args.gps_outages,
                           args.gps_outage_s))
        jobs = [(spec, off, car, v, pipelines, args.model, args.ceiling, args.runtime_knows_plant) for spec in specs]
        with worker_pool(args.jobs) if args.jobs > 1 else nullcontext() as ex:
            results = ex.map(score_drive, jobs) if ex is not None else map(score_drive, jobs)
            # in the suite's order, whatever the workers' speed: the same totals as one process
            for spec, (scores, base_scores, trace) in tqdm(zip(specs, results), total=len(specs),
                                                           desc=f"drives, {label}", file=sys.stderr):
                for kind, sc in scores.items():
                    totals[kind] = merge(totals.get(kind, {}), sc)
                    if kind == "jdp":
                        key = f"jdp, road class {spec.road_class}"
                        by_class[key] = merge(by_class.get(key, {}), sc)
                for th, sc in base_scores.items():
                    base[th] = merge(base.get(th, {}), sc)
                if trace is not None:
                    traces.append(trace)
        th, sc = best_baseline(base)
        totals[f"baseline |dq/dt| > {th:g} m/s"] = sc
        th, sc = precise_baseline(base)
        totals[f"baseline |dq/dt| > {th:g}, prec>=0.95"] = sc
        sets = "" if args.seed0 == (100,) else f" (seeds from {', '.join(map(str, args.seed0))})"
        if args.mix is not None or args.road_classes != "ABC" or args.speeds != (5.0, 25.0):
            mix = args.mix or DEFAULT_MIX
            sets += (f" (classes {args.road_classes} in turn; {args.speeds[0]:g}-{args.speeds[1]:g} m/s; mix "
                     f"{', '.join(f'{k}={w:g}' for k, w in mix.items())})")
        if args.urban or args.load_transfer:
            sets += " (in town: stops and turns, body load transfer)" if args.urban else " (body load transfer)"
        print(f"--- plant {'nominal' if not off else f'~{off:.0%} off the vehicle file'}, "
              f"{len(seeds)} drives x {args.duration:.0f} s{sets}")
        for name, s in {**totals, **dict(sorted(by_class.items()))}.items():
            print(fmt(name, s))
        print(f"{'baseline curve':29}{baseline_curve(base)}")
        if args.plot and not off and "jdp" in totals:
            from onboard.plotting import plot_recall_by_speed
            plot_recall_by_speed(args.plot, totals["jdp"]["matched"],
                                 title=f"JDP + Algorithm 3.1, {len(seeds)} simulated drives, sensors {','.join(v.sensors.susp_defl)}")
            log.warning("wrote %s", args.plot)
        if traces:
            print_ceiling(traces, v, args.ceiling)


if __name__ == "__main__":
    main()
