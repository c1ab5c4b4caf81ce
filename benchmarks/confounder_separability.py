"""How far the sensors can tell a small pothole from a smooth sunk manhole (the suite's main confounder).

The learned decision's false reports, once its threshold is lowered for
recall, are mostly sunk manholes (``detection_accuracy.py --operating-points``),
and its misses mostly small potholes at speed.  This benchmark asks the
signals themselves, without any detector.  For each speed it simulates (the
simulator of ``replay/sim``, the default car) each small pothole of a grid
over the suite's sizes and each sunk manhole of a grid over theirs, at the
left wheels, and takes each one's *response*: the sensor signals with the
feature less those of the same drive without it, on a class A road, with no
sensor noise or bias, each through the DBC and the pipeline as the decision
sees it (``replay/sim/template_bank.py``).  The window runs from 0.2 s before to 0.8 s after the
front axle's arrival (long enough for the rear axle's echo), on the
channels the default car has (rates of ``SuspDeflFL`` and ``SuspDeflRL``,
``BodyAccelZ``, ``RollRate``): 400 numbers.

The noise is the road itself: windows of a 300 s featureless drive of class A,
B or C at that speed, with the suite's sensor noise; their covariance Σ
(Ledoit–Wolf shrinkage, scikit-learn).  For a known response in Gaussian noise
of known covariance the best possible test has the *detectability*
d' = √(Δᵀ Σ⁻¹ Δ) (Mahalanobis distance; the errors of a test halfway are
Φ(−d'/2) each way).  It prints, medians over the pothole grid:

* ``corr``: the correlation of a pothole's response with the manhole response
  that fits it best (any of the grid, shifted by up to ±5 samples, scaled;
  plain least squares): 1 is the same shape;
* ``d' road``: pothole against plain road, what any detector has;
* ``d' manhole``: pothole against the best-fitting manhole (fit in the Σ⁻¹
  metric, any size of the grid and any scale, so an upper bound for a decision
  that does not know the sizes); below about 2 a decision mistakes one for the
  other more than 16 % of the time.

These are bounds for a decision that knew the exact response shapes; a real
one, which must learn them across speeds, sizes and plants, does worse.

With ``--axles`` it prints instead, on class B and C roads, the same two d' for three windows
(``PRE`` samples before the front axle's arrival on): up to the sample before the rear axle meets
the feature (what the front-axle template bank reads), on to ``REAR_POST`` samples after the rear
axle's arrival (both hits), and the rear part alone, from 3 samples before the rear axle's arrival
(what a rear-axle bank reads, ``v2c2v sim train-detector --rear-bank``).

Run: python benchmarks/confounder_separability.py [--speeds 8,12,16,20,25] [--axles]
"""
from __future__ import annotations

import argparse
import logging

import numpy as np

from onboard.vehicle import load_vehicle
from replay.sim.template_bank import responses, road_noise, template_features

log = logging.getLogger("bench.separability")

CHANNELS = ("SuspDeflFL", "SuspDeflRL", "BodyAccelZ", "RollRate")
BEFORE, AFTER = 20, 80          # samples (10 ms) around the front axle's arrival
MAX_LAG = 5


def trim(x: np.ndarray, lag: int = 0) -> np.ndarray:
    """The window of a response, shifted by ``lag`` samples within its margin."""
    return x[MAX_LAG + lag:len(x) - MAX_LAG + lag].ravel()


def best_fit(p: np.ndarray, manholes: list[np.ndarray], metric: np.ndarray | None = None) -> tuple[float, float]:
    """The manhole response (any of ``manholes``, shifted by up to ±MAX_LAG, scaled by α ≥ 0) nearest
    to ``p`` in the metric (identity: least squares): (its correlation with ``p``, the distance)."""
    target = trim(p)
    W = np.eye(len(target)) if metric is None else metric
    Wt = W @ target
    best, corr = np.inf, 0.0
    for m in manholes:
        for lag in range(-MAX_LAG, MAX_LAG + 1):
            x = trim(m, lag)
            Wx = W @ x
            alpha = max(float(x @ Wt) / max(float(x @ Wx), 1e-18), 0.0)
            d = target - alpha * x
            dist = float(np.sqrt(max(d @ (W @ d), 0.0)))
            if dist < best:
                best = dist
                corr = float(x @ target) / max(float(np.linalg.norm(x) * np.linalg.norm(target)), 1e-18)
    return corr, best


def grids() -> tuple[list, list]:
    """The small potholes and the sunk manholes at the left wheels among the decision's templates
    (``replay/sim/template_bank.py``: grids over the suite's sizes)."""
    feats = template_features()
    return ([f for fam, f in feats if fam == "small_left"], [f for fam, f in feats if fam == "manhole_left"])


def speeds(text: str) -> list[float]:
    """``--speeds``: a comma list of speeds in m/s, each in 2–40 (the simulator's range)."""
    try:
        vs = [float(x) for x in text.split(",") if x.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"a comma list of speeds in m/s, got {text!r}") from None
    if not vs or not all(2.0 <= x <= 40.0 for x in vs):
        raise argparse.ArgumentTypeError(f"speeds must lie in 2–40 m/s, got {text!r}")
    return vs


#: the --axles windows: samples before the front axle's arrival, and after the rear axle's
PRE, REAR_POST = 15, 30


def axle_windows(v, speed: float, potholes: list, manholes: list) -> list[str]:
    """``--axles``: per road class B and C, the median d' (road, manhole) of the front-axle window,
    both axles' window and the rear axle's alone (module docstring)."""
    rear = int(round(v.wheelbase_m / speed / 0.01))
    wins = {"front": (PRE, rear - 1), "both": (PRE, rear + REAR_POST), "rear": (-(rear - 3), rear + REAR_POST)}
    pre_all, post_all = PRE + MAX_LAG, rear + REAR_POST + MAX_LAG
    rp = responses(v, CHANNELS, speed, potholes, pre_all, post_all)
    rm = responses(v, CHANNELS, speed, manholes, pre_all, post_all)
    out = []
    for cls in "BC":
        cells = []
        for name, (a, b) in wins.items():       # a samples before the front axle's arrival (< 0: after), b after
            s0, s1 = pre_all - a - MAX_LAG, pre_all + b + MAX_LAG
            scale, W = road_noise(v, CHANNELS, speed, cls, a + b)
            ps, ms = [p[s0:s1] / scale for p in rp], [m[s0:s1] / scale for m in rm]
            road = np.median([float(np.sqrt(trim(p) @ W @ trim(p))) for p in ps])
            man = np.median([best_fit(p, ms, W)[1] for p in ps])
            cells.append(f"{name} {road:.1f} / {man:.2f}")
        out.append(f"class {cls}: " + ", ".join(cells))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--speeds", type=speeds, default=[8.0, 12.0, 16.0, 20.0, 25.0], help="m/s, comma list")
    ap.add_argument("--axles", action="store_true",
                    help="d' of the front axle's window, both axles' and the rear axle's alone (class B, C)")
    args = ap.parse_args()
    logging.basicConfig(level=logging.WARNING)
    v = load_vehicle()
    potholes, manholes = grids()
    if args.axles:
        print(f"{len(potholes)} small potholes x {len(manholes)} sunk manholes, default car, left wheels; "
              f"d' road / d' manhole, medians over the potholes")
        for speed in args.speeds:
            print(f"{speed:4.0f} m/s  " + " | ".join(axle_windows(v, speed, potholes, manholes)), flush=True)
        return
    print(f"{len(potholes)} small potholes x {len(manholes)} sunk manholes, default car, left wheels; "
          f"window -0.2..+0.8 s, channels {', '.join(CHANNELS)} (deflections as rates); medians over the potholes")
    print(f"{'speed':>6s}  {'corr':>5s}  " + "  ".join(f"d' road {c}  d' manhole {c}" for c in "ABC"))
    for speed in args.speeds:
        pre, post = BEFORE + MAX_LAG, AFTER + MAX_LAG
        rp = responses(v, CHANNELS, speed, potholes, pre, post)
        rm = responses(v, CHANNELS, speed, manholes, pre, post)
        corr = np.median([best_fit(p, rm)[0] for p in rp])
        cells = []
        for cls in "ABC":
            scale, W = road_noise(v, CHANNELS, speed, cls, BEFORE + AFTER)
            ps, ms = [p / scale for p in rp], [m / scale for m in rm]
            road = [float(np.sqrt(trim(p) @ W @ trim(p))) for p in ps]
            man = [best_fit(p, ms, W)[1] for p in ps]
            cells.append(f"{np.median(road):9.1f}  {np.median(man):12.1f}")
        print(f"{speed:6.0f}  {corr:5.2f}  " + "  ".join(cells), flush=True)


if __name__ == "__main__":
    main()
