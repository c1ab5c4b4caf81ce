"""Which plant errors cost detections: the suite with one plant parameter off the file at a time.

A car is rarely its vehicle file: load moves the sprung mass, wear the dampers,
tyre pressure the tyre stiffness, wheels and brakes the unsprung mass.  The
issue's bar holds with the plant 15–25 % off; ``detection_accuracy.py`` moves all
parameters at once, each by about 20 % in a random direction, and so cannot say
which error costs what.  Here the suite of ``detection_accuracy.py`` (the same
seeds) is replayed through the DBC and the full pipeline (the JDP and the default
decision, the runtime on the vehicle file) with the *plant* of the simulator off
in one parameter only, × (1 − f) and × (1 + f), and scored as there: recall,
precision, and the recall of the short features (small potholes, road joints)
where a plant error shows first.

Each line: 8 drives × 120 s by default, about 25 s on two cores; 13 lines.
Run: python benchmarks/plant_sensitivity.py [--drives 8] [--by 0.2] [--jobs 2]
"""
from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path

from tqdm import tqdm

from onboard.config import PipelineConfig
from onboard.replay_run import make_tracker, replay_frames
from onboard.vehicle import load_vehicle
from replay.logs import drive_frames
from replay.sim.drive import simulate_drive
from replay.sim.scoring import merge, score
from replay.workers import worker_pool

sys.path.insert(0, str(Path(__file__).resolve().parent))
from detection_accuracy import suite  # noqa: E402

#: (label, Vehicle.scaled key) of the plant parameters moved one at a time
PARAMETERS = (
    ("sprung mass m_s", "sprung_mass_kg"),
    ("spring rate k_s", "spring_rate_n_per_m"),
    ("damping c_s (every mode)", "damping_modes_ns_per_m"),
    ("roll inertia I_x", "roll_inertia_kgm2"),
    ("tyre stiffness k_t", "tire_stiffness_n_per_m"),
    ("unsprung mass m_u", "unsprung_mass_kg"),
)
SHORT = ("small_pothole", "road_joint")


def _drive(args) -> dict:
    spec, key, factor = args
    logging.getLogger("onboard").setLevel(logging.ERROR)
    v = load_vehicle()
    plant = v if key is None else v.scaled(**{key: factor})
    r = simulate_drive(spec, plant, v)
    cfg = PipelineConfig()
    res = replay_frames(drive_frames(r), v, cfg, make_tracker(v, cfg))
    sc = score(r.truth_features, [x.to_dict() for x in res.reports])
    sc["per_class"] = dict(sc["per_class"])          # a plain dict crosses the process boundary
    return sc


def short_recall(sc: dict) -> tuple[int, int]:
    """(found, total) of the small potholes and road joints."""
    found = total = 0
    for cls, (f, n) in sc["per_class"].items():
        if cls.startswith(SHORT):
            found, total = found + f, total + n
    return found, total


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--drives", type=int, default=8)
    ap.add_argument("--by", type=float, default=0.2, help="each parameter × (1 - BY) and × (1 + BY)")
    ap.add_argument("--jobs", type=int, default=2)
    args = ap.parse_args()
    if not (args.drives >= 1 and 0.0 < args.by < 0.9 and args.jobs >= 1):
        ap.error("--drives >= 1, --by in (0, 0.9), --jobs >= 1")
    logging.basicConfig(level=logging.WARNING)
    specs = list(suite(args.drives, 120.0))
    cases = [("nominal plant", None, 1.0)] + [(f"{label} x{f:g}", key, f) for label, key in PARAMETERS
                                              for f in (1 - args.by, 1 + args.by)]
    jobs = [(s, key, f) for _, key, f in cases for s in specs]
    with worker_pool(args.jobs) as ex:
        scores = list(tqdm(ex.map(_drive, jobs), total=len(jobs), desc="drives", file=sys.stderr))
    print(f"JDP + default decision, {args.drives} drives x 120 s; the plant off the file in one parameter")
    print(f"{'plant':34s} {'recall':>7s} {'precision':>9s}  {'small potholes + joints':>24s}")
    base = None
    for i, (name, _, _) in enumerate(cases):
        sc: dict = {}
        for s in scores[i * len(specs):(i + 1) * len(specs)]:
            sc = merge(sc, s)
        rec = sc["tp"] / max(sc["n_true"], 1)
        prec = sc["tp"] / max(sc["tp"] + sc["fp"], 1)
        f, n = short_recall(sc)
        base = rec if base is None else base
        print(f"{name:34s} {rec:7.3f} {prec:9.3f}  {f / max(n, 1):9.3f} ({f}/{n})"
              + ("" if i == 0 else f"   recall {rec - base:+.3f}"))


if __name__ == "__main__":
    main()
