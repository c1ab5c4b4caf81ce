"""Train the learned decision of Algorithm 3.1 (``onboard/detection/window.py``) on simulated drives.

Each training drive (ISO 8608 classes A, B, C in turn, 5–25 m/s, every second
one with the plant about 20 % off the vehicle file; optionally (``--renderings``,
``--noise``) potholes drawn by the simulator's two renderings in turn — tyre
enveloping and the chapter 2 multi-phase model — and the sensor noise scaled by
a factor drawn per drive; ``--defl-delay``: the deflections sampled some ms after
the body sensors, in the drives and the bank, for a car whose suspension ECU
samples on its own clock; ``--damping-modes``: each drive in a damping mode, its candidates scored with
that mode's template bank, and a threshold per mode chosen out of fold on its drives; seeds from ``seed0`` —
disjoint from the benchmark suite's 100–123 and the threshold calibration's
500–) is written through the DBC and replayed by the full pipeline, whose
detector collects every candidate's feature window instead of deciding
(:class:`~onboard.detection.window.WindowDetector` without a model): the
features are those the runtime computes, by the same code.  A candidate is
positive when a true anomaly's front-axle odometer lies in
``[s_c + positive_from_m, s_c + positive_to_m]``.  Unless ``--no-templates``,
the window is extended by the whitened matched filters' family scores
(:mod:`onboard.detection.templates`), from a template bank built first by
simulating the car alone over each template feature
(:mod:`replay.sim.template_bank`) and stored in the model file.

A ``HistGradientBoostingClassifier`` (scikit-learn) is fitted to decide; its threshold
is the lowest whose out-of-fold probabilities (5 folds grouped by drive) give
precision ≥ ``target_precision`` after the streaming suppression
(:func:`~onboard.detection.window.chain_best`).  A second, multi-class one
learns the label from the positive candidates' true kinds.  The trees are exported to an
``.npz`` (:func:`~onboard.detection.trees.save_models`: ``decide`` and ``label``) with the layout, the
threshold and the out-of-fold figures in its metadata, among them the curve
``threshold:recall:precision`` from 0.30 to 0.95 (``detector.model_threshold``
picks another point of it).

Run: ``v2c2v sim train-detector --drives 200 --out onboard/detection/models/window_jdp.npz``
"""
from __future__ import annotations

import argparse
import logging
import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from onboard.config import PipelineConfig
from onboard.detection.modebanks import ModeBanks, mode_bank_arrays, read_mode_banks
from onboard.detection.select import estimator_outputs, plant_bands
from onboard.detection.templates import FAMILIES, TemplateBank
from onboard.detection.trees import TreeEnsemble, save_models
from onboard.detection.window import WindowDetector, WindowLayout, chain_best
from onboard.errors import ConfigError
from onboard.pipeline import OnboardPipeline
from onboard.quiet import quieter
from onboard.replay_run import make_tracker, replay_frames
from onboard.vehicle import Vehicle, load_vehicle
from replay.logs import drive_frames
from replay.sim.drive import DriveSpec, simulate_drive
from replay.sim.family import FamilySpread, draw_car
from replay.sim.urban import UrbanSpec
from replay.workers import worker_pool

log = logging.getLogger(__name__)


@dataclass
class DriveCandidates:
    """One drive's candidates (odometer order) and its true anomalies (front-axle odometer)."""

    seed: int
    s: np.ndarray          # (n,)
    X: np.ndarray          # (n, F)
    truth_s: np.ndarray    # (m,)
    truth_kind: list[str]
    road_class: str = ""   # the drive's ISO 8608 class ("" in caches written before it was kept)
    damping_mode: int | None = None   # the damping mode it was driven in (None: the car's default)

    def road_class_of(self, k: int) -> str:
        """This drive's road class; for caches that did not keep it, the shipped recipe's for drive ``k``."""
        return self.road_class or ROAD_CLASSES[k % len(ROAD_CLASSES)]


def window_channels(vehicle: Vehicle) -> tuple[str, ...]:
    """The learned decision's channels for ``vehicle``: every deflection it has (FL, FR, RL, RR order),
    then ``BodyAccelZ`` and ``RollRate`` where it has them."""
    ch = [f"SuspDefl{c}" for c in ("FL", "FR", "RL", "RR") if c in vehicle.sensors.susp_defl]
    ch += [n for n, has in (("BodyAccelZ", vehicle.sensors.body_accel_z), ("RollRate", vehicle.sensors.roll_rate)) if has]
    return tuple(ch)


def plant_off(v: Vehicle, off: float, rng: np.random.Generator) -> Vehicle:
    """The plant about ``off`` away from the file, parameter by parameter (as the benchmark's)."""
    f = lambda: 1 + off * rng.choice([-1.0, 1.0]) * rng.uniform(0.75, 1.25)
    return v.scaled(sprung_mass_kg=f(), spring_rate_n_per_m=f(), damping_modes_ns_per_m=f(),
                    roll_inertia_kgm2=f(), tire_stiffness_n_per_m=f(), unsprung_mass_kg=f())


RENDERINGS = ("envelope", "multiphase")


ROAD_CLASSES = "ABC"

#: drive k of a family recipe draws its car from the generator seeded seed0 + k + FAMILY_SEED
FAMILY_SEED = 4242


def drive_mode(k: int, modes: tuple[int, ...], renderings: tuple[str, ...] = ("envelope",),
               road_classes: str = ROAD_CLASSES) -> int | None:
    """The damping mode drive ``k`` runs in: ``modes`` in turn, a block of drives each, the block one
    period of the recipe's plant, road class and rendering (12 drives for A, B, C and two
    renderings), so that every mode meets each of their combinations; None (no ``modes``): the car's
    default mode, as every drive before modes were drawn."""
    if not modes:
        return None
    block = math.lcm(2 * len(renderings), len(road_classes))
    return modes[(k // block) % len(modes)]


def training_spec(k: int, seed0: int, duration_s: float, renderings: tuple[str, ...] = ("envelope",),
                  noise: tuple[float, float] = (1.0, 1.0), road_classes: str = ROAD_CLASSES,
                  defl_delay_s: tuple[float, float] = (0.0, 0.0),
                  damping_modes: tuple[int, ...] = (), town: float = 0.0) -> DriveSpec:
    """Drive ``k``: road class ``road_classes[k % n]`` (A, B, C in turn by default; an odd number of
    them, so each meets the plant nominal and off); pothole rendering ``renderings[(k // 2) % n]`` (so
    each comes with the plant nominal and off); sensor noise scaled by a factor drawn in ``noise``;
    the deflections sampled after the body sensors by a delay drawn in ``defl_delay_s`` (seconds: a
    car whose suspension ECU samples on its own clock, ``DriveSpec.defl_delay_s``); the damping mode
    :func:`drive_mode` gives; with ``town`` (a share in [0, 1]), drives ``2j`` and ``2j + 1`` (the
    same recipe with the plant nominal and off) are driven in town, stops and turns with the body
    loaded (:class:`~replay.sim.urban.UrbanSpec`), with that probability."""
    if not road_classes or len(road_classes) % 2 == 0:
        raise ValueError(f"road classes: an odd number of them (drive k's plant is off for odd k), got {road_classes!r}")
    scale = float(np.random.default_rng(seed0 + k + 555).uniform(*noise)) if noise[1] > noise[0] else noise[0]
    lo, hi = defl_delay_s
    delay = float(np.random.default_rng(seed0 + k + 999).uniform(lo, hi)) if hi > lo else lo
    base = DriveSpec()
    urban = UrbanSpec() if town > 0 and np.random.default_rng(seed0 + k // 2 + 4242).uniform() < town else None
    return DriveSpec(duration_s=duration_s, seed=seed0 + k, speed_range_mps=(5, 25),
                     road_class=road_classes[k % len(road_classes)],
                     pothole_model=renderings[(k // 2) % len(renderings)], accel_noise=base.accel_noise * scale,
                     roll_noise=base.roll_noise * scale, defl_noise=base.defl_noise * scale, defl_delay_s=delay,
                     damping_mode=drive_mode(k, damping_modes, renderings, road_classes), urban=urban)


def collect_drive(spec: DriveSpec, plant: Vehicle, vehicle: Vehicle, cfg: PipelineConfig,
                  layout: WindowLayout, bank: TemplateBank | None = None,
                  rear_bank: TemplateBank | None = None,
                  trained_wheelbase_m: float | None = None,
                  mode_banks: dict[int, ModeBanks] | None = None) -> DriveCandidates:
    """Simulate, replay through the pipeline with a collecting detector, label nothing yet.
    ``trained_wheelbase_m``: the wheelbase the rear axle's rows are aligned to (the model's
    ``training.wheelbase_m``); ``None``: ``vehicle``'s own (no shift).  ``mode_banks``: the banks of
    the damping modes other than ``vehicle``'s default (whose are ``bank`` and ``rear_bank``): a
    candidate's family scores are those of the mode it was found in, as the runtime's."""
    sim = simulate_drive(spec, plant, vehicle)
    det = WindowDetector(cfg.detector, None, layout, bank=bank, rear_bank=rear_bank,
                         bank_mode=vehicle.default_mode if bank is not None else None, mode_banks=mode_banks,
                         plant=plant_bands(layout, vehicle, cfg.runtime.period_s),
                         wheelbase_m=vehicle.wheelbase_m,
                         trained_wheelbase_m=trained_wheelbase_m if trained_wheelbase_m is not None
                         else vehicle.wheelbase_m)
    pipe = OnboardPipeline(vehicle, cfg, detector=det)
    replay_frames(drive_frames(sim), vehicle, cfg, make_tracker(vehicle, cfg), pipeline=pipe)
    cands = det.collected
    truth = [(pipe.odometer.at(f["time"]), f["kind"]) for f in sim.truth_features
             if f["anomaly"] and f["time"] is not None]
    X = np.array([c.features for c in cands]).reshape(len(cands), layout.n_features)
    return DriveCandidates(spec.seed, np.array([c.s for c in cands]), X,
                           np.array([s for s, _ in truth]), [k for _, k in truth], spec.road_class,
                           spec.damping_mode)


def _collect_job(args) -> DriveCandidates:
    k, seed0, duration, off, vehicle_path, layout, renderings, noise, bank, knows_plant, classes, delay, rear, \
        family, modes, mode_banks, town = args
    with quieter():
        return _collect(k, seed0, duration, off, vehicle_path, layout, renderings, noise, bank, knows_plant, classes,
                        delay, rear, family, modes, mode_banks, town)


def _collect(k, seed0, duration, off, vehicle_path, layout, renderings, noise, bank, knows_plant, classes, delay,
             rear, family, modes=(), mode_banks=None, town=0.0) -> DriveCandidates:
    base = load_vehicle(vehicle_path)
    # family: drive k is its own car, drawn around the file; that car is its runtime's vehicle file
    car = draw_car(base, np.random.default_rng(seed0 + k + FAMILY_SEED), family) if family is not None else base
    plant = plant_off(car, off, np.random.default_rng(seed0 + k + 7777)) if (off and k % 2) else car
    spec = training_spec(k, seed0, duration, renderings, noise, classes, delay, modes, town)
    # knows_plant: the runtime is given the drive's true plant as its vehicle file (the estimator's
    # gains, observer and c_s fit the car; the bank stays the file's), as detection_accuracy.py's
    # --runtime-knows-plant: the decision an ideal plant identification would be trained for
    return collect_drive(spec, plant, plant if knows_plant else car, PipelineConfig(), layout, bank, rear,
                         trained_wheelbase_m=base.wheelbase_m, mode_banks=mode_banks)


def true_kinds(d: DriveCandidates, layout: WindowLayout) -> tuple[np.ndarray, list[str]]:
    """Indices of the positive candidates and the kind of the nearest true anomaly in each one's span."""
    if not len(d.truth_s):
        return np.zeros(0, int), []
    rel = d.truth_s[None, :] - d.s[:, None]
    span = (rel >= layout.positive_from_m) & (rel <= layout.positive_to_m)
    idx = np.nonzero(span.any(axis=1))[0]
    kinds = []
    for k in idx:
        j = np.nonzero(span[k])[0]
        kinds.append(d.truth_kind[int(j[np.argmin(np.abs(rel[k, j]))])])
    return idx, kinds


def labels(d: DriveCandidates, layout: WindowLayout) -> np.ndarray:
    """1 where a true anomaly lies in the candidate's positive span."""
    if not len(d.truth_s):
        return np.zeros(len(d.s), bool)
    rel = d.truth_s[None, :] - d.s[:, None]
    return np.any((rel >= layout.positive_from_m) & (rel <= layout.positive_to_m), axis=1)


def score(drives: list[DriveCandidates], probs: list[np.ndarray], threshold: float,
          layout: WindowLayout) -> tuple[int, int, int]:
    """(true positives, false positives, anomalies) of the streaming decision at ``threshold``."""
    tp = fp = n = 0
    for d, p in zip(drives, probs):
        kept = chain_best(d.s, p, threshold, layout.nms_m)
        n += len(d.truth_s)
        free = np.ones(len(d.truth_s), bool)
        for k in kept:
            rel = d.truth_s - d.s[k]
            hit = np.nonzero(free & (rel >= layout.positive_from_m) & (rel <= layout.positive_to_m))[0]
            if len(hit):
                free[hit[np.argmin(np.abs(rel[hit]))]] = False
                tp += 1
            else:
                fp += 1
    return tp, fp, n


def choose_threshold(drives: list[DriveCandidates], probs: list[np.ndarray], layout: WindowLayout,
                     target_precision: float) -> tuple[float, float, float]:
    """The lowest threshold whose precision reaches the target: (threshold, recall, precision)."""
    for thr in np.round(np.arange(0.05, 0.995, 0.01), 2):
        tp, fp, n = score(drives, probs, float(thr), layout)
        if tp and tp / (tp + fp) >= target_precision:
            return float(thr), tp / max(n, 1), tp / (tp + fp)
    raise RuntimeError(f"no threshold reaches precision {target_precision} on the training drives")


def make_classifier(seed: int = 0):
    from sklearn.ensemble import HistGradientBoostingClassifier
    return HistGradientBoostingClassifier(max_iter=400, learning_rate=0.05, max_leaf_nodes=31,
                                          l2_regularization=1.0, early_stopping=False, random_state=seed)


def make_label_classifier(seed: int = 0):
    from sklearn.ensemble import HistGradientBoostingClassifier
    return HistGradientBoostingClassifier(max_iter=100, learning_rate=0.1, max_leaf_nodes=15,
                                          early_stopping=False, random_state=seed)


def train_labels(drives: list[DriveCandidates], layout: WindowLayout, folds: int = 5) -> tuple[TreeEnsemble, float]:
    """The label ensemble on the positive candidates, and its out-of-fold accuracy."""
    Xs: list[np.ndarray] = []
    ys: list[str] = []
    gs: list[np.ndarray] = []
    for i, d in enumerate(drives):
        idx, kinds = true_kinds(d, layout)
        Xs.append(d.X[idx])
        ys += kinds
        gs.append(np.full(len(idx), i))
    X, y, g = np.concatenate(Xs), np.array(ys), np.concatenate(gs)
    pred = np.empty(len(y), dtype=object)
    for f in range(folds):
        test = g % folds == f
        pred[test] = make_label_classifier(f).fit(X[~test], y[~test]).predict(X[test])
        log.info("labels: fold %d/%d fitted", f + 1, folds)
    acc = float(np.mean(pred == y))
    log.info("labels: fitting on all %d positives (out of fold %.4f)", len(y), acc)
    return TreeEnsemble.from_sklearn(make_label_classifier().fit(X, y), {"oof_label_accuracy": f"{acc:.4f}"}), acc


def out_of_fold(drives: list[DriveCandidates], layout: WindowLayout, folds: int = 5) -> list[np.ndarray]:
    """Per drive, the decision's probabilities of its candidates from the fold that left it out
    (folds grouped by drive: drive i is in fold i mod ``folds``)."""
    X = np.concatenate([d.X for d in drives])
    y = np.concatenate([labels(d, layout) for d in drives])
    g = np.concatenate([np.full(len(d.s), i) for i, d in enumerate(drives)])
    oof = np.zeros(len(y))
    log.info("decision: %d folds over %d candidates of %d drives", folds, len(y), len(drives))
    for f in range(folds):
        test = g % folds == f
        oof[test] = make_classifier(f).fit(X[~test], y[~test]).predict_proba(X[test])[:, 1]
        log.info("decision: fold %d/%d fitted", f + 1, folds)
    probs, k = [], 0
    for d in drives:
        probs.append(oof[k:k + len(d.s)])
        k += len(d.s)
    return probs


def mode_figures(drives: list[DriveCandidates], probs: list[np.ndarray], layout: WindowLayout,
                 target_precision: float) -> dict[str, str]:
    """Where the drives ran in more than one damping mode: each mode's own threshold, the lowest whose
    out-of-fold precision on that mode's drives reaches the target (``threshold.mode{M}``, which the
    runtime judges that mode's candidates by: :mod:`onboard.detection.modebanks`), and its
    out-of-fold figures there (``oof_mode{M}`` = threshold:recall:precision:drives)."""
    modes = sorted({d.damping_mode for d in drives if d.damping_mode is not None})
    if len(modes) < 2:
        return {}
    out: dict[str, str] = {}
    for m in modes:
        ds = [d for d in drives if d.damping_mode == m]
        ps = [p for d, p in zip(drives, probs) if d.damping_mode == m]
        thr, rec, prec = choose_threshold(ds, ps, layout, target_precision)
        log.info("decision, damping mode %d: threshold %.2f (out of fold recall %.4f, precision %.4f, %d drives)",
                 m, thr, rec, prec, len(ds))
        out[f"threshold.mode{m}"] = f"{thr:.2f}"
        out[f"threshold.mode{m}_from"] = (f"out of fold on the {len(ds)} training drives in mode {m}: the lowest "
                                          f"threshold reaching precision {target_precision}")
        out[f"oof_mode{m}"] = f"{thr:.2f}:{rec:.4f}:{prec:.4f}:{len(ds)}"
    return out


def train(drives: list[DriveCandidates], layout: WindowLayout, target_precision: float = 0.97,
          folds: int = 5, training: dict[str, str] | None = None,
          estimator_outputs: str | None = None,
          extra_meta: dict[str, str] | None = None) -> tuple[dict[str, TreeEnsemble], dict]:
    """Fit on all drives; the threshold from out-of-fold probabilities grouped by drive.  Returns the
    ensembles ``decide`` and ``label`` (for :func:`~onboard.detection.trees.save_models`) and the figures.
    ``extra_meta``: more of the decision's metadata (its banks' damping modes)."""
    probs = out_of_fold(drives, layout, folds)
    X = np.concatenate([d.X for d in drives])
    y = np.concatenate([labels(d, layout) for d in drives])
    thr, rec, prec = choose_threshold(drives, probs, layout, target_precision)
    log.info("decision: threshold %.2f (out of fold recall %.4f, precision %.4f); fitting on all %d candidates",
             thr, rec, prec, len(y))
    clf = make_classifier().fit(X, y)
    curve = []
    for t in np.round(np.arange(0.3, 0.96, 0.05), 2):
        tp, fp, n = score(drives, probs, float(t), layout)
        curve.append(f"{t:.2f}:{tp / max(n, 1):.3f}:{tp / max(tp + fp, 1):.3f}")
    figures = {"threshold": thr, "target_precision": target_precision,
               "oof_recall": round(rec, 4), "oof_precision": round(prec, 4),
               "oof_curve": " ".join(curve),
               "drives": len(drives), "candidates": int(len(y)), "positives": int(y.sum()),
               "anomalies": int(sum(len(d.truth_s) for d in drives))}
    figures |= mode_figures(drives, probs, layout, target_precision)
    label_model, label_acc = train_labels(drives, layout, folds)
    figures["oof_label_accuracy"] = round(label_acc, 4)
    meta = (layout.to_meta() | {k: str(v) for k, v in figures.items()}
            | {"estimator": "jdp"} | ({"estimator_outputs": estimator_outputs} if estimator_outputs else {})
            | {f"training.{k}": v for k, v in (training or {}).items()} | (extra_meta or {}))
    return {"decide": TreeEnsemble.from_sklearn(clf, meta), "label": label_model}, figures


def collect(n: int, seed0: int, duration: float, off: float, vehicle_path: str | None, layout: WindowLayout,
            jobs: int = 1, progress: bool = True, renderings: tuple[str, ...] = ("envelope",),
            noise: tuple[float, float] = (1.0, 1.0), bank: TemplateBank | None = None,
            runtime_knows_plant: bool = False, start: int = 0,
            road_classes: str = ROAD_CLASSES, defl_delay_s: tuple[float, float] = (0.0, 0.0),
            rear_bank: TemplateBank | None = None, family: FamilySpread | None = None,
            damping_modes: tuple[int, ...] = (), mode_banks: dict[int, ModeBanks] | None = None,
            town: float = 0.0,
            each: Callable[[DriveCandidates], None] | None = None) -> list[DriveCandidates]:
    """Candidates of drives ``start`` … ``n - 1`` of the recipe; with ``family``, each drive's car is
    drawn around the vehicle file (:func:`~replay.sim.family.draw_car`); with ``damping_modes``, each
    drive runs in the mode :func:`drive_mode` gives, judged with that mode's banks (``mode_banks``); with
    ``town``, that share of drive pairs is driven in town (:func:`training_spec`).  ``each`` is called
    with every drive's candidates as they come, in drive order."""
    args = [(k, seed0, duration, off, vehicle_path, layout, renderings, noise, bank, runtime_knows_plant,
             road_classes, defl_delay_s, rear_bank, family, damping_modes, mode_banks, town)
            for k in range(start, n)]
    from tqdm import tqdm
    out: list[DriveCandidates] = []
    with worker_pool(jobs) as ex:
        for d in tqdm(ex.map(_collect_job, args), total=len(args), desc="training drives", disable=not progress):
            out.append(d)
            if each is not None:
                each(d)
    return out


def checkpoint_every(n: int) -> int:
    """How many drives a cached collection of ``n`` drives writes its cache after: a tenth of them, at
    least 50 (at the default recipe's 1200 drives, every 120: about 2.5 min on two cores)."""
    return max(50, n // 10)


def collect_cached(cache: str | Path | None, key: tuple, n: int, *args, every: int | None = None,
                   **kw) -> list[DriveCandidates]:
    """:func:`collect`'s ``n`` drives through the candidate cache ``cache`` (None: none): reused when it
    holds ``key``'s, grown when it holds the first drives of the same recipe, written when collected.
    While collecting, the cache is also written every ``every`` drives (default
    :func:`checkpoint_every`) as the first drives of the recipe (``key`` with their count for
    ``key[0]``), so a run that is stopped resumes from there instead of from nothing."""
    drives = (read_cache(cache, key, grow=True) if cache else None) or []
    if len(drives) >= n:
        return drives
    step = every if every is not None else checkpoint_every(n)
    partial = isinstance(key[0], int) and step > 0

    def each(d: DriveCandidates) -> None:
        drives.append(d)
        if cache and partial and len(drives) < n and len(drives) % step == 0:
            write_cache(cache, (len(drives),) + tuple(key[1:]), drives)
            log.info("candidates of %d of %d drives written to %s", len(drives), n, cache)

    collect(n, *args, **(kw | {"start": len(drives), "each": each}))
    if cache:
        write_cache(cache, key, drives)
    return drives


def write_cache(path: str | Path, key: tuple, drives: list[DriveCandidates]) -> None:
    """Write the candidate cache: beside ``path`` and moved into place, so an interrupted write leaves
    the cache that was there whole."""
    import os
    import pickle
    tmp = Path(f"{path}.part")
    with open(tmp, "wb") as f:
        pickle.dump((key, drives), f)
    os.replace(tmp, path)


def add_parser(sub) -> None:
    t = sub.add_parser("train-detector", help="train the learned decision of Algorithm 3.1 on simulated drives")
    t.add_argument("--drives", type=int, default=200)
    t.add_argument("--duration", type=float, default=120.0)
    t.add_argument("--seed0", type=int, default=1000)
    t.add_argument("--off", type=float, default=0.2, help="every second drive's plant this far off the file")
    t.add_argument("--vehicle", help="vehicle file (default: the shipped one)")
    t.add_argument("--precision", type=float, default=0.97,
                   help="target precision of the threshold on the training drives (out of fold); above the "
                        "0.95 wanted on the road, which the benchmarks measure to about ±0.02 (a lower target, "
                        "checked on the benchmarks: v2c2v sim set-threshold; docs/estimation.md)")
    t.add_argument("--renderings", default="envelope",
                   help="pothole renderings of the simulator the drives take in turn (envelope, multiphase); "
                        "the thesis-car model ships trained on envelope, the four-corner one on both")
    t.add_argument("--noise", default="1,1", metavar="LO,HI",
                   help="each drive's sensor noise, times the simulator's default, drawn in [LO, HI]")
    t.add_argument("--no-templates", action="store_true",
                   help="leave out the whitened matched filters' family scores (onboard/detection/templates.py; "
                        "their bank, built by simulating the car, about 11 min on two cores, is stored in the model file)")
    t.add_argument("--noise-classes", metavar="C[,C...]",
                   help="the ISO 8608 road classes the template bank is whitened against, one group of eight "
                        "family scores each (default B, as the shipped models; B,C gained 0.002 out of fold on "
                        "the default car, docs/estimation.md; with --bank-from, the bank's own)")
    t.add_argument("--bank-from", metavar="MODEL",
                   help="take the template bank from this model file instead of building it (about 11 min or "
                        "more): only a model trained on a car of the same name and channels, and the same "
                        "vehicle file, is a right source")
    t.add_argument("--plant-bands", default="none", metavar="E,E,E[,...]",
                   help="append the car's wheel-hop band powers (onboard/detection/plantid.py): band edges as "
                        "fractions of the vehicle file's wheel-hop frequency, e.g. 0.5,0.88,1.25; 'none' (the "
                        "default, as the shipped models: on the suite they gained 0.005, within its noise) "
                        "leaves them out")
    t.add_argument("--runtime-knows-plant", action="store_true",
                   help="a diagnostic: the runtime of each training drive is given its true plant as the vehicle "
                        "file (an identification that is never wrong; score the model with detection_accuracy.py "
                        "--runtime-knows-plant); the model file records it (training.runtime_knows_plant)")
    t.add_argument("--road-classes", default=ROAD_CLASSES, metavar="LETTERS",
                   help="the ISO 8608 classes drive k takes in turn, LETTERS[k mod n] (default ABC, the shipped "
                        "models'; an odd number, so each class meets both plants; e.g. C for extra rough-road "
                        "drives: benchmarks/extra_drives.py)")
    t.add_argument("--town", type=float, default=0.0, metavar="SHARE",
                   help="this share of the drives (pairs of the same recipe, plant nominal and off) are driven in "
                        "town: stops every 250-600 m, braking, pulling away and right-angle turns, the body loaded "
                        "by them (replay/sim/urban.py); 0 (the default, as the shipped models): all on the open road")
    t.add_argument("--defl-delay", default="0", metavar="MS[,HI]",
                   help="the car's deflections sampled this many ms after its body sensors (a suspension ECU "
                        "on its own clock): the drives and the bank are simulated so; LO,HI draws each drive's "
                        "delay in [LO, HI] and builds the bank at the middle; in [0, the loop period)")
    t.add_argument("--rear-bank", action="store_true",
                   help="also match the template families where the rear axle meets them, one wheelbase on "
                        "(a second bank, about as long to build; with --bank-from, that model's rear bank if it has one)")
    t.add_argument("--family", action="store_true",
                   help="each drive is its own car, drawn around the vehicle file (replay/sim/family.py: body and "
                        "wheel masses, spring, damper and tyre rates, wheelbase 2.55-3.15 m, track, radius, CG), as "
                        "its runtime's vehicle file and, 20 %% off it in odd drives, its plant; the rear axle's rows "
                        "are aligned to the file's wheelbase, which the model records. The template bank stays "
                        "the file's car's. Measured on 400 drives: less recall than the car's own model on "
                        "every car tried (docs/estimation.md), so no shipped model uses it")
    t.add_argument("--damping-modes", metavar="M[,M...]",
                   help="the damping modes the drives take in turn, a block of drives each (one period of "
                        "the recipe's plants, road classes and renderings: 12 drives by default); a mode may "
                        "be listed more than once to weigh it; 'all': each of the car's. Each drive's "
                        "candidates are scored with its mode's template bank (with --bank-from, that model's, "
                        "which must hold every listed mode's: sim fit-bank --modes), the model keeps them all "
                        "and a threshold per mode, chosen out of fold on that mode's drives (default: every "
                        "drive in the car's default mode, as the shipped models until 2026-12-21)")
    t.add_argument("--c0", type=float, default=WindowLayout.c0,
                   help="candidate threshold: a peak of max(|v̂₁|, |v̂₂|) at or above this fraction of th₂(v) "
                        f"is judged (default {WindowLayout.c0}); stored in the model's layout")
    t.add_argument("--jobs", type=int, default=2)
    t.add_argument("--out", required=True, help="model file (.npz)")
    t.add_argument("--cache", help="keep the collected candidates in this file and reuse them when it exists "
                                   "(same drives and layout: refit without re-simulating); a cache of the same "
                                   "recipe on fewer drives is grown: its drives kept, the rest collected. While "
                                   "collecting, the file is written every --checkpoint drives, so a stopped run "
                                   "started again with the same arguments resumes from there")
    t.add_argument("--checkpoint", type=int, metavar="N",
                   help="with --cache, write it every N drives while collecting (default: a tenth of --drives, "
                        "at least 50; 0: only at the end)")
    t.set_defaults(func=cmd_train_detector)


def parse_damping_modes(text: str | None, vehicle: Vehicle) -> tuple[int, ...]:
    """``--damping-modes``: ``all``, or the car's damping modes in the order the drives take them (a mode
    may repeat, to weigh it); None: () (every drive in the car's default mode)."""
    if text is None:
        return ()
    if text.strip().lower() == "all":
        return tuple(range(vehicle.n_modes))
    try:
        modes = tuple(int(x) for x in text.split(","))
    except ValueError:
        raise ValueError(f"--damping-modes: 'all' or a comma list of damping modes, got {text!r}") from None
    if not modes or any(not 0 <= m < vehicle.n_modes for m in modes):
        raise ValueError(f"--damping-modes: vehicle {vehicle.name!r} has damping modes 0 to {vehicle.n_modes - 1}, "
                         f"got {text!r}")
    return modes


def drive_mode_banks(modes: tuple[int, ...], vehicle: Vehicle, bank: TemplateBank | None,
                     rear: TemplateBank | None, source: str | None, **build: Any) -> dict[int, ModeBanks]:
    """The template banks of the listed damping modes other than the car's default (whose are ``bank``
    and ``rear``): from model file ``source`` (``--bank-from``), which must hold each, built in the
    mode its metadata records; else built here like ``bank`` and ``rear`` by simulating the car in each
    mode (:func:`~replay.sim.fit_bank.bank_like`, about 8 min a mode on two cores; ``build``: its
    keywords)."""
    others = sorted(set(modes) - {vehicle.default_mode})
    if bank is None or not others:
        return {}
    if source:
        from onboard.detection.modebanks import bank_mode
        from onboard.detection.trees import read_arrays, read_meta
        own = bank_mode(read_meta(source), f"--bank-from {source}")
        if own is not None and own != vehicle.default_mode:
            raise ConfigError(f"--bank-from {source}: its bank was built in damping mode {own}, not vehicle "
                              f"{vehicle.name!r}'s default {vehicle.default_mode}")
        held = read_mode_banks(read_arrays(source), f"--bank-from {source}")
        missing = [m for m in others if m not in held or (rear is not None and held[m][1] is None)]
        if missing:
            raise ConfigError(f"--bank-from {source}: no {'rear-axle ' if rear is not None else ''}template bank "
                              f"for damping modes {', '.join(map(str, missing))} (`v2c2v sim fit-bank {source} "
                              f"--vehicle FILE --modes all` builds them)")
        return {m: (held[m][0], held[m][1] if rear is not None else None) for m in others}
    from replay.sim.fit_bank import bank_like
    out: dict[int, ModeBanks] = {}
    for m in others:
        log.info("building the template banks for damping mode %d", m)
        out[m] = (bank_like(bank, vehicle, m, **build),
                  bank_like(rear, vehicle, m, rear=True, **build) if rear is not None else None)
    return out


def bank_from(path: str | Path, vehicle: Vehicle, channels: tuple[str, ...]) -> TemplateBank:
    """The template bank stored in model file ``path``, refused unless it was built for a car of
    ``vehicle``'s name on ``channels`` (the bank is the car's response: another car's would be wrong)."""
    from onboard.detection.trees import read_arrays, read_meta
    meta, arrs = read_meta(path), read_arrays(path)        # a missing or broken file: ConfigError
    bank = TemplateBank.from_arrays(arrs, where=f"--bank-from {path}")
    if bank is None:
        raise ConfigError(f"--bank-from {path}: the model file holds no template bank")
    if meta.get("training.vehicle") != vehicle.name or bank.channels != channels:
        raise ConfigError(f"--bank-from {path}: built for vehicle {meta.get('training.vehicle')!r} on "
                          f"{', '.join(bank.channels)}, not {vehicle.name!r} on {', '.join(channels)}")
    return bank


#: samples a rear-axle template keeps before the rear axle meets its feature (the front axle's hit, a
#: speed-dependent time earlier, stays out of it but for its tail)
REAR_PRE = 3


def _delay_ms(text: str) -> tuple[float, float]:
    """``--defl-delay``'s text (MS or LO,HI) as a (LO, HI) pair, for comparing two recipes."""
    try:
        v = tuple(float(x) for x in str(text).split(","))
    except ValueError:
        return (math.nan, math.nan)
    return (v * 2) if len(v) == 1 else v     # type: ignore[return-value]


def bank_digest(bank: TemplateBank | None) -> str:
    """A digest of a bank's arrays, so that a candidate cache is not reused under another bank."""
    if bank is None:
        return ""
    import hashlib
    h = hashlib.sha256()
    arrays = bank.to_arrays()
    if bank.axle_offset_m == 0.0:        # a front-axle bank, as every bank before rear ones: as then
        arrays.pop("bank.axle_offset_m")
    if bank.n_features == len(FAMILIES) and bank.noise_classes in ((), ("B",)):
        # one class B group, as every bank before groups existed: the digest of those days, so their
        # caches stay valid
        arrays = {k: a for k, a in arrays.items() if not k.endswith(("groups", "noise_classes"))}
    for k, a in sorted(arrays.items()):
        h.update(k.encode())
        h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()[:16]


def read_cache(path: str | Path, key: tuple, grow: bool = False) -> list[DriveCandidates] | None:
    """The cached candidates if ``path`` holds those of ``key``; None (and a warning) otherwise.  With
    ``grow``, also those of a cache of the same recipe on fewer drives (``key[0]`` is the number of
    drives): the first drives of ``key``'s, the caller collects the rest.
    The file is the trainer's own (``--cache``), read with pickle: do not point it at others' files."""
    import pickle
    try:
        with open(path, "rb") as f:
            cached_key, cached = pickle.load(f)
    except FileNotFoundError:
        return None
    except Exception as e:
        log.warning("%s is not a candidate cache (%s); collecting afresh", path, e)
        return None
    if (grow and isinstance(cached_key, tuple) and len(cached_key) == len(key) and cached_key[1:] == key[1:]
            and isinstance(cached_key[0], int) and cached_key[0] < key[0] and len(cached) == cached_key[0]):
        log.info("candidates of the first %d of %d drives from %s; collecting the rest", len(cached), key[0], path)
        return cached
    if cached_key != key:
        log.warning("%s holds other drives or another layout; collecting afresh", path)
        return None
    log.info("candidates of %d drives from %s", len(cached), path)
    return cached


def load_cache(path: str | Path) -> tuple[WindowLayout, list[DriveCandidates]]:
    """The layout and candidates of any cache the trainer wrote (``--cache``), for the benchmarks that
    refit on it; ValueError with the reason for anything else.  Read with pickle: the trainer's own
    files only."""
    import pickle
    try:
        with open(path, "rb") as f:
            key, drives = pickle.load(f)
        layout = key[5]
    except (OSError, pickle.UnpicklingError, EOFError, ValueError, TypeError, IndexError, AttributeError) as e:
        raise ValueError(f"{path}: not a train-detector candidate cache ({e})") from None
    if not isinstance(layout, WindowLayout) or not all(isinstance(d, DriveCandidates) for d in drives):
        raise ValueError(f"{path}: not a train-detector candidate cache")
    return layout, drives


def cmd_train_detector(args: argparse.Namespace) -> int:
    if args.checkpoint is not None and args.checkpoint < 0:
        raise ValueError(f"--checkpoint: a number of drives, 0 or more, got {args.checkpoint}")
    if args.checkpoint is not None and not args.cache:
        raise ValueError("--checkpoint: writes the --cache file while collecting; give --cache too")
    if args.drives < 10:
        raise ValueError(f"--drives: need at least 10 (5 folds of 2), got {args.drives}")
    if not 0.5 <= args.precision < 1.0:
        raise ValueError(f"--precision: must be in [0.5, 1), got {args.precision}")
    if not (args.duration >= 30.0 and 0.0 <= args.off < 1.0 and args.jobs >= 1):
        raise ValueError("--duration must be >= 30 s, --off in [0, 1), --jobs >= 1")
    if not (math.isfinite(args.town) and 0.0 <= args.town <= 1.0):
        raise ValueError(f"--town: a share of the drives in [0, 1], got {args.town}")
    if not (math.isfinite(args.c0) and 0.0 < args.c0 < 10.0):
        raise ValueError(f"--c0: a fraction of th2 in (0, 10), got {args.c0}")
    from replay.sim.road import ISO8608_GD0
    road_classes = args.road_classes.strip().upper()
    if not road_classes or set(road_classes) - set(ISO8608_GD0) or len(road_classes) % 2 == 0:
        raise ValueError(f"--road-classes: an odd number of the letters {''.join(ISO8608_GD0)} (drive k's plant "
                         f"is off for odd k, so each class meets both), got {args.road_classes!r}")
    renderings = tuple(r.strip() for r in args.renderings.split(",") if r.strip())
    if not renderings or set(renderings) - set(RENDERINGS):
        raise ValueError(f"--renderings: a comma list of {', '.join(RENDERINGS)}, got {args.renderings!r}")
    try:
        noise = tuple(float(x) for x in args.noise.split(","))
    except ValueError:
        noise = ()
    if len(noise) != 2 or not all(math.isfinite(x) for x in noise) or not 0.0 < noise[0] <= noise[1]:
        raise ValueError(f"--noise: LO,HI with 0 < LO <= HI, got {args.noise!r}")
    period_ms = PipelineConfig().runtime.period_s * 1000.0
    try:
        delay = tuple(float(x) for x in args.defl_delay.split(","))
    except ValueError:
        delay = ()
    if len(delay) == 1:
        delay = delay * 2
    if len(delay) != 2 or not all(math.isfinite(x) for x in delay) or not 0.0 <= delay[0] <= delay[1] < period_ms:
        raise ValueError(f"--defl-delay: MS or LO,HI in milliseconds, 0 <= LO <= HI < {period_ms:g}, "
                         f"got {args.defl_delay!r}")
    delay_s = (delay[0] / 1000.0, delay[1] / 1000.0)
    if args.plant_bands.strip().lower() == "none":
        bands: tuple[float, ...] = ()
    else:
        try:
            bands = tuple(float(x) for x in args.plant_bands.split(","))
        except ValueError:
            raise ValueError(f"--plant-bands: a comma list of band edges or 'none', got {args.plant_bands!r}") from None
    vehicle = load_vehicle(args.vehicle)  # a bad vehicle file is refused here, not in every worker
    modes = parse_damping_modes(args.damping_modes, vehicle)   # refused here, before a bank is built
    family = FamilySpread() if args.family else None
    # bad band edges too, before the bank is built
    plant_bands(WindowLayout(plant_bands=bands), vehicle, PipelineConfig().runtime.period_s)
    channels = window_channels(vehicle)
    from replay.sim.template_bank import NOISE_CLASSES
    classes = NOISE_CLASSES if args.noise_classes is None else tuple(
        c.strip().upper() for c in args.noise_classes.split(",") if c.strip())
    if not classes or set(classes) - set(ISO8608_GD0) or len(set(classes)) < len(classes):
        raise ValueError(f"--noise-classes: distinct road classes of {', '.join(ISO8608_GD0)}, got {args.noise_classes!r}")
    bank = None
    if args.bank_from and not args.no_templates:
        bank = bank_from(args.bank_from, vehicle, channels)
        from onboard.detection.trees import read_meta
        was = read_meta(args.bank_from).get("training.defl_delay_ms", "0")
        if _delay_ms(was) != _delay_ms(args.defl_delay):
            raise ConfigError(f"--bank-from {args.bank_from}: its bank is for deflections {was} ms late, "
                              f"not {args.defl_delay} ms")
        if args.noise_classes is not None and bank.noise_classes != classes:
            raise ConfigError(f"--bank-from {args.bank_from}: its bank is whitened against "
                              f"{','.join(bank.noise_classes) or '(not recorded)'}, not {','.join(classes)}")
    elif not args.no_templates:
        from replay.sim.template_bank import build_bank
        bank = build_bank(vehicle, channels, jobs=args.jobs, road_classes=classes,
                          defl_delay_s=(delay_s[0] + delay_s[1]) / 2)
    rear = None
    if args.rear_bank and not args.no_templates:
        if args.bank_from:
            from onboard.detection.trees import read_arrays
            rear = TemplateBank.from_arrays(read_arrays(args.bank_from), prefix="rear_bank.",
                                            where=f"--bank-from {args.bank_from}")
            if rear is not None and (set(rear.channels) - set(channels)
                                     or abs(rear.axle_offset_m - vehicle.wheelbase_m) > 1e-9):
                raise ConfigError(f"--bank-from {args.bank_from}: its rear-axle bank is on {', '.join(rear.channels)}, "
                                  f"{rear.axle_offset_m} m on, not this car's ({vehicle.wheelbase_m} m wheelbase)")
        if rear is None:
            from replay.sim.template_bank import build_bank
            rear = build_bank(vehicle, channels, pre=REAR_PRE, jobs=args.jobs, road_classes=classes,
                              defl_delay_s=(delay_s[0] + delay_s[1]) / 2, rear=True)
    mode_banks = drive_mode_banks(modes, vehicle, bank, rear, args.bank_from, jobs=args.jobs,
                                  defl_delay_s=(delay_s[0] + delay_s[1]) / 2)
    layout = WindowLayout(channels=channels, templates=bank.n_features if bank is not None else 0,
                          rear_templates=rear.n_features if rear is not None else 0,
                          plant_bands=bands, c0=args.c0)
    key = (args.drives, args.seed0, args.duration, args.off, args.vehicle, layout, renderings, noise,
           bank_digest(bank)) + (("runtime knows the plant",) if args.runtime_knows_plant else ()) + (
           (f"road classes {road_classes}",) if road_classes != ROAD_CLASSES else ()) + (
           (f"deflections late {delay_s}",) if delay_s[1] > 0 else ()) + (
           (f"rear bank {bank_digest(rear)}",) if rear is not None else ()) + (
           (f"family {family.describe()}",) if family is not None else ()) + (
           (f"town {args.town:g}",) if args.town > 0 else ()) + (
           (f"damping modes {modes}",) + tuple(f"mode {m} banks {bank_digest(f)} {bank_digest(r)}"
                                               for m, (f, r) in sorted(mode_banks.items())) if modes else ())
    drives = collect_cached(args.cache, key, args.drives, args.seed0, args.duration, args.off, args.vehicle,
                            layout, args.jobs, renderings=renderings, noise=noise, bank=bank,
                            runtime_knows_plant=args.runtime_knows_plant, road_classes=road_classes,
                            defl_delay_s=delay_s, rear_bank=rear, family=family, damping_modes=modes,
                            mode_banks=mode_banks or None, town=args.town, every=args.checkpoint)
    models, figures = train(drives, layout, args.precision,
                            training={"renderings": ",".join(renderings), "noise": args.noise,
                                      "seed0": str(args.seed0), "plant_off": str(args.off),
                                      "vehicle": vehicle.name, "wheelbase_m": f"{vehicle.wheelbase_m:g}"}
                            | ({"road_classes": road_classes} if road_classes != ROAD_CLASSES else {})
                            | ({"defl_delay_ms": args.defl_delay} if delay_s[1] > 0 else {})
                            | ({"runtime_knows_plant": "true"} if args.runtime_knows_plant else {})
                            | ({"family": family.describe()} if family is not None else {})
                            | ({"damping_modes": ",".join(map(str, modes))} if modes else {})
                            | ({"town": f"{args.town:g}"} if args.town > 0 else {}),
                            estimator_outputs=estimator_outputs(vehicle),
                            extra_meta=({"bank.damping_mode": str(vehicle.default_mode),
                                         "bank.modes": ",".join(map(str, sorted({vehicle.default_mode, *mode_banks}))),
                                         "bank.cs_ns_per_m": ",".join(f"{c:g}" for c in vehicle.damping_modes_ns_per_m)}
                                        if bank is not None else {}))
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    extra = (bank.to_arrays() if bank is not None else {}) | (rear.to_arrays("rear_bank.") if rear is not None else {})
    for m, (front_m, rear_m) in sorted(mode_banks.items()):
        extra |= mode_bank_arrays(m, front_m, rear_m)
    save_models(args.out, models, extra or None)
    log.info("wrote %s: %s", args.out, figures)
    import json
    print(json.dumps({"model": str(args.out), **figures}))
    return 0
