"""How much of a small pothole's template score survives an arrival off the bank's phase and speed.

The learned decision's template scores (``onboard/detection/templates.py``) are
whitened matched filters, and a whitened filter is sharp.  The car meets a
pothole at any instant between two 100 Hz ticks and at any speed between two
of the bank's bins (2.5 m/s apart), so what counts is how much of the score an
arrival *off* the template's phase and speed keeps.  For each speed S this
builds two banks of one small pothole (0.3 m × 35 mm, left) for the bins
S − 2.5, S, S + 2.5 m/s (``replay/sim/template_bank.py``):

* ``one phase, full window``: the recipe shipped until 2026-12-13, the template at
  one arrival phase, its window 0.3 s after the front axle's arrival (holding
  the rear axle's hit above ~10 m/s);
* ``shipped``: four phases (0, 2.5, 5, 7.5 ms) and each bin's window ending
  before the rear axle's hit at the bin's top speed.

Then the car drives over the pothole alone (class A, noise-free, through the
DBC and the pipeline) at S + Δv with arrival phase φ, and the benchmark
prints the family score's energy (explained energy, exp(score) − 1) relative
to that of the arrival at S on the template's phase: 1 keeps it all.

Run: python benchmarks/template_robustness.py [--speeds 12.5,20] [--offsets 0,0.3,0.625,1] [--phases-ms 0,2.5,5]
"""
from __future__ import annotations

import argparse
import dataclasses
import logging

import numpy as np

from onboard.detection.templates import FAMILIES
from onboard.detection.window import WindowLayout
from onboard.vehicle import load_vehicle
from replay.sim.road import Feature
from replay.sim.template_bank import X0, build_bank, pipeline_rows, steady_drive
from replay.sim.train_detector import window_channels

log = logging.getLogger("benchmarks.template_robustness")
POTHOLE = Feature("small_pothole_left", 0.0, 0.3, "left", -0.035, {"edge_m": 0.02})


def energy(bank, vehicle, channels, speed: float, bin_speed: float, phase_s: float) -> float:
    """Explained energy of the small-left family at the arrival (+3 ticks, where ŵ peaks) of a drive at
    ``speed`` whose front axle meets the pothole ``phase_s`` after the bin's whole-second instant."""
    x0 = max(X0, 5.0 * bin_speed) * speed / bin_speed + speed * phase_s
    r = steady_drive(vehicle, speed, "A", [dataclasses.replace(POTHOLE, x_start_m=x0)], False, x0 / speed + 2.0)
    t, ch = pipeline_rows(r, vehicle, channels)
    k = int(np.searchsorted(t, r.truth_features[0]["time"])) + 3
    lay = WindowLayout(channels=channels)
    return float(np.expm1(bank.features(t, ch, lay.defl_columns, k, speed)[FAMILIES.index("small_left")]))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--speeds", default="12.5,20")
    ap.add_argument("--offsets", default="0,0.3,0.625,1", help="speed offsets from the bin, m/s")
    ap.add_argument("--phases-ms", default="0,2.5,5")
    ap.add_argument("--vehicle", help="vehicle file (default: the shipped one)")
    args = ap.parse_args(argv)
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    logging.getLogger("onboard").setLevel(logging.ERROR)
    v = load_vehicle(args.vehicle)
    channels = window_channels(v)
    try:
        speeds = [float(x) for x in args.speeds.split(",")]
        offsets = [float(x) for x in args.offsets.split(",")]
        phases = [float(x) / 1000 for x in args.phases_ms.split(",")]
    except ValueError as e:
        ap.error(f"--speeds, --offsets and --phases-ms take comma lists of numbers ({e})")
    if any(not 5.0 <= s <= 78.0 for s in speeds) or any(not 0.0 <= p < 0.01 for p in phases):
        ap.error("--speeds: 5 … 78 m/s (a bin 2.5 m/s below each); --phases-ms: 0 … <10")
    cols = [(dv, ph) for dv in offsets for ph in phases]
    print("energy kept, relative to the arrival on the bin's speed and the template's phase")
    print(f"{'speed':>6} {'recipe':<22} " + " ".join(f"{f'+{dv:g} m/s {ph*1000:g} ms':>15}" for dv, ph in cols))
    for s in speeds:
        kw = dict(speeds=(s - 2.5, s, s + 2.5), progress=False, features=[("small_left", POTHOLE)], noise_s=120.0)
        for name, bank in (("one phase, full window", build_bank(v, channels, phases_s=(0.0,), front_only=False, **kw)),
                           ("shipped", build_bank(v, channels, **kw))):
            ref = energy(bank, v, channels, s, s, 0.0)
            kept = [energy(bank, v, channels, s + dv, s, ph) / ref for dv, ph in cols]
            print(f"{s:6.1f} {name:<22} " + " ".join(f"{k:15.2f}" for k in kept), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
