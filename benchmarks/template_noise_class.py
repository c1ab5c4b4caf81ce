"""Whitening the template scores against the road they run on: a class B noise or a class C one, on class C roads.

The shipped bank (``replay/sim/template_bank.py``) whitens every filter against
the windows of a featureless *class B* drive.  The learned decision loses most
of its anomalies on class C roads, and most with the plant off the file (the
24-drive suite, plant off: class C recall 0.64, small potholes 0.25 / 0.45),
where the road's own excitation is four times class B's.  This benchmark asks
whether a filter whitened against class C noise separates better there.

At 15 m/s it builds the shipped bin's small-pothole and sunk-manhole templates
(both sides, four phases, the window ending before the rear axle's hit) twice:
Σ from a 300 s class B drive, and from a class C one.  Then it drives the
default car over class C roads with the simulator's random features (seeds
``--seeds``, every second one with the plant about 20 % off the file) and, at
each small pothole's and each manhole's true arrival (+3 ticks, where ŵ
peaks) and at random plain-road instants at least 1 s from any feature, takes
the family scores.  It prints the AUC of small pothole against manhole (on the
small-pothole score less the manhole score, the larger side of each) and of
small pothole against plain road (on the small-pothole score).

Run: python benchmarks/template_noise_class.py [--seeds 9000-9011]
"""
from __future__ import annotations

import argparse
import logging

import numpy as np
from sklearn.metrics import roc_auc_score

from onboard.detection.templates import FAMILIES, TemplateBank
from onboard.detection.window import WindowLayout
from onboard.vehicle import load_vehicle
from replay.sim.drive import DriveSpec, simulate_drive
from replay.sim.template_bank import PHASES_S, front_post, pipeline_rows, speed_bin, template_features
from replay.sim.train_detector import plant_off, window_channels

log = logging.getLogger("benchmarks.template_noise_class")
SPEED = 15.0
PRE, POST = 15, 30


def bank_for(v, channels, road_class: str) -> TemplateBank:
    """The shipped 15 m/s bin's small-pothole and manhole templates, whitened against ``road_class``."""
    feats = [(f, x) for f, x in template_features() if f in ("small_left", "manhole_left", "small_right", "manhole_right")]
    scale, G, norms, fams, _ = speed_bin(v, channels, SPEED, PRE, POST, 300.0, phases_s=PHASES_S,
                                      post_used=front_post(v, SPEED + 1.25, POST, 0.01), features=feats,
                                      road_classes=(road_class,))
    return TemplateBank(channels, np.array([SPEED]), scale[None], G[None], norms[None], tuple(fams), PRE, POST, -5, 10)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--seeds", default="9000-9011", help="FIRST-LAST drive seeds (odd ones: plant off)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("onboard").setLevel(logging.ERROR)
    try:
        lo, hi = (int(x) for x in args.seeds.split("-"))
    except ValueError:
        ap.error(f"--seeds: FIRST-LAST, e.g. 9000-9011, got {args.seeds!r}")
    if hi < lo:
        ap.error(f"--seeds: LAST before FIRST in {args.seeds!r}")
    v = load_vehicle(None)
    channels = window_channels(v)
    lay = WindowLayout(channels=channels)
    banks = {c: bank_for(v, channels, c) for c in ("B", "C")}
    log.info("banks built")
    rows: dict[str, dict[str, list]] = {c: {"small": [], "manhole": [], "road": []} for c in banks}
    j = {f: FAMILIES.index(f) for f in ("small_left", "small_right", "manhole_left", "manhole_right")}
    for seed in range(lo, hi + 1):
        plant = plant_off(v, 0.2, np.random.default_rng(seed)) if seed % 2 else v
        r = simulate_drive(DriveSpec(duration_s=120, seed=seed, speed_mps=SPEED, road_class="C"), plant, v)
        t, x = pipeline_rows(r, v, channels)
        at = [("small" if f["kind"].startswith("small_pothole") else "manhole", f["time"])
              for f in r.truth_features if f["kind"].startswith("small_pothole") or f["kind"] == "manhole"]
        times = np.array([f["time"] for f in r.truth_features])
        for tt in np.random.default_rng(seed).uniform(t[300], t[-300], 40):
            if np.min(np.abs(times - tt)) > 1.0:
                at.append(("road", tt))
        for what, tt in at:
            k = int(np.searchsorted(t, tt)) + 3
            if k < 100 or k > len(t) - 100:
                continue
            for c, b in banks.items():
                sc = b.features(t, x, lay.defl_columns, k, SPEED)
                rows[c][what].append((max(sc[j["small_left"]], sc[j["small_right"]]),
                                      max(sc[j["manhole_left"]], sc[j["manhole_right"]]), seed % 2))
        log.info("drive %d done", seed)
    print("class C roads, 15 m/s: AUC of the template scores")
    print(f"{'whitened against':<18} {'plant':<8} {'small':>6} {'manhole':>8} {'road':>5} {'small vs manhole':>17} {'small vs road':>14}")
    for c in banks:
        for off in (0, 1):
            S, M, R = (np.array([q for q in rows[c][w] if q[2] == off]) for w in ("small", "manhole", "road"))
            if not (len(S) and len(M) and len(R)):
                continue
            auc_sm = roc_auc_score(np.r_[np.ones(len(S)), np.zeros(len(M))], np.r_[S[:, 0] - S[:, 1], M[:, 0] - M[:, 1]])
            auc_sr = roc_auc_score(np.r_[np.ones(len(S)), np.zeros(len(R))], np.r_[S[:, 0], R[:, 0]])
            print(f"{'class ' + c:<18} {'off' if off else 'nominal':<8} {len(S):6d} {len(M):8d} {len(R):5d} "
                  f"{auc_sm:17.3f} {auc_sr:14.3f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
